//! Exposure times on the GPS/INS clock, stereo pairs and the GPS/INS solution at each
//! exposure: the synchroniser's parts, pure and in fixed memory.
//!
//! - [`clock`]: host monotonic clock → GPS time from time-stamped messages (offset and
//!   drift, robust to jitter and late messages, jumps detected: TIME_SYNC), and a step
//!   check of each camera's own stamps.
//! - [`marks`]: frame sequence ↔ `MARKnTIME` event marks, when the cameras' trigger is
//!   wired to the receiver.
//! - [`pair`]: left/right frames paired within a tolerance.
//! - [`nav`]: records → solutions on one GPS time line, interpolated to exposure times;
//!   a gap longer than allowed is GNSS_TIMEOUT.

pub mod clock;
pub mod marks;
pub mod nav;
pub mod pair;

pub use clock::{ClockConfig, ClockCounters, ClockModel, StampCheck, Update};
pub use marks::{MarkCounters, MarkMatch, Marks};
pub use nav::{Assembler, LEAP_SECONDS, NavGap, NavWindow, Timeline};
pub use pair::{PairCounters, Pairer, Side};
