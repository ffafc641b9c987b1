//! Estimator output as calibration documents and as a table for a person.

use crate::calib::StereoCalibration;
use crate::camera::{NI, RadialCamera};
use crate::document::{
    CameraDoc, Document, HealthDoc, RotationDoc, SCHEMA, StereoDoc, StereoSigma, SystemDoc,
};
use crate::health::SigmaSummary;
use crate::layout::{BASELINE, CALIB, LEFT, RIGHT, ROT_RL};
use crate::metrics::{ideal_map_error, map_error, ray_map_sigma};
use nalgebra::SMatrix;
use std::fmt::Write;

type CalibCov = SMatrix<f64, { crate::layout::CALIB_DIM }, { crate::layout::CALIB_DIM }>;

fn sd(cov: &CalibCov, global: usize) -> f64 {
    cov[(global - CALIB, global - CALIB)].max(0.0).sqrt()
}

fn camera_doc(c: &RadialCamera, cov: &CalibCov, col: usize) -> CameraDoc {
    let s = nalgebra::SVector::<f64, NI>::from_fn(|i, _| sd(cov, col + i));
    CameraDoc::new(&c.to_params(), &c.sigma_to_params(&s))
}

pub fn document(
    cal: &StereoCalibration,
    cov: &CalibCov,
    t: f64,
    epoch: u32,
    health: HealthDoc,
) -> Document {
    let rot_sd = [0, 1, 2].map(|i| sd(cov, ROT_RL + i).to_degrees());
    Document {
        drift: None,
        schema: SCHEMA.to_string(),
        t,
        epoch: epoch as u64,
        left: camera_doc(&cal.left, cov, LEFT),
        right: camera_doc(&cal.right, cov, RIGHT),
        stereo: StereoDoc {
            baseline_m: cal.baseline.into(),
            rotation_right_to_left: RotationDoc::from_matrix(&cal.rot_rl),
            sigma: StereoSigma {
                baseline_m: [0.0, sd(cov, BASELINE), sd(cov, BASELINE + 1)],
                rotvec_deg: rot_sd,
            },
        },
        system: None,
        health,
    }
}

pub fn sigma_summary(cal: &StereoCalibration, cov: &CalibCov) -> SigmaSummary {
    let max = |cols: &[usize]| cols.iter().map(|&c| sd(cov, c)).fold(0.0, f64::max);
    let map = |c: &RadialCamera, col: usize| {
        ray_map_sigma(
            c,
            &cov.fixed_view::<NI, NI>(col - CALIB, col - CALIB)
                .into_owned(),
        )
    };
    SigmaSummary {
        f_px: max(&[LEFT, RIGHT]),
        c_px: max(&[LEFT + 1, LEFT + 2, RIGHT + 1, RIGHT + 2]),
        rot_deg: max(&[ROT_RL, ROT_RL + 1, ROT_RL + 2]).to_degrees(),
        baseline_deg: (max(&[BASELINE, BASELINE + 1]) / cal.baseline.norm()).to_degrees(),
        map_px: map(&cal.left, LEFT).max(map(&cal.right, RIGHT)),
    }
}

/// One parameter as (name, estimate, sigma, value in another calibration) in file units.
fn rows(d: &Document) -> Vec<(String, f64, f64)> {
    let mut v = Vec::new();
    for (n, c) in [("left", &d.left), ("right", &d.right)] {
        let s = &c.sigma;
        for (k, x, e) in [
            ("f", c.f, s.f),
            ("cx", c.cx, s.cx),
            ("cy", c.cy, s.cy),
            ("k1", c.k1, s.k1),
            ("k2", c.k2, s.k2),
            ("k3", c.k3, s.k3),
        ] {
            v.push((format!("{n}.{k}"), x, e));
        }
    }
    let st = &d.stereo;
    for (i, a) in ["y", "z"].iter().enumerate() {
        v.push((
            format!("baseline.{a} m"),
            st.baseline_m[i + 1],
            st.sigma.baseline_m[i + 1],
        ));
    }
    for (i, a) in ["x", "y", "z"].iter().enumerate() {
        v.push((
            format!("rot_rl.{a} deg"),
            st.rotation_right_to_left.rotvec_deg[i],
            st.sigma.rotvec_deg[i],
        ));
    }
    v
}

/// Normalised errors (estimate − truth)/σ of every parameter; the rotation by its
/// error vector Log(Ĉᵀ C) per axis, as conventions.md defines its sigma.
pub fn normalised_errors(est: &Document, truth: &Document) -> Vec<(String, f64)> {
    let (e, t) = (rows(est), rows(truth));
    let mut out: Vec<(String, f64)> = e
        .iter()
        .zip(t.iter())
        .take(14)
        .map(|(a, b)| (a.0.clone(), (a.1 - b.1) / a.2))
        .collect();
    let c = est.stereo.rotation_right_to_left.to_matrix().transpose()
        * truth.stereo.rotation_right_to_left.to_matrix();
    let d = crate::so3::log(&c).map(f64::to_degrees);
    for i in 0..3 {
        out.push((e[14 + i].0.clone(), -d[i] / e[14 + i].2));
    }
    out
}

