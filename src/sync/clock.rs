//! Host monotonic clock → GPS/INS clock, from time-stamped messages.
//!
//! Each timed GPS/INS message gives one sample: the host time it arrived and the GPS
//! time it carries. A message can only arrive *after* the instant it describes (serial
//! transfer, the receiver's own output latency, scheduling), so the samples lie on or
//! below the true line `gps(host)`; the model is that line's upper envelope:
//!
//! - the drift (slope) is a least-squares fit over a window of samples, refitted
//!   without the samples that sit far below it (late messages);
//! - the offset (intercept) is the upper envelope of the kept samples under that slope:
//!   the least-delayed messages fix it, jitter and late messages only ever lie below.
//!
//! A sample more than `jump_s` off the line is held back. `confirm` such samples in a
//! row that agree with each other are a clock jump (TIME_SYNC): the window restarts
//! from them. Fewer, or disagreeing ones, are single late (or corrupt) messages and are
//! only counted. While the model is young (under 10 samples), a sample well *earlier*
//! than it allows restarts it instead: the first messages read after opening a port
//! may have waited in its buffer. Fixed memory: the window is an array.

/// Samples kept for the fit (10 Hz messages: 25.6 s, enough to see a 10 ppm drift).
pub const WINDOW: usize = 256;

/// A model of fewer samples is young: an early sample restarts it (no jump).
const WARMUP: usize = 10;

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ClockConfig {
    /// A sample this far off the model (s) is late, early or a jump.
    pub jump_s: f64,
    /// Consecutive consistent off-model samples that make a jump.
    pub confirm: usize,
    /// Samples before the model is used.
    pub min_samples: usize,
    /// Floor of the robust residual scale (s) under which nothing counts as late.
    pub jitter_floor_s: f64,
}

impl Default for ClockConfig {
    fn default() -> Self {
        ClockConfig {
            jump_s: 0.05,
            confirm: 3,
            min_samples: 3,
            jitter_floor_s: 0.0005,
        }
    }
}

/// What one sample did.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Update {
    /// Joined the fit.
    Accepted,
    /// Off the model by more than `jump_s`: held back (a late message unless more follow).
    Held,
    /// The clock jumped: the model restarted from the held samples.
    Jump,
    /// Not finite, or not later than the previous sample's host time: ignored.
    Invalid,
}

#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ClockCounters {
    pub accepted: u64,
    /// Samples off the model that did not turn into a jump (late or corrupt messages).
    pub late: u64,
    pub jumps: u64,
    pub invalid: u64,
}

/// The clock model; see the module documentation.
#[derive(Clone, Debug)]
pub struct ClockModel {
    cfg: ClockConfig,
    /// Host ns and GPS s of the first sample after a (re)start: all sums are relative.
    ref_host_ns: u64,
    ref_gps: f64,
    host: [f64; WINDOW],
    gps: [f64; WINDOW],
    len: usize,
    head: usize,
    last_host_ns: Option<u64>,
    /// gps − ref_gps = offset + rate · (host − ref_host) (s).
    offset: f64,
    rate: f64,
    /// Off-model samples waiting for confirmation (host ns, gps s).
    held: [(u64, f64); 8],
    n_held: usize,
    counters: ClockCounters,
}

impl ClockModel {
    pub fn new(cfg: ClockConfig) -> ClockModel {
        ClockModel {
            cfg: ClockConfig {
                confirm: cfg.confirm.clamp(1, 8),
                min_samples: cfg.min_samples.clamp(1, WINDOW),
                ..cfg
            },
            ref_host_ns: 0,
            ref_gps: 0.0,
            host: [0.0; WINDOW],
            gps: [0.0; WINDOW],
            len: 0,
            head: 0,
            last_host_ns: None,
            offset: 0.0,
            rate: 1.0,
            held: [(0, 0.0); 8],
            n_held: 0,
            counters: ClockCounters::default(),
        }
    }

    /// Whether enough samples back the model.
    pub fn is_valid(&self) -> bool {
        self.len >= self.cfg.min_samples
    }

