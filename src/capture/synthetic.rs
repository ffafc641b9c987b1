//! A deterministic camera: a textured pattern that scrolls a fixed number of pixels per
//! frame, with increasing sequence numbers and timestamps on a regular grid.
//!
//! It stands in for a V4L2 device wherever the machine has none (tests, the end-to-end
//! pipeline). A [`SyntheticControl`] handle makes it misbehave the way real cameras do:
//! stall (no frames: `CAMERA_TIMEOUT`), drop frames (sequence gaps), jump its clock
//! (`TIME_SYNC`). [`pair`] gives a left and a right source from one generator, as an
//! external trigger would: same sequence numbers, the right image shifted by a
//! disparity, its timestamp offset and jittered.
//!
//! Frame `k` (counted from 0) is the same for any pacing: sequence `start_sequence + k`,
//! time `start_ns + k·period + offset + jitter(k) + Σ clock jumps`, pixels
//! `texture(x + k·velocity.0 + disparity, y + k·velocity.1)`.

use super::{CaptureError, FrameBuf, FrameMeta, FrameSource};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicI64, AtomicU32, Ordering};
use std::time::{Duration, Instant};

/// How fast frames come.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Pacing {
    /// Frame `k` is not delivered before `k·period` after the source was made (like a
    /// camera); a late caller gets the frames that are due at once, none is dropped.
    RealTime,
    /// Every call returns the next frame at once (tests, benchmarks).
    Unpaced,
}

#[derive(Clone, Debug, PartialEq)]
pub struct SyntheticConfig {
    pub width: u32,
    pub height: u32,
    /// Frame rate, Hz (> 0).
    pub fps: f64,
    pub pacing: Pacing,
    pub start_sequence: u32,
    /// Time stamp of frame 0, ns; `None`: CLOCK_MONOTONIC when the source is made, so
    /// real-time frames carry host times like a V4L2 driver's.
    pub start_ns: Option<u64>,
    /// Pattern motion, pixels per frame (x right, y down).
    pub velocity: (i32, i32),
    /// Selects the texture.
    pub seed: u64,
}

impl Default for SyntheticConfig {
    fn default() -> Self {
        SyntheticConfig {
            width: 640,
            height: 480,
            fps: 10.0,
            pacing: Pacing::Unpaced,
            start_sequence: 0,
            start_ns: Some(1_000_000_000),
            velocity: (2, 1),
            seed: 1,
        }
    }
}

/// The right source of a [`pair`], relative to the left.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct PairOptions {
    /// Added to every right time stamp, ns (a constant trigger-to-exposure delay).
    pub offset_ns: i64,
    /// Right time stamps also move by a deterministic pseudo-random amount in
    /// `[-jitter_ns, jitter_ns]`; must stay below a quarter period (order kept).
    pub jitter_ns: u64,
    /// The right image sees the texture this many pixels further right.
    pub disparity_px: i32,
}

/// Misbehaviour switches of one synthetic source; clones act on the same source and may
/// be used from any thread.
#[derive(Clone, Debug, Default)]
pub struct SyntheticControl {
    inner: Arc<Shared>,
}

#[derive(Debug, Default)]
struct Shared {
    stalled: AtomicBool,
    unplugged: AtomicBool,
    drop_next: AtomicU32,
    clock_jump_ns: AtomicI64,
}

impl SyntheticControl {
    /// While stalled, `next_frame` waits out its timeout and returns
    /// [`CaptureError::Timeout`]; frames that fall due meanwhile are lost (sequence gap).
    pub fn set_stalled(&self, stalled: bool) {
        self.inner.stalled.store(stalled, Ordering::SeqCst);
    }

    /// While unplugged, `next_frame` returns [`CaptureError::Disconnected`] at once, as a
    /// V4L2 camera whose cable was pulled does.
    pub fn set_unplugged(&self, unplugged: bool) {
        self.inner.unplugged.store(unplugged, Ordering::SeqCst);
    }

    /// Skips the next `n` frames: the driver dropped them, their sequence numbers are
    /// missing.
    pub fn drop_frames(&self, n: u32) {
        self.inner.drop_next.fetch_add(n, Ordering::SeqCst);
    }

    /// Moves every later time stamp by `delta_ns` (a clock step; negative goes back).
    pub fn jump_clock(&self, delta_ns: i64) {
        self.inner
            .clock_jump_ns
            .fetch_add(delta_ns, Ordering::SeqCst);
    }

