//! The daemon's configuration: one TOML file with devices, formats, rates, tolerances,
//! the nominal calibration with its prior sigmas, outputs and persistence.
//!
//! Every table and key is optional (defaults: [`Config::default`]); unknown keys are
//! errors, so typos are caught. [`parse`] / [`load`] deserialize and then
//! [`Config::validate`]: every error names its key path (`gnss.baud`) and, for numbers,
//! the allowed range. `srecal check-config FILE` runs [`load`] and prints
//! [`Config::summary`].

use crate::dataset::SystemNominal;
use crate::estimator::Mode;
use crate::offline::PriorSigmas;
use crate::sensors::serial::{DataBits, FlowControl, Parity, SerialConfig, StopBits};
use crate::system::{ErrorModel, TrackConfig};
use serde::{Deserialize, Deserializer};
use std::fmt;
use std::net::{IpAddr, SocketAddr};
use std::path::{Path, PathBuf};
use std::time::Duration;

/// Serial rates a GNSS receiver port may run at.
pub const STANDARD_BAUDS: [u32; 9] = [
    4800, 9600, 19200, 38400, 57600, 115200, 230400, 460800, 921600,
];

/// Where udev puts stable camera names; a bare `device` name is looked up here.
pub const V4L_BY_ID: &str = "/dev/v4l/by-id";

// ---------------------------------------------------------------------------------
// Tables

/// A camera `device` of this name is the synthetic test pattern (bring-up, benches).
pub const SYNTHETIC_DEVICE: &str = "synthetic";

#[derive(Clone, Debug, Default, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Config {
    pub cameras: Cameras,
    pub camera: CameraNominal,
    pub stereo: Stereo,
    pub prior: PriorSigmas,
    pub system: SystemTable,
    pub gnss: Gnss,
    pub sync: Sync,
    pub estimator: EstimatorTable,
    pub outputs: Outputs,
    pub persistence: Persistence,
}

/// `[cameras]`: `[cameras.left]` and `[cameras.right]`.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Cameras {
    pub left: CameraDevice,
    pub right: CameraDevice,
}

impl Default for Cameras {
    fn default() -> Self {
        Cameras {
            left: CameraDevice::with_device("/dev/video0"),
            right: CameraDevice::with_device("/dev/video2"),
        }
    }
}

#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CameraDevice {
    /// A device path (`/dev/video0`, `/dev/v4l/by-id/…`) or a bare `/dev/v4l/by-id` name.
    pub device: String,
    pub width: u32,
    pub height: u32,
    pub pixel_format: PixelFormat,
    pub fps: f64,
    /// How the camera is wired: checked (both alike) and logged. Pairing is by time
    /// stamp either way, within `sync.pair_tolerance_ms`: free-running cameras need
    /// about half a frame period there, triggered ones a millisecond.
    pub trigger: Trigger,
}

impl CameraDevice {
    fn with_device(device: &str) -> Self {
        CameraDevice {
            device: device.into(),
            width: 640,
            height: 480,
            pixel_format: PixelFormat::Grey,
            fps: 10.0,
            trigger: Trigger::External,
        }
    }

    /// The device path: `device` itself if it is a path, else `/dev/v4l/by-id/<device>`.
    pub fn device_path(&self) -> PathBuf {
        if self.device.contains('/') {
            PathBuf::from(&self.device)
        } else {
            Path::new(V4L_BY_ID).join(&self.device)
        }
    }
}

impl Default for CameraDevice {
    fn default() -> Self {
        CameraDevice::with_device("/dev/video0")
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize)]
pub enum PixelFormat {
    #[serde(rename = "GREY")]
    Grey,
    #[serde(rename = "YUYV")]
    Yuyv,
    #[serde(rename = "MJPEG")]
    Mjpeg,
}

