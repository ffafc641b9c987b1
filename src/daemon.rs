//! `srecal run`, `srecal replay` and `srecal record`: the pipeline put together from a
//! configuration file, from a recording, or writing one.

use crate::calib::{Nominal, StereoCalibration};
use crate::calibrator::{Calibrator, DriftConfig};
use crate::capture::dataset::{DatasetSource, Side as DsSide, write_image};
use crate::capture::synthetic::{self, Pacing, PairOptions, SyntheticConfig};
use crate::capture::v4l2::{Reconnecting, V4l2Source};
use crate::capture::{CaptureError, FrameBuf, FrameMeta, FrameSource};
use crate::config::{CameraDevice, Config};
use crate::dataset::{
    Dataset, DatasetInfo, Epoch as DsEpoch, GpsIns, Journal, JournalFile, check_geometry,
};
use crate::offline::{PriorSigmas, nominal_calibration, system_inputs};
use crate::pipeline::{
    Backpressure, DatasetRows, Epoch, FeatureInput, GnssInput, Inputs, NoFeatures, NullSink,
    Pipeline, Settings, Sink, Summary, TimeSource,
};
use crate::system::{ErrorModel, GpsInsTrack, SystemConfig};
use nalgebra::{Matrix3, Vector3};
use std::path::{Path, PathBuf};
use std::sync::atomic::Ordering;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

pub use crate::config::SYNTHETIC_DEVICE;

type Result<T> = std::result::Result<T, String>;

/// Step 1 (and the drift monitors) from the configuration's nominal calibration and
/// priors; step 2 needs a GPS/INS track, which only a recording has up front.
pub fn calibrator(cfg: &Config, system: Option<(GpsInsTrack, SystemConfig)>) -> Calibrator {
    let (nl, nr) = nominals(cfg);
    let b = cfg.stereo.baseline_nominal_m;
    let init = StereoCalibration {
        left: nl.camera(),
        right: nr.camera(),
        baseline: Vector3::new(b[0], b[1], b[2]),
        rot_rl: Matrix3::identity(),
    };
    Calibrator::new(
        init,
        estimator_config(cfg, nl.f0, nr.f0),
        system,
        DriftConfig::default(),
    )
}

fn nominals(cfg: &Config) -> (Nominal, Nominal) {
    let n = |[f0, cx0, cy0]: [f64; 3]| Nominal { f0, cx0, cy0 };
    (n(cfg.camera.left()), n(cfg.camera.right()))
}

fn estimator_config(cfg: &Config, f0l: f64, f0r: f64) -> crate::estimator::Config {
    let mode = cfg.mode();
    let mut c = crate::estimator::Config::new(
        mode,
        cfg.estimator.pixel_sigma,
        cfg.prior.internal(f0l, f0r),
    );
    c.gate_p = cfg.estimator.gate_p;
    c.hold_up_to = cfg.estimator.hold_up_to;
    if mode == crate::estimator::Mode::Paper {
        c.geometry.min_parallax = 0.0; // as offline::config
    }
    c
}

/// A camera of the configuration: V4L2, or the synthetic pattern by name.
fn open_cameras(cfg: &Config) -> Result<(Box<dyn FrameSource>, Box<dyn FrameSource>)> {
    let (l, r) = (&cfg.cameras.left, &cfg.cameras.right);
    if l.device == SYNTHETIC_DEVICE || r.device == SYNTHETIC_DEVICE {
        let (a, b) = synthetic::pair(
            SyntheticConfig {
                width: l.width,
                height: l.height,
                fps: l.fps,
                pacing: Pacing::RealTime,
                start_ns: None,
                ..SyntheticConfig::default()
            },
            PairOptions {
                offset_ns: 200_000,
                jitter_ns: 100_000,
                disparity_px: 8,
            },
        )
        .map_err(|e| e.to_string())?;
        return Ok((Box::new(a), Box::new(b)));
    }
    // a camera that re-enumerates (a brown-out, EMI on the USB) comes back: without
    // this its capture would wait on the dead device for ever, CAMERA_TIMEOUT raised
    let open = |c: &CameraDevice, side: &str| -> Result<Box<dyn FrameSource>> {
        let first = V4l2Source::open(c).map_err(|e| format!("cameras.{side}: {e}"))?;
        let c = c.clone();
        Ok(Box::new(Reconnecting::with_source(
            first,
            CAMERA_RETRY,
            move || V4l2Source::open(&c),
        )))
    };
    Ok((open(l, "left")?, open(r, "right")?))
}

