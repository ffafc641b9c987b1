//! The calibration document `srecal.calibration/1` (conventions.md), as serde types.

use crate::calib::{Nominal, StereoCalibration, SystemCalibration};
use crate::camera::{RadialCamera, RadialParams};
use crate::so3;
use nalgebra::{Matrix3, Vector3};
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
    /// The last detected drift, from its detection until one document after the
    /// re-convergence (absent otherwise; not part of conventions.md's required fields).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub drift: Option<DriftDoc>,
}

/// A detected change of the installation and what it did to the calibration.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
pub struct DriftDoc {
    /// The flags of the groups found to have moved (`DRIFT_STEREO`, …).
    pub groups: Vec<String>,
    pub detected_epoch: u64,
    /// The calibration before the change: the estimate at the start of the detection window.
    pub before: CalibrationValues,
    /// The re-converged calibration; null while `RECALIBRATING`.
    pub after: Option<CalibrationValues>,
}

#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
pub struct CalibrationValues {
    pub epoch: u64,
    pub left: CameraDoc,
    pub right: CameraDoc,
    pub stereo: StereoDoc,
    pub system: Option<SystemDoc>,
}

impl Document {
    pub fn values(&self) -> CalibrationValues {
        CalibrationValues {
            epoch: self.epoch,
            left: self.left.clone(),
            right: self.right.clone(),
            stereo: self.stereo.clone(),
            system: self.system.clone(),
        }
    }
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

/// Why a document was rejected.
#[derive(Debug)]
pub enum DocumentError {
    /// Not JSON, or JSON that does not have the document's fields (serde_json's message
    /// carries the line and column).
    Json(serde_json::Error),
    /// A document of another schema (or none): refuse rather than misread it.
    Schema { found: Option<String> },
    /// A number that is not finite, by its path in the document (e.g. `left.sigma.k1`).
    NonFinite { path: String },
}

impl std::fmt::Display for DocumentError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            DocumentError::Json(e) => write!(f, "{e}"),
            DocumentError::Schema { found: Some(s) } => {
                write!(f, "schema is {s:?}, expected {SCHEMA:?}")
            }
            DocumentError::Schema { found: None } => {
                write!(f, "no \"schema\" string, expected {SCHEMA:?}")
            }
            DocumentError::NonFinite { path } => write!(f, "{path}: expected a finite number"),
        }
    }
}

impl std::error::Error for DocumentError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            DocumentError::Json(e) => Some(e),
            _ => None,
        }
    }
}

impl From<serde_json::Error> for DocumentError {
    fn from(e: serde_json::Error) -> Self {
        DocumentError::Json(e)
    }
}

impl Document {
    /// One line, for JSON Lines output.
    pub fn to_json(&self) -> String {
        serde_json::to_string(self).expect("a Document always serialises")
    }

    pub fn to_json_pretty(&self) -> String {
        serde_json::to_string_pretty(self).expect("a Document always serialises")
    }

    pub fn from_json(s: &str) -> Result<Document, DocumentError> {
        // The schema is checked before the fields, so a foreign document is reported as
        // such and not as whatever field it happens to lack.
        #[derive(Deserialize)]
        struct SchemaOnly {
            schema: Option<serde_json::Value>,
        }
        let found = serde_json::from_str::<SchemaOnly>(s)?.schema;
        match found.as_ref().and_then(|v| v.as_str()) {
            Some(SCHEMA) => {}
            Some(other) => {
                return Err(DocumentError::Schema {
                    found: Some(other.to_string()),
                });
            }
            None => {
                return Err(DocumentError::Schema {
                    found: found.map(|v| v.to_string()),
                });
            }
        }
        // float_roundtrip (Cargo.toml) makes the parsed numbers exact
        let doc: Document = serde_json::from_str(s)?;
        doc.check_finite()?;
        Ok(doc)
    }