impl fmt::Display for PixelFormat {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            PixelFormat::Grey => "GREY",
            PixelFormat::Yuyv => "YUYV",
            PixelFormat::Mjpeg => "MJPEG",
        })
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Trigger {
    /// Each camera free-runs; pairs are matched by timestamp.
    Free,
    /// Both exposures start on one external (hardware) trigger.
    External,
}

impl fmt::Display for Trigger {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Trigger::Free => "free",
            Trigger::External => "external",
        })
    }
}

/// `[camera]`: nominal intrinsics (px), with optional `[camera.left]` / `[camera.right]`
/// overrides of `f0`, `cx0`, `cy0`.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CameraNominal {
    pub f0: f64,
    pub cx0: f64,
    pub cy0: f64,
    pub left: IntrinsicsOverride,
    pub right: IntrinsicsOverride,
}

impl Default for CameraNominal {
    fn default() -> Self {
        CameraNominal {
            f0: crate::sim::F0,
            cx0: crate::sim::CX0,
            cy0: crate::sim::CY0,
            left: IntrinsicsOverride::default(),
            right: IntrinsicsOverride::default(),
        }
    }
}

impl CameraNominal {
    /// (f0, cx0, cy0) of the left camera, overrides applied.
    pub fn left(&self) -> [f64; 3] {
        self.resolve(&self.left)
    }
    /// (f0, cx0, cy0) of the right camera, overrides applied.
    pub fn right(&self) -> [f64; 3] {
        self.resolve(&self.right)
    }
    fn resolve(&self, o: &IntrinsicsOverride) -> [f64; 3] {
        [
            o.f0.unwrap_or(self.f0),
            o.cx0.unwrap_or(self.cx0),
            o.cy0.unwrap_or(self.cy0),
        ]
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Default, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct IntrinsicsOverride {
    pub f0: Option<f64>,
    pub cx0: Option<f64>,
    pub cy0: Option<f64>,
}

/// `[stereo]`: `baseline_nominal_m` is a number b (meaning [b, 0, 0]) or a 3-vector.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Stereo {
    #[serde(deserialize_with = "baseline")]
    pub baseline_nominal_m: [f64; 3],
}

impl Default for Stereo {
    fn default() -> Self {
        Stereo {
            baseline_nominal_m: [crate::sim::BASELINE_NOMINAL_M, 0.0, 0.0],
        }
    }
}

fn baseline<'de, D: Deserializer<'de>>(d: D) -> Result<[f64; 3], D::Error> {
    #[derive(Deserialize)]
    #[serde(untagged)]
    enum B {
        Scalar(f64),
        Vector([f64; 3]),
    }
    match B::deserialize(d) {
        Ok(B::Scalar(b)) => Ok([b, 0.0, 0.0]),
        Ok(B::Vector(v)) => Ok(v),
        Err(_) => Err(serde::de::Error::custom(
            "expected a number or an array of 3 numbers",
        )),
    }
}

/// `[system]`: optional camera-to-body nominals with their 1σ.
#[derive(Clone, Copy, Debug, PartialEq, Default, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SystemTable {
    pub lever_arm_nominal_m: Option<[f64; 3]>,
    pub rotvec_camera_to_body_nominal_deg: Option<[f64; 3]>,
    pub lever_arm_sigma_m: Option<[f64; 3]>,
    pub rotvec_camera_to_body_sigma_deg: Option<[f64; 3]>,
}

impl SystemTable {
    /// As the dataset reader's type; `None` when the table sets nothing.
    pub fn nominal(&self) -> Option<SystemNominal> {
        let n = SystemNominal {
            lever_arm_nominal_m: self.lever_arm_nominal_m,
            rotvec_camera_to_body_nominal_deg: self.rotvec_camera_to_body_nominal_deg,
            lever_arm_sigma_m: self.lever_arm_sigma_m,
            rotvec_camera_to_body_sigma_deg: self.rotvec_camera_to_body_sigma_deg,
        };
        (n != SystemNominal::default()).then_some(n)
    }
}

