//! Crash-safe persistence of the calibration and of the filter state needed to resume.
//!
//! # The state file (`srecal.state/2`, JSON)
//! One JSON object: `schema`, `crate_version` (of the writer, for people), `epoch` and
//! `t` of the last processed epoch, the current calibration `document`
//! (`srecal.calibration/1`), `stereo` (step 1 in internal form: per camera the nominal
//! `f0, cx0, cy0` and the six internal parameters `p`, the `baseline`, `rot_rl` as
//! rows, and `sqrt_information`, the 17×17 upper-triangular square-root information
//! of the calibration in layout order, rows, positive diagonal) and `system` (step 2's
//! estimator, [`SystemState`], or `null`). Matrices not meant for people are flat and
//! column-major. Floats round-trip exactly (serde_json `float_roundtrip`).
//!
//! # Atomicity
//! [`save`] writes `.NAME.tmp` in the target's directory, fsyncs it, renames it over
//! the target and fsyncs the directory: at any moment, a kill included, the target is
//! either the previous complete state or the new complete state.
//!
//! # Resuming
//! [`load`] refuses anything it cannot use in full — not JSON, truncated, another
//! schema, a newer schema version, wrong dimensions, a factor that is not upper
//! triangular with a positive diagonal, a rotation that is not one, nominal intrinsics
//! other than the configured ones — with a one-line [`LoadError`]; the caller then
//! starts from the configured prior and says so ([`Session::resume`]). JSON cannot
//! carry NaN or infinity (serde_json refuses `NaN` and out-of-range numbers), and
//! [`capture`] refuses to write a non-finite state, so what loads is finite.

use crate::calib::{Nominal, StereoCalibration};
use crate::calibrator::{Calibrator, DriftConfig};
use crate::camera::{NI, RadialCamera};
use crate::document::Document;
use crate::estimator::{Config, Estimator};
use crate::layout::CALIB_DIM;
use crate::system::{EpochPair, GpsInsTrack, NavSample, SystemConfig, SystemEstimator};
use nalgebra::{Matrix3, Matrix6, SMatrix, Vector3};
use serde::{Deserialize, Serialize};
use std::io::Write;
use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

pub const SCHEMA: &str = "srecal.state/2";
const SCHEMA_PREFIX: &str = "srecal.state/";
/// 2: step 2 carries step 1's calibration error as consider columns (its factor is
/// 13 × 31, each buffered pair has its 6 × 17 sensitivity); a version-1 state lacks them.
const VERSION: u32 = 2;

/// The whole state file.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
pub struct Saved {
    pub schema: String,
    pub crate_version: String,
    pub epoch: u64,
    pub t: f64,
    pub document: Document,
    pub stereo: StereoState,
    pub system: Option<SystemState>,
}

/// One camera in internal form (`RadialCamera`).
#[derive(Serialize, Deserialize, Clone, Copy, Debug, PartialEq)]
pub struct CameraState {
    pub f0: f64,
    pub cx0: f64,
    pub cy0: f64,
    pub p: [f64; NI],
}

#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
pub struct StereoState {
    pub left: CameraState,
    pub right: CameraState,
    pub baseline: [f64; 3],
    /// C_cR^cL by rows.
    pub rot_rl: [[f64; 3]; 3],
    /// By rows; upper triangular, positive diagonal.
    pub sqrt_information: Vec<[f64; CALIB_DIM]>,
}

/// Step 2's estimator: the pairs buffered while initialising and the running filter.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
pub struct SystemState {
    pub pairs: Vec<PairState>,
    pub filter: Option<SystemFilterState>,
}

/// The running step-2 filter (fields as in `system::filter`); matrices column-major.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
pub struct SystemFilterState {
    /// The 13×14 persistent factor with its right-hand side.
    pub r: Vec<f64>,
    pub carried: Option<(f64, [f64; 6])>,
    pub lever_arm: [f64; 3],
    pub rot_cb: [f64; 9],
    pub ln_scale: f64,
    pub prior_lever_arm: [f64; 3],
    pub prior_rot_cb: [f64; 9],
    pub prior_ln_scale: f64,
    pub prior_sigma: [f64; 7],
    /// 9×9.
    pub kron: Vec<f64>,
    pub used: usize,
    pub rejected: usize,
}

