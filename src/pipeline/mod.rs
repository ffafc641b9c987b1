//! The on-vehicle pipeline: one thread per stage, joined by bounded channels.
//!
//! ```text
//!  capture left ──┐
//!  capture right ─┼─▶ synchroniser ─▶ features ─▶ estimator ─▶ outputs
//!  GPS/INS serial ┘    (clock model, marks, pairs, GPS/INS at each exposure)
//!  watchdog: flags a stage that is stuck on one item
//! ```
//!
//! - Live ([`Backpressure::DropOldest`]), no stage ever waits for a slower one: a full
//!   queue loses its oldest item, counted, and the next document carries
//!   `FRAMES_DROPPED`. The estimator's queue is short, so a slow epoch costs the
//!   oldest waiting epochs, not latency. Replays from files block instead.
//! - Pixels live in per-camera pools of [`FrameBuf`]s and rows in a pool of row
//!   buffers, allocated at start: the per-frame path moves buffers, it does not
//!   allocate. (Each document is a fresh value: the estimator stage allocates per epoch.)
//! - Sensor conditions become document health flags ([`flags`]): `CAMERA_TIMEOUT`,
//!   `GNSS_TIMEOUT`, `TIME_SYNC`, `FRAMES_DROPPED`, `STAGE_STALLED`. With no epoch
//!   flowing (a stalled camera), the estimator stage still publishes the current
//!   calibration with them every `status_every`.
//! - Stop: set [`Pipeline::stop_flag`] (the daemon ties SIGINT/SIGTERM to it). Capture
//!   and the serial reader end, every later stage drains its queue and ends; the
//!   estimator saves the state, the outputs flush. A replay ends by itself at the end
//!   of its files.

pub mod flags;
pub mod lane;

mod capture;
mod estimate;
mod features;
mod gnss;
mod publish;
mod synchroniser;
mod watchdog;

pub use estimate::Persistence;
pub use features::{DatasetRows, FeatureInput, NoFeatures};
pub use flags::{Flag, Flags};
pub use lane::Backpressure;
pub use publish::{ChannelSink, NullSink, Sink, StdoutSink};

use crate::calibrator::Calibrator;
use crate::capture::{FrameBuf, FrameMeta, FrameSource};
use crate::dataset::{GpsIns, Row};
use crate::sensors::{ReaderSummary, SerialConfig};
use crate::sync::{ClockCounters, MarkCounters, Side};
use std::panic::AssertUnwindSafe;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Duration;

/// How frames get their GPS/INS time.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TimeSource {
    /// Event marks when they come, else the clock model from the GPS/INS messages.
    Gnss,
    /// Frame stamps are already GPS/INS time (recordings: `t_mono_ns` = t · 10⁹).
    Recorded,
}

#[derive(Clone, Debug)]
pub struct Settings {
    pub pair_tolerance_ns: u64,
    pub max_gnss_gap_s: f64,
    pub time: TimeSource,
    /// No frame for this long is `CAMERA_TIMEOUT`.
    pub camera_timeout: Duration,
    pub backpressure: Backpressure,
    /// A stage busy with one item for this long is `STAGE_STALLED`.
    pub stall_after: Duration,
    /// Without epochs, the current calibration is published this often.
    pub status_every: Duration,
    /// An epoch waits at most this long for its event mark and GPS/INS solution.
    pub gnss_wait: Duration,
    /// Whether GPS/INS data is expected at all (no GNSS_TIMEOUT without it).
    pub expect_gnss: bool,
    /// Event-mark input wired to the camera trigger (1…4).
    pub mark_input: u8,
    /// Frame size, to allocate the pools at start (they grow to the first frame else).
    pub frame_size: (u32, u32),
    /// Event marks' expected offset from the clock model's prediction, s
    /// (`[sync] mark_offset_ms`).
    pub mark_offset_s: f64,
}

impl Settings {
    /// From the daemon's configuration (live: drop-oldest).
    pub fn from_config(cfg: &crate::config::Config) -> Settings {
        let cam = &cfg.cameras.left;
        Settings {
            pair_tolerance_ns: (cfg.sync.pair_tolerance_ms * 1e6) as u64,
            max_gnss_gap_s: cfg.sync.max_gnss_gap_s,
            mark_offset_s: cfg.sync.mark_offset_ms * 1e-3,
            frame_size: (cam.width, cam.height),
            camera_timeout: camera_timeout(cam.fps),
            ..Settings::default()
        }
    }
}

/// 2.5 frame periods, within 50…250 ms: a stall is seen within a quarter second.
pub fn camera_timeout(fps: f64) -> Duration {
    Duration::from_secs_f64((2.5 / fps).clamp(0.05, 0.25))
}

