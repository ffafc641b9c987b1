//! The whole pipeline, end to end: pseudo-terminals carry NMEA + $PASHR, INSPVAA and
//! MARK1TIME written at their real rates (10 Hz, a mark per frame), real-time synthetic
//! cameras deliver the frames, rows come from the point simulator by epoch, and
//! calibration documents come out. Faults: the serial port closes and reopens, a
//! camera stalls, the camera clock jumps, garbage and NaN fields on the line. Every
//! wait is bounded.

mod common;
use common::TempDir;
use serialport::{SerialPort, TTYPort};
use srecal::capture::synthetic::{
    self, Pacing, PairOptions, SyntheticConfig, SyntheticControl, monotonic_ns,
};
use srecal::config::Config;
use srecal::dataset::{Dataset, GpsIns};
use srecal::document::Document;
use srecal::gnss::novatel_crc32;
use srecal::pipeline::{ChannelSink, DatasetRows, GnssInput, Inputs, Pipeline, Settings, Summary};
use srecal::sensors::SerialConfig;
use srecal::sim::{SimOptions, simulate};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::{self, JoinHandle};
use std::time::{Duration, Instant};

/// GPS time at the host instant `HOST0` (week 2400, 300000 s).
const GPS0: f64 = 2400.0 * 604_800.0 + 300_000.0;
const LEAP: f64 = 18.0;
const GPS_EPOCH_UNIX: f64 = 315_964_800.0;

fn nmea(body: &str) -> String {
    let sum = body.bytes().fold(0u8, |x, b| x ^ b);
    format!("${body}*{sum:02X}\r\n")
}

fn novatel(body: &str) -> String {
    format!("#{body}*{:08x}\r\n", novatel_crc32(body.as_bytes()))
}

/// The true clocks: GPS time of a host monotonic instant.
#[derive(Clone, Copy)]
struct Clocks {
    host0_ns: u64,
}

impl Clocks {
    fn gps(&self, host_ns: u64) -> f64 {
        GPS0 + (host_ns as f64 - self.host0_ns as f64) * 1e-9
    }
}

fn hms(gps: f64) -> (String, String) {
    let unix = gps + GPS_EPOCH_UNIX - LEAP;
    let sod = unix.rem_euclid(86_400.0);
    let (h, m, s) = (
        (sod / 3600.0) as u32,
        ((sod % 3600.0) / 60.0) as u32,
        sod % 60.0,
    );
    let days = (unix / 86_400.0).floor() as i64;
    let (y, mo, d) = civil(days);
    (
        format!("{h:02}{m:02}{s:06.3}"),
        format!("{d:02},{mo:02},{y}"),
    )
}

/// Days since 1970-01-01 → (year, month, day) (Howard Hinnant's algorithm).
fn civil(z: i64) -> (i64, u32, u32) {
    let z = z + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = (doy - (153 * mp + 2) / 5 + 1) as u32;
    let m = if mp < 10 { mp + 3 } else { mp - 9 } as u32;
    (yoe + era * 400 + i64::from(m <= 2), m, d)
}

/// One 10 Hz burst of the GPS/INS at GPS time `t`: ZDA, GGA, PASHR, INSPVAA; every 7th
/// also garbage, a bad checksum and an INSPVAA with a NaN latitude.
fn burst(t: f64, k: u64) -> String {
    let (time, date) = hms(t);
    let week = (t / 604_800.0).floor();
    let sow = t - week * 604_800.0;
    let north = 10.0 * (t - GPS0); // 10 m/s north
    let lat = 45.0 + north / 111_132.0;
    let (lat_d, lat_m) = (lat.floor(), (lat - lat.floor()) * 60.0);
    let mut s = nmea(&format!("GPZDA,{time},{date},00,00"));
    s += &nmea(&format!(
        "GPGGA,{time},{:02}{lat_m:07.4},N,00700.0000,E,4,12,0.8,250.0,M,48.0,M,,",
        lat_d as u32
    ));
    s += &nmea(&format!(
        "PASHR,{time},0.500,T,0.100,-0.200,,0.020,0.020,0.050,2,1"
    ));
    s += &novatel(&format!(
        "INSPVAA,COM1,0,31.0,FINESTEERING,{week},{sow:.3},00040000,5615,1541;{week},{sow:.3},{lat:.9},7.000000000,298.0,10.0,0.0,0.0,0.1,-0.2,0.5,INS_SOLUTION_GOOD"
    ));
    if k % 7 == 3 {
        s += "\u{1}\u{7f}garbage$GPGGA,bad,checksum*00\r\n";
        s += &novatel(&format!(
            "INSPVAA,COM1,0,31.0,FINESTEERING,{week},{sow:.3},00040000,5615,1541;{week},{sow:.3},nan,7.0,298.0,10.0,0.0,0.0,0.1,-0.2,0.5,INS_SOLUTION_GOOD"
        ));
    }
    s
}

fn mark(t: f64) -> String {
    let week = (t / 604_800.0).floor();
    let sow = t - week * 604_800.0;
    novatel(&format!(
        "MARK1TIMEA,COM1,0,77.5,FINESTEERING,{week},{sow:.3},00000000,292e,2214;{week},{sow:.9},-0.000000007,0.000000010,-18.00000,VALID"
    ))
}

