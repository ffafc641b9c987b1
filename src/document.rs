//! The calibration document `srecal.calibration/1` (conventions.md), as serde types.

use serde::{Deserialize, Serialize};

pub const SCHEMA: &str = "srecal.calibration/1";

#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
pub struct Document {
    pub schema: String,
    pub t: f64,
    pub epoch: u64,
    pub left: CameraDoc,
    pub right: CameraDoc,
    pub stereo: StereoDoc,
    pub system: Option<SystemDoc>,
    pub health: HealthDoc,
}

#[derive(Serialize, Deserialize, Clone, Copy, Debug, PartialEq, Default)]
pub struct CameraSigma {
    pub f: f64,
    pub cx: f64,
    pub cy: f64,
    pub k1: f64,
    pub k2: f64,
    pub k3: f64,
}

#[derive(Serialize, Deserialize, Clone, Copy, Debug, PartialEq)]
pub struct CameraDoc {
    pub f: f64,
    pub cx: f64,
    pub cy: f64,
    pub k1: f64,
    pub k2: f64,
    pub k3: f64,
    pub sigma: CameraSigma,
}

#[derive(Serialize, Deserialize, Clone, Copy, Debug, PartialEq)]
pub struct RotationDoc {
    pub quat_wxyz: [f64; 4],
    pub rotvec_deg: [f64; 3],
}

#[derive(Serialize, Deserialize, Clone, Copy, Debug, PartialEq)]
pub struct StereoSigma {
    pub baseline_m: [f64; 3],
    pub rotvec_deg: [f64; 3],
}

#[derive(Serialize, Deserialize, Clone, Copy, Debug, PartialEq)]
pub struct StereoDoc {
    pub baseline_m: [f64; 3],
    pub rotation_right_to_left: RotationDoc,
    pub sigma: StereoSigma,
}

#[derive(Serialize, Deserialize, Clone, Copy, Debug, PartialEq)]
pub struct SystemSigma {
    pub lever_arm_m: [f64; 3],
    pub scale: f64,
    pub rotvec_deg: [f64; 3],
}

#[derive(Serialize, Deserialize, Clone, Copy, Debug, PartialEq)]
pub struct SystemDoc {
    pub lever_arm_m: [f64; 3],
    pub scale: f64,
    pub rotation_camera_to_body: RotationDoc,
    pub sigma: SystemSigma,
}

#[derive(Serialize, Deserialize, Clone, Copy, Debug, PartialEq, Eq)]
#[serde(rename_all = "SCREAMING_SNAKE_CASE")]
pub enum HealthState {
    Initialising,
    Converging,
    Calibrated,
    DriftSuspected,
    Recalibrating,
    Degraded,
    Fault,
}

#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
pub struct HealthDoc {
    pub state: HealthState,
    /// Flag names as in conventions.md (`LOW_FEATURES`, `OUTLIERS_HIGH`, …).
    pub flags: Vec<String>,
}