impl Default for Settings {
    fn default() -> Self {
        Settings {
            pair_tolerance_ns: 5_000_000,
            max_gnss_gap_s: 1.0,
            time: TimeSource::Gnss,
            camera_timeout: camera_timeout(10.0),
            backpressure: Backpressure::DropOldest,
            stall_after: Duration::from_secs(2),
            status_every: Duration::from_millis(100),
            gnss_wait: Duration::from_millis(300),
            expect_gnss: true,
            mark_input: 1,
            frame_size: (640, 480),
            mark_offset_s: 0.0,
        }
    }
}

/// Where the GPS/INS data comes from.
pub enum GnssInput {
    None,
    /// A receiver on a serial port.
    Serial(SerialConfig),
    /// A recorded solution (replay), on the frames' time line.
    Recorded(Vec<GpsIns>),
}

/// Everything a run needs.
pub struct Inputs {
    pub left: Box<dyn FrameSource>,
    pub right: Box<dyn FrameSource>,
    pub gnss: GnssInput,
    pub features: Box<dyn FeatureInput>,
    pub calibrator: Calibrator,
    pub sink: Box<dyn Sink>,
    pub persistence: Option<Persistence>,
    /// Receives every GPS/INS solution as assembled (the recorder).
    pub nav_tap: Option<crossbeam_channel::Sender<GpsIns>>,
}

/// One camera frame on its way to the synchroniser.
pub struct FrameMsg {
    pub side: Side,
    pub meta: FrameMeta,
    pub buf: FrameBuf,
    /// Host monotonic time the capture thread got it (latency reference), ns.
    pub received_ns: u64,
}

/// How an epoch's time was found.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TimeFrom {
    Mark,
    ClockModel,
    Recorded,
    /// No GPS time known yet (TIME_SYNC): host seconds.
    Host,
}

/// A stereo pair with its exposure time on the GPS/INS clock.
pub struct Epoch {
    /// Left frame sequence − the first paired one: gaps where frames were lost.
    pub index: u32,
    pub t: f64,
    pub time_from: TimeFrom,
    /// The GPS/INS solution at `t`, None beyond `max_gnss_gap_s` (GNSS_TIMEOUT).
    pub nav: Option<GpsIns>,
    pub left: FrameMsg,
    pub right: FrameMsg,
}

/// An epoch's rows on their way to the estimator.
pub struct Features {
    pub index: u32,
    pub t: f64,
    pub nav: Option<GpsIns>,
    pub rows: Vec<Row>,
    pub received_ns: u64,
}

/// A document with the capture time of its frames.
pub struct Published {
    pub doc: crate::document::Document,
    pub received_ns: u64,
}

/// Counters of a run; every stage adds to them.
#[derive(Debug, Default)]
pub struct Counters {
    pub frames: [AtomicU64; 2],
    pub capture_dropped: [AtomicU64; 2],
    pub camera_timeouts: [AtomicU64; 2],
    pub capture_errors: [AtomicU64; 2],
    pub gnss_records: AtomicU64,
    pub gnss_dropped: AtomicU64,
    pub gnss_timeouts: AtomicU64,
    pub solutions: AtomicU64,
    /// Solutions the recorder's tap could not take (its writer lagged).
    pub solutions_not_recorded: AtomicU64,
    pub unplaced_records: AtomicU64,
    pub pairs: AtomicU64,
    pub unpaired: AtomicU64,
    pub time_steps: AtomicU64,
    pub epochs: AtomicU64,
    pub epochs_dropped: AtomicU64,
    pub epochs_without_nav: AtomicU64,
    pub epochs_without_gps_time: AtomicU64,
    pub features_dropped: AtomicU64,
    pub documents: AtomicU64,
    pub status_documents: AtomicU64,
    pub documents_dropped: AtomicU64,
    pub stalls: AtomicU64,
}

/// State shared by all stages.
pub struct Shared {
    pub flags: Flags,
    pub counters: Counters,
    pub stop: Arc<AtomicBool>,
    pub beats: watchdog::Beats,
    /// Stages that panicked (by thread name).
    pub failed: Mutex<Vec<String>>,
}

/// Starts a stage on its own thread. A panic in it (its message goes to stderr as
/// usual) stops the whole pipeline and is recorded in [`Summary::failed`]: a run
/// without one of its stages would go on publishing stale documents, with nothing to
/// restart it.
fn spawn_stage<T, F>(name: impl Into<String>, shared: Arc<Shared>, f: F) -> JoinHandle<T>
where
    T: Default + Send + 'static,
    F: FnOnce() -> T + Send + 'static,
{
    let name = name.into();
    std::thread::Builder::new()
        .name(name.clone())
        .spawn(
            move || match std::panic::catch_unwind(AssertUnwindSafe(f)) {
                Ok(t) => t,
                Err(_) => {
                    shared
                        .failed
                        .lock()
                        .unwrap_or_else(|e| e.into_inner())
                        .push(name);
                    shared.stop.store(true, Ordering::SeqCst);
                    T::default()
                }
            },
        )
        .unwrap_or_else(|e| panic!("cannot start a pipeline thread: {e}"))
}