#[derive(Serialize, Deserialize, Clone, Copy, Debug, PartialEq)]
pub struct NavState {
    pub t: f64,
    pub rot_bn: [f64; 9],
    pub pos: [f64; 3],
    pub rot_ln: [f64; 9],
    pub roll: f64,
    pub pitch: f64,
    pub sigma: [f64; 6],
    pub sigma_interp: [f64; 6],
}

#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
pub struct PairState {
    pub t0: f64,
    pub t1: f64,
    pub nav0: NavState,
    pub nav1: NavState,
    pub rot_rel: [f64; 9],
    pub dx_local: [f64; 3],
    /// 6×6.
    pub cov: Vec<f64>,
    /// 6×17.
    pub sens: Vec<f64>,
    pub rot_c1: [f64; 9],
}

/// Sizes of the step-2 filter's flat matrices.
pub const SYSTEM_R_SHAPE: (usize, usize) = (13, 13 + CALIB_DIM + 1);
pub const SYSTEM_KRON_LEN: usize = 81;

/// Why a state file was not used (one line each).
#[derive(Debug)]
pub enum LoadError {
    Missing,
    Io(std::io::Error),
    Truncated(serde_json::Error),
    NotJson(serde_json::Error),
    Foreign {
        found: Option<String>,
    },
    FutureVersion {
        found: String,
        writer: Option<String>,
    },
    OlderVersion {
        found: String,
    },
    /// Well-formed JSON without the fields of this schema (or mistyped ones).
    Fields(serde_json::Error),
    /// Fields present but unusable: what is wrong, by path.
    Invalid(String),
}

impl std::fmt::Display for LoadError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            LoadError::Missing => write!(f, "no saved state"),
            LoadError::Io(e) => write!(f, "cannot read it: {e}"),
            LoadError::Truncated(e) => write!(f, "truncated (it ends early: {e})"),
            LoadError::NotJson(e) => write!(f, "corrupt, not JSON ({e})"),
            LoadError::Foreign { found: Some(s) } => {
                write!(
                    f,
                    "not a srecal state file (schema {s:?}, expected {SCHEMA:?})"
                )
            }
            LoadError::Foreign { found: None } => {
                write!(
                    f,
                    "not a srecal state file (no \"schema\", expected {SCHEMA:?})"
                )
            }
            LoadError::FutureVersion { found, writer } => write!(
                f,
                "written by a newer srecal ({found}{}); this build reads {SCHEMA}",
                writer
                    .as_deref()
                    .map(|w| format!(", crate {w}"))
                    .unwrap_or_default()
            ),
            LoadError::OlderVersion { found } => write!(
                f,
                "written by an older srecal ({found}), whose step-2 state lacks what this \
                 build carries; this build reads {SCHEMA}"
            ),
            LoadError::Fields(e) => write!(f, "incomplete or mistyped state ({e})"),
            LoadError::Invalid(m) => write!(f, "unusable state: {m}"),
        }
    }
}

impl std::error::Error for LoadError {}

fn invalid(m: impl Into<String>) -> LoadError {
    LoadError::Invalid(m.into())
}

fn rows3(m: &Matrix3<f64>) -> [[f64; 3]; 3] {
    core::array::from_fn(|i| core::array::from_fn(|j| m[(i, j)]))
}

pub(crate) fn flat9(m: &Matrix3<f64>) -> [f64; 9] {
    core::array::from_fn(|i| m.as_slice()[i])
}

pub(crate) fn mat9(a: &[f64; 9]) -> Matrix3<f64> {
    Matrix3::from_column_slice(a)
}

impl CameraState {
    fn of(c: &RadialCamera) -> Self {
        CameraState {
            f0: c.f0,
            cx0: c.cx0,
            cy0: c.cy0,
            p: core::array::from_fn(|i| c.p[i]),
        }
    }

    fn camera(&self) -> RadialCamera {
        RadialCamera {
            f0: self.f0,
            cx0: self.cx0,
            cy0: self.cy0,
            p: self.p.into(),
        }
    }
}

impl NavState {
    pub fn of(n: &NavSample) -> Self {
        NavState {
            t: n.t,
            rot_bn: flat9(&n.rot_bn),
            pos: n.pos.into(),
            rot_ln: flat9(&n.rot_ln),
            roll: n.roll,
            pitch: n.pitch,
            sigma: n.sigma,
            sigma_interp: n.sigma_interp,
        }
    }