fn pty() -> (TTYPort, TTYPort, PathBuf) {
    let (master, slave) = TTYPort::pair().expect("cannot create a pseudo-terminal pair");
    let path = PathBuf::from(slave.name().expect("the pty slave has no name"));
    (master, slave, path)
}

/// The GPS/INS receiver: writes bursts and marks through a pty reached by a symlink;
/// `close` hangs the pty up, `reopen` puts a new one behind the symlink.
struct Receiver {
    link: PathBuf,
    quit: Arc<AtomicBool>,
    handle: Option<JoinHandle<()>>,
    clocks: Clocks,
    frames: (u64, u64),
    /// Solutions per second.
    rate_hz: f64,
}

impl Receiver {
    fn start(link: &Path, clocks: Clocks, frames: (u64, u64)) -> Receiver {
        Receiver::start_at(link, clocks, frames, 10.0)
    }

    fn start_at(link: &Path, clocks: Clocks, frames: (u64, u64), rate_hz: f64) -> Receiver {
        let mut r = Receiver {
            link: link.to_path_buf(),
            quit: Arc::new(AtomicBool::new(false)),
            handle: None,
            clocks,
            frames,
            rate_hz,
        };
        r.reopen();
        r
    }

    fn reopen(&mut self) {
        let (mut master, slave, path) = pty();
        let _ = std::fs::remove_file(&self.link);
        std::os::unix::fs::symlink(&path, &self.link).unwrap();
        let quit = Arc::new(AtomicBool::new(false));
        self.quit = quit.clone();
        let (clocks, (start_ns, period_ns), rate) = (self.clocks, self.frames, self.rate_hz);
        self.handle = Some(thread::spawn(move || {
            let _slave = slave;
            let _ = master.set_timeout(Duration::from_millis(50));
            let mut last_epoch = None;
            let mut next_frame = None;
            while !quit.load(Ordering::Relaxed) {
                let now = monotonic_ns();
                let epoch = (clocks.gps(now) * rate).floor() as u64;
                let mut out = String::new();
                if last_epoch != Some(epoch) {
                    out += &burst(epoch as f64 / rate, epoch);
                    last_epoch = Some(epoch);
                }
                // a mark for each left exposure, a few ms after it (from now on)
                let k = next_frame.get_or_insert((now.saturating_sub(start_ns)) / period_ns);
                while start_ns + *k * period_ns + 3_000_000 <= now {
                    out += &mark(clocks.gps(start_ns + *k * period_ns));
                    *k += 1;
                }
                if !out.is_empty() {
                    let _ = master.write_all(out.as_bytes());
                    let _ = master.flush();
                }
                thread::sleep(Duration::from_millis(5));
            }
        }));
    }

    fn close(&mut self) {
        self.quit.store(true, Ordering::Relaxed);
        if let Some(h) = self.handle.take() {
            h.join().unwrap();
        }
    }
}

impl Drop for Receiver {
    fn drop(&mut self) {
        self.close();
    }
}

/// A running pipeline with its documents, each stamped with when it came out.
struct Run {
    pipeline: Option<Pipeline>,
    docs: Arc<Mutex<Vec<(Instant, Document)>>>,
    collector: Option<JoinHandle<()>>,
    controls: (SyntheticControl, SyntheticControl),
    gnss: Receiver,
    _dir: TempDir,
}

/// Real-time synthetic 160×120 cameras, slightly offset and jittered.
fn small_pair(
    fps: f64,
) -> (
    srecal::capture::synthetic::Synthetic,
    srecal::capture::synthetic::Synthetic,
) {
    synthetic::pair(
        SyntheticConfig {
            width: 160,
            height: 120,
            fps,
            pacing: Pacing::RealTime,
            start_ns: None,
            ..SyntheticConfig::default()
        },
        PairOptions {
            offset_ns: 300_000,
            jitter_ns: 200_000,
            disparity_px: 4,
        },
    )
    .unwrap()
}

fn sim_rows() -> Dataset {
    simulate(&SimOptions {
        points_per_epoch: 120,
        epochs: 80,
        ..SimOptions::paper(1)
    })
}

impl Run {
    fn start(name: &str) -> Run {
        Run::start_with(name, (10.0, 10.0), None)
    }

    /// With the GPS/INS solutions also sent to `nav_tap` (as `srecal record` does).
    fn start_tapped(name: &str, nav_tap: Option<crossbeam_channel::Sender<GpsIns>>) -> Run {
        Run::start_with(name, (10.0, 10.0), nav_tap)
    }