    fn stalled(&self) -> bool {
        self.inner.stalled.load(Ordering::SeqCst)
    }

    /// Takes one pending drop, if any.
    fn take_drop(&self) -> bool {
        self.inner
            .drop_next
            .fetch_update(Ordering::SeqCst, Ordering::SeqCst, |n| n.checked_sub(1))
            .is_ok()
    }
}

/// One synthetic camera; implements [`FrameSource`].
pub struct Synthetic {
    cfg: SyntheticConfig,
    name: String,
    period_ns: u64,
    start_ns: u64,
    /// Wall-clock instant of frame 0 (real-time pacing).
    epoch: Instant,
    /// Index of the next frame.
    k: u64,
    side: PairOptions,
    control: SyntheticControl,
}

impl Synthetic {
    /// A single camera; fails only on a bad configuration (size, rate).
    pub fn new(cfg: SyntheticConfig) -> Result<Synthetic, CaptureError> {
        Synthetic::with_side(cfg, "synthetic", PairOptions::default(), Instant::now())
    }

    fn with_side(
        cfg: SyntheticConfig,
        name: &str,
        side: PairOptions,
        epoch: Instant,
    ) -> Result<Synthetic, CaptureError> {
        check(&cfg, &side)?;
        let period_ns = (1e9 / cfg.fps).round() as u64;
        let start_ns = cfg.start_ns.unwrap_or_else(monotonic_ns);
        Ok(Synthetic {
            cfg,
            name: name.into(),
            period_ns,
            start_ns,
            epoch,
            k: 0,
            side,
            control: SyntheticControl::default(),
        })
    }

    /// A handle to stall it, drop frames or jump its clock.
    pub fn control(&self) -> SyntheticControl {
        self.control.clone()
    }

    /// The configuration it was made with.
    pub fn config(&self) -> &SyntheticConfig {
        &self.cfg
    }

    /// Nominal frame period, ns.
    pub fn period_ns(&self) -> u64 {
        self.period_ns
    }

    /// When frame `k` is due on the wall clock (real-time pacing).
    fn due(&self, k: u64) -> Instant {
        self.epoch + Duration::from_nanos(k.saturating_mul(self.period_ns))
    }

    /// Sleeps until `until` or `deadline`, whichever is first; false if the deadline came.
    fn wait_until(until: Instant, deadline: Instant) -> bool {
        let now = Instant::now();
        if until > deadline {
            std::thread::sleep(deadline.saturating_duration_since(now));
            return false;
        }
        std::thread::sleep(until.saturating_duration_since(now));
        true
    }

    /// A stall: wait out the timeout (waking early if released), losing the frames that
    /// fell due meanwhile.
    fn stall(&mut self, deadline: Instant) -> Result<(), CaptureError> {
        if !self.control.stalled() {
            return Ok(());
        }
        while self.control.stalled() {
            let now = Instant::now();
            if now >= deadline {
                self.skip_due_frames(now);
                return Err(CaptureError::Timeout);
            }
            std::thread::sleep((deadline - now).min(Duration::from_millis(2)));
        }
        self.skip_due_frames(Instant::now());
        Ok(())
    }

    fn skip_due_frames(&mut self, now: Instant) {
        if self.cfg.pacing == Pacing::RealTime {
            let elapsed = now.saturating_duration_since(self.epoch).as_nanos() as u64;
            self.k = self.k.max(elapsed / self.period_ns);
        }
    }

    fn meta(&self, k: u64) -> FrameMeta {
        let jump = self.control.inner.clock_jump_ns.load(Ordering::SeqCst);
        let t = self.start_ns as i128
            + (k as i128) * self.period_ns as i128
            + self.side.offset_ns as i128
            + jitter(self.cfg.seed, k, self.side.jitter_ns) as i128
            + jump as i128;
        FrameMeta {
            sequence: self.cfg.start_sequence.wrapping_add(k as u32),
            t_mono_ns: t.clamp(0, u64::MAX as i128) as u64,
            width: self.cfg.width,
            height: self.cfg.height,
        }
    }

    fn render(&self, k: u64, buf: &mut FrameBuf) {
        buf.resize(self.cfg.width, self.cfg.height);
        let (vx, vy) = self.cfg.velocity;
        let x0 = (k as i64 * vx as i64 + self.side.disparity_px as i64) as u32;
        let y0 = (k as i64 * vy as i64) as u32;
        render_texture(self.cfg.seed, x0, y0, buf);
    }
}

