//! The one place that owns state indices. The state is
//! `[pose slot 0 (oldest) | … | pose slot W−1 (newest) | calibration]`: poses in age
//! order so that marginalising the oldest is dropping the leading block of the
//! square-root factor, and the calibration last so that its marginal is the trailing
//! block (cheap sigmas every epoch).

use crate::camera::NI;

/// Pose slots in the sliding window (also the longest track processed in one piece).
pub const WINDOW: usize = 8;
/// δθ (3, camera frame) then δX (3, n').
pub const POSE_DIM: usize = 6;
pub const CALIB: usize = WINDOW * POSE_DIM;
pub const LEFT: usize = CALIB;
pub const RIGHT: usize = LEFT + NI;
/// Baseline y and z (x is the datum).
pub const BASELINE: usize = RIGHT + NI;
/// δφ of C_cR^cL = Ĉ·Exp(δφ), right-camera frame.
pub const ROT_RL: usize = BASELINE + 2;
pub const CALIB_DIM: usize = 2 * NI + 5;
pub const N: usize = CALIB + CALIB_DIM;
/// Augmented width: the right-hand side is column N.
pub const NA: usize = N + 1;

pub const fn pose(slot: usize) -> usize {
    slot * POSE_DIM
}

/// Calibration parameter names in state order (internal units), for tables and logs.
pub const CALIB_NAMES: [&str; CALIB_DIM] = [
    "L.df", "L.dcx", "L.dcy", "L.k1", "L.k2", "L.k3", "R.df", "R.dcx", "R.dcy", "R.k1", "R.k2",
    "R.k3", "b.y", "b.z", "rot.x", "rot.y", "rot.z",
];