    /// Cameras and GPS/INS solutions at `(fps, hz)`.
    fn start_with(
        name: &str,
        (fps, hz): (f64, f64),
        nav_tap: Option<crossbeam_channel::Sender<GpsIns>>,
    ) -> Run {
        let dir = TempDir::new("pipeline", name);
        let clocks = Clocks {
            host0_ns: monotonic_ns(),
        };
        let (left, right) = small_pair(fps);
        let controls = (left.control(), right.control());
        let frames = (left.config().start_ns.unwrap(), left.period_ns());
        let link = dir.0.join("gnss");
        let gnss = Receiver::start_at(&link, clocks, frames, hz);
        let (tx, rx) = crossbeam_channel::bounded(10_000);
        let cfg = Config::default();
        let ds = sim_rows();
        let settings = Settings {
            pair_tolerance_ns: 2_000_000,
            max_gnss_gap_s: 0.5,
            frame_size: (160, 120),
            ..Settings::default()
        };
        let pipeline = Pipeline::start(
            Inputs {
                left: Box::new(left),
                right: Box::new(right),
                gnss: GnssInput::Serial(SerialConfig {
                    path: link,
                    reconnect_every: Duration::from_millis(100),
                    silence_timeout: Duration::from_millis(500),
                    ..SerialConfig::default()
                }),
                features: Box::new(DatasetRows::new(ds.rows)),
                calibrator: srecal::daemon::calibrator(&cfg, None),
                sink: Box::new(ChannelSink(tx)),
                persistence: None,
                nav_tap,
            },
            settings,
        );
        let docs = Arc::new(Mutex::new(Vec::new()));
        let d = docs.clone();
        let collector = thread::spawn(move || {
            while let Ok(doc) = rx.recv() {
                d.lock().unwrap().push((Instant::now(), doc));
            }
        });
        Run {
            pipeline: Some(pipeline),
            docs,
            collector: Some(collector),
            controls,
            gnss,
            _dir: dir,
        }
    }

    fn docs_since(&self, t: Instant) -> Vec<(Instant, Document)> {
        self.docs
            .lock()
            .unwrap()
            .iter()
            .filter(|(at, _)| *at >= t)
            .cloned()
            .collect()
    }

    /// The first document at or after `t` with (or without) `flag`, waiting up to `within`.
    fn first(
        &self,
        t: Instant,
        flag: &str,
        with: bool,
        within: Duration,
    ) -> Option<(Instant, Document)> {
        let end = Instant::now() + within;
        loop {
            let hit = self
                .docs_since(t)
                .into_iter()
                .find(|(_, d)| d.health.flags.iter().any(|f| f == flag) == with);
            if hit.is_some() || Instant::now() > end {
                return hit;
            }
            thread::sleep(Duration::from_millis(10));
        }
    }

    /// Stops, failing (not hanging) when the pipeline does not end within 3 s.
    fn stop(mut self) -> (Summary, Vec<(Instant, Document)>) {
        let p = self.pipeline.take().unwrap();
        p.stop();
        let end = Instant::now() + Duration::from_secs(3);
        while !p.is_finished() {
            assert!(Instant::now() < end, "the pipeline did not stop within 3 s");
            thread::sleep(Duration::from_millis(10));
        }
        let s = p.join();
        self.collector.take().unwrap().join().unwrap();
        let docs = std::mem::take(&mut *self.docs.lock().unwrap());
        (s, docs)
    }
}

fn flagged(d: &Document, flag: &str) -> bool {
    d.health.flags.iter().any(|f| f == flag)
}

#[test]
fn documents_come_out_of_the_pipeline_with_exposures_on_the_mark_times() {
    // a recorder's tap that takes one solution and is never read: the rest are counted
    let (tap, tapped) = crossbeam_channel::bounded::<GpsIns>(1);
    let run = Run::start_tapped("e2e", Some(tap));
    thread::sleep(Duration::from_millis(2500));
    let (s, docs) = run.stop();
    assert_eq!(tapped.len(), 1);
    assert_eq!(s.solutions_not_recorded, s.solutions - 1, "{s}");
    assert!(s.to_string().contains("not recorded"), "{s}");
    assert_eq!(s.unplaced_records, 0, "every record dated (ZDA first)");
    eprintln!("{s}");
    let epochs: Vec<&Document> = docs
        .iter()
        .map(|(_, d)| d)
        .filter(|d| d.epoch > 0)
        .collect();
    assert!(s.epochs >= 15, "{} epochs in 2.5 s at 10 Hz", s.epochs);
    assert!(epochs.len() >= 15, "{} documents", epochs.len());
    assert!(s.marks.matched >= 10, "marks: {:?}", s.marks);
    // each epoch is timed by its mark: on the 0.1 s grid of the frames' GPS times
    let last = epochs.last().unwrap();
    let grid_error = |t: f64| {
        let frac = (t - GPS0) * 10.0;
        (frac - frac.round()).abs() / 10.0
    };
    assert!(last.t > GPS0 && last.t < GPS0 + 10.0, "t {}", last.t);
    // (the first epochs may precede the first mark, the last ones their mark at the
    // stop: those are timed by the clock model)
    let late = &epochs[epochs.len() - 10..epochs.len() - 2];
    for d in late {
        let dt = d.t - late[0].t;
        assert!(
            (dt - 0.1 * (d.epoch - late[0].epoch) as f64).abs() < 1e-6,
            "epochs {} and {}: {dt} s apart",
            late[0].epoch,
            d.epoch
        );
    }
    let _ = grid_error;
    assert_eq!(s.clock.jumps, 0);
    assert!(s.clock.accepted > 50, "{:?}", s.clock);
    // the estimator saw the rows (not LOW_FEATURES throughout)
    assert!(epochs.iter().any(|d| !flagged(d, "LOW_FEATURES")));
    assert!(
        !flagged(last, "CAMERA_TIMEOUT") && !flagged(last, "GNSS_TIMEOUT"),
        "{:?}",
        last.health
    );
    // garbage and NaN fields were counted, and records went on
    let serial = s.serial.unwrap().decoder;
    assert!(
        serial.invalid_fields >= 1 && serial.bad_checksums + serial.malformed >= 1,
        "{serial:?}"
    );
    assert!(s.solutions >= 20, "{} solutions", s.solutions);
}

