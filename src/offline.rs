//! Step 1 over a whole dataset folder: the loop `srecal calibrate` and the tests run.

use crate::calib::StereoCalibration;
use crate::calibrator::{Calibrator, DriftConfig};
use crate::camera::{RadialCamera, RadialParams};
use crate::dataset::Dataset;
use crate::document::Document;
use crate::estimator::{Config, EpochReport, Estimator, Mode};
use crate::health::{HealthLimits, assess};
use crate::layout::CALIB_DIM;
use crate::persist::Saved;
use crate::report::{document, sigma_summary};
use crate::system::{ErrorModel, GpsInsTrack, SystemConfig, SystemEstimator, TrackConfig};
use nalgebra::{Matrix3, SVector, Vector3};
use std::ops::ControlFlow;
use std::time::Instant;

/// Prior 1σ of the calibration about its nominal, in file units.
#[derive(Clone, Copy, Debug, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PriorSigmas {
    pub f_px: f64,
    pub c_px: f64,
    pub k1: f64,
    pub k2: f64,
    pub k3: f64,
    pub baseline_m: f64,
    pub rot_deg: f64,
}

impl Default for PriorSigmas {
    /// Wide enough for any lens this model suits (k1 up to ±2e−6 px⁻² is ±25 % radial
    /// correction at the corner of a 640×480, 50° image), narrow enough to keep the first
    /// epochs' Gauss–Newton steps sane.
    fn default() -> Self {
        PriorSigmas {
            f_px: 20.0,
            c_px: 20.0,
            k1: 2e-6,
            k2: 2e-12,
            k3: 2e-18,
            baseline_m: 0.05,
            rot_deg: 2.0,
        }
    }
}

impl PriorSigmas {
    /// In internal units; the distortion scaling differs per camera (its own f0).
    pub fn internal(&self, f0_left: f64, f0_right: f64) -> SVector<f64, CALIB_DIM> {
        let q = RadialParams {
            f: self.f_px,
            cx: self.c_px,
            cy: self.c_px,
            k1: self.k1,
            k2: self.k2,
            k3: self.k3,
        };
        let mut s = SVector::<f64, CALIB_DIM>::zeros();
        s.fixed_rows_mut::<6>(0)
            .copy_from(&RadialCamera::sigma_from_params(f0_left, &q));
        s.fixed_rows_mut::<6>(6)
            .copy_from(&RadialCamera::sigma_from_params(f0_right, &q));
        s[12] = self.baseline_m;
        s[13] = self.baseline_m;
        for i in 0..3 {
            s[14 + i] = self.rot_deg.to_radians();
        }
        s
    }
}

/// The paper's initialisation: all corrections 0, baseline [b, 0, 0], rotation 0.
pub fn nominal_calibration(ds: &Dataset) -> StereoCalibration {
    let b = ds.info.baseline_nominal_m;
    StereoCalibration {
        left: ds.info.left.camera(),
        right: ds.info.right.camera(),
        baseline: Vector3::new(b[0], b[1], b[2]),
        rot_rl: Matrix3::identity(),
    }
}

pub fn config(ds: &Dataset, mode: Mode, prior: &PriorSigmas) -> Config {
    let mut c = Config::new(
        mode,
        ds.info.pixel_sigma,
        prior.internal(ds.info.left.f0, ds.info.right.f0),
    );
    if mode == Mode::Paper {
        // With the proper Gauss–Helmert linearisation a parallax gate only adds a
        // selection bias (it is tested on noisy pixels) and a trust region only slows
        // the approach from the nominal start; the depth and χ² gates stay.
        c.geometry.min_parallax = 0.0;
    }
    c
}

pub struct Outcome {
    pub last: Document,
    pub reports: Vec<EpochReport>,
    pub estimator: Estimator<RadialCamera>,
    /// Step 2's estimator, when the dataset has a usable GPS/INS solution.
    pub system: Option<SystemEstimator>,
    /// Wall time of the estimator alone (s).
    pub seconds: f64,
}