    pub fn sample(&self) -> NavSample {
        NavSample {
            t: self.t,
            rot_bn: mat9(&self.rot_bn),
            pos: Vector3::from(self.pos),
            rot_ln: mat9(&self.rot_ln),
            roll: self.roll,
            pitch: self.pitch,
            sigma: self.sigma,
            sigma_interp: self.sigma_interp,
        }
    }
}

impl PairState {
    pub fn of(p: &EpochPair) -> Self {
        PairState {
            t0: p.t0,
            t1: p.t1,
            nav0: NavState::of(&p.nav0),
            nav1: NavState::of(&p.nav1),
            rot_rel: flat9(&p.rot_rel),
            dx_local: p.dx_local.into(),
            cov: p.cov.as_slice().to_vec(),
            sens: p.sens.as_slice().to_vec(),
            rot_c1: flat9(&p.rot_c1),
        }
    }

    /// Checked by [`SystemState::check`] first.
    pub fn pair(&self) -> EpochPair {
        EpochPair {
            t0: self.t0,
            t1: self.t1,
            nav0: self.nav0.sample(),
            nav1: self.nav1.sample(),
            rot_rel: mat9(&self.rot_rel),
            dx_local: Vector3::from(self.dx_local),
            cov: Matrix6::from_column_slice(&self.cov),
            sens: SMatrix::from_column_slice(&self.sens),
            rot_c1: mat9(&self.rot_c1),
        }
    }
}

impl SystemState {
    /// Dimensions and triangularity; what `SystemEstimator::restore` relies on.
    pub fn check(&self) -> Result<(), String> {
        for (i, p) in self.pairs.iter().enumerate() {
            if p.cov.len() != 36 {
                return Err(format!(
                    "system.pairs[{i}].cov has {} numbers, expected 36",
                    p.cov.len()
                ));
            }
            if p.sens.len() != 6 * CALIB_DIM {
                return Err(format!(
                    "system.pairs[{i}].sens has {} numbers, expected {}",
                    p.sens.len(),
                    6 * CALIB_DIM
                ));
            }
        }
        if let Some(f) = &self.filter {
            let (rows, cols) = SYSTEM_R_SHAPE;
            if f.r.len() != rows * cols {
                return Err(format!(
                    "system.filter.r has {} numbers, expected {rows}×{cols}",
                    f.r.len()
                ));
            }
            if f.kron.len() != SYSTEM_KRON_LEN {
                return Err(format!(
                    "system.filter.kron has {} numbers, expected 81",
                    f.kron.len()
                ));
            }
            // column-major: entry (i, j) at j·rows + i
            if let Some((i, j)) = (0..rows)
                .flat_map(|i| (0..i).map(move |j| (i, j)))
                .find(|&(i, j)| f.r[j * rows + i] != 0.0)
            {
                return Err(format!(
                    "system.filter.r is not upper triangular (entry {i},{j} is not 0)"
                ));
            }
            if f.prior_sigma.iter().any(|s| !(*s > 0.0)) {
                return Err("system.filter.prior_sigma must be > 0".into());
            }
            for (name, r) in [("rot_cb", &f.rot_cb), ("prior_rot_cb", &f.prior_rot_cb)] {
                if !is_rotation(&mat9(r)) {
                    return Err(format!("system.filter.{name} is not a rotation matrix"));
                }
            }
        }
        Ok(())
    }
}

fn is_rotation(m: &Matrix3<f64>) -> bool {
    (m.transpose() * m - Matrix3::identity()).amax() < 1e-9 && m.determinant() > 0.0
}