/// `[gnss]`: the GPS/INS serial port.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Gnss {
    pub port: String,
    pub baud: u32,
    /// Data bits, parity, stop bits: `"8N1"`, `"7E1"`, `"8N2"`, …
    pub framing: String,
    pub flow_control: Flow,
    pub protocol: Vec<Protocol>,
    pub silence_timeout_s: f64,
    pub reconnect_s: f64,
    /// Correlation time (s) of the solution's errors, modelled as first-order
    /// Gauss–Markov by step 2; 0: white (fresh every record). See
    /// [`ErrorModel::DEFAULT`] for why white is not the default.
    pub error_correlation_s: f64,
    /// Step 2 interpolates a recorded solution to an exposure only across intervals
    /// between records up to this long (s): above a 10 Hz solution's, below a 1 Hz
    /// logger's (which needs more, and brings its interpolation error).
    pub max_gap_s: f64,
}

impl Default for Gnss {
    fn default() -> Self {
        Gnss {
            port: "/dev/ttyUSB0".into(),
            baud: 115_200,
            framing: "8N1".into(),
            flow_control: Flow::None,
            protocol: Protocol::ALL.to_vec(),
            silence_timeout_s: 1.0,
            reconnect_s: 0.5,
            error_correlation_s: match ErrorModel::DEFAULT {
                ErrorModel::GaussMarkov { tau_s } => tau_s,
                ErrorModel::White => 0.0,
            },
            max_gap_s: TrackConfig::MAX_GAP_S,
        }
    }
}

impl Gnss {
    /// How step 2 treats the solution's errors over time.
    pub fn error_model(&self) -> ErrorModel {
        if self.error_correlation_s > 0.0 {
            ErrorModel::GaussMarkov {
                tau_s: self.error_correlation_s,
            }
        } else {
            ErrorModel::White
        }
    }

    /// How step 2 reads a recorded solution.
    pub fn track_config(&self) -> TrackConfig {
        TrackConfig {
            max_gap_s: self.max_gap_s,
            ..self.error_model().into()
        }
    }

    /// The reader's port settings (call after validation; a bad framing falls back to 8N1).
    pub fn serial_config(&self) -> SerialConfig {
        let (data_bits, parity, stop_bits) =
            parse_framing(&self.framing).unwrap_or((DataBits::Eight, Parity::None, StopBits::One));
        SerialConfig {
            path: PathBuf::from(&self.port),
            baud: self.baud,
            data_bits,
            parity,
            stop_bits,
            flow_control: match self.flow_control {
                Flow::None => FlowControl::None,
                Flow::Software => FlowControl::Software,
                Flow::Hardware => FlowControl::Hardware,
            },
            silence_timeout: Duration::from_secs_f64(self.silence_timeout_s),
            reconnect_every: Duration::from_secs_f64(self.reconnect_s),
            protocols: self.protocol.clone(),
            ..SerialConfig::default()
        }
    }
}

fn parse_framing(s: &str) -> Option<(DataBits, Parity, StopBits)> {
    let b = s.as_bytes();
    if b.len() != 3 {
        return None;
    }
    let data = match b[0] {
        b'5' => DataBits::Five,
        b'6' => DataBits::Six,
        b'7' => DataBits::Seven,
        b'8' => DataBits::Eight,
        _ => return None,
    };
    let parity = match b[1].to_ascii_uppercase() {
        b'N' => Parity::None,
        b'E' => Parity::Even,
        b'O' => Parity::Odd,
        _ => return None,
    };
    let stop = match b[2] {
        b'1' => StopBits::One,
        b'2' => StopBits::Two,
        _ => return None,
    };
    Some((data, parity, stop))
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Flow {
    None,
    Software,
    Hardware,
}

pub use crate::gnss::Protocol;

/// `[sync]`: pairing tolerances.
#[derive(Clone, Copy, Debug, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Sync {
    /// Largest left/right exposure time difference of one stereo pair, ms.
    pub pair_tolerance_ms: f64,
    /// Largest GPS/INS gap an epoch may be interpolated across, s.
    pub max_gnss_gap_s: f64,
    /// How much later than the clock model's prediction for a frame its event mark is,
    /// ms: the GPS/INS messages' latency (transfer and the receiver's output delay, by
    /// which the model runs early) less the camera's time-stamp delay after the trigger.
    /// srecal says when the marks it pairs sit so far from the prediction that they may
    /// be one frame off (TIME_SYNC), and by how much.
    pub mark_offset_ms: f64,
}