/// How often an unplugged camera is looked for again.
const CAMERA_RETRY: Duration = Duration::from_millis(500);

/// Waits for the end of a replay or for SIGINT/SIGTERM, then joins. A stage that
/// panicked makes it an error (a non-zero exit: systemd's `Restart=on-failure`).
fn wait(p: Pipeline, mut progress: impl FnMut(&Pipeline)) -> Result<Summary> {
    let stop = p.stop_flag();
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, stop.clone())
            .map_err(|e| format!("cannot install the signal handler: {e}"))?;
    }
    while !p.is_finished() {
        if stop.load(Ordering::Relaxed) {
            eprintln!(
                "srecal: stopping: draining the pipeline, saving the state, flushing the outputs"
            );
            break;
        }
        progress(&p);
        std::thread::sleep(Duration::from_millis(100));
    }
    p.stop();
    let summary = p.join();
    if summary.failed.is_empty() {
        return Ok(summary);
    }
    Err(format!(
        "{summary}\nthe {} stage failed (its panic is above): stopped with an error, so that \
         the service manager restarts srecal",
        summary.failed.join(", ")
    ))
}

/// Largest angle (°) between the nominal baseline and the left camera's x axis that the
/// image front end takes.
pub const MAX_BASELINE_OFF_AXIS_DEG: f64 = 20.0;

/// The image front end searches the epipolar curve as a function of u: a rig whose
/// baseline is far from the camera x axis (vertical, diagonal) finds almost no matches.
/// (Step 1 from recorded rows takes any rig.)
fn front_end_refusal(cfg: &Config) -> Option<String> {
    let b = cfg.stereo.baseline_nominal_m;
    let off_axis = b[1].hypot(b[2]).atan2(b[0]).to_degrees();
    (off_axis > MAX_BASELINE_OFF_AXIS_DEG).then(|| {
        format!(
            "stereo.baseline_nominal_m points {off_axis:.1}° away from the left camera's x \
             axis: the image front end needs a side-by-side rig (within \
             {MAX_BASELINE_OFF_AXIS_DEG}°); for a vertical one, turn both cameras by 90° \
             about their optical axes"
        )
    })
}

/// What `srecal run` would refuse before it starts (the rig's geometry for the front
/// end, and on this machine its output and state folders), checked without creating or
/// binding anything: `srecal check-config` reports it. Cameras and the serial port are
/// not among it: `run` waits for them.
pub fn refusals_here(cfg: &Config) -> Vec<String> {
    let mut out: Vec<String> = front_end_refusal(cfg).into_iter().collect();
    if let Err(e) = crate::output::Outputs::check(&cfg.outputs) {
        out.push(e.to_string());
    }
    let dir = &cfg.persistence.state_dir;
    // run creates it: what must exist is a directory at it or at its nearest ancestor
    let existing = dir
        .ancestors()
        .find(|a| a.as_os_str().is_empty() || a.exists());
    if let Some(a) = existing.filter(|a| !a.as_os_str().is_empty() && !a.is_dir()) {
        out.push(format!(
            "persistence.state_dir {}: {} is not a directory",
            dir.display(),
            a.display()
        ));
    }
    out
}