/// The table printed at the end of `srecal calibrate`: estimate ± σ, and where a truth
/// exists, truth, error and error/σ; the paper's SRE2 column where given.
pub fn table(
    est: &Document,
    truth: Option<&Document>,
    paper: Option<&Document>,
    size: (u32, u32),
    nominal: (RadialCamera, RadialCamera),
) -> String {
    let mut s = String::new();
    if let Some(sys) = &est.system {
        s += &system_table(sys, truth.and_then(|t| t.system.as_ref()));
    }
    let e = rows(est);
    let t = truth.map(rows);
    let p = paper.map(rows);
    let ne = truth.map(|t| normalised_errors(est, t));
    let _ = writeln!(
        s,
        "{:<16} {:>14} {:>11} {:>14} {:>11} {:>7} {:>14}",
        "parameter", "estimate", "sigma", "truth", "error", "err/sd", "paper SRE2"
    );
    for (i, (name, x, sd)) in e.iter().enumerate() {
        let _ = write!(s, "{name:<16} {x:>14.6e} {sd:>11.3e}");
        if let (Some(t), Some(ne)) = (&t, &ne) {
            let _ = write!(
                s,
                " {:>14.6e} {:>11.3e} {:>7.2}",
                t[i].1,
                x - t[i].1,
                ne[i].1
            );
        }
        if let Some(p) = &p {
            let _ = write!(s, " {:>14.6e}", p[i].1);
        }
        let _ = writeln!(s);
    }
    if let Some(truth) = truth {
        let (w, h) = size;
        let cams =
            |d: &Document| d.stereo_calibration(nominal_of(&nominal.0), nominal_of(&nominal.1));
        let (ce, ct) = (cams(est), cams(truth));
        let cp = paper.map(cams);
        for (name, f) in [
            (
                "ray map",
                map_error as fn(&RadialCamera, &RadialCamera, u32, u32) -> f64,
            ),
            // conventions.md's, printed because it is defined there: it does not see f
            // and hardly c (the ray map does)
            ("ideal-point map (blind to f)", ideal_map_error),
        ] {
            let _ = write!(
                s,
                "{name} error (px, RMS over the image): left {:.3}  right {:.3}",
                f(&ce.left, &ct.left, w, h),
                f(&ce.right, &ct.right, w, h)
            );
            if let Some(cp) = &cp {
                let _ = write!(
                    s,
                    "   paper SRE2: left {:.3}  right {:.3}",
                    f(&cp.left, &ct.left, w, h),
                    f(&cp.right, &ct.right, w, h)
                );
            }
            let _ = writeln!(s);
        }
    }
    s
}

fn nominal_of(c: &RadialCamera) -> crate::calib::Nominal {
    crate::calib::Nominal {
        f0: c.f0,
        cx0: c.cx0,
        cy0: c.cy0,
    }
}

/// Replace the stereo values of a document by those of `cal` (sigmas untouched).
pub fn with_calibration(d: &mut Document, cal: &StereoCalibration) {
    let keep = |c: &CameraDoc, cam: &RadialCamera| CameraDoc {
        sigma: c.sigma,
        ..CameraDoc::new(&cam.to_params(), &cam.to_params())
    };
    d.left = keep(&d.left, &cal.left);
    d.right = keep(&d.right, &cal.right);
    d.stereo.baseline_m = cal.baseline.into();
    d.stereo.rotation_right_to_left = RotationDoc::from_matrix(&cal.rot_rl);
}

/// Step 2's lines of the table: lever arm, bore-sight (error as Log(Ĉᵀ C)), scale.
fn system_table(est: &SystemDoc, truth: Option<&SystemDoc>) -> String {
    let mut s = String::from("system calibration (step 2)    estimate ± sigma");
    s += if truth.is_some() {
        "      truth      error\n"
    } else {
        "\n"
    };
    for i in 0..3 {
        let _ = write!(
            s,
            "lever_arm.{} m  {:>12.4} ± {:.4}",
            ["x", "y", "z"][i],
            est.lever_arm_m[i],
            est.sigma.lever_arm_m[i]
        );
        if let Some(t) = truth {
            let _ = write!(
                s,
                "  {:>9.4}  {:>+9.4}",
                t.lever_arm_m[i],
                est.lever_arm_m[i] - t.lever_arm_m[i]
            );
        }
        s += "\n";
    }
    let _ = write!(
        s,
        "scale          {:>12.6} ± {:.6}",
        est.scale, est.sigma.scale
    );
    if let Some(t) = truth {
        let _ = write!(
            s,
            "  {:>9.6}  {:>+7.0} ppm",
            t.scale,
            1e6 * (est.scale / t.scale - 1.0)
        );
    }
    s += "\n";
    let d = truth.map(|t| {
        crate::so3::log(
            &(est.rotation_camera_to_body.to_matrix().transpose()
                * t.rotation_camera_to_body.to_matrix()),
        )
        .map(f64::to_degrees)
    });
    for i in 0..3 {
        let _ = write!(
            s,
            "bore-sight.{} deg (δθ)    ± {:.4}",
            ["x", "y", "z"][i],
            est.sigma.rotvec_deg[i]
        );
        if let Some(d) = &d {
            let _ = write!(s, "             {:>+9.4}", -d[i]);
        }
        s += "\n";
    }
    s
}