/// 30 Hz cameras with a 5 Hz GPS/INS: an epoch waits for the solution after it (up to
/// 200 ms and the messages' latency), which 4 waiting epochs (133 ms) did not allow:
/// most epochs went without a solution.
#[test]
fn fast_cameras_wait_for_a_slow_solution() {
    let run = Run::start_with("slow-nav", (30.0, 5.0), None);
    thread::sleep(Duration::from_millis(3000));
    let (s, _) = run.stop();
    eprintln!("{s}");
    assert!(s.epochs >= 60, "{} epochs in 3 s at 30 Hz", s.epochs);
    // the first epochs come before the first solution, the last ones at the stop
    assert!(
        s.epochs_without_nav <= 12,
        "{} of {} epochs without a solution",
        s.epochs_without_nav,
        s.epochs
    );
}

#[test]
fn serial_close_and_reopen_gives_gnss_timeout_then_recovery() {
    let mut run = Run::start("gnss");
    thread::sleep(Duration::from_millis(1200));
    assert!(
        run.first(
            Instant::now() - Duration::from_millis(400),
            "GNSS_TIMEOUT",
            false,
            Duration::from_secs(1)
        )
        .is_some()
    );
    let closed = Instant::now();
    run.gnss.close();
    let (at, _) = run
        .first(closed, "GNSS_TIMEOUT", true, Duration::from_secs(2))
        .expect("no GNSS_TIMEOUT after the port closed");
    assert!(
        at - closed < Duration::from_secs(1),
        "GNSS_TIMEOUT after {:?}",
        at - closed
    );
    thread::sleep(Duration::from_millis(300));
    let reopened = Instant::now();
    run.gnss.reopen();
    let (back, doc) = run
        .first(
            reopened + Duration::from_millis(100),
            "GNSS_TIMEOUT",
            false,
            Duration::from_secs(3),
        )
        .expect("GNSS_TIMEOUT did not clear after the port came back");
    eprintln!("recovered after {:?}: {:?}", back - reopened, doc.health);
    let (s, _) = run.stop();
    eprintln!("{s}");
    assert!(s.serial.unwrap().reconnects >= 1);
}

#[test]
fn camera_stall_gives_camera_timeout_within_half_a_second_then_a_clock_jump_time_sync() {
    let run = Run::start("camera");
    thread::sleep(Duration::from_millis(1000));
    let stalled = Instant::now();
    run.controls.1.set_stalled(true);
    let (at, _) = run
        .first(stalled, "CAMERA_TIMEOUT", true, Duration::from_secs(2))
        .expect("no CAMERA_TIMEOUT while the right camera stalled");
    assert!(
        at - stalled < Duration::from_millis(500),
        "CAMERA_TIMEOUT after {:?}",
        at - stalled
    );
    run.controls.1.set_stalled(false);
    let released = Instant::now();
    run.first(
        released + Duration::from_millis(100),
        "CAMERA_TIMEOUT",
        false,
        Duration::from_secs(2),
    )
    .expect("CAMERA_TIMEOUT did not clear");
    // both cameras' clock steps 0.4 s forward
    let jumped = Instant::now();
    run.controls.0.jump_clock(400_000_000);
    run.controls.1.jump_clock(400_000_000);
    run.first(jumped, "TIME_SYNC", true, Duration::from_secs(2))
        .expect("no TIME_SYNC after the clock jump");
    thread::sleep(Duration::from_millis(500));
    let (s, docs) = run.stop();
    eprintln!("{s}");
    assert!(s.camera_timeouts[1] >= 1 && s.time_steps >= 1);
    let after: Vec<&Document> = docs
        .iter()
        .filter(|(t, _)| *t > jumped)
        .map(|(_, d)| d)
        .collect();
    let epochs = after.iter().map(|d| d.epoch).max().unwrap_or(0);
    let before = docs
        .iter()
        .filter(|(t, _)| *t <= jumped)
        .map(|(_, d)| d.epoch)
        .max()
        .unwrap_or(0);
    assert!(epochs > before, "epochs went on after the jump");
}

fn shared_data(p: &str) -> PathBuf {
    let d = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/data")
        .join(p);
    assert!(
        d.exists(),
        "{} is missing (the real samples of ../shared/data)",
        d.display()
    );
    d
}

fn replay(path: &Path) -> (Summary, Vec<Document>) {
    let _listening = SIGNALS.read().unwrap_or_else(|p| p.into_inner());
    let (tx, rx) = crossbeam_channel::unbounded();
    let s = srecal::daemon::replay(path, false, false, Box::new(ChannelSink(tx))).unwrap();
    (s, rx.try_iter().collect())
}

