//! Sensor and pipeline conditions shared by the stages, as health flags of the next
//! document. A condition is either held (set while it lasts: a stalled camera) or an
//! event (raised once: a clock jump); either way the next document carries it, so a
//! short outage between two documents is not lost.

use std::sync::atomic::{AtomicU32, Ordering};

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Flag {
    LeftCamera,
    RightCamera,
    /// The serial reader heard nothing for its silence timeout, or lost the port.
    GnssSilent,
    /// An exposure without a GPS/INS solution within `max_gnss_gap_s`.
    GnssGap,
    TimeSync,
    FramesDropped,
    Stalled,
}

impl Flag {
    const ALL: [Flag; 7] = [
        Flag::LeftCamera,
        Flag::RightCamera,
        Flag::GnssSilent,
        Flag::GnssGap,
        Flag::TimeSync,
        Flag::FramesDropped,
        Flag::Stalled,
    ];

    fn bit(self) -> u32 {
        1 << self as u32
    }

    /// The document's flag name (conventions.md).
    pub fn name(self) -> &'static str {
        match self {
            Flag::LeftCamera | Flag::RightCamera => "CAMERA_TIMEOUT",
            Flag::GnssSilent | Flag::GnssGap => "GNSS_TIMEOUT",
            Flag::TimeSync => "TIME_SYNC",
            Flag::FramesDropped => "FRAMES_DROPPED",
            Flag::Stalled => "STAGE_STALLED",
        }
    }
}

#[derive(Debug, Default)]
pub struct Flags {
    held: AtomicU32,
    seen: AtomicU32,
}

impl Flags {
    /// Holds or releases a condition.
    pub fn set(&self, f: Flag, on: bool) {
        if on {
            self.held.fetch_or(f.bit(), Ordering::SeqCst);
            self.seen.fetch_or(f.bit(), Ordering::SeqCst);
        } else {
            self.held.fetch_and(!f.bit(), Ordering::SeqCst);
        }
    }

    /// A one-off event.
    pub fn raise(&self, f: Flag) {
        self.seen.fetch_or(f.bit(), Ordering::SeqCst);
    }

    pub fn is_held(&self, f: Flag) -> bool {
        self.held.load(Ordering::SeqCst) & f.bit() != 0
    }

    /// What the next document must carry; events are consumed.
    pub fn take(&self) -> u32 {
        self.held.load(Ordering::SeqCst) | self.seen.swap(0, Ordering::SeqCst)
    }
}

/// Flag names of `bits`, each once, in a fixed order.
pub fn names(bits: u32, out: &mut heapless::Vec<&'static str, 8>) {
    out.clear();
    for f in Flag::ALL {
        if bits & f.bit() != 0 && !out.contains(&f.name()) {
            let _ = out.push(f.name());
        }
    }
}