/// The state after an epoch: `document` is that epoch's document. Err when the
/// estimate is not finite (a diverged filter must not overwrite a good state).
pub fn capture(
    document: &Document,
    est: &Estimator<RadialCamera>,
    system: Option<&SystemEstimator>,
) -> Result<Saved, String> {
    let cal = est.calibration();
    let mut r = est.calib_sqrt_information().upper_triangle();
    // Householder leaves signed diagonals; a row's sign does not change RᵀR
    for i in 0..CALIB_DIM {
        if r[(i, i)] < 0.0 {
            r.row_mut(i).neg_mut();
        }
    }
    let saved = Saved {
        schema: SCHEMA.into(),
        crate_version: env!("CARGO_PKG_VERSION").into(),
        epoch: document.epoch,
        t: document.t,
        document: document.clone(),
        stereo: StereoState {
            left: CameraState::of(&cal.left),
            right: CameraState::of(&cal.right),
            baseline: cal.baseline.into(),
            rot_rl: rows3(&cal.rot_rl),
            sqrt_information: (0..CALIB_DIM)
                .map(|i| core::array::from_fn(|j| r[(i, j)]))
                .collect(),
        },
        system: system.map(SystemEstimator::snapshot),
    };
    // serde_json writes NaN and infinity as null, which then does not read back
    Document::from_json(&document.to_json())
        .map_err(|e| format!("document has a number that is not finite ({e})"))?;
    for (name, part) in [
        ("stereo", serde_json::to_value(&saved.stereo)),
        ("system", serde_json::to_value(&saved.system)),
    ] {
        let v = part.map_err(|e| e.to_string())?;
        if let Some(path) = first_null(&v, name.to_string()) {
            return Err(format!("{path} is not finite"));
        }
    }
    Ok(saved)
}

/// The first null where a number belongs in the stereo or system state (`system`,
/// `filter` and `carried` are the optional fields).
fn first_null(v: &serde_json::Value, path: String) -> Option<String> {
    match v {
        serde_json::Value::Null => {
            let optional = ["system", ".filter", ".carried"]
                .iter()
                .any(|o| path.ends_with(o));
            (!optional).then_some(path)
        }
        serde_json::Value::Array(a) => a
            .iter()
            .enumerate()
            .find_map(|(i, x)| first_null(x, format!("{path}[{i}]"))),
        serde_json::Value::Object(o) => o
            .iter()
            .find_map(|(k, x)| first_null(x, format!("{path}.{k}"))),
        _ => None,
    }
}

impl Saved {
    pub fn stereo_calibration(&self) -> StereoCalibration {
        let s = &self.stereo;
        StereoCalibration {
            left: s.left.camera(),
            right: s.right.camera(),
            baseline: Vector3::from(s.baseline),
            rot_rl: Matrix3::from_fn(|i, j| s.rot_rl[i][j]),
        }
    }

    pub fn sqrt_information(&self) -> SMatrix<f64, CALIB_DIM, CALIB_DIM> {
        SMatrix::from_fn(|i, j| self.stereo.sqrt_information[i][j])
    }

    pub fn to_json(&self) -> String {
        serde_json::to_string(self).expect("a state serialises")
    }

    /// Parse and check a state file's text. `nominal`: the configured (left, right)
    /// nominal intrinsics, which the saved internal form is relative to.
    pub fn from_json(text: &str, nominal: (Nominal, Nominal)) -> Result<Saved, LoadError> {
        let v: serde_json::Value = serde_json::from_str(text).map_err(|e| {
            if e.is_eof() {
                LoadError::Truncated(e)
            } else {
                LoadError::NotJson(e)
            }
        })?;
        check_schema(&v)?;
        let s: Saved = serde_json::from_value(v).map_err(LoadError::Fields)?;
        s.check(nominal)?;
        Ok(s)
    }

    fn check(&self, (left, right): (Nominal, Nominal)) -> Result<(), LoadError> {
        Document::from_json(&self.document.to_json())
            .map_err(|e| invalid(format!("document: {e}")))?;
        if self.document.epoch != self.epoch {
            return Err(invalid(format!(
                "document.epoch {} differs from epoch {}",
                self.document.epoch, self.epoch
            )));
        }
        let st = &self.stereo;
        for (name, c, n) in [("left", &st.left, left), ("right", &st.right, right)] {
            if (c.f0, c.cx0, c.cy0) != (n.f0, n.cx0, n.cy0) {
                return Err(invalid(format!(
                    "stereo.{name} was saved for nominal f0 {} cx0 {} cy0 {}, the configuration has f0 {} cx0 {} cy0 {} (another camera or dataset)",
                    c.f0, c.cx0, c.cy0, n.f0, n.cx0, n.cy0
                )));
            }
        }
        if !is_rotation(&Matrix3::from_fn(|i, j| st.rot_rl[i][j])) {
            return Err(invalid("stereo.rot_rl is not a rotation matrix"));
        }
        let r = &st.sqrt_information;
        if r.len() != CALIB_DIM {
            return Err(invalid(format!(
                "stereo.sqrt_information has {} rows, expected {CALIB_DIM}",
                r.len()
            )));
        }
        for (i, row) in r.iter().enumerate() {
            if let Some(j) = (0..i).find(|&j| row[j] != 0.0) {
                return Err(invalid(format!(
                    "stereo.sqrt_information is not upper triangular (entry {i},{j} is not 0)"
                )));
            }
            if !(row[i] > 0.0) {
                return Err(invalid(format!(
                    "stereo.sqrt_information diagonal entry {i} is {}, expected > 0",
                    row[i]
                )));
            }
        }
        if let Some(sys) = &self.system {
            sys.check().map_err(invalid)?;
        }
        Ok(())
    }
}