impl FrameSource for Synthetic {
    fn next_frame(
        &mut self,
        buf: &mut FrameBuf,
        timeout: Duration,
    ) -> Result<FrameMeta, CaptureError> {
        if self.control.inner.unplugged.load(Ordering::SeqCst) {
            return Err(CaptureError::Disconnected(format!(
                "{} unplugged",
                self.name
            )));
        }
        let deadline = Instant::now() + timeout;
        loop {
            self.stall(deadline)?;
            if self.cfg.pacing == Pacing::RealTime && !Self::wait_until(self.due(self.k), deadline)
            {
                return Err(CaptureError::Timeout);
            }
            let k = self.k;
            self.k += 1;
            if self.control.take_drop() {
                continue;
            }
            if self.control.stalled() {
                continue; // stalled while we slept: this frame is lost too
            }
            self.render(k, buf);
            return Ok(self.meta(k));
        }
    }

    fn name(&self) -> &str {
        &self.name
    }
}

/// A left and a right camera on one external trigger: same frames, same sequence
/// numbers, the right one shifted and offset by `right`. Each has its own control (stall
/// or drop one side only); the pattern and the pacing are shared.
pub fn pair(
    cfg: SyntheticConfig,
    right: PairOptions,
) -> Result<(Synthetic, Synthetic), CaptureError> {
    // one start time for both, even when it is read from the clock
    let cfg = SyntheticConfig {
        start_ns: Some(cfg.start_ns.unwrap_or_else(monotonic_ns)),
        ..cfg
    };
    let epoch = Instant::now();
    let left = Synthetic::with_side(cfg.clone(), "synthetic left", PairOptions::default(), epoch)?;
    let right = Synthetic::with_side(cfg, "synthetic right", right, epoch)?;
    Ok((left, right))
}

fn check(cfg: &SyntheticConfig, side: &PairOptions) -> Result<(), CaptureError> {
    let bad = |s: String| Err(CaptureError::Other(format!("synthetic camera: {s}")));
    if cfg.width == 0 || cfg.height == 0 || cfg.width > 16384 || cfg.height > 16384 {
        return bad(format!(
            "size {}×{} must be within 1..16384 each way",
            cfg.width, cfg.height
        ));
    }
    if !(cfg.fps.is_finite() && cfg.fps > 0.0 && cfg.fps <= 1e6) {
        return bad(format!("fps {} must be within (0, 1e6]", cfg.fps));
    }
    let period_ns = 1e9 / cfg.fps;
    if side.jitter_ns as f64 >= period_ns / 4.0 {
        return bad(format!(
            "jitter {} ns must stay below a quarter period ({:.0} ns)",
            side.jitter_ns,
            period_ns / 4.0
        ));
    }
    Ok(())
}

/// Deterministic jitter of frame `k` in `[-amp, amp]`.
fn jitter(seed: u64, k: u64, amp: u64) -> i64 {
    if amp == 0 {
        return 0;
    }
    let h = mix(seed ^ 0x6a09_e667_f3bc_c908, k);
    (h % (2 * amp + 1)) as i64 - amp as i64
}

/// Blocks of 8 and 32 pixels with pseudo-random grey levels: strong corners at several
/// scales for a feature detector, cheap to draw.
fn render_texture(seed: u64, x0: u32, y0: u32, buf: &mut FrameBuf) {
    let w = buf.width as usize;
    for (y, row) in buf.data.chunks_exact_mut(w).enumerate() {
        let ty = y0.wrapping_add(y as u32);
        for (x, p) in row.iter_mut().enumerate() {
            let tx = x0.wrapping_add(x as u32);
            let fine = cell(seed, tx >> 3, ty >> 3) as u32;
            let coarse = cell(seed ^ 0xc0a5e, tx >> 5, ty >> 5) as u32;
            *p = ((fine * 5 + coarse * 3) >> 3) as u8;
        }
    }
}

fn cell(seed: u64, cx: u32, cy: u32) -> u8 {
    (mix(seed, ((cx as u64) << 32) | cy as u64) >> 56) as u8
}

/// splitmix64 of `seed + x`.
fn mix(seed: u64, x: u64) -> u64 {
    let mut z = seed.wrapping_add(x).wrapping_mul(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// CLOCK_MONOTONIC, ns: the clock V4L2 drivers stamp buffers with.
pub fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid timespec to write into; CLOCK_MONOTONIC always exists.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}
