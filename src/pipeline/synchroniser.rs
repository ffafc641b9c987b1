//! The synchroniser: frames of both cameras and the GPS/INS records in; epochs out,
//! each a stereo pair with its exposure time on the GPS/INS clock and the GPS/INS
//! solution interpolated to it.
//!
//! An epoch waits (at most `gnss_wait`, in order) for its event mark and for the
//! solution after its exposure; then it goes with what there is: the clock model's
//! time without a mark, no solution (GNSS_TIMEOUT) when the records around it are
//! too far apart or do not come.

use super::gnss::{Feed, Stamped};
use super::lane::{Lane, Pool};
use super::{Epoch, Flag, FrameMsg, Settings, Shared, TimeFrom, TimeSource};
use crate::capture::FrameBuf;
use crate::capture::synthetic::monotonic_ns;
use crate::dataset::GpsIns;
use crate::gnss::TimeRef;
use crate::sync::{
    Assembler, ClockConfig, ClockCounters, ClockModel, MarkCounters, MarkMatch, Marks, NavGap,
    NavWindow, Pairer, Side, StampCheck, Timeline, Update,
};
use crossbeam_channel::{Receiver, Sender, never, select};
use heapless::Deque;
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::thread::JoinHandle;
use std::time::Duration;

/// Epochs that wait at most for their mark and solution, the oldest resolved without
/// when one more comes: 8 frame periods (267 ms at 30 Hz) cover a 5 Hz solution and its
/// latency; with 4, a 30 Hz camera's epochs went out before a 5–10 Hz solution came.
pub(super) const PENDING: usize = 8;

pub(super) struct Io {
    pub frames: [Receiver<FrameMsg>; 2],
    pub gnss: Feed,
    pub out: Lane<Epoch>,
    pub pools: [Pool<FrameBuf>; 2],
    pub nav_tap: Option<Sender<GpsIns>>,
}

pub(super) fn spawn(
    io: Io,
    settings: &Settings,
    shared: &Arc<Shared>,
) -> JoinHandle<(ClockCounters, MarkCounters)> {
    let shared = shared.clone();
    let settings = settings.clone();
    super::spawn_stage("synchroniser", shared.clone(), move || {
        Sync::new(io, settings, shared).run()
    })
}

/// Where the GPS/INS solutions come from.
enum Nav {
    Live(Box<NavWindow>),
    Recorded { nav: Vec<GpsIns>, max_gap_s: f64 },
}

impl Nav {
    fn at(&self, t: f64) -> Result<GpsIns, NavGap> {
        match self {
            Nav::Live(w) => w.at(t),
            Nav::Recorded { nav, max_gap_s } => {
                let i = nav.partition_point(|g| g.t < t);
                if i == nav.len() {
                    return Err(NavGap::Gap {
                        gap_s: f64::INFINITY,
                    });
                }
                if i == 0 && nav[0].t > t {
                    return Err(NavGap::TooOld);
                }
                let mut w = NavWindow::new(*max_gap_s);
                w.push(nav[i.saturating_sub(1)]);
                w.push(nav[i]);
                w.at(t)
            }
        }
    }
}

/// A pair waiting for its mark or solution.
struct Pending {
    index: u32,
    /// The exposure time, once found.
    t: Option<(f64, TimeFrom)>,
    left: FrameMsg,
    right: FrameMsg,
}

struct Sync {
    settings: Settings,
    shared: Arc<Shared>,
    frames: [Receiver<FrameMsg>; 2],
    gnss: Receiver<Stamped>,
    out: Lane<Epoch>,
    pools: [Pool<FrameBuf>; 2],
    nav_tap: Option<Sender<GpsIns>>,
    clock: ClockModel,
    marks: Marks,
    timeline: Timeline,
    assembler: Assembler,
    nav: Nav,
    pairer: Pairer<FrameMsg>,
    stamps: [StampCheck; 2],
    pending: Deque<Pending, PENDING>,
    epochs: EpochCounter,
    /// Whether the log has said that NMEA records wait for a date.
    said_undated: bool,
}