fn check_schema(v: &serde_json::Value) -> Result<(), LoadError> {
    let found = v.get("schema");
    let Some(s) = found.and_then(|s| s.as_str()) else {
        return Err(LoadError::Foreign {
            found: found.map(|s| s.to_string()),
        });
    };
    if s == SCHEMA {
        return Ok(());
    }
    match s
        .strip_prefix(SCHEMA_PREFIX)
        .and_then(|n| n.parse::<u32>().ok())
    {
        Some(n) if n > VERSION => Err(LoadError::FutureVersion {
            found: s.into(),
            writer: v
                .get("crate_version")
                .and_then(|w| w.as_str())
                .map(String::from),
        }),
        Some(n) if n >= 1 => Err(LoadError::OlderVersion { found: s.into() }),
        _ => Err(LoadError::Foreign {
            found: Some(s.into()),
        }),
    }
}

/// A calibrator continuing `saved`: step 1 from its calibration and square-root
/// information (a new window of poses, so the first epoch only places its pose), step 2
/// from its snapshot when this run has step 2's inputs. The drift monitors start afresh
/// (see [`Calibrator::resumed`] for their warm-up and a drift being re-calibrated).
pub fn resume_calibrator(
    saved: &Saved,
    cfg: Config,
    system: Option<(GpsInsTrack, SystemConfig)>,
    drift: DriftConfig,
) -> Calibrator {
    let system_cfg = system.as_ref().map(|(_, c)| *c);
    let est = Estimator::resume(saved.stereo_calibration(), cfg, &saved.sqrt_information());
    let cal = Calibrator::from_estimator(est, system, drift).resumed(&saved.document);
    match (system_cfg, &saved.system) {
        (Some(c), Some(snap)) => match SystemEstimator::restore(c, snap) {
            Ok(e) => cal.with_system_estimator(e),
            Err(e) => {
                eprintln!("srecal: saved step-2 state not usable ({e}); step 2 starts afresh");
                cal
            }
        },
        _ => cal,
    }
}

/// Read and check the state at `path`.
pub fn load(path: &Path, nominal: (Nominal, Nominal)) -> Result<Saved, LoadError> {
    let text = std::fs::read_to_string(path).map_err(|e| match e.kind() {
        std::io::ErrorKind::NotFound => LoadError::Missing,
        _ => LoadError::Io(e),
    })?;
    Saved::from_json(&text, nominal)
}

/// Write atomically: temporary file beside the target, fsync, rename, fsync the folder.
pub fn save(path: &Path, state: &Saved) -> std::io::Result<()> {
    write_atomic(path, state.to_json().as_bytes())
}

pub fn write_atomic(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    let name = path
        .file_name()
        .ok_or_else(|| std::io::Error::new(std::io::ErrorKind::InvalidInput, "not a file path"))?;
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    let tmp = dir.join(format!(".{}.tmp", name.to_string_lossy()));
    let written = std::fs::File::create(&tmp).and_then(|mut f| {
        f.write_all(bytes)?;
        f.sync_all()
    });
    if let Err(e) = written.and_then(|_| std::fs::rename(&tmp, path)) {
        let _ = std::fs::remove_file(&tmp); // a full disk must not keep half a copy
        return Err(e);
    }
    // renamed: the new state is in place, only its directory entry may not be on disk yet
    std::fs::File::open(dir)?.sync_all()
}

/// The state file inside `[persistence] state_dir`.
pub fn state_path(p: &crate::config::Persistence) -> PathBuf {
    p.state_dir.join("state.json")
}