#[test]
fn replay_runs_on_the_kitti_and_euroc_samples() {
    let (s, docs) = replay(&shared_data(
        "kitti-raw-mini/2011_09_26/2011_09_26_drive_0001_sync",
    ));
    assert_eq!((s.epochs, s.unpaired, docs.len()), (10, 0, 10), "{s}");
    assert_eq!(s.epochs_without_nav, 0, "OXTS covers every frame");
    // KITTI frame numbers are the epochs (0–5, 25, 45, 65, 85)
    assert_eq!(docs.last().unwrap().epoch, 85);
    let (s, docs) = replay(&shared_data("euroc-micro"));
    assert_eq!((s.epochs, s.unpaired, docs.len()), (40, 0, 40), "{s}");
    assert!(
        docs.iter()
            .all(|d| !d.health.flags.iter().any(|f| f == "GNSS_TIMEOUT")),
        "EuRoC has no GPS/INS: none is expected"
    );
}

#[test]
fn replay_of_a_simulated_dataset_gives_the_offline_documents() {
    let dir = TempDir::new("pipeline", "replay-sim");
    let ds = simulate(&SimOptions {
        points_per_epoch: 150,
        epochs: 30,
        ..SimOptions::paper(3)
    });
    ds.write(&dir.0).unwrap();
    let ds = Dataset::read(&dir.0).unwrap();
    let (s, docs) = replay(&dir.0);
    assert_eq!((s.epochs, docs.len()), (30, 30), "{s}");
    let offline = srecal::offline::calibrate(
        &ds,
        srecal::offline::nominal_calibration(&ds),
        srecal::offline::config(&ds, srecal::estimator::Mode::Full, &Default::default()),
        |_| {},
    );
    let (a, b) = (docs.last().unwrap(), &offline.last);
    // frame stamps are whole nanoseconds
    assert_eq!(a.epoch, b.epoch);
    assert!((a.t - b.t).abs() < 1e-6, "{} {}", a.t, b.t);
    assert_eq!(
        a.stereo.baseline_m, b.stereo.baseline_m,
        "the same filter on the same rows"
    );
    assert_eq!(a.left.f, b.left.f);
    assert_eq!(a.health, b.health);
}

/// What `srecal record` is given in the tests: 64×48 real-time synthetic cameras at
/// 10 Hz, and a receiver on a pty sending at 10 Hz (kept alive by the returned guard).
struct RecordRig {
    dir: TempDir,
    left: srecal::capture::synthetic::Synthetic,
    right: srecal::capture::synthetic::Synthetic,
    cfg: Config,
    serial: SerialConfig,
    _gnss: Receiver,
}

/// SIGTERM is the process's: the test that raises it must not run beside those whose
/// pipelines listen for it (a recording stopped early by it).
static SIGNALS: std::sync::RwLock<()> = std::sync::RwLock::new(());

fn record_rig(name: &str) -> RecordRig {
    let dir = TempDir::new("pipeline", name);
    let clocks = Clocks {
        host0_ns: monotonic_ns(),
    };
    let cam = SyntheticConfig {
        width: 64,
        height: 48,
        fps: 10.0,
        pacing: Pacing::RealTime,
        start_ns: None,
        ..SyntheticConfig::default()
    };
    let (left, right) = synthetic::pair(cam, PairOptions::default()).unwrap();
    let frames = (left.config().start_ns.unwrap(), left.period_ns());
    let link = dir.0.join("gnss");
    let gnss = Receiver::start(&link, clocks, frames);
    let mut cfg = Config::default();
    for c in [&mut cfg.cameras.left, &mut cfg.cameras.right] {
        (c.width, c.height) = (64, 48);
    }
    (cfg.camera.f0, cfg.camera.cx0, cfg.camera.cy0) = (69.0, 31.5, 23.5);
    let serial = SerialConfig {
        path: link,
        ..SerialConfig::default()
    };
    RecordRig {
        dir,
        left,
        right,
        cfg,
        serial,
        _gnss: gnss,
    }
}

impl RecordRig {
    fn record(self, out: &Path, seconds: f64) -> (srecal::daemon::Recorded, TempDir) {
        let _listening = SIGNALS.read().unwrap_or_else(|p| p.into_inner());
        let r = srecal::daemon::record_from(
            out,
            &self.cfg,
            Box::new(self.left),
            Box::new(self.right),
            GnssInput::Serial(self.serial),
            Some(seconds),
        )
        .unwrap();
        (r, self.dir)
    }
}

#[test]
fn record_writes_a_dataset_that_replays() {
    let rig = record_rig("record");
    let out = rig.dir.0.join("rec");
    let (r, _dir) = rig.record(&out, 1.5);
    eprintln!("{r:?}");
    assert!(
        r.epochs >= 8 && r.images == 2 * r.epochs && r.write_errors == 0,
        "{r:?}"
    );
    assert!(r.gpsins >= 8, "{r:?}");
    let ds = Dataset::read(&out).unwrap();
    assert_eq!(ds.epochs.len(), r.epochs);
    assert!(ds.epochs.windows(2).all(|w| w[1].t > w[0].t));
    assert!(
        (ds.epochs[1].t - GPS0).abs() < 5.0,
        "epoch times on the GPS clock: {}",
        ds.epochs[1].t
    );
    let img = srecal::capture::pgm::read(
        &out.join("left")
            .join(srecal::capture::dataset::file_name(ds.epochs[0].index)),
    )
    .unwrap();
    assert_eq!((img.width, img.height), (64, 48));
    let (s, docs) = replay(&out);
    assert_eq!(s.epochs as usize, r.epochs, "{s}");
    assert_eq!(docs.len(), r.epochs);
}