/// Live epoch numbers from the left camera's frame sequence: its differences within one
/// stream (a dropped frame is a gap), and after the stream starts again (a reconnected
/// camera counts from 0) on from the last epoch after a gap, so that epochs keep
/// increasing (they went back to 0, and step 1 refused every later epoch as old).
#[derive(Default)]
struct EpochCounter {
    /// The stream's first sequence and the epoch it is.
    base: Option<(u32, u32)>,
    /// The last sequence seen and its epoch.
    last: Option<(u32, u32)>,
}

impl EpochCounter {
    fn index(&mut self, sequence: u32) -> u32 {
        let (first, epoch0) = match (self.base, self.last) {
            (Some(b), Some((seq, _))) if sequence > seq => b,
            // a new stream: one epoch left out, so no track links across the restart
            (_, Some((_, epoch))) => (sequence, epoch.saturating_add(2)),
            (_, None) => (sequence, 0),
        };
        self.base = Some((first, epoch0));
        let index = epoch0.saturating_add(sequence - first);
        self.last = Some((sequence, index));
        index
    }
}

impl Sync {
    fn new(io: Io, settings: Settings, shared: Arc<Shared>) -> Sync {
        let nav = match io.gnss.recorded {
            Some(nav) => Nav::Recorded {
                nav,
                max_gap_s: settings.max_gnss_gap_s,
            },
            None => Nav::Live(Box::new(NavWindow::new(settings.max_gnss_gap_s))),
        };
        Sync {
            clock: ClockModel::new(ClockConfig::default()),
            // marks within 30 ms of the clock model's prediction, and under half their interval
            marks: Marks::new(0.03).with_offset(settings.mark_offset_s),
            timeline: Timeline::default(),
            assembler: Assembler::default(),
            nav,
            pairer: Pairer::new(settings.pair_tolerance_ns),
            stamps: [StampCheck::default(); 2],
            pending: Deque::new(),
            said_undated: false,
            epochs: EpochCounter::default(),
            frames: io.frames,
            gnss: io.gnss.rx,
            out: io.out,
            pools: io.pools,
            nav_tap: io.nav_tap,
            settings,
            shared,
        }
    }

    fn run(mut self) -> (ClockCounters, MarkCounters) {
        let [mut left, mut right] = [self.frames[0].clone(), self.frames[1].clone()];
        let mut gnss = self.gnss.clone();
        let tick = Duration::from_millis(20);
        let mut open = [true, true];
        while (open[0] || open[1]) && !self.shared.stop.load(Ordering::Relaxed) {
            // Replaying, a side that is ahead waits in its queue: no frame is lost to it.
            let blocking = self.settings.backpressure == super::Backpressure::Block;
            let full = |s: Side| blocking && self.pairer.waiting(s) >= crate::sync::pair::DEPTH - 1;
            let l = if full(Side::Left) && open[1] {
                never()
            } else {
                left.clone()
            };
            let r = if full(Side::Right) && open[0] {
                never()
            } else {
                right.clone()
            };
            select! {
                recv(l) -> m => match m {
                    Ok(f) => self.frame(f),
                    Err(_) => {
                        left = never();
                        open[0] = false;
                    }
                },
                recv(r) -> m => match m {
                    Ok(f) => self.frame(f),
                    Err(_) => {
                        right = never();
                        open[1] = false;
                    }
                },
                recv(gnss) -> m => match m {
                    Ok(s) => self.record(&s),
                    Err(_) => gnss = never(),
                },
                default(tick) => {}
            }
            self.resolve(false);
        }
        // the last records may still complete the waiting epochs
        while let Ok(s) = self.gnss.try_recv() {
            self.record(&s);
        }
        self.resolve(true);
        let pools = self.pools.clone();
        self.pairer.drain(|side, f| pools[side.index()].put(f.buf));
        (self.clock.counters(), self.marks.counters())
    }

