//! srecal: recursive stereo auto-calibration (scale restraint equations) and system
//! calibration against a GPS/INS. The math core is pure and I/O-free.

pub mod batch;
pub mod calib;
pub mod camera;
pub mod capture;
pub mod chi2;
pub mod config;
pub mod dataset;
pub mod document;
pub mod estimator;
pub mod export;
pub mod geodesy;
pub mod gnss;
pub mod health;
pub mod layout;
pub mod metrics;
pub mod motion;
pub mod offline;
pub mod pose;
pub mod replay;
pub mod report;
pub mod reprojection;
pub mod sensors;
pub mod sim;
pub mod so3;
pub mod sre;
pub mod srif;
pub mod state;
pub mod system;
pub mod tracks;