/// What a run did.
#[derive(Clone, Debug, Default)]
pub struct Summary {
    pub frames: [u64; 2],
    pub capture_dropped: [u64; 2],
    pub camera_timeouts: [u64; 2],
    pub gnss_records: u64,
    pub gnss_timeouts: u64,
    /// Records that could not be placed on the GPS time line (NMEA times before any date).
    pub unplaced_records: u64,
    pub solutions: u64,
    /// `srecal record`: solutions left out of gpsins.csv because its writer lagged.
    pub solutions_not_recorded: u64,
    pub pairs: u64,
    pub unpaired: u64,
    pub time_steps: u64,
    pub epochs: u64,
    pub epochs_dropped: u64,
    pub epochs_without_nav: u64,
    pub features_dropped: u64,
    pub documents: u64,
    pub status_documents: u64,
    pub documents_dropped: u64,
    pub stalls: u64,
    /// Stages that panicked: the run stopped because of them.
    pub failed: Vec<String>,
    pub clock: ClockCounters,
    pub marks: MarkCounters,
    pub serial: Option<ReaderSummary>,
    /// Frame capture → document published, µs, sorted.
    pub latency_us: Vec<u32>,
    pub last: Option<crate::document::Document>,
}

impl Summary {
    /// The `q` quantile (0…1) of the frame-to-output latency, ms.
    pub fn latency_ms(&self, q: f64) -> Option<f64> {
        let n = self.latency_us.len();
        (n > 0).then(|| {
            let i = ((n - 1) as f64 * q.clamp(0.0, 1.0)).round() as usize;
            f64::from(self.latency_us[i]) / 1e3
        })
    }
}

impl std::fmt::Display for Summary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(
            f,
            "frames left/right {}/{} (dropped {}/{}, camera timeouts {}/{}); pairs {} (unpaired {}); epochs {} (dropped {}, without GPS/INS {}; features dropped {})",
            self.frames[0],
            self.frames[1],
            self.capture_dropped[0],
            self.capture_dropped[1],
            self.camera_timeouts[0],
            self.camera_timeouts[1],
            self.pairs,
            self.unpaired,
            self.epochs,
            self.epochs_dropped,
            self.epochs_without_nav,
            self.features_dropped
        )?;
        writeln!(
            f,
            "GPS/INS records {} (undated {}), solutions {}, silences {}; clock: accepted {}, late {}, jumps {}; camera time steps {}; marks {} (matched {}, missing {})",
            self.gnss_records,
            self.unplaced_records,
            self.solutions,
            self.gnss_timeouts,
            self.clock.accepted,
            self.clock.late,
            self.clock.jumps,
            self.time_steps,
            self.marks.marks,
            self.marks.matched,
            self.marks.missing
        )?;
        if let Some(s) = &self.serial {
            writeln!(f, "serial: {}", s.decoder)?;
            if s.not_configured > 0 {
                writeln!(
                    f,
                    "serial: {} records of a message family not in [gnss] protocol left out",
                    s.not_configured
                )?;
            }
        }
        if self.solutions_not_recorded > 0 {
            writeln!(
                f,
                "record: {} GPS/INS solutions not recorded (the gpsins.csv writer lagged: slow storage?)",
                self.solutions_not_recorded
            )?;
        }
        write!(
            f,
            "documents {} (+{} status, dropped {}); stalls {}",
            self.documents, self.status_documents, self.documents_dropped, self.stalls
        )?;
        if let (Some(p50), Some(p99)) = (self.latency_ms(0.5), self.latency_ms(0.99)) {
            write!(
                f,
                "; frame-to-output latency p50 {p50:.1} ms, p99 {p99:.1} ms"
            )?;
        }
        Ok(())
    }
}

/// Stage results collected at join.
struct Results {
    sync: JoinHandle<(ClockCounters, MarkCounters)>,
    serial: Option<JoinHandle<ReaderSummary>>,
    publish: JoinHandle<(Vec<u32>, Option<crate::document::Document>)>,
    others: Vec<JoinHandle<()>>,
}

/// A running pipeline.
pub struct Pipeline {
    shared: Arc<Shared>,
    results: Results,
}