impl Default for Sync {
    fn default() -> Self {
        Sync {
            pair_tolerance_ms: 5.0,
            max_gnss_gap_s: 1.0,
            mark_offset_ms: 0.0,
        }
    }
}

/// `[estimator]`.
#[derive(Clone, Copy, Debug, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EstimatorTable {
    pub mode: ModeName,
    /// 1σ of one observed pixel coordinate, px.
    pub pixel_sigma: f64,
    /// Gate probability of the χ² test on each measurement.
    pub gate_p: f64,
    /// Full mode: an epoch's finished tracks are linearised again in the next epoch's
    /// passes when at most this many finish (`estimator::Config::hold_up_to`).
    pub hold_up_to: usize,
}

impl Default for EstimatorTable {
    fn default() -> Self {
        EstimatorTable {
            mode: ModeName::Full,
            pixel_sigma: 0.5,
            gate_p: 0.999,
            hold_up_to: 160,
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ModeName {
    Full,
    Paper,
}

impl From<ModeName> for Mode {
    fn from(m: ModeName) -> Mode {
        match m {
            ModeName::Full => Mode::Full,
            ModeName::Paper => Mode::Paper,
        }
    }
}

/// `[outputs]`: where the calibration documents (JSON Lines) go.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Outputs {
    pub stdout: bool,
    pub file: Option<PathBuf>,
    /// `"host:port"`; must be a loopback address unless `allow_remote = true`.
    pub udp: Option<String>,
    pub allow_remote: bool,
    /// Unix datagram/stream socket path.
    pub unix: Option<PathBuf>,
    pub rate_hz: f64,
}

impl Default for Outputs {
    fn default() -> Self {
        Outputs {
            stdout: true,
            file: None,
            udp: None,
            allow_remote: false,
            unix: None,
            rate_hz: 1.0,
        }
    }
}

/// `[persistence]`.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Persistence {
    pub state_dir: PathBuf,
    pub save_every_s: f64,
    pub resume: bool,
}

impl Default for Persistence {
    fn default() -> Self {
        Persistence {
            state_dir: PathBuf::from("/var/lib/srecal"),
            save_every_s: 60.0,
            resume: true,
        }
    }
}

// ---------------------------------------------------------------------------------
// Errors

#[derive(Debug)]
pub enum ConfigError {
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    /// TOML syntax or type error (including unknown keys and variants).
    Toml {
        /// Key path at the error, best effort (`cameras.left.pixel_format`).
        key: Option<String>,
        /// 1-based.
        line: Option<usize>,
        column: Option<usize>,
        message: String,
    },
    /// A value outside its allowed range or set.
    Invalid { key: String, message: String },
}

impl ConfigError {
    /// The offending key path, when known.
    pub fn key(&self) -> Option<&str> {
        match self {
            ConfigError::Io { .. } => None,
            ConfigError::Toml { key, .. } => key.as_deref(),
            ConfigError::Invalid { key, .. } => Some(key),
        }
    }
    /// 1-based line of a TOML error.
    pub fn line(&self) -> Option<usize> {
        match self {
            ConfigError::Toml { line, .. } => *line,
            _ => None,
        }
    }
}

impl fmt::Display for ConfigError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ConfigError::Io { path, source } => {
                write!(f, "cannot read {}: {source}", path.display())
            }
            ConfigError::Toml {
                key,
                line,
                column,
                message,
            } => {
                if let (Some(l), Some(c)) = (line, column) {
                    write!(f, "line {l}, column {c}: ")?;
                }
                if let Some(k) = key {
                    write!(f, "{k}: ")?;
                }
                f.write_str(message)
            }
            ConfigError::Invalid { key, message } => write!(f, "{key}: {message}"),
        }
    }
}