    pub fn counters(&self) -> ClockCounters {
        self.counters
    }

    /// Drift of the host clock against GPS time, parts per million (gps rate − 1).
    pub fn drift_ppm(&self) -> f64 {
        (self.rate - 1.0) * 1e6
    }

    /// GPS time (s) of the host instant `host_ns`; `None` until the model is valid.
    pub fn to_gps(&self, host_ns: u64) -> Option<f64> {
        self.is_valid().then(|| self.predict(host_ns))
    }

    fn predict(&self, host_ns: u64) -> f64 {
        let h = rel_s(host_ns, self.ref_host_ns);
        self.ref_gps + self.offset + self.rate * h
    }

    /// Adds one message: it arrived at `host_ns` and carries GPS time `gps`.
    pub fn update(&mut self, host_ns: u64, gps: f64) -> Update {
        if !gps.is_finite() || self.last_host_ns.is_some_and(|l| host_ns <= l) {
            self.counters.invalid += 1;
            return Update::Invalid;
        }
        self.last_host_ns = Some(host_ns);
        if self.len == 0 {
            self.restart(host_ns, gps);
            self.counters.accepted += 1;
            return Update::Accepted;
        }
        let residual = gps - self.predict(host_ns);
        if residual.abs() <= self.cfg.jump_s {
            self.counters.late += self.n_held as u64;
            self.n_held = 0;
            self.push(host_ns, gps);
            self.fit();
            self.counters.accepted += 1;
            return Update::Accepted;
        }
        if residual > self.cfg.jump_s && self.len < WARMUP {
            // Earlier than a young model allows: it was built on stale messages (bytes
            // that sat in the port's buffer before it was opened). Start again from here.
            self.counters.late += self.len as u64;
            self.restart(host_ns, gps);
            self.counters.accepted += 1;
            return Update::Accepted;
        }
        self.hold(host_ns, gps)
    }

    fn hold(&mut self, host_ns: u64, gps: f64) -> Update {
        // A held sample agrees with the previous held one when both sit on one line of
        // the current rate (a step of the clock keeps the rate).
        let agrees = |&(h0, g0): &(u64, f64)| {
            let d = (gps - g0) - self.rate * rel_s(host_ns, h0);
            d.abs() <= self.cfg.jump_s
        };
        if self.n_held > 0 && !agrees(&self.held[self.n_held - 1]) {
            self.counters.late += self.n_held as u64;
            self.n_held = 0;
        }
        self.held[self.n_held] = (host_ns, gps);
        self.n_held += 1;
        if self.n_held < self.cfg.confirm {
            return Update::Held;
        }
        let (h0, g0) = self.held[0];
        let rest = self.held;
        let n = self.n_held;
        self.n_held = 0;
        self.len = 0;
        self.restart(h0, g0);
        for &(h, g) in &rest[1..n] {
            self.push(h, g);
        }
        self.fit();
        self.counters.jumps += 1;
        self.counters.accepted += n as u64;
        Update::Jump
    }

    fn restart(&mut self, host_ns: u64, gps: f64) {
        self.ref_host_ns = host_ns;
        self.ref_gps = gps;
        self.len = 0;
        self.head = 0;
        self.push(host_ns, gps);
        self.offset = 0.0;
        // keep the rate learnt so far: a jump steps the clock, it does not change its rate
    }

    fn push(&mut self, host_ns: u64, gps: f64) {
        self.host[self.head] = rel_s(host_ns, self.ref_host_ns);
        self.gps[self.head] = gps - self.ref_gps;
        self.head = (self.head + 1) % WINDOW;
        self.len = (self.len + 1).min(WINDOW);
    }

    /// Slope by least squares without the late samples, offset by the upper envelope.
    fn fit(&mut self) {
        let n = self.len;
        if n >= 2 {
            if let Some(rate) = self.slope(|_| true) {
                self.rate = rate;
                self.offset = self.envelope();
                let scale = self.residual_scale();
                let off = self.offset;
                let rate = self.rate;
                let keep = |i: usize| self.gps[i] - (off + rate * self.host[i]) >= -5.0 * scale;
                if let Some(r) = self.slope(keep) {
                    self.rate = r;
                }
            }
        }
        self.offset = self.envelope();
    }