/// A run that saves its state: every `every` (zero: after each epoch) and at the end,
/// and stops its loop at SIGINT/SIGTERM so that the caller saves and exits cleanly.
/// The files are written by a thread of their own, the latest state winning: storage
/// that hangs (a failing SD card, a stuck network mount) held the estimator, and with it
/// every document, the stall flag and the shutdown.
pub struct Session {
    path: PathBuf,
    every: Duration,
    last_save: Instant,
    stop: Arc<AtomicBool>,
    writer: Arc<Writer>,
    final_wait: Duration,
}

impl Drop for Session {
    fn drop(&mut self) {
        self.writer.lock().closed = true;
        self.writer.changed.notify_all();
    }
}

/// How long the end of a run waits for its last state to be written by default: well
/// inside systemd's 90 s stop timeout, long beyond a slow card's fsync.
const FINAL_WAIT: Duration = Duration::from_secs(60);

/// The state waiting to be written and what became of the writes.
#[derive(Default)]
struct Writes {
    pending: Option<Saved>,
    busy: bool,
    saves: u64,
    errors: u64,
    /// Whether the latest write succeeded.
    last_ok: bool,
    /// The session is gone: the thread ends once nothing is pending.
    closed: bool,
}

struct Writer {
    path: PathBuf,
    writes: std::sync::Mutex<Writes>,
    changed: std::sync::Condvar,
}

impl Writer {
    fn lock(&self) -> std::sync::MutexGuard<'_, Writes> {
        self.writes.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// The writing thread: one state at a time, the newest pending one.
    fn run(self: Arc<Self>) {
        loop {
            let state = {
                let mut w = self.lock();
                loop {
                    if let Some(s) = w.pending.take() {
                        w.busy = true;
                        break s;
                    }
                    if w.closed {
                        return;
                    }
                    w = self.changed.wait(w).unwrap_or_else(|p| p.into_inner());
                }
            };
            let result = save(&self.path, &state);
            let mut w = self.lock();
            w.busy = false;
            match result {
                Ok(()) => (w.saves, w.last_ok) = (w.saves + 1, true),
                Err(e) => {
                    // the first failure, and every hundredth after it: a disk that stays
                    // full is said again, not once a run
                    if w.errors % 100 == 0 {
                        eprintln!(
                            "srecal: cannot save the state to {} ({e}); the last state saved stays in place ({} failures so far)",
                            self.path.display(),
                            w.errors + 1
                        );
                    }
                    (w.errors, w.last_ok) = (w.errors + 1, false);
                }
            }
            self.changed.notify_all();
        }
    }

    fn hand(&self, state: Saved) {
        self.lock().pending = Some(state);
        self.changed.notify_all();
    }

    /// Waits until nothing is pending or being written; false after `timeout`.
    fn settle(&self, timeout: Duration) -> bool {
        let end = Instant::now() + timeout;
        let mut w = self.lock();
        while w.pending.is_some() || w.busy {
            let left = end.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return false;
            }
            w = self
                .changed
                .wait_timeout(w, left)
                .unwrap_or_else(|p| p.into_inner())
                .0;
        }
        true
    }
}