impl std::error::Error for ConfigError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            ConfigError::Io { source, .. } => Some(source),
            _ => None,
        }
    }
}

fn invalid(key: impl Into<String>, message: impl Into<String>) -> ConfigError {
    ConfigError::Invalid {
        key: key.into(),
        message: message.into(),
    }
}

// ---------------------------------------------------------------------------------
// Loading

/// Read, parse and validate a config file.
pub fn load(path: &Path) -> Result<Config, ConfigError> {
    let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    parse(&text)
}

/// Parse and validate config text.
pub fn parse(text: &str) -> Result<Config, ConfigError> {
    let c: Config = toml::from_str(text).map_err(|e| toml_error(text, &e))?;
    c.validate()?;
    Ok(c)
}

fn toml_error(text: &str, e: &toml::de::Error) -> ConfigError {
    let (line, column, key) = match e.span() {
        Some(span) => {
            let at = span.start.min(text.len());
            let before = &text[..at];
            let line = before.matches('\n').count() + 1;
            let line_start = before.rfind('\n').map_or(0, |i| i + 1);
            let column = before[line_start..].chars().count() + 1;
            (Some(line), Some(column), key_at(text, line_start))
        }
        None => (None, None, None),
    };
    ConfigError::Toml {
        key,
        line,
        column,
        message: e
            .message()
            .trim()
            .lines()
            .map(str::trim)
            .collect::<Vec<_>>()
            .join("; "),
    }
}

/// Best-effort key path of the `key = value` line starting at `line_start`: the last
/// table header above it joined with the key.
fn key_at(text: &str, line_start: usize) -> Option<String> {
    let mut table: Option<String> = None;
    for l in text[..line_start].lines() {
        let l = l.trim();
        if l.starts_with('[') {
            let h = l.trim_start_matches('[');
            if let Some(end) = h.find(']') {
                table = Some(h[..end].trim().to_string());
            }
        }
    }
    let rest = &text[line_start..];
    let line = rest.lines().next().unwrap_or("").trim();
    if line.starts_with('[') {
        // The error is at a table header (e.g. an unknown table).
        let h = line.trim_start_matches('[');
        return h.find(']').map(|end| h[..end].trim().to_string());
    }
    let key = line
        .split('=')
        .next()
        .map(str::trim)
        .filter(|k| !k.is_empty() && *k != line);
    match (table, key) {
        (Some(t), Some(k)) => Some(format!("{t}.{k}")),
        (None, Some(k)) => Some(k.to_string()),
        (t, None) => t,
    }
}

// ---------------------------------------------------------------------------------
// Validation

/// `lo < v ≤ hi` (open_lo) or `lo ≤ v ≤ hi`.
fn range(key: &str, v: f64, lo: f64, hi: f64, open_lo: bool) -> Result<(), ConfigError> {
    let ok = v.is_finite() && if open_lo { v > lo } else { v >= lo } && v <= hi;
    if ok {
        Ok(())
    } else {
        let b = if open_lo { '(' } else { '[' };
        Err(invalid(
            key,
            format!("must be within {b}{lo}, {hi}], found {v}"),
        ))
    }
}

fn positive(key: &str, v: f64) -> Result<(), ConfigError> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(invalid(key, format!("must be finite and > 0, found {v}")))
    }
}

fn non_empty(key: &str, s: &str) -> Result<(), ConfigError> {
    if s.trim().is_empty() {
        Err(invalid(key, "must not be empty"))
    } else {
        Ok(())
    }
}