/// `srecal run`: the cameras and the GPS/INS receiver of the configuration, until
/// SIGINT/SIGTERM.
pub fn run(cfg: &Config) -> Result<Summary> {
    if let Some(e) = front_end_refusal(cfg) {
        return Err(e);
    }
    let (left, right) = open_cameras(cfg)?;
    let sink = crate::output::Outputs::open(&cfg.outputs).map_err(|e| e.to_string())?;
    let dir = &cfg.persistence.state_dir;
    std::fs::create_dir_all(dir).map_err(|e| {
        format!(
            "persistence.state_dir {}: cannot create it: {e} (a systemd unit's StateDirectory= makes it)",
            dir.display()
        )
    })?;
    let path = crate::persist::state_path(&cfg.persistence);
    let session = crate::persist::Session::open(&path, cfg.persistence.save_every_s)?;
    let saved = cfg
        .persistence
        .resume
        .then(|| session.resume(nominals(cfg), cfg.stereo.baseline_nominal_m[0]))
        .flatten();
    let calibrator = match &saved {
        Some(saved) => {
            let (nl, nr) = nominals(cfg);
            crate::persist::resume_calibrator(
                saved,
                estimator_config(cfg, nl.f0, nr.f0),
                None,
                DriftConfig::default(),
            )
        }
        None => calibrator(cfg, None),
    };
    // step 2 on the solution the synchroniser interpolates to each exposure
    let calibrator = with_live_step2(calibrator, cfg, saved.as_ref());
    eprintln!(
        "srecal: running: cameras {} / {}, GPS/INS {}",
        left.name(),
        right.name(),
        cfg.gnss.port
    );
    let p = Pipeline::start(
        Inputs {
            left,
            right,
            gnss: GnssInput::Serial(cfg.gnss.serial_config()),
            // no external rows live: the image front end on the paired frames
            features: Box::new(crate::imaging::FrontEndFeatures::new(
                calibrator.estimator().calibration().clone(),
                cfg.system
                    .nominal()
                    .as_ref()
                    .and_then(crate::imaging::nominal_system),
            )),
            calibrator,
            sink: Box::new(sink),
            persistence: Some(session),
            nav_tap: None,
        },
        Settings::from_config(cfg),
    );
    wait(p, |_| {})
}

/// A replay's frames, rows, GPS/INS and calibrator, by layout.
struct Recording {
    left: Box<dyn FrameSource>,
    right: Box<dyn FrameSource>,
    frames: usize,
    features: Box<dyn FeatureInput>,
    gnss: Vec<GpsIns>,
    calibrator: Calibrator,
    size: (u32, u32),
    what: String,
}

/// `srecal replay`: a srecal dataset folder, a KITTI raw drive or an EuRoC (ASL) sequence
/// through the pipeline; documents to `sink`. `realtime`: at the recorded pace,
/// dropping like the vehicle would; else as fast as it goes, nothing dropped.
pub fn replay(path: &Path, realtime: bool, progress: bool, sink: Box<dyn Sink>) -> Result<Summary> {
    let rec = open_recording(path, realtime)?;
    eprintln!("srecal: replaying {} ({} frames)", rec.what, rec.frames);
    let settings = Settings {
        time: TimeSource::Recorded,
        backpressure: if realtime {
            Backpressure::DropOldest
        } else {
            Backpressure::Block
        },
        expect_gnss: !rec.gnss.is_empty(),
        frame_size: rec.size,
        // a recording's own gaps are what they are: no waiting for data that will not come
        gnss_wait: Duration::ZERO,
        status_every: Duration::from_secs(3600),
        pair_tolerance_ns: 1_000_000,
        ..Settings::default()
    };
    let p = Pipeline::start(
        Inputs {
            left: rec.left,
            right: rec.right,
            gnss: GnssInput::Recorded(rec.gnss),
            features: rec.features,
            calibrator: rec.calibrator,
            sink,
            persistence: None,
            nav_tap: None,
        },
        settings,
    );
    let total = rec.frames as u64;
    let mut last_draw = Instant::now();
    let summary = wait(p, |p| {
        if progress && last_draw.elapsed() > Duration::from_millis(200) {
            last_draw = Instant::now();
            draw_progress(p.progress().0, total);
        }
    })?;
    if progress {
        draw_progress(summary.epochs, total);
        eprintln!();
    }
    Ok(summary)
}

/// `…_sync` drives one or two levels below `path`.
fn kitti_drives(path: &Path) -> Vec<PathBuf> {
    let children = |p: &Path| -> Vec<PathBuf> {
        std::fs::read_dir(p)
            .map(|d| {
                d.flatten()
                    .map(|e| e.path())
                    .filter(|p| p.is_dir())
                    .collect()
            })
            .unwrap_or_default()
    };
    let is_drive =
        |p: &PathBuf| p.to_string_lossy().ends_with("_sync") && p.join("image_00").is_dir();
    let mut out: Vec<PathBuf> = children(path).into_iter().filter(is_drive).collect();
    for c in children(path) {
        out.extend(children(&c).into_iter().filter(is_drive));
    }
    out
}

