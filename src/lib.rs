//! srecal: recursive stereo auto-calibration (scale restraint equations) and system
//! calibration against a GPS/INS. The math core is pure and I/O-free.

pub mod camera;
pub mod so3;
pub mod calib;
pub mod metrics;
pub mod dataset;
pub mod document;