fn vec3(
    key: &str,
    v: Option<[f64; 3]>,
    check: impl Fn(&str, f64) -> Result<(), ConfigError>,
) -> Result<(), ConfigError> {
    if let Some(v) = v {
        for (i, x) in v.iter().enumerate() {
            check(&format!("{key}[{i}]"), *x)?;
        }
    }
    Ok(())
}

impl Config {
    /// Check every value; the error names the first offending key and its allowed range.
    pub fn validate(&self) -> Result<(), ConfigError> {
        // [cameras]
        for (side, c) in [("left", &self.cameras.left), ("right", &self.cameras.right)] {
            let k = |name: &str| format!("cameras.{side}.{name}");
            non_empty(&k("device"), &c.device)?;
            range(&k("width"), c.width as f64, 16.0, 16384.0, false)?;
            range(&k("height"), c.height as f64, 16.0, 16384.0, false)?;
            range(&k("fps"), c.fps, 0.0, 240.0, true)?;
            if c.pixel_format == PixelFormat::Yuyv && c.width % 2 != 0 {
                return Err(invalid(
                    k("width"),
                    format!("must be even for YUYV, found {}", c.width),
                ));
            }
        }
        let (l, r) = (&self.cameras.left, &self.cameras.right);
        // the synthetic pattern is one generator for both cameras
        if l.device_path() == r.device_path() && l.device != SYNTHETIC_DEVICE {
            return Err(invalid(
                "cameras.right.device",
                format!("is the same device as cameras.left.device ({})", l.device),
            ));
        }
        if l.trigger != r.trigger {
            return Err(invalid(
                "cameras.right.trigger",
                format!(
                    "must equal cameras.left.trigger ({}), found {}",
                    l.trigger, r.trigger
                ),
            ));
        }

        // [camera]
        for (side, dev, o) in [
            ("left", l, &self.camera.left),
            ("right", r, &self.camera.right),
        ] {
            // The base keys are checked against each camera they apply to.
            let name = |k: &str, set: bool| {
                if set {
                    format!("camera.{side}.{k}")
                } else {
                    format!("camera.{k}")
                }
            };
            let [f0, cx0, cy0] = self.camera.resolve(o);
            range(&name("f0", o.f0.is_some()), f0, 0.0, 100_000.0, true)?;
            range(
                &name("cx0", o.cx0.is_some()),
                cx0,
                0.0,
                dev.width as f64 - 1.0,
                false,
            )?;
            range(
                &name("cy0", o.cy0.is_some()),
                cy0,
                0.0,
                dev.height as f64 - 1.0,
                false,
            )?;
        }

        // [stereo]
        let b = self.stereo.baseline_nominal_m;
        range("stereo.baseline_nominal_m[0]", b[0], 0.0, 5.0, true)?;
        range("stereo.baseline_nominal_m[1]", b[1], -1.0, 1.0, false)?;
        range("stereo.baseline_nominal_m[2]", b[2], -1.0, 1.0, false)?;

        // [prior]
        let p = &self.prior;
        for (key, v) in [
            ("prior.f_px", p.f_px),
            ("prior.c_px", p.c_px),
            ("prior.k1", p.k1),
            ("prior.k2", p.k2),
            ("prior.k3", p.k3),
            ("prior.baseline_m", p.baseline_m),
            ("prior.rot_deg", p.rot_deg),
        ] {
            positive(key, v)?;
        }

        // [system]
        let s = &self.system;
        vec3(
            "system.lever_arm_nominal_m",
            s.lever_arm_nominal_m,
            |k, v| range(k, v, -100.0, 100.0, false),
        )?;
        vec3(
            "system.rotvec_camera_to_body_nominal_deg",
            s.rotvec_camera_to_body_nominal_deg,
            |k, v| range(k, v, -180.0, 180.0, false),
        )?;
        vec3("system.lever_arm_sigma_m", s.lever_arm_sigma_m, |k, v| {
            range(k, v, 0.0, 100.0, true)
        })?;
        vec3(
            "system.rotvec_camera_to_body_sigma_deg",
            s.rotvec_camera_to_body_sigma_deg,
            |k, v| range(k, v, 0.0, 180.0, true),
        )?;

        // [gnss]
        let g = &self.gnss;
        non_empty("gnss.port", &g.port)?;
        if !STANDARD_BAUDS.contains(&g.baud) {
            let list: Vec<String> = STANDARD_BAUDS.iter().map(|b| b.to_string()).collect();
            return Err(invalid(
                "gnss.baud",
                format!("{} is not a standard rate ({})", g.baud, list.join(", ")),
            ));
        }
        if parse_framing(&g.framing).is_none() {
            return Err(invalid(
                "gnss.framing",
                format!(
                    "\"{}\" is not data bits 5-8, parity N|E|O, stop bits 1|2 (e.g. \"8N1\")",
                    g.framing
                ),
            ));
        }
        if g.protocol.is_empty() {
            return Err(invalid(
                "gnss.protocol",
                "must list at least one of \"nmea\", \"pashr\", \"novatel\"",
            ));
        }
        for (i, p) in g.protocol.iter().enumerate() {
            if g.protocol[..i].contains(p) {
                return Err(invalid("gnss.protocol", format!("lists \"{p}\" twice")));
            }
        }
        range(
            "gnss.silence_timeout_s",
            g.silence_timeout_s,
            0.0,
            60.0,
            true,
        )?;
        range("gnss.reconnect_s", g.reconnect_s, 0.0, 60.0, true)?;
        range(
            "gnss.error_correlation_s",
            g.error_correlation_s,
            0.0,
            3600.0,
            false,
        )?;
        range("gnss.max_gap_s", g.max_gap_s, 0.0, 60.0, true)?;

        // [sync]
        range(
            "sync.pair_tolerance_ms",
            self.sync.pair_tolerance_ms,
            0.0,
            50.0,
            true,
        )?;
        range(
            "sync.max_gnss_gap_s",
            self.sync.max_gnss_gap_s,
            0.0,
            10.0,
            true,
        )?;
        range(
            "sync.mark_offset_ms",
            self.sync.mark_offset_ms,
            -500.0,
            500.0,
            false,
        )?;

        // [estimator]
        range(
            "estimator.pixel_sigma",
            self.estimator.pixel_sigma,
            0.0,
            10.0,
            true,
        )?;
        let gp = self.estimator.gate_p;
        if !(gp.is_finite() && gp > 0.5 && gp < 1.0) {
            return Err(invalid(
                "estimator.gate_p",
                format!("must be within (0.5, 1), found {gp}"),
            ));
        }
        let most = crate::tracks::MAX_ROWS;
        if self.estimator.hold_up_to > most {
            return Err(invalid(
                "estimator.hold_up_to",
                format!(
                    "must be at most {most} (the tracks an epoch can hold), found {}",
                    self.estimator.hold_up_to
                ),
            ));
        }

        // [outputs]
        let o = &self.outputs;
        if let Some(f) = &o.file {
            non_empty("outputs.file", &f.to_string_lossy())?;
        }
        if let Some(u) = &o.udp {
            check_udp(u, o.allow_remote)?;
        }
        if let Some(u) = &o.unix {
            let s = u.to_string_lossy();
            non_empty("outputs.unix", &s)?;
            if s.len() > 107 {
                return Err(invalid(
                    "outputs.unix",
                    format!("socket path must be at most 107 bytes, found {}", s.len()),
                ));
            }
        }
        range("outputs.rate_hz", o.rate_hz, 0.0, 100.0, true)?;

        // [persistence]
        non_empty(
            "persistence.state_dir",
            &self.persistence.state_dir.to_string_lossy(),
        )?;
        range(
            "persistence.save_every_s",
            self.persistence.save_every_s,
            1.0,
            86_400.0,
            false,
        )?;
        Ok(())
    }