    /// serde_json never yields a non-finite f64 today; this keeps the promise to readers
    /// independent of that.
    pub fn check_finite(&self) -> Result<(), DocumentError> {
        let mut nums: Vec<(String, f64)> = vec![("t".into(), self.t)];
        let mut push = |path: &str, v: &[f64]| {
            let indexed = v.len() > 1;
            for (i, &x) in v.iter().enumerate() {
                nums.push((
                    if indexed {
                        format!("{path}[{i}]")
                    } else {
                        path.to_string()
                    },
                    x,
                ));
            }
        };
        for (name, c) in [("left", &self.left), ("right", &self.right)] {
            for (prefix, p) in [
                (name.to_string(), c.params()),
                (format!("{name}.sigma"), c.sigma.params()),
            ] {
                for (k, x) in [
                    ("f", p.f),
                    ("cx", p.cx),
                    ("cy", p.cy),
                    ("k1", p.k1),
                    ("k2", p.k2),
                    ("k3", p.k3),
                ] {
                    push(&format!("{prefix}.{k}"), &[x]);
                }
            }
        }
        let st = &self.stereo;
        push("stereo.baseline_m", &st.baseline_m);
        push(
            "stereo.rotation_right_to_left.quat_wxyz",
            &st.rotation_right_to_left.quat_wxyz,
        );
        push(
            "stereo.rotation_right_to_left.rotvec_deg",
            &st.rotation_right_to_left.rotvec_deg,
        );
        push("stereo.sigma.baseline_m", &st.sigma.baseline_m);
        push("stereo.sigma.rotvec_deg", &st.sigma.rotvec_deg);
        if let Some(sy) = &self.system {
            push("system.lever_arm_m", &sy.lever_arm_m);
            push("system.scale", &[sy.scale]);
            push(
                "system.rotation_camera_to_body.quat_wxyz",
                &sy.rotation_camera_to_body.quat_wxyz,
            );
            push(
                "system.rotation_camera_to_body.rotvec_deg",
                &sy.rotation_camera_to_body.rotvec_deg,
            );
            push("system.sigma.lever_arm_m", &sy.sigma.lever_arm_m);
            push("system.sigma.scale", &[sy.sigma.scale]);
            push("system.sigma.rotvec_deg", &sy.sigma.rotvec_deg);
        }
        match nums.into_iter().find(|(_, x)| !x.is_finite()) {
            Some((path, _)) => Err(DocumentError::NonFinite { path }),
            None => Ok(()),
        }
    }

    /// Step 1's result as values; the nominals fix the internal (scaled) parametrisation.
    pub fn stereo_calibration(&self, left: Nominal, right: Nominal) -> StereoCalibration {
        let cam =
            |n: Nominal, c: &CameraDoc| RadialCamera::from_params(n.f0, n.cx0, n.cy0, &c.params());
        StereoCalibration {
            left: cam(left, &self.left),
            right: cam(right, &self.right),
            baseline: Vector3::from(self.stereo.baseline_m),
            rot_rl: self.stereo.rotation_right_to_left.to_matrix(),
        }
    }

    /// Step 2's result as values, when the document has one.
    pub fn system_calibration(&self) -> Option<SystemCalibration> {
        self.system.as_ref().map(|s| SystemCalibration {
            lever_arm: Vector3::from(s.lever_arm_m),
            rot_cb: s.rotation_camera_to_body.to_matrix(),
            scale: s.scale,
        })
    }
}

impl RotationDoc {
    pub fn from_matrix(c: &Matrix3<f64>) -> Self {
        RotationDoc {
            quat_wxyz: so3::to_quat_wxyz(c),
            rotvec_deg: so3::rotvec_deg(c),
        }
    }

    /// The quaternion is authoritative; `rotvec_deg` is for people.
    pub fn to_matrix(&self) -> Matrix3<f64> {
        so3::from_quat_wxyz(self.quat_wxyz)
    }
}

impl CameraDoc {
    /// `sigma` holds the 1σ of each parameter in the same (file) units.
    pub fn new(p: &RadialParams, sigma: &RadialParams) -> Self {
        CameraDoc {
            f: p.f,
            cx: p.cx,
            cy: p.cy,
            k1: p.k1,
            k2: p.k2,
            k3: p.k3,
            sigma: CameraSigma {
                f: sigma.f,
                cx: sigma.cx,
                cy: sigma.cy,
                k1: sigma.k1,
                k2: sigma.k2,
                k3: sigma.k3,
            },
        }
    }

    pub fn params(&self) -> RadialParams {
        RadialParams {
            f: self.f,
            cx: self.cx,
            cy: self.cy,
            k1: self.k1,
            k2: self.k2,
            k3: self.k3,
        }
    }
}

impl CameraSigma {
    pub fn params(&self) -> RadialParams {
        RadialParams {
            f: self.f,
            cx: self.cx,
            cy: self.cy,
            k1: self.k1,
            k2: self.k2,
            k3: self.k3,
        }
    }
}
