//! Frame sequence ↔ event marks (NovAtel `MARKnTIME`): the receiver times the trigger
//! pulse of each exposure on the GPS clock, to well under a microsecond.
//!
//! Marks carry no frame number, so the link is an offset between the frame sequence
//! and the running count of marks. It is found (and re-found after a lost mark or a
//! dropped frame) by time: the mark nearest the clock model's prediction for the frame,
//! within `tolerance_s`. Once locked, the sequence alone picks the mark, and the
//! prediction only checks it. Fixed memory: a ring of the latest marks.

/// Marks kept (10 Hz: 3.2 s).
pub const RING: usize = 32;

/// What a frame's lookup found.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum MarkMatch {
    /// The frame's exposure time on the GPS clock (s).
    Found(f64),
    /// Its mark has not arrived yet: ask again later.
    Pending,
    /// No mark fits it (lost on the line, or too old): use the clock model.
    Missing,
}

#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct MarkCounters {
    pub marks: u64,
    pub matched: u64,
    pub missing: u64,
    /// Times the sequence-to-mark offset was (re)found.
    pub locks: u64,
    /// Marks not later than the previous one (ignored).
    pub invalid: u64,
}

#[derive(Clone, Debug)]
pub struct Marks {
    ring: [f64; RING],
    /// Marks seen in all; mark `n` is in `ring[n % RING]` while `n + RING > count`.
    count: u64,
    /// mark number − frame sequence.
    lock: Option<i64>,
    tolerance_s: f64,
    counters: MarkCounters,
    /// Marks refused in a row: after a few, the marks kept are dropped and the new time
    /// line followed (a mis-dated mark, or the receiver's time stepping back, refused
    /// every later mark, for as long as it lasted).
    in_a_row: u32,
    /// Added to every prediction: the marks' expected offset from the clock model (its
    /// message latency, less the camera's stamp delay), `[sync] mark_offset_ms`.
    offset_s: f64,
    /// Mark minus (offset) prediction of the latest matches, for [`Marks::ambiguous`].
    residuals: [f64; RESIDUALS],
    matches: usize,
}

/// Matches whose residuals judge the pairing.
const RESIDUALS: usize = 16;
/// A median residual beyond this fraction of the mark period leaves the nearest mark
/// in doubt: the frame's own and its neighbour's are nearly as far.
const AMBIGUOUS: f64 = 0.3;

const FOLLOW_AFTER: u32 = 5;

impl Marks {
    /// `tolerance_s`: largest distance between a frame's predicted time and its mark;
    /// below half a frame period, above the clock model's error.
    pub fn new(tolerance_s: f64) -> Marks {
        Marks {
            ring: [f64::NAN; RING],
            count: 0,
            lock: None,
            tolerance_s,
            counters: MarkCounters::default(),
            in_a_row: 0,
            offset_s: 0.0,
            residuals: [0.0; RESIDUALS],
            matches: 0,
        }
    }

    /// With the marks expected `offset_s` after the clock model's prediction.
    pub fn with_offset(mut self, offset_s: f64) -> Marks {
        self.offset_s = offset_s;
        self
    }

    /// The median interval between the latest marks (s), once there are a few.
    pub fn period(&self) -> Option<f64> {
        let mut d: heapless::Vec<f64, RING> = heapless::Vec::new();
        let oldest = self.count.saturating_sub(RING as u64) as i64;
        for n in oldest + 1..self.count as i64 {
            if let (Some(a), Some(b)) = (self.get(n - 1), self.get(n)) {
                let _ = d.push(b - a);
            }
        }
        (d.len() >= 4).then(|| median(&mut d))
    }

    /// The median residual (mark − prediction, s) of the latest matches and whether it
    /// is so large a share of the mark period that the nearest mark may be the
    /// neighbour's: the marks are then possibly one frame off (the clock model's
    /// prediction runs early by its message latency; at 20 Hz and 30 ms of it every
    /// frame took the previous frame's mark, silently). None until there are enough.
    pub fn ambiguous(&self) -> Option<(f64, bool)> {
        let (period, n) = (self.period()?, self.matches.min(RESIDUALS));
        if n < RESIDUALS / 2 {
            return None;
        }
        let mut r: heapless::Vec<f64, RESIDUALS> = self.residuals[..n].iter().copied().collect();
        let m = median(&mut r);
        Some((m, m.abs() > AMBIGUOUS * period))
    }