fn draw_progress(done: u64, total: u64) {
    let width = 40;
    let filled = (done.min(total) * width / total.max(1)) as usize;
    eprint!(
        "\r[{}{}] {done}/{total} epochs",
        "#".repeat(filled),
        ".".repeat(width as usize - filled)
    );
}

fn open_recording(path: &Path, realtime: bool) -> Result<Recording> {
    if path.join("dataset.toml").is_file() {
        return srecal_dataset(path, realtime);
    }
    if path.join("oxts").is_dir() || path.join("image_00").is_dir() {
        return kitti(path, realtime);
    }
    for mav0 in [path.to_path_buf(), path.join("mav0")] {
        if mav0.join("cam0").is_dir() {
            return euroc(&mav0, realtime);
        }
    }
    // a KITTI download keeps its drives under a date folder: accept either level when
    // there is exactly one drive
    if let [drive] = kitti_drives(path).as_slice() {
        return kitti(drive, realtime);
    }
    Err(format!(
        "{}: not a recording srecal knows: expected a srecal dataset (dataset.toml), a KITTI raw drive \
         (…_drive_NNNN_sync with image_00/ and oxts/) or an EuRoC sequence (mav0/ with cam0/)",
        path.display()
    ))
}

fn srecal_dataset(dir: &Path, realtime: bool) -> Result<Recording> {
    let ds = Dataset::read(dir).map_err(|e| e.to_string())?;
    if let Some(note) = ds.skipped_note() {
        eprintln!("srecal: {note}");
    }
    let pacing = if realtime {
        Pacing::RealTime
    } else {
        Pacing::Unpaced
    };
    let images = |side| DatasetSource::open(dir, side).map(|s| s.with_pacing(pacing));
    let (left, right): (Box<dyn FrameSource>, Box<dyn FrameSource>) =
        match (images(DsSide::Left), images(DsSide::Right)) {
            (Ok(l), Ok(r)) => (Box::new(l), Box::new(r)),
            // a dataset without images (simulated): the epochs alone, rows beside them
            _ => {
                let times: Vec<(u32, f64)> = ds.epochs.iter().map(|e| (e.index, e.t)).collect();
                let (w, h) = (ds.info.width, ds.info.height);
                (
                    Box::new(ListSource::new(
                        "dataset epochs (left)",
                        times.clone(),
                        w,
                        h,
                        realtime,
                    )),
                    Box::new(ListSource::new(
                        "dataset epochs (right)",
                        times,
                        w,
                        h,
                        realtime,
                    )),
                )
            }
        };
    let mode = crate::estimator::Mode::Full;
    let calibrator = Calibrator::new(
        nominal_calibration(&ds),
        crate::offline::config(&ds, mode, &PriorSigmas::default()),
        system_inputs(&ds, ErrorModel::DEFAULT.into()),
        DriftConfig::default(),
    );
    Ok(Recording {
        left,
        right,
        frames: ds.epochs.len(),
        features: Box::new(DatasetRows::new(ds.rows.clone())),
        gnss: ds.gpsins.clone(),
        calibrator,
        size: (ds.info.width, ds.info.height),
        what: format!("srecal dataset {}", dir.display()),
    })
}

fn kitti(dir: &Path, realtime: bool) -> Result<Recording> {
    let d = crate::replay::kitti::read(dir).map_err(|e| e.to_string())?;
    let k = &d.calib;
    let nominal = Nominal {
        f0: k.fx,
        cx0: k.cx,
        cy0: k.cy,
    };
    check_geometry((k.width, k.height), [&nominal; 2], k.baseline_m)
        .map_err(|e| format!("{}: calib_cam_to_cam.txt: {e}", dir.display()))?;
    let times: Vec<(u32, f64)> = d.frames.iter().map(|f| (f.index, f.t)).collect();
    let cfg = Config {
        camera: crate::config::CameraNominal {
            f0: k.fx,
            cx0: k.cx,
            cy0: k.cy,
            ..Default::default()
        },
        stereo: crate::config::Stereo {
            baseline_nominal_m: [k.baseline_m, 0.0, 0.0],
        },
        ..Config::default()
    };
    let system = GpsInsTrack::new(&d.gpsins)
        .ok()
        .map(|t| (t, SystemConfig::default()));
    Ok(Recording {
        left: Box::new(ListSource::new(
            "KITTI image_00",
            times.clone(),
            k.width,
            k.height,
            realtime,
        )),
        right: Box::new(ListSource::new(
            "KITTI image_01",
            times,
            k.width,
            k.height,
            realtime,
        )),
        frames: d.frames.len(),
        features: Box::new(NoFeatures),
        gnss: d.gpsins.clone(),
        calibrator: calibrator(&cfg, system),
        size: (k.width, k.height),
        what: format!("KITTI raw drive {} ({})", dir.display(), d.date),
    })
}