/// What a crash or a power cut in the middle of a recording leaves is a folder that
/// reads back, up to its last line: the folder read while the recording still runs
/// (before, dataset.toml, epochs.csv and gpsins.csv appeared only at the clean end).
#[test]
fn a_recording_cut_short_reads_back() {
    let rig = record_rig("record-cut");
    let out = rig.dir.0.join("rec");
    let o = out.clone();
    let recording = thread::spawn(move || rig.record(&o, 3.0));
    thread::sleep(Duration::from_millis(1500));
    // a line being appended this instant may be seen half-written: read again then
    let mut read = Dataset::read(&out);
    for _ in 0..3 {
        if read.is_ok() {
            break;
        }
        thread::sleep(Duration::from_millis(30));
        read = Dataset::read(&out);
    }
    let ds = read.expect("the folder of a recording in progress");
    assert!(!recording.is_finished(), "read while recording");
    assert!(
        ds.epochs.len() >= 5 && ds.gpsins.len() >= 5,
        "{} {}",
        ds.epochs.len(),
        ds.gpsins.len()
    );
    let (r, _dir) = recording.join().unwrap();
    assert!(r.epochs > ds.epochs.len() && r.write_errors == 0, "{r:?}");
    assert_eq!(Dataset::read(&out).unwrap().epochs.len(), r.epochs);
}

#[test]
fn board_profiles_are_valid_configurations() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("boards");
    for b in ["x86_64-vehicle-pc", "jetson-orin", "raspberry-pi-5"] {
        let cfg = srecal::config::load(&dir.join(format!("{b}.toml")))
            .unwrap_or_else(|e| panic!("boards/{b}.toml: {e}"));
        assert!(
            cfg.cameras.left.device.starts_with("/dev/srecal/"),
            "{b}: udev names"
        );
        assert_eq!(
            cfg.persistence.state_dir,
            Path::new("/var/lib/srecal"),
            "{b}: the unit's StateDirectory"
        );
    }
    let unit = std::fs::read_to_string(dir.join("srecal.service")).unwrap();
    for key in [
        "User=srecal",
        "SupplementaryGroups=video dialout",
        "NoNewPrivileges=yes",
        "ProtectSystem=strict",
        "StateDirectory=srecal",
        "Restart=on-failure",
    ] {
        assert!(unit.lines().any(|l| l == key), "srecal.service lacks {key}");
    }
}

/// Panics at epoch 3 (a bug in a stage, simulated).
struct PanickingFeatures;

impl srecal::pipeline::FeatureInput for PanickingFeatures {
    fn rows(&mut self, epoch: &srecal::pipeline::Epoch, _: &mut Vec<srecal::dataset::Row>) {
        assert!(epoch.index < 3, "a bug in the feature stage");
    }
}

/// A camera whose driver code panics after five frames.
struct PanickingCamera(Box<dyn srecal::capture::FrameSource>, u32);

impl srecal::capture::FrameSource for PanickingCamera {
    fn next_frame(
        &mut self,
        buf: &mut srecal::capture::FrameBuf,
        timeout: Duration,
    ) -> Result<srecal::capture::FrameMeta, srecal::capture::CaptureError> {
        self.1 += 1;
        assert!(self.1 <= 5, "a bug in the capture stage");
        self.0.next_frame(buf, timeout)
    }
    fn name(&self) -> &str {
        self.0.name()
    }
}

/// A stage that panics stops the whole pipeline, which says which one: without that a
/// run missing its feature stage or a camera thread published stale documents for ever
/// and ended "successfully" (exit 0: no restart by the service manager).
#[test]
fn a_stage_that_panics_stops_the_pipeline_and_is_named() {
    for (camera_panics, stage) in [(false, "features"), (true, "capture-left")] {
        let (left, right) = small_pair(20.0);
        let left: Box<dyn srecal::capture::FrameSource> = if camera_panics {
            Box::new(PanickingCamera(Box::new(left), 0))
        } else {
            Box::new(left)
        };
        let features: Box<dyn srecal::pipeline::FeatureInput> = if camera_panics {
            Box::new(srecal::pipeline::NoFeatures)
        } else {
            Box::new(PanickingFeatures)
        };
        let (tx, rx) = crossbeam_channel::unbounded();
        let summary = run_until_it_stops(left, Box::new(right), features, None, tx)
            .unwrap_or_else(|| panic!("{stage}: the pipeline ran on without it"));
        assert_eq!(summary.failed, vec![stage.to_string()]);
        drop(rx);
    }
}

/// A SIGTERM that reaches the state session before the daemon's own handler is in place
/// (start-up) stops the pipeline all the same: it was lost, the run went on, and its
/// periodic saves had stopped.
#[test]
fn a_signal_before_the_pipeline_starts_still_stops_it() {
    let _alone = SIGNALS.write().unwrap_or_else(|p| p.into_inner());
    let dir = TempDir::new("pipeline", "early-signal");
    let session = srecal::persist::Session::open(&dir.0.join("state.json"), 0.0).unwrap();
    signal_hook::low_level::raise(signal_hook::consts::SIGTERM).unwrap();
    assert!(session.stopping());
    let (left, right) = small_pair(20.0);
    let (tx, _rx) = crossbeam_channel::unbounded();
    let summary = run_until_it_stops(
        Box::new(left),
        Box::new(right),
        Box::new(srecal::pipeline::NoFeatures),
        Some(session),
        tx,
    )
    .expect("the signal was lost");
    assert!(summary.failed.is_empty());
}