impl Session {
    /// Registers the SIGINT/SIGTERM flag (a first signal then no longer kills the
    /// process: the loop must poll [`Session::after_epoch`]; a second one does). The
    /// handlers stay for the life of the process.
    pub fn open(path: &Path, every_s: f64) -> Result<Session, String> {
        if !(every_s.is_finite() && every_s >= 0.0) {
            return Err(format!(
                "--save-every-s must be a finite number ≥ 0, found {every_s}"
            ));
        }
        let stop = Arc::new(AtomicBool::new(false));
        for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
            // a second signal while the first is being handled ends the process (exit 1)
            signal_hook::flag::register_conditional_shutdown(sig, 1, Arc::clone(&stop))
                .and_then(|_| signal_hook::flag::register(sig, Arc::clone(&stop)))
                .map_err(|e| format!("cannot install the signal handler: {e}"))?;
        }
        let writer = Arc::new(Writer {
            path: path.to_path_buf(),
            writes: Default::default(),
            changed: Default::default(),
        });
        let w = Arc::clone(&writer);
        std::thread::Builder::new()
            .name("state writer".into())
            .spawn(move || w.run())
            .map_err(|e| format!("cannot start the state writer: {e}"))?;
        Ok(Session {
            path: path.to_path_buf(),
            every: Duration::from_secs_f64(every_s),
            last_save: Instant::now(),
            stop,
            writer,
            final_wait: FINAL_WAIT,
        })
    }

    /// How long [`save_now`](Self::save_now) waits for the write (default 60 s).
    pub fn with_final_wait(mut self, wait: Duration) -> Session {
        self.final_wait = wait;
        self
    }

    /// States written, and writes that failed, so far.
    pub fn saves(&self) -> (u64, u64) {
        let w = self.writer.lock();
        (w.saves, w.errors)
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// A SIGINT or SIGTERM has arrived.
    pub fn stopping(&self) -> bool {
        self.stop.load(Ordering::Relaxed)
    }

    /// The saved state to resume from, or None with a line on stderr saying why the
    /// configured prior is used instead. `baseline_x`: the configured nominal baseline x,
    /// step 1's datum, which a state saved for another must not carry in.
    pub fn resume(&self, nominal: (Nominal, Nominal), baseline_x: f64) -> Option<Saved> {
        let same_datum = |s: Saved| {
            let saved = s.stereo.baseline[0];
            if (saved - baseline_x).abs() <= 1e-9 * baseline_x.abs().max(1.0) {
                Ok(s)
            } else {
                Err(invalid(format!(
                    "stereo.baseline x was saved as {saved} m, the configuration has {baseline_x} m \
                     (another rig, or [stereo] baseline_nominal_m changed)"
                )))
            }
        };
        match load(&self.path, nominal).and_then(same_datum) {
            Ok(s) => {
                eprintln!(
                    "srecal: resuming from {} (epoch {}, t {}, health {:?})",
                    self.path.display(),
                    s.epoch,
                    s.t,
                    s.document.health.state
                );
                Some(s)
            }
            Err(e) => {
                eprintln!(
                    "srecal: state {}: {e}; starting from the configured prior{}",
                    self.path.display(),
                    self.set_aside()
                );
                None
            }
        }
    }

    /// Moves a state file that cannot be used out of the way of the next save, so that a
    /// good calibration refused by a mistaken configuration is not overwritten; says
    /// where it went (nothing when there was no file).
    fn set_aside(&self) -> String {
        if !self.path.exists() {
            return String::new();
        }
        let mut aside = self.path.clone().into_os_string();
        aside.push(".rejected");
        match std::fs::rename(&self.path, &aside) {
            Ok(()) => format!(" (the file is kept as {})", Path::new(&aside).display()),
            Err(e) => format!(" (cannot keep the file aside: {e}; the next save replaces it)"),
        }
    }

    /// After each epoch: save when due; Break once a signal has arrived.
    pub fn after_epoch(
        &mut self,
        doc: &Document,
        est: &Estimator<RadialCamera>,
        system: Option<&SystemEstimator>,
    ) -> ControlFlow<()> {
        if self.stopping() {
            return ControlFlow::Break(());
        }
        if self.last_save.elapsed() >= self.every {
            self.hand(doc, est, system);
        }
        ControlFlow::Continue(())
    }

    /// Hands the state to the writer now, regardless of the interval; false when it
    /// cannot be captured (not finite: a diverged filter must not overwrite a good
    /// state). Errors are logged and counted: persistence never stops the estimator.
    fn hand(
        &mut self,
        doc: &Document,
        est: &Estimator<RadialCamera>,
        system: Option<&SystemEstimator>,
    ) -> bool {
        self.last_save = Instant::now();
        match capture(doc, est, system) {
            Ok(s) => {
                self.writer.hand(s);
                true
            }
            Err(e) => {
                let mut w = self.writer.lock();
                if w.errors % 100 == 0 {
                    eprintln!(
                        "srecal: the state is not saved ({e}); the last state saved stays in place ({} failures so far)",
                        w.errors + 1
                    );
                }
                (w.errors, w.last_ok) = (w.errors + 1, false);
                false
            }
        }
    }

    /// Save regardless of the interval and wait for it to be written (at the end of a
    /// run or after a signal; at most the final wait). Whether it was.
    pub fn save_now(
        &mut self,
        doc: &Document,
        est: &Estimator<RadialCamera>,
        system: Option<&SystemEstimator>,
    ) -> bool {
        if !self.hand(doc, est, system) {
            return false;
        }
        if !self.writer.settle(self.final_wait) {
            eprintln!(
                "srecal: the state was not written to {} within {} s: is its storage hung?",
                self.path.display(),
                self.final_wait.as_secs_f64()
            );
            return false;
        }
        self.writer.lock().last_ok
    }
}