fn euroc(mav0: &Path, realtime: bool) -> Result<Recording> {
    let s = crate::replay::euroc::read(mav0).map_err(|e| e.to_string())?;
    let [fu, _fv, cu, cv] = s.cam0.intrinsics;
    let [w, h] = s.cam0.resolution;
    let b = s.baseline_m();
    let nominal = Nominal {
        f0: fu,
        cx0: cu,
        cy0: cv,
    };
    check_geometry((w, h), [&nominal; 2], b.norm()).map_err(|e| {
        format!(
            "{}: cam0/sensor.yaml, cam1/sensor.yaml: {e}",
            mav0.display()
        )
    })?;
    if s.cam0.t_bs.try_inverse().is_none() {
        return Err(format!("{}: cam0/sensor.yaml: T_BS is singular", mav0.display()).into());
    }
    let cfg = Config {
        camera: crate::config::CameraNominal {
            f0: fu,
            cx0: cu,
            cy0: cv,
            ..Default::default()
        },
        stereo: crate::config::Stereo {
            baseline_nominal_m: [b.norm(), 0.0, 0.0],
        },
        ..Config::default()
    };
    let times: Vec<(u32, f64)> = s.frames.iter().map(|f| (f.index, f.t)).collect();
    Ok(Recording {
        left: Box::new(ListSource::new("EuRoC cam0", times.clone(), w, h, realtime)),
        right: Box::new(ListSource::new("EuRoC cam1", times, w, h, realtime)),
        frames: s.frames.len(),
        features: Box::new(NoFeatures),
        gnss: Vec::new(),
        calibrator: calibrator(&cfg, None),
        size: (w, h),
        what: format!("EuRoC sequence {}", mav0.display()),
    })
}

/// Frames of a recording by their times alone: sequence = frame index, `t_mono_ns` =
/// t · 10⁹ (the recording's clock). Pixels are not decoded (KITTI and EuRoC images are
/// PNG, and no front end reads them yet): the buffer is sized and left as it is.
struct ListSource {
    name: String,
    times: Vec<(u32, f64)>,
    next: usize,
    width: u32,
    height: u32,
    started: Option<(Instant, f64)>,
    realtime: bool,
}

impl ListSource {
    fn new(
        name: &str,
        times: Vec<(u32, f64)>,
        width: u32,
        height: u32,
        realtime: bool,
    ) -> ListSource {
        ListSource {
            name: name.into(),
            times,
            next: 0,
            width,
            height,
            started: None,
            realtime,
        }
    }
}

impl FrameSource for ListSource {
    fn next_frame(
        &mut self,
        buf: &mut FrameBuf,
        timeout: Duration,
    ) -> std::result::Result<FrameMeta, CaptureError> {
        let Some(&(sequence, t)) = self.times.get(self.next) else {
            return Err(CaptureError::End);
        };
        if !(t.is_finite() && t >= 0.0) {
            self.next += 1;
            return Err(CaptureError::Other(format!(
                "{}: frame {sequence} has time {t}",
                self.name
            )));
        }
        if self.realtime {
            let (t0, first) = *self.started.get_or_insert((Instant::now(), t));
            let Some(due) = crate::capture::due_at(t0, t - first) else {
                self.next += 1;
                return Err(CaptureError::Other(format!(
                    "{}: frame {sequence} at {t} s is too far after the first frame ({first} s) to be replayed in real time",
                    self.name
                )));
            };
            let now = Instant::now();
            if due > now + timeout {
                std::thread::sleep(timeout);
                return Err(CaptureError::Timeout);
            }
            std::thread::sleep(due.saturating_duration_since(now));
        }
        self.next += 1;
        buf.resize(self.width, self.height);
        Ok(FrameMeta {
            sequence,
            t_mono_ns: (t * 1e9).round() as u64,
            width: self.width,
            height: self.height,
        })
    }

