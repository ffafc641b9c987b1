//! Step 1 over a whole dataset folder: the loop `srecal calibrate` and the tests run.

use crate::calib::StereoCalibration;
use crate::camera::{RadialCamera, RadialParams};
use crate::dataset::Dataset;
use crate::document::{Document, HealthState};
use crate::estimator::{Config, EpochReport, Estimator, Mode};
use crate::health::{HealthLimits, assess};
use crate::layout::CALIB_DIM;
use crate::report::{document, sigma_summary};
use crate::system::{GpsInsTrack, SystemConfig, SystemEstimator};
use nalgebra::{Matrix3, SVector, Vector3};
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
    /// Wall time of the estimator alone (s).
    pub seconds: f64,
}

/// Step 2 beside step 1 when the dataset has a GPS/INS solution: fed with each pose as
/// it leaves step 1's window.
struct Step2 {
    track: GpsInsTrack,
    estimator: SystemEstimator,
}

impl Step2 {
    fn new(ds: &Dataset) -> Option<Step2> {
        if ds.gpsins.is_empty() {
            return None;
        }
        match GpsInsTrack::new(&ds.gpsins) {
            Ok(track) => {
                let cfg = SystemConfig {
                    nominal: ds.info.system.unwrap_or_default(),
                    ..SystemConfig::default()
                };
                Some(Step2 {
                    track,
                    estimator: SystemEstimator::new(cfg),
                })
            }
            Err(e) => {
                eprintln!("srecal: gpsins.csv not usable, step 2 skipped: {e}");
                None
            }
        }
    }

    fn push(&mut self, ds: &Dataset, rep: &EpochReport, doc: &mut Document) {
        if let Some(fp) = &rep.finalised {
            let t = |k: u32| ds.epochs.iter().find(|e| e.index == k).map(|e| e.t);
            if let (Some(t0), Some(t1)) = (t(fp.epoch), t(fp.epoch + 1)) {
                self.estimator.push_final_pose(fp, t0, t1, &self.track);
            }
        }
        if let Some(e) = self.estimator.estimate() {
            doc.system = Some(e.to_system_doc());
            if e.low_excitation {
                // never CALIBRATED while a needed direction is not observed
                doc.health.flags.push("LOW_EXCITATION".into());
                if doc.health.state == HealthState::Calibrated {
                    doc.health.state = HealthState::Converging;
                }
            }
        }
    }
}

/// Run step 1 (and step 2 when the dataset has `gpsins.csv`) over every epoch, handing
/// each epoch's document to `sink`.
pub fn calibrate(
    ds: &Dataset,
    init: StereoCalibration,
    cfg: Config,
    mut sink: impl FnMut(&Document),
) -> Outcome {
    let mut est = Estimator::new(init, cfg);
    let mut step2 = Step2::new(ds);
    let mut reports = Vec::with_capacity(ds.epochs.len());
    let mut seconds = 0.0;
    let mut last = None;
    for e in &ds.epochs {
        let t0 = Instant::now();
        let rep = est.process(e.index, ds.rows_of(e.index));
        seconds += t0.elapsed().as_secs_f64();
        let cov = est.calib_covariance();
        let finite = cov.iter().all(|x| x.is_finite())
            && est.calibration().baseline.iter().all(|x| x.is_finite());
        let health = assess(
            &rep.stats,
            &sigma_summary(&cov),
            finite,
            &HealthLimits::default(),
        );
        let mut doc = document(est.calibration(), &cov, e.t, e.index, health);
        if let Some(s2) = step2.as_mut() {
            s2.push(ds, &rep, &mut doc);
        }
        sink(&doc);
        last = Some(doc);
        reports.push(rep);
    }
    let last = last.unwrap_or_else(|| {
        document(
            est.calibration(),
            &est.calib_covariance(),
            0.0,
            0,
            assess(
                &Default::default(),
                &sigma_summary(&est.calib_covariance()),
                true,
                &HealthLimits::default(),
            ),
        )
    });
    Outcome {
        last,
        reports,
        estimator: est,
        seconds,
    }
}