/// Step 2's inputs when the dataset has a usable GPS/INS solution, read as `track` says
/// (usually `ErrorModel::DEFAULT.into()`). What would make step 2 quietly useless is
/// said on stderr: dropped records, records further apart than it interpolates across.
pub fn system_inputs(ds: &Dataset, track: TrackConfig) -> Option<(GpsInsTrack, SystemConfig)> {
    if ds.gpsins.is_empty() {
        return None;
    }
    match GpsInsTrack::with_config(&ds.gpsins, track) {
        Ok(t) => {
            if t.dropped() > 0 {
                eprintln!(
                    "srecal: gpsins.csv: {} of {} records left out (a non-finite value or sd, \
                     or a time not after the previous record's)",
                    t.dropped(),
                    ds.gpsins.len()
                );
            }
            if t.median_interval() > track.max_gap_s {
                eprintln!(
                    "srecal: gpsins.csv: records are {:.3} s apart, more than the {} s step 2 \
                     interpolates across: step 2 will find no solution at the exposures; \
                     set [gnss] max_gap_s (calibrate --config) above the logger's interval",
                    t.median_interval(),
                    track.max_gap_s
                );
            }
            Some((
                t,
                SystemConfig {
                    nominal: ds.info.system.unwrap_or_default(),
                    error_model: track.error_model,
                    ..SystemConfig::default()
                },
            ))
        }
        Err(e) => {
            eprintln!("srecal: gpsins.csv not usable, step 2 skipped: {e}");
            None
        }
    }
}

/// Run step 1 (and step 2 when the dataset has `gpsins.csv`) over every epoch, handing
/// each epoch's document to `sink`.
pub fn calibrate(
    ds: &Dataset,
    init: StereoCalibration,
    cfg: Config,
    sink: impl FnMut(&Document),
) -> Outcome {
    let cal = Calibrator::new(
        init,
        cfg,
        system_inputs(ds, ErrorModel::DEFAULT.into()),
        DriftConfig::default(),
    );
    run(ds, cal, sink)
}

/// [`calibrate`] with a prepared calibrator (a resumed state, other drift settings).
pub fn run(ds: &Dataset, cal: Calibrator, mut sink: impl FnMut(&Document)) -> Outcome {
    run_from(ds, cal, None, |doc, _| {
        sink(doc);
        ControlFlow::Continue(())
    })
}

/// [`run`] continuing a saved state (`cal` from [`crate::persist::resume_calibrator`];
/// the saved epoch and earlier ones are skipped), with a sink that sees the calibrator
/// (to save it) and may stop the run.
pub fn run_from(
    ds: &Dataset,
    mut cal: Calibrator,
    resume: Option<&Saved>,
    mut sink: impl FnMut(&Document, &Calibrator) -> ControlFlow<()>,
) -> Outcome {
    let after = resume.map(|s| s.epoch);
    let mut reports = Vec::with_capacity(ds.epochs.len());
    let mut seconds = 0.0;
    let mut last = None;
    for e in ds
        .epochs
        .iter()
        .filter(|e| after.is_none_or(|a| u64::from(e.index) > a))
    {
        let t0 = Instant::now();
        let (doc, rep) = cal.epoch(e.index, e.t, ds.rows_of(e.index), &[]);
        seconds += t0.elapsed().as_secs_f64();
        let flow = sink(&doc, &cal);
        last = Some(doc);
        reports.push(rep);
        if flow.is_break() {
            break;
        }
    }
    let (est, system) = cal.into_parts();
    // a resumed run with nothing left to do still ends at the saved document
    let last = last
        .or_else(|| resume.map(|s| s.document.clone()))
        .unwrap_or_else(|| {
            let cov = est.calib_covariance();
            let health = assess(
                &Default::default(),
                &sigma_summary(est.calibration(), &cov),
                true,
                &HealthLimits::default(),
            );
            document(est.calibration(), &cov, 0.0, 0, health)
        });
    Outcome {
        last,
        reports,
        estimator: est,
        system,
        seconds,
    }
}