impl Pipeline {
    /// Starts every stage.
    pub fn start(inputs: Inputs, settings: Settings) -> Pipeline {
        let stop = Arc::new(AtomicBool::new(false));
        let shared = Arc::new(Shared {
            flags: Flags::default(),
            counters: Counters::default(),
            stop: stop.clone(),
            beats: watchdog::Beats::default(),
            failed: Mutex::new(Vec::new()),
        });
        let bp = settings.backpressure;
        let (left_lane, left_rx) = lane::lane(4, bp);
        let (right_lane, right_rx) = lane::lane(4, bp);
        let (epoch_lane, epoch_rx) = lane::lane(2, bp);
        let (feature_lane, feature_rx) = lane::lane(2, bp);
        let (doc_lane, doc_rx) = lane::lane(8, bp);
        let (w, h) = settings.frame_size;
        // frames waiting for their solution, pairing, on their way to and in the features
        // stage, with a few to spare for the capture queue
        let frames = synchroniser::PENDING + crate::sync::pair::DEPTH + 4;
        let pools = [0, 1].map(|_| lane::Pool::new((0..frames).map(|_| FrameBuf::new(w, h))));
        let row_pool = lane::Pool::new((0..5).map(|_| Vec::with_capacity(crate::tracks::MAX_ROWS)));

        let mut others = vec![
            capture::spawn(
                Side::Left,
                inputs.left,
                pools[0].clone(),
                left_lane,
                &shared,
                &settings,
            ),
            capture::spawn(
                Side::Right,
                inputs.right,
                pools[1].clone(),
                right_lane,
                &shared,
                &settings,
            ),
        ];
        let (feed, serial) = gnss::spawn(inputs.gnss, &shared, &mut others);
        let sync = synchroniser::spawn(
            synchroniser::Io {
                frames: [left_rx, right_rx],
                gnss: feed,
                out: epoch_lane,
                pools: pools.clone(),
                nav_tap: inputs.nav_tap,
            },
            &settings,
            &shared,
        );
        others.push(features::spawn(
            inputs.features,
            epoch_rx,
            feature_lane,
            pools,
            row_pool.clone(),
            &shared,
        ));
        others.push(estimate::spawn(
            inputs.calibrator,
            inputs.persistence,
            feature_rx,
            doc_lane,
            row_pool,
            &settings,
            &shared,
        ));
        let publish = publish::spawn(inputs.sink, doc_rx, &shared);
        others.push(watchdog::spawn(&settings, &shared));
        Pipeline {
            shared,
            results: Results {
                sync,
                serial,
                publish,
                others,
            },
        }
    }

    /// Set it to stop the run (SIGINT/SIGTERM handlers set it).
    pub fn stop_flag(&self) -> Arc<AtomicBool> {
        self.shared.stop.clone()
    }

    pub fn stop(&self) {
        self.shared.stop.store(true, Ordering::SeqCst);
    }

    /// Whether the outputs stage has ended (a replay reached its end, or a stop).
    pub fn is_finished(&self) -> bool {
        self.results.publish.is_finished()
    }

    /// Counters so far (progress).
    pub fn progress(&self) -> (u64, u64) {
        let c = &self.shared.counters;
        (
            c.epochs.load(Ordering::Relaxed),
            c.documents.load(Ordering::Relaxed),
        )
    }

    /// Waits for every stage to end (after [`stop`](Self::stop), or the end of a
    /// replay) and sums up.
    pub fn join(self) -> Summary {
        let Results {
            sync,
            serial,
            publish,
            others,
        } = self.results;
        let (clock, marks) = sync.join().unwrap_or_default();
        let (mut latency_us, last) = publish.join().unwrap_or_default();
        // the watchdog and the serial reader end on the stop flag
        self.shared.stop.store(true, Ordering::SeqCst);
        for h in others {
            let _ = h.join();
        }
        let serial = serial.and_then(|h| h.join().ok());
        latency_us.sort_unstable();
        let c = &self.shared.counters;
        let g = |a: &AtomicU64| a.load(Ordering::SeqCst);
        Summary {
            frames: [g(&c.frames[0]), g(&c.frames[1])],
            capture_dropped: [g(&c.capture_dropped[0]), g(&c.capture_dropped[1])],
            camera_timeouts: [g(&c.camera_timeouts[0]), g(&c.camera_timeouts[1])],
            gnss_records: g(&c.gnss_records),
            gnss_timeouts: g(&c.gnss_timeouts),
            unplaced_records: g(&c.unplaced_records),
            solutions: g(&c.solutions),
            solutions_not_recorded: g(&c.solutions_not_recorded),
            pairs: g(&c.pairs),
            unpaired: g(&c.unpaired),
            time_steps: g(&c.time_steps),
            epochs: g(&c.epochs),
            epochs_dropped: g(&c.epochs_dropped),
            epochs_without_nav: g(&c.epochs_without_nav),
            features_dropped: g(&c.features_dropped),
            documents: g(&c.documents),
            status_documents: g(&c.status_documents),
            documents_dropped: g(&c.documents_dropped),
            stalls: g(&c.stalls),
            failed: std::mem::take(
                &mut *self.shared.failed.lock().unwrap_or_else(|e| e.into_inner()),
            ),
            clock,
            marks,
            serial,
            latency_us,
            last,
        }
    }
}
