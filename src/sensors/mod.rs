//! On-vehicle sensor inputs of the daemon. I/O lives here, not in the math core.

pub mod serial;

pub use serial::{GnssEvent, ReaderSummary, SerialConfig, read};
