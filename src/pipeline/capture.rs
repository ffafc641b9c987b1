//! One camera: frames into pooled buffers, on to the synchroniser. Never waits for it:
//! short of buffers, it takes back the oldest frame still queued (dropped, counted).

use super::lane::{Backpressure, Lane, Pool};
use super::{Flag, FrameMsg, Settings, Shared};
use crate::capture::synthetic::monotonic_ns;
use crate::capture::{CaptureError, FrameBuf, FrameSource};
use crate::sync::Side;
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::thread::{self, JoinHandle};
use std::time::Duration;

pub(super) fn spawn(
    side: Side,
    mut source: Box<dyn FrameSource>,
    pool: Pool<FrameBuf>,
    out: Lane<FrameMsg>,
    shared: &Arc<Shared>,
    settings: &Settings,
) -> JoinHandle<()> {
    let shared = shared.clone();
    let timeout = settings.camera_timeout;
    let blocking = settings.backpressure == Backpressure::Block;
    super::spawn_stage(
        format!("capture-{}", side.name()),
        shared.clone(),
        move || {
            run(
                side,
                source.as_mut(),
                &pool,
                &out,
                &shared,
                timeout,
                blocking,
            )
        },
    )
}

/// Unusable frames in a row that make an outage (`CAMERA_TIMEOUT`, and a pause before
/// the next attempt) rather than a frame skipped.
const UNUSABLE_OUTAGE: u32 = 5;

fn run(
    side: Side,
    source: &mut dyn FrameSource,
    pool: &Pool<FrameBuf>,
    out: &Lane<FrameMsg>,
    shared: &Shared,
    timeout: Duration,
    blocking: bool,
) {
    let i = side.index();
    let c = &shared.counters;
    let flag = if side == Side::Left {
        Flag::LeftCamera
    } else {
        Flag::RightCamera
    };
    let mut outage = false;
    let mut unusable_in_a_row = 0;
    while !shared.stop.load(Ordering::Relaxed) {
        let Some(mut buf) = buffer(pool, out, shared, i, blocking) else {
            continue;
        };
        match source.next_frame(&mut buf, timeout) {
            Ok(meta) => {
                if outage {
                    eprintln!(
                        "srecal: camera {} ({}): frames again",
                        side.name(),
                        source.name()
                    );
                    outage = false;
                }
                shared.flags.set(flag, false);
                unusable_in_a_row = 0;
                c.frames[i].fetch_add(1, Ordering::Relaxed);
                let msg = FrameMsg {
                    side,
                    meta,
                    buf,
                    received_ns: monotonic_ns(),
                };
                let dropped = &c.capture_dropped[i];
                if !out.send(msg, dropped, &shared.stop, |old| {
                    shared.flags.raise(Flag::FramesDropped);
                    pool.put(old.buf)
                }) {
                    break;
                }
            }
            Err(CaptureError::End) => {
                pool.put(buf);
                break;
            }
            // one frame that cannot be used (a corrupt MJPEG frame, an unreadable image)
            // while the stream goes on: counted and skipped, not an outage
            Err(CaptureError::Other(e)) if unusable_in_a_row + 1 < UNUSABLE_OUTAGE => {
                pool.put(buf);
                unusable_in_a_row += 1;
                let n = c.capture_errors[i].fetch_add(1, Ordering::Relaxed) + 1;
                if n == 10u64.pow(n.ilog10()) {
                    eprintln!(
                        "srecal: camera {} ({}): a frame skipped: {e} ({n} so far)",
                        side.name(),
                        source.name()
                    );
                }
            }
            Err(e) => {
                pool.put(buf);
                shared.flags.set(flag, true);
                if !outage {
                    c.camera_timeouts[i].fetch_add(1, Ordering::Relaxed);
                    eprintln!(
                        "srecal: camera {} ({}): {e} (CAMERA_TIMEOUT)",
                        side.name(),
                        source.name()
                    );
                    outage = true;
                }
                if !matches!(e, CaptureError::Timeout) {
                    c.capture_errors[i].fetch_add(1, Ordering::Relaxed);
                    // a vanished device: do not spin while it comes back
                    thread::sleep(timeout);
                }
            }
        }
    }
}

/// A free buffer: from the pool, else the oldest frame still queued (dropped), else
/// wait a little for one to come back.
fn buffer(
    pool: &Pool<FrameBuf>,
    out: &Lane<FrameMsg>,
    shared: &Shared,
    i: usize,
    blocking: bool,
) -> Option<FrameBuf> {
    if let Some(b) = pool.get() {
        return Some(b);
    }
    if !blocking {
        if let Some(old) = out.take_oldest() {
            shared.counters.capture_dropped[i].fetch_add(1, Ordering::Relaxed);
            shared.flags.raise(Flag::FramesDropped);
            return Some(old.buf);
        }
    }
    pool.get_timeout(Duration::from_millis(20))
}