    fn name(&self) -> &str {
        &self.name
    }
}

/// What `srecal record` wrote.
#[derive(Clone, Debug, Default)]
pub struct Recorded {
    pub epochs: usize,
    pub images: usize,
    pub gpsins: usize,
    pub write_errors: usize,
    pub summary: Summary,
}

/// Writes each epoch's images and time as the pipeline delivers them.
struct Recorder {
    dir: PathBuf,
    epochs: Arc<Mutex<Vec<DsEpoch>>>,
    journal: Synced,
    images: usize,
    errors: Arc<Mutex<(usize, usize)>>,
    /// The last epoch time written, and the epochs left out for a time not after it.
    last_t: f64,
    out_of_order: u64,
}

/// A journal file forced to the disk about once a second (and at its end).
struct Synced(JournalFile, Instant);

impl Synced {
    fn new(f: JournalFile) -> Synced {
        Synced(f, Instant::now())
    }

    /// After an append: a write error is the caller's, a failed sync only delays.
    fn tick(&mut self) {
        if self.1.elapsed() >= Duration::from_secs(1) {
            let _ = self.0.sync();
            self.1 = Instant::now();
        }
    }
}

impl Drop for Synced {
    fn drop(&mut self) {
        let _ = self.0.sync();
    }
}

impl FeatureInput for Recorder {
    fn rows(&mut self, e: &Epoch, _: &mut Vec<crate::dataset::Row>) {
        // epochs.csv's times must increase (the reader refuses it otherwise: replay paces
        // and pairs by them): an epoch dated at or before the last one (a GPS time step)
        // is left out, and said
        if !(e.t > self.last_t && (0.0..crate::dataset::MAX_TIME_S).contains(&e.t)) {
            self.out_of_order += 1;
            let n = self.out_of_order;
            if n == 10u64.pow(n.ilog10()) {
                eprintln!(
                    "srecal: record: epoch {} at t {} s is not after the last one recorded ({} s): left out ({n} so far)",
                    e.index, e.t, self.last_t
                );
            }
            return;
        }
        self.last_t = e.t;
        let mut ok = true;
        for (side, f) in [(DsSide::Left, &e.left), (DsSide::Right, &e.right)] {
            if let Err(err) = write_image(&self.dir, side, e.index, &f.buf) {
                ok = false;
                let mut errs = self.errors.lock().unwrap_or_else(|p| p.into_inner());
                if errs.0 == 0 {
                    eprintln!("srecal: record: {err}");
                }
                errs.0 += 1;
            } else {
                self.images += 1;
            }
        }
        if ok {
            let epoch = DsEpoch {
                index: e.index,
                t: e.t,
            };
            let mut errs = self.errors.lock().unwrap_or_else(|p| p.into_inner());
            errs.1 = self.images;
            if let Err(err) = self.journal.0.epoch(&epoch) {
                if errs.0 == 0 {
                    eprintln!("srecal: record: epochs.csv: {err}");
                }
                errs.0 += 1;
            }
            drop(errs);
            self.journal.tick();
            self.epochs
                .lock()
                .unwrap_or_else(|p| p.into_inner())
                .push(epoch);
        }
    }
}

/// Step 2 on the live GPS/INS solution, continuing a saved one's calibration.
fn with_live_step2(
    cal: Calibrator,
    cfg: &Config,
    saved: Option<&crate::persist::Saved>,
) -> Calibrator {
    let cal = cal.with_live_step2(SystemConfig {
        nominal: cfg.system.nominal().unwrap_or_default(),
        error_model: cfg.gnss.error_model(),
        ..SystemConfig::default()
    });
    match saved.and_then(|s| s.system.as_ref()) {
        Some(snap) => cal.continuing_live_step2(snap),
        None => cal,
    }
}