    /// The estimator mode of `[estimator] mode`.
    pub fn mode(&self) -> Mode {
        self.estimator.mode.into()
    }

    /// A few lines for `srecal check-config`: devices, rates, outputs.
    pub fn summary(&self) -> String {
        let mut s = String::new();
        for (side, c) in [("left", &self.cameras.left), ("right", &self.cameras.right)] {
            s += &format!(
                "camera {side:5}: {} {}x{} {} {} fps, trigger {}\n",
                c.device_path().display(),
                c.width,
                c.height,
                c.pixel_format,
                c.fps,
                c.trigger
            );
        }
        let [f, cx, cy] = self.camera.left();
        let [fr, cxr, cyr] = self.camera.right();
        let b = self.stereo.baseline_nominal_m;
        s += &format!(
            "nominal    : left f0 {f} c0 ({cx}, {cy}), right f0 {fr} c0 ({cxr}, {cyr}), baseline [{}, {}, {}] m\n",
            b[0], b[1], b[2]
        );
        let protos: Vec<String> = self.gnss.protocol.iter().map(|p| p.to_string()).collect();
        s += &format!(
            "gnss       : {} {} {} [{}], silence {} s, reconnect {} s, errors {}\n",
            self.gnss.port,
            self.gnss.baud,
            self.gnss.framing,
            protos.join(", "),
            self.gnss.silence_timeout_s,
            self.gnss.reconnect_s,
            match self.gnss.error_model() {
                ErrorModel::White => "white".to_string(),
                ErrorModel::GaussMarkov { tau_s } => format!("Gauss-Markov, {tau_s} s"),
            }
        );
        s += &format!(
            "sync       : pairs within {} ms, GNSS gaps up to {} s; estimator {}, pixel sigma {} px\n",
            self.sync.pair_tolerance_ms,
            self.sync.max_gnss_gap_s,
            match self.estimator.mode {
                ModeName::Full => "full",
                ModeName::Paper => "paper",
            },
            self.estimator.pixel_sigma
        );
        let o = &self.outputs;
        let mut outs = Vec::new();
        if o.stdout {
            outs.push("stdout".to_string());
        }
        if let Some(f) = &o.file {
            outs.push(format!("file {}", f.display()));
        }
        if let Some(u) = &o.udp {
            outs.push(format!("udp {u}"));
        }
        if let Some(u) = &o.unix {
            outs.push(format!("unix {}", u.display()));
        }
        if outs.is_empty() {
            outs.push("none".into());
        }
        s += &format!("outputs    : {} at {} Hz\n", outs.join(", "), o.rate_hz);
        s += &format!(
            "persistence: {} every {} s, resume {}\n",
            self.persistence.state_dir.display(),
            self.persistence.save_every_s,
            self.persistence.resume
        );
        s
    }
}

fn check_udp(u: &str, allow_remote: bool) -> Result<(), ConfigError> {
    const KEY: &str = "outputs.udp";
    let bad = || invalid(KEY, format!("\"{u}\" is not \"host:port\" (port 1-65535)"));
    let (host, port) = u.rsplit_once(':').ok_or_else(bad)?;
    let port: u16 = port.parse().map_err(|_| bad())?;
    if port == 0 || host.is_empty() {
        return Err(bad());
    }
    let loopback = match u.parse::<SocketAddr>() {
        Ok(a) => a.ip().is_loopback(),
        Err(_) => {
            let h = host.trim_start_matches('[').trim_end_matches(']');
            match h.parse::<IpAddr>() {
                Ok(ip) => ip.is_loopback(),
                Err(_) => h.eq_ignore_ascii_case("localhost"),
            }
        }
    };
    if !loopback && !allow_remote {
        return Err(invalid(
            KEY,
            format!(
                "{u} is not a loopback address (127.0.0.0/8, ::1, localhost); set outputs.allow_remote = true to send off the vehicle PC"
            ),
        ));
    }
    Ok(())
}