    fn frame(&mut self, f: FrameMsg) {
        let shared = self.shared.clone();
        let _busy = shared.beats.busy(super::watchdog::Stage::Sync);
        let i = f.side.index();
        if self.settings.time == TimeSource::Gnss
            && self.stamps[i].check(f.meta.sequence, f.meta.t_mono_ns)
        {
            self.shared
                .counters
                .time_steps
                .fetch_add(1, Ordering::Relaxed);
            self.shared.flags.raise(Flag::TimeSync);
            // said at the 1st, 10th, 100th…: a camera whose stamps keep stepping must
            // not flood the journal at its frame rate
            let n = self.stamps[i].steps;
            if n == 10u64.pow(n.ilog10()) {
                eprintln!(
                    "srecal: camera {}: its time stamps stepped (TIME_SYNC; {n} so far)",
                    f.side.name()
                );
            }
        }
        let pools = &self.pools;
        let counters = &self.shared.counters;
        let t = f.meta.t_mono_ns;
        let side = f.side;
        let Some((l, r)) = self.pairer.push(side, t, f, |s, x| {
            counters.unpaired.fetch_add(1, Ordering::Relaxed);
            pools[s.index()].put(x.buf)
        }) else {
            return;
        };
        counters.pairs.fetch_add(1, Ordering::Relaxed);
        // a recording's sequence is its epoch number; live, epochs count from the first pair
        let index = match self.settings.time {
            TimeSource::Recorded => l.meta.sequence,
            TimeSource::Gnss => self.epochs.index(l.meta.sequence),
        };
        if self.pending.is_full() {
            self.resolve_front(true);
        }
        let _ = self.pending.push_back(Pending {
            index,
            t: None,
            left: l,
            right: r,
        });
    }

    fn record(&mut self, s: &Stamped) {
        let r = &s.record;
        let Some(gps) = self.timeline.gps_time(r) else {
            self.shared
                .counters
                .unplaced_records
                .fetch_add(1, Ordering::Relaxed);
            if r.time_ref == Some(TimeRef::UtcSod)
                && !std::mem::replace(&mut self.said_undated, true)
            {
                eprintln!(
                    "srecal: GPS/INS {} records carry a time of day but no date, and no dated \
                     record came before: they wait for one (TIME_SYNC, step 2 paused); if this \
                     lasts, enable ZDA or RMC output on the receiver",
                    r.source
                );
            }
            return;
        };
        if r.mark == Some(self.settings.mark_input) && r.source.ends_with("TIMEA") {
            self.marks.push(gps);
            return;
        }
        if r.mark.is_none() && self.clock.update(s.host_ns, gps) == Update::Jump {
            self.shared
                .counters
                .time_steps
                .fetch_add(1, Ordering::Relaxed);
            self.shared.flags.raise(Flag::TimeSync);
            eprintln!("srecal: GPS/INS time jumped against the host clock (TIME_SYNC)");
        }
        if let Some(g) = self.assembler.push(r, gps) {
            self.shared
                .counters
                .solutions
                .fetch_add(1, Ordering::Relaxed);
            if let Nav::Live(w) = &mut self.nav {
                w.push(g);
            }
            if let Some(tap) = &self.nav_tap {
                if let Err(crossbeam_channel::TrySendError::Full(_)) = tap.try_send(g) {
                    self.shared
                        .counters
                        .solutions_not_recorded
                        .fetch_add(1, Ordering::Relaxed);
                }
            }
        }
    }

    /// Sends every waiting epoch that is ready (or all of them, `force`), in order.
    fn resolve(&mut self, force: bool) {
        while !self.pending.is_empty() {
            if !self.resolve_front(force) {
                return;
            }
        }
    }