    fn slope(&self, keep: impl Fn(usize) -> bool) -> Option<f64> {
        let (mut n, mut sh, mut sg) = (0.0, 0.0, 0.0);
        for i in (0..self.len).filter(|&i| keep(i)) {
            n += 1.0;
            sh += self.host[i];
            sg += self.gps[i];
        }
        if n < 2.0 {
            return None;
        }
        let (mh, mg) = (sh / n, sg / n);
        let (mut shh, mut shg) = (0.0, 0.0);
        for i in (0..self.len).filter(|&i| keep(i)) {
            let dh = self.host[i] - mh;
            shh += dh * dh;
            shg += dh * (self.gps[i] - mg);
        }
        // under a second of span the drift is not observable: keep the previous rate
        (shh > 0.25 * n)
            .then(|| shg / shh)
            .filter(|r| (r - 1.0).abs() < 1e-3)
    }

    /// Largest `gps − rate·host` over the window: the least-delayed sample.
    fn envelope(&self) -> f64 {
        (0..self.len)
            .map(|i| self.gps[i] - self.rate * self.host[i])
            .fold(f64::NEG_INFINITY, f64::max)
    }

    /// Median distance below the envelope, floored: the typical message jitter.
    fn residual_scale(&self) -> f64 {
        let mut d = [0.0; WINDOW];
        for (i, slot) in d.iter_mut().enumerate().take(self.len) {
            *slot = self.offset + self.rate * self.host[i] - self.gps[i];
        }
        let d = &mut d[..self.len];
        d.sort_unstable_by(f64::total_cmp);
        d[d.len() / 2].max(self.cfg.jitter_floor_s)
    }
}

/// `a − b` in seconds, signed.
fn rel_s(a: u64, b: u64) -> f64 {
    if a >= b {
        (a - b) as f64 * 1e-9
    } else {
        -((b - a) as f64 * 1e-9)
    }
}

/// Steps in one camera's time stamps: consecutive frames must be `Δsequence` nominal
/// periods apart, within a quarter period. The period is learnt from the stamps; two
/// intervals in a row at one new period are a change of frame rate (auto-exposure in a
/// tunnel, a mode switch), which is learnt after one step, not a step every frame.
#[derive(Clone, Copy, Debug, Default)]
pub struct StampCheck {
    last: Option<(u32, u64)>,
    period_ns: Option<f64>,
    /// The per-frame interval of the last interval that stepped.
    stepped_ns: Option<f64>,
    pub steps: u64,
}

impl StampCheck {
    /// `true` when this frame's stamp jumped against the previous one.
    pub fn check(&mut self, sequence: u32, t_ns: u64) -> bool {
        let Some((s0, t0)) = self.last.replace((sequence, t_ns)) else {
            return false;
        };
        let frames = sequence.wrapping_sub(s0);
        if frames == 0 || frames > 1000 {
            // a restarted sequence: start learning again
            self.period_ns = None;
            return false;
        }
        let dt = rel_s(t_ns, t0) * 1e9;
        let Some(p) = self.period_ns else {
            if dt > 0.0 {
                self.period_ns = Some(dt / frames as f64);
            }
            return false;
        };
        let off = dt - frames as f64 * p;
        let q = dt / frames as f64;
        if off.abs() > 0.25 * p {
            let again = self.stepped_ns.take();
            if again.is_some_and(|c| q > 0.0 && (q - c).abs() <= 0.25 * c) {
                self.period_ns = Some(q);
                return false;
            }
            self.stepped_ns = Some(q);
            self.steps += 1;
            return true;
        }
        self.stepped_ns = None;
        // follow slow rate changes
        self.period_ns = Some(p + 0.05 * (q - p));
        false
    }
}
