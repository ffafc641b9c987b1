//! The dataset folder (srecal dataset v1, conventions.md): reading and writing.

use crate::calib::Nominal;
use crate::document::Document;

/// One 4-view correspondence: raw observed pixels (ul, vl, ur, vr) at `epoch` and at
/// `epoch − 1`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Row {
    pub epoch: u32,
    pub cur: [f64; 4],
    pub prev: [f64; 4],
    pub track: Option<u64>,
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Epoch {
    pub index: u32,
    pub t: f64,
}

/// `[system]` of dataset.toml: nominal values, when known, with their sigmas.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct SystemNominal {
    pub lever_arm_nominal_m: Option<[f64; 3]>,
    pub rotvec_camera_to_body_nominal_deg: Option<[f64; 3]>,
    pub lever_arm_sigma_m: Option<[f64; 3]>,
    pub rotvec_camera_to_body_sigma_deg: Option<[f64; 3]>,
}

/// dataset.toml.
#[derive(Clone, Debug, PartialEq)]
pub struct DatasetInfo {
    pub width: u32,
    pub height: u32,
    pub left: Nominal,
    pub right: Nominal,
    pub pixel_sigma: f64,
    pub baseline_nominal_m: [f64; 3],
    pub system: Option<SystemNominal>,
    pub description: String,
}

/// One row of gpsins.csv.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GpsIns {
    pub t: f64,
    pub lat_deg: f64,
    pub lon_deg: f64,
    pub h_m: f64,
    pub roll_deg: f64,
    pub pitch_deg: f64,
    pub heading_deg: f64,
    /// sd_n_m, sd_e_m, sd_d_m, sd_roll_deg, sd_pitch_deg, sd_heading_deg
    pub sd: Option<[f64; 6]>,
}

/// Rows that were read but not used, by reason.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct Skipped {
    pub nonfinite: usize,
    pub unknown_epoch: usize,
}

#[derive(Clone, Debug, PartialEq)]
pub struct Dataset {
    pub info: DatasetInfo,
    pub epochs: Vec<Epoch>,
    /// Sorted by epoch (stable: file order within an epoch).
    pub rows: Vec<Row>,
    pub gpsins: Vec<GpsIns>,
    pub truth: Option<Document>,
    pub skipped: Skipped,
}