    /// The oldest waiting epoch, if ready or forced; false when it must wait more.
    fn resolve_front(&mut self, force: bool) -> bool {
        let Some(p) = self.pending.front() else {
            return false;
        };
        let waited = Duration::from_nanos(monotonic_ns().saturating_sub(p.left.received_ns));
        let patient = !force && waited < self.settings.gnss_wait;
        let (sequence, host_ns) = (p.left.meta.sequence, p.left.meta.t_mono_ns);
        let found = match p.t {
            Some(t) => Some(t),
            None => self.exposure_time(sequence, host_ns, patient),
        };
        let Some((t, time_from)) = found else {
            return false;
        };
        if let Some(p) = self.pending.front_mut() {
            p.t = Some((t, time_from));
        }
        // GNSS_TIMEOUT when the solutions around it are too far apart, or did not come in
        // time; not for the epochs cut short by the end of the run
        let (nav, missed) = match self.nav.at(t) {
            Ok(g) => (Some(g), false),
            Err(NavGap::NotYet) if patient && self.settings.expect_gnss => return false,
            Err(NavGap::NotYet) => (None, !self.shared.stop.load(Ordering::Relaxed)),
            Err(_) => (None, true),
        };
        let Some(p) = self.pending.pop_front() else {
            return false;
        };
        self.send(p, t, time_from, nav, missed);
        true
    }

    /// Exposure time of a frame on the GPS/INS clock; None: wait for it.
    fn exposure_time(
        &mut self,
        sequence: u32,
        host_ns: u64,
        patient: bool,
    ) -> Option<(f64, TimeFrom)> {
        if self.settings.time == TimeSource::Recorded {
            return Some((host_ns as f64 * 1e-9, TimeFrom::Recorded));
        }
        let predicted = self.clock.to_gps(host_ns);
        if self.marks.active() {
            match self.marks.lookup(sequence, predicted) {
                MarkMatch::Found(t) => {
                    self.judge_marks();
                    return Some((t, TimeFrom::Mark));
                }
                MarkMatch::Pending if patient => return None,
                // no pairing now to be ambiguous about (the marks stopped, or this one
                // was lost): released, judged again at the next match
                _ => self.shared.flags.set(Flag::TimeSync, false),
            }
        }
        match predicted {
            Some(t) => Some((t, TimeFrom::ClockModel)),
            None if patient && self.settings.expect_gnss => None,
            None => Some((host_ns as f64 * 1e-9, TimeFrom::Host)),
        }
    }

    /// TIME_SYNC held while the marks paired sit so far from the prediction that they
    /// may be the neighbouring frames' (said when it starts and ends).
    fn judge_marks(&mut self) {
        let Some((median, ambiguous)) = self.marks.ambiguous() else {
            return;
        };
        if ambiguous != self.shared.flags.is_held(Flag::TimeSync) {
            let period = self.marks.period().unwrap_or(f64::NAN);
            eprintln!(
                "srecal: event marks: {:.1} ms from the clock model's prediction at a {:.1} ms \
                 mark interval: {}",
                1e3 * median,
                1e3 * period,
                if ambiguous {
                    "a frame may have its neighbour's mark (TIME_SYNC): set [sync] mark_offset_ms \
                     to the marks' offset (add this one to it)"
                } else {
                    "paired unambiguously again"
                }
            );
        }
        self.shared.flags.set(Flag::TimeSync, ambiguous);
    }

    fn send(&mut self, p: Pending, t: f64, time_from: TimeFrom, nav: Option<GpsIns>, missed: bool) {
        let c = &self.shared.counters;
        let flags = &self.shared.flags;
        if time_from == TimeFrom::Host && self.settings.expect_gnss {
            c.epochs_without_gps_time.fetch_add(1, Ordering::Relaxed);
            flags.raise(Flag::TimeSync);
        }
        if self.settings.expect_gnss && (nav.is_some() || missed) {
            flags.set(Flag::GnssGap, missed);
        }
        if nav.is_none() {
            c.epochs_without_nav.fetch_add(1, Ordering::Relaxed);
        }
        c.epochs.fetch_add(1, Ordering::Relaxed);
        let epoch = Epoch {
            index: p.index,
            t,
            time_from,
            nav,
            left: p.left,
            right: p.right,
        };
        let pools = &self.pools;
        self.out
            .send(epoch, &c.epochs_dropped, &self.shared.stop, |old| {
                flags.raise(Flag::FramesDropped);
                pools[0].put(old.left.buf);
                pools[1].put(old.right.buf);
            });
    }
}