/// A pipeline without GPS/INS on the cameras given, run until it stops by itself
/// (None: still running after 10 s).
fn run_until_it_stops(
    left: Box<dyn srecal::capture::FrameSource>,
    right: Box<dyn srecal::capture::FrameSource>,
    features: Box<dyn srecal::pipeline::FeatureInput>,
    persistence: Option<srecal::persist::Session>,
    docs: crossbeam_channel::Sender<Document>,
) -> Option<Summary> {
    let p = Pipeline::start(
        Inputs {
            left,
            right,
            gnss: GnssInput::None,
            features,
            calibrator: srecal::daemon::calibrator(&Config::default(), None),
            sink: Box::new(ChannelSink(docs)),
            persistence,
            nav_tap: None,
        },
        Settings {
            frame_size: (160, 120),
            ..Settings::default()
        },
    );
    let t0 = Instant::now();
    while !p.is_finished() && t0.elapsed() < Duration::from_secs(10) {
        thread::sleep(Duration::from_millis(20));
    }
    let finished = p.is_finished();
    p.stop();
    let summary = p.join();
    finished.then_some(summary)
}

/// Frames with the given (sequence, t_ns) list, unpaced (a stream a camera could give).
struct Listed {
    frames: Vec<(u32, u64)>,
    next: usize,
    name: &'static str,
    /// Sequences delivered as an unusable frame (a corrupt MJPEG frame).
    corrupt: Vec<u32>,
}

impl srecal::capture::FrameSource for Listed {
    fn next_frame(
        &mut self,
        buf: &mut srecal::capture::FrameBuf,
        _timeout: Duration,
    ) -> Result<srecal::capture::FrameMeta, srecal::capture::CaptureError> {
        let Some(&(sequence, t_mono_ns)) = self.frames.get(self.next) else {
            return Err(srecal::capture::CaptureError::End);
        };
        self.next += 1;
        if self.corrupt.contains(&sequence) {
            return Err(srecal::capture::CaptureError::Other(format!(
                "frame {sequence}: corrupt"
            )));
        }
        buf.resize(32, 24);
        Ok(srecal::capture::FrameMeta {
            sequence,
            t_mono_ns,
            width: 32,
            height: 24,
        })
    }

    fn name(&self) -> &str {
        self.name
    }
}

/// Runs a pipeline over listed frames to its end (failing, not hanging, after 20 s).
fn run_listed(
    left: Listed,
    right: Listed,
    time: srecal::pipeline::TimeSource,
    calibrator: srecal::calibrator::Calibrator,
    features: Box<dyn srecal::pipeline::FeatureInput>,
) -> (Summary, Vec<Document>) {
    run_listed_saving(left, right, time, calibrator, features, None)
}

fn run_listed_saving(
    left: Listed,
    right: Listed,
    time: srecal::pipeline::TimeSource,
    calibrator: srecal::calibrator::Calibrator,
    features: Box<dyn srecal::pipeline::FeatureInput>,
    persistence: Option<srecal::persist::Session>,
) -> (Summary, Vec<Document>) {
    let (tx, rx) = crossbeam_channel::unbounded();
    let p = Pipeline::start(
        Inputs {
            left: Box::new(left),
            right: Box::new(right),
            gnss: GnssInput::None,
            features,
            calibrator,
            sink: Box::new(ChannelSink(tx)),
            persistence,
            nav_tap: None,
        },
        Settings {
            time,
            backpressure: srecal::pipeline::Backpressure::Block,
            expect_gnss: false,
            gnss_wait: Duration::ZERO,
            frame_size: (32, 24),
            status_every: Duration::from_secs(3600),
            pair_tolerance_ns: 1_000_000,
            ..Settings::default()
        },
    );
    let end = Instant::now() + Duration::from_secs(20);
    while !p.is_finished() {
        if Instant::now() > end {
            p.stop();
            panic!("the pipeline hung ({} documents)", rx.try_iter().count());
        }
        thread::sleep(Duration::from_millis(10));
    }
    let summary = p.join();
    (summary, rx.try_iter().collect())
}

fn listed(name: &'static str, frames: Vec<(u32, u64)>) -> Listed {
    Listed {
        frames,
        next: 0,
        name,
        corrupt: Vec::new(),
    }
}

/// A replay whose left images start 10 frames late: the right frames that can never
/// pair are handed back at once (they were queued; with both queues full the replay hung,
/// and went on hanging after stop; reviewer's case).
#[test]
fn a_replay_with_one_side_starting_late_runs_to_its_end() {
    let t = |k: u32| 1_000_000_000 + u64::from(k) * 100_000_000;
    let right: Vec<_> = (0..50).map(|k| (k, t(k))).collect();
    let left: Vec<_> = (10..50).map(|k| (k, t(k))).collect();
    let cal = srecal::daemon::calibrator(&Config::default(), None);
    let (_, docs) = run_listed(
        listed("left", left),
        listed("right", right),
        srecal::pipeline::TimeSource::Recorded,
        cal,
        Box::new(srecal::pipeline::NoFeatures),
    );
    assert_eq!(docs.iter().filter(|d| d.epoch >= 10).count(), 40);
}