/// `srecal record`: what the cameras and the GPS/INS deliver into a dataset folder
/// (left/ and right/ PGM images, epochs.csv, gpsins.csv, dataset.toml from the
/// configuration; tracks.csv empty), for `seconds` or until SIGINT/SIGTERM.
pub fn record(out: &Path, cfg: &Config, seconds: Option<f64>) -> Result<Recorded> {
    let (left, right) = open_cameras(cfg)?;
    record_from(
        out,
        cfg,
        left,
        right,
        GnssInput::Serial(cfg.gnss.serial_config()),
        seconds,
    )
}

/// [`record`] with the sources given (tests).
pub fn record_from(
    out: &Path,
    cfg: &Config,
    left: Box<dyn FrameSource>,
    right: Box<dyn FrameSource>,
    gnss: GnssInput,
    seconds: Option<f64>,
) -> Result<Recorded> {
    for side in ["left", "right"] {
        std::fs::create_dir_all(out.join(side))
            .map_err(|e| format!("cannot create {}: {e}", out.join(side).display()))?;
    }
    let (nl, nr) = nominals(cfg);
    let info = DatasetInfo {
        width: cfg.cameras.left.width,
        height: cfg.cameras.left.height,
        left: nl,
        right: nr,
        pixel_sigma: cfg.estimator.pixel_sigma,
        baseline_nominal_m: cfg.stereo.baseline_nominal_m,
        system: cfg.system.nominal(),
        description: format!("recorded by srecal {} record", env!("CARGO_PKG_VERSION")),
    };
    // written as it comes: a crash or a power cut leaves a folder that replays
    let (epoch_journal, nav_journal) = Journal::create(out, &info)
        .map_err(|e| format!("cannot start the dataset in {}: {e}", out.display()))?;
    let epochs = Arc::new(Mutex::new(Vec::new()));
    let errors = Arc::new(Mutex::new((0, 0)));
    let (nav_tx, nav_rx) = crossbeam_channel::bounded::<GpsIns>(1024);
    let nav_errors = errors.clone();
    let nav_thread = std::thread::spawn(move || {
        let mut journal = Synced::new(nav_journal);
        let mut all = Vec::new();
        for g in nav_rx.iter() {
            if let Err(e) = journal.0.gpsins(&g) {
                let mut errs = nav_errors.lock().unwrap_or_else(|p| p.into_inner());
                if errs.0 == 0 {
                    eprintln!("srecal: record: gpsins.csv: {e}");
                }
                errs.0 += 1;
            }
            journal.tick();
            all.push(g);
        }
        all
    });
    let p = Pipeline::start(
        Inputs {
            left,
            right,
            gnss,
            features: Box::new(Recorder {
                dir: out.to_path_buf(),
                epochs: epochs.clone(),
                journal: Synced::new(epoch_journal),
                images: 0,
                errors: errors.clone(),
                last_t: f64::NEG_INFINITY,
                out_of_order: 0,
            }),
            calibrator: calibrator(cfg, None),
            sink: Box::new(NullSink),
            persistence: None,
            nav_tap: Some(nav_tx),
        },
        Settings {
            // a recording keeps every frame it can write
            ..Settings::from_config(cfg)
        },
    );
    let start = Instant::now();
    let stop = p.stop_flag();
    let summary = wait(p, |_| {
        if seconds.is_some_and(|s| start.elapsed().as_secs_f64() >= s) {
            stop.store(true, Ordering::SeqCst);
        }
    })?;
    let gpsins = nav_thread.join().unwrap_or_default();
    let epochs = std::mem::take(&mut *epochs.lock().unwrap_or_else(|p| p.into_inner()));
    let (write_errors, images) = *errors.lock().unwrap_or_else(|p| p.into_inner());
    let ds = Dataset {
        info,
        epochs,
        rows: Vec::new(),
        gpsins,
        truth: None,
        skipped: Default::default(),
    };
    ds.write(out)
        .map_err(|e| format!("cannot write the dataset to {}: {e}", out.display()))?;
    Ok(Recorded {
        epochs: ds.epochs.len(),
        images,
        gpsins: ds.gpsins.len(),
        write_errors,
        summary,
    })
}
