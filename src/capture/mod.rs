//! Camera capture behind one small trait, so the pipeline does not know whether frames
//! come from a V4L2 device, a recorded dataset or the synthetic scene.
//!
//! Frames are 8-bit grey (the front end works on intensity); a source that delivers
//! YUYV or MJPEG converts into the caller's buffer. The caller owns the buffer: a
//! source writes into it and never allocates per frame in the steady state.

pub mod dataset;
pub mod pgm;
pub mod synthetic;
pub mod v4l2;

use std::fmt;
use std::time::{Duration, Instant};

/// What the driver says about one frame; the pixels are in the caller's [`FrameBuf`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub struct FrameMeta {
    /// The driver's frame sequence number (V4L2 `sequence`); external-trigger set-ups
    /// pair left and right by it.
    pub sequence: u32,
    /// Exposure time stamp on the host's monotonic clock (CLOCK_MONOTONIC), ns; the
    /// synchroniser maps it to GPS time.
    pub t_mono_ns: u64,
    pub width: u32,
    pub height: u32,
}

/// A reusable 8-bit grey image buffer, `width × height`, row-major, no padding.
#[derive(Clone, Debug, Default)]
pub struct FrameBuf {
    pub width: u32,
    pub height: u32,
    pub data: Vec<u8>,
}

impl FrameBuf {
    pub fn new(width: u32, height: u32) -> FrameBuf {
        FrameBuf {
            width,
            height,
            data: vec![0; width as usize * height as usize],
        }
    }

    /// Makes the buffer `width × height`; allocates only when it grows.
    pub fn resize(&mut self, width: u32, height: u32) {
        self.width = width;
        self.height = height;
        self.data.resize(width as usize * height as usize, 0);
    }
}

#[derive(Debug)]
pub enum CaptureError {
    /// No frame within the timeout (a stalled camera: `CAMERA_TIMEOUT`).
    Timeout,
    /// The device went away (unplugged); the source may be reopened.
    Disconnected(String),
    /// The source has no more frames (a recording ended).
    End,
    /// Anything else, with what to do about it.
    Other(String),
}

impl fmt::Display for CaptureError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            CaptureError::Timeout => write!(f, "no frame within the timeout"),
            CaptureError::Disconnected(s) => write!(f, "camera disconnected: {s}"),
            CaptureError::End => write!(f, "end of the recording"),
            CaptureError::Other(s) => write!(f, "{s}"),
        }
    }
}

impl std::error::Error for CaptureError {}

/// `start` + `secs` (negative: `start`), for replaying recorded frame times in real
/// time; `None` when that instant cannot be represented (times far apart in a recording:
/// `Duration::from_secs_f64` and `Instant + Duration` would panic).
pub(crate) fn due_at(start: Instant, secs: f64) -> Option<Instant> {
    Duration::try_from_secs_f64(secs.max(0.0))
        .ok()
        .and_then(|d| start.checked_add(d))
}

/// A camera: one frame at a time into the caller's buffer.
pub trait FrameSource: Send {
    /// Waits up to `timeout` for the next frame and writes it into `buf` (resized to the
    /// frame's size).
    fn next_frame(
        &mut self,
        buf: &mut FrameBuf,
        timeout: Duration,
    ) -> Result<FrameMeta, CaptureError>;

    /// Human-readable name for logs ("/dev/v4l/by-id/…", "synthetic left", …).
    fn name(&self) -> &str;
}