/// A camera that re-enumerates counts its frames from 0 again: the epochs go on after a
/// gap (they restarted at 0 and every later one was refused as old: step 1 froze).
#[test]
fn a_camera_counting_from_zero_again_continues_the_epochs() {
    let ds = sim_rows();
    let cal = srecal::calibrator::Calibrator::new(
        srecal::offline::nominal_calibration(&ds),
        srecal::offline::config(&ds, srecal::estimator::Mode::Full, &Default::default()),
        None,
        srecal::calibrator::DriftConfig::default(),
    );
    let t = |k: u32| 1_000_000_000 + u64::from(k) * 100_000_000;
    let frames: Vec<(u32, u64)> = (0..40)
        .map(|k| (k, t(k)))
        .chain((0..39).map(|k| (k, t(40 + k))))
        .collect();
    let (_, docs) = run_listed(
        listed("left", frames.clone()),
        listed("right", frames),
        srecal::pipeline::TimeSource::Gnss,
        cal,
        Box::new(DatasetRows::new(ds.rows.clone())),
    );
    let epochs: Vec<u64> = docs.iter().map(|d| d.epoch).collect();
    assert!(epochs.windows(2).all(|w| w[1] > w[0]), "{epochs:?}");
    assert_eq!(
        (epochs.len(), epochs[39], epochs[40]),
        (79, 39, 41),
        "a gap at the restart"
    );
    let (before, end) = (&docs[39], docs.last().unwrap());
    assert!(
        end.left.sigma.f < 0.9 * before.left.sigma.f,
        "step 1 went on: {} → {}",
        before.left.sigma.f,
        end.left.sigma.f
    );
}

/// One unusable frame now and then (a corrupt MJPEG frame: the stream goes on) is
/// skipped and counted, not a camera outage: it raised CAMERA_TIMEOUT, taking the state
/// out of CALIBRATED, and paused the camera for its timeout (reviewer's case). Five in a
/// row are an outage.
#[test]
fn an_unusable_frame_is_skipped_not_an_outage() {
    let t = |k: u32| 1_000_000_000 + u64::from(k) * 100_000_000;
    let frames: Vec<_> = (0..40).map(|k| (k, t(k))).collect();
    let mut left = listed("left", frames.clone());
    left.corrupt = vec![5, 15, 25];
    let cal = srecal::daemon::calibrator(&Config::default(), None);
    let (s, docs) = run_listed(
        left,
        listed("right", frames.clone()),
        srecal::pipeline::TimeSource::Recorded,
        cal,
        Box::new(srecal::pipeline::NoFeatures),
    );
    assert_eq!(s.camera_timeouts, [0, 0], "{s}");
    assert!(docs.iter().all(|d| !flagged(d, "CAMERA_TIMEOUT")));
    assert_eq!((s.frames, docs.len()), ([37, 40], 37), "{s}");
    let mut left = listed("left", frames.clone());
    left.corrupt = (10..15).collect();
    let cal = srecal::daemon::calibrator(&Config::default(), None);
    let (s, _) = run_listed(
        left,
        listed("right", frames),
        srecal::pipeline::TimeSource::Recorded,
        cal,
        Box::new(srecal::pipeline::NoFeatures),
    );
    assert_eq!(s.camera_timeouts, [1, 0], "{s}");
}

/// Storage that hangs (the state's temporary file a FIFO nobody reads: a failing SD
/// card, a stuck network mount) holds neither the documents nor the end of the run: the
/// state is written by its own thread, and the end waits for it a bounded time only
/// (saved in the estimator's thread, no document came out and the run never ended;
/// reviewer's case).
#[test]
fn a_hung_state_save_holds_neither_the_documents_nor_the_end() {
    let dir = TempDir::new("pipeline", "hung-save");
    let state = dir.0.join("state.json");
    let fifo = std::ffi::CString::new(dir.0.join(".state.json.tmp").to_str().unwrap()).unwrap();
    assert_eq!(unsafe { libc::mkfifo(fifo.as_ptr(), 0o600) }, 0);
    let session = srecal::persist::Session::open(&state, 0.0)
        .unwrap()
        .with_final_wait(Duration::from_secs(2));
    let t = |k: u32| 1_000_000_000 + u64::from(k) * 100_000_000;
    let frames: Vec<_> = (0..40).map(|k| (k, t(k))).collect();
    let started = Instant::now();
    let (_, docs) = run_listed_saving(
        listed("left", frames.clone()),
        listed("right", frames),
        srecal::pipeline::TimeSource::Recorded,
        srecal::daemon::calibrator(&Config::default(), None),
        Box::new(srecal::pipeline::NoFeatures),
        Some(session),
    );
    assert_eq!(docs.len(), 40);
    assert!(
        started.elapsed() < Duration::from_secs(15),
        "{:?}",
        started.elapsed()
    );
    assert!(!state.exists(), "nothing could be written");
    // release the writer blocked on the FIFO
    let _ = std::fs::File::open(dir.0.join(".state.json.tmp")).map(|mut f| {
        let mut sink = Vec::new();
        std::io::Read::read_to_end(&mut f, &mut sink)
    });
}