    pub fn counters(&self) -> MarkCounters {
        self.counters
    }

    /// Whether any mark was seen: event marks are in use.
    pub fn active(&self) -> bool {
        self.count > 0
    }

    /// A mark at GPS time `t` (s).
    pub fn push(&mut self, t: f64) {
        let last = self
            .count
            .checked_sub(1)
            .map(|n| self.ring[(n % RING as u64) as usize]);
        if !t.is_finite() {
            self.counters.invalid += 1;
            return;
        }
        if last.is_some_and(|l| t <= l) {
            self.counters.invalid += 1;
            self.in_a_row += 1;
            if self.in_a_row < FOLLOW_AFTER {
                return;
            }
            self.ring = [f64::NAN; RING];
            self.lock = None;
        }
        self.in_a_row = 0;
        self.ring[(self.count % RING as u64) as usize] = t;
        self.count += 1;
        self.counters.marks += 1;
    }

    fn get(&self, n: i64) -> Option<f64> {
        let oldest = self.count.saturating_sub(RING as u64) as i64;
        (n >= oldest && n < self.count as i64).then(|| self.ring[(n as u64 % RING as u64) as usize])
    }

    /// The exposure time of frame `sequence`, whose time the clock model predicts as
    /// `predicted` (GPS s, if the model is valid). Ask once per frame until it is not
    /// `Pending`: the counters count the answers.
    pub fn lookup(&mut self, sequence: u32, predicted: Option<f64>) -> MarkMatch {
        let predicted = predicted.map(|p| p + self.offset_s);
        let found = match self.locked(sequence, predicted) {
            Some(m) => m,
            None => self.search(sequence, predicted),
        };
        match found {
            MarkMatch::Found(t) => {
                self.counters.matched += 1;
                if let Some(p) = predicted {
                    self.residuals[self.matches % RESIDUALS] = t - p;
                    self.matches += 1;
                }
            }
            MarkMatch::Missing => self.counters.missing += 1,
            MarkMatch::Pending => {}
        }
        found
    }

    /// By the locked offset; `None` when there is none or the mark contradicts the
    /// prediction (the lock is then dropped).
    fn locked(&mut self, sequence: u32, predicted: Option<f64>) -> Option<MarkMatch> {
        let n = sequence as i64 + self.lock?;
        if n >= self.count as i64 {
            return Some(self.pending_or_missing(predicted));
        }
        let t = self.get(n)?;
        if predicted.is_some_and(|p| (t - p).abs() > self.tolerance()) {
            self.lock = None;
            return None;
        }
        Some(MarkMatch::Found(t))
    }

    /// The tolerance: the configured one, and under half the mark period (at 30 Hz a
    /// 30 ms tolerance reached the neighbours' marks).
    fn tolerance(&self) -> f64 {
        self.period()
            .map_or(self.tolerance_s, |p| self.tolerance_s.min(0.45 * p))
    }

    /// The mark nearest the prediction, within the tolerance: (re)locks.
    fn search(&mut self, sequence: u32, predicted: Option<f64>) -> MarkMatch {
        let Some(p) = predicted else {
            return if self.active() {
                MarkMatch::Pending
            } else {
                MarkMatch::Missing
            };
        };
        let oldest = self.count.saturating_sub(RING as u64) as i64;
        let best = (oldest..self.count as i64)
            .filter_map(|n| self.get(n).map(|t| (n, (t - p).abs())))
            .min_by(|a, b| a.1.total_cmp(&b.1));
        match best {
            Some((n, d)) if d <= self.tolerance() => {
                self.lock = Some(n - sequence as i64);
                self.counters.locks += 1;
                MarkMatch::Found(self.ring[(n as u64 % RING as u64) as usize])
            }
            _ => self.pending_or_missing(Some(p)),
        }
    }

    /// A mark for `predicted` may still come while the newest mark is older than it.
    fn pending_or_missing(&self, predicted: Option<f64>) -> MarkMatch {
        let newest = self.count.checked_sub(1).and_then(|n| self.get(n as i64));
        match (predicted, newest) {
            (Some(p), Some(t)) if t >= p + self.tolerance() => MarkMatch::Missing,
            _ => MarkMatch::Pending,
        }
    }
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_unstable_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}
