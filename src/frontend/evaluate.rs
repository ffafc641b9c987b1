//! Measuring stereo matches against a calibration the front end did not use: the
//! vertical disparity of a rectified pair (KITTI), and the epipolar residual under a
//! Kalibr pinhole + radial-tangential calibration (EuRoC), which the three-term radial
//! model only approximates; plus that approximation, fitted for matching.

use crate::camera::RadialCamera;
use crate::replay::euroc::{EurocCamera, EurocSet};
use nalgebra::{Matrix3, Vector3};

/// Kalibr's pinhole + radial-tangential camera ("radtan").
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Radtan {
    /// fu, fv, cu, cv (px)
    pub k: [f64; 4],
    /// k1, k2, p1, p2
    pub d: [f64; 4],
}

impl Radtan {
    pub fn from_euroc(c: &EurocCamera) -> Radtan {
        Radtan {
            k: c.intrinsics,
            d: c.distortion,
        }
    }

    /// Distorted normalised coordinates of ideal ones (Kalibr's forward model).
    fn distort(&self, x: f64, y: f64) -> (f64, f64) {
        let [k1, k2, p1, p2] = self.d;
        let r2 = x * x + y * y;
        let g = 1.0 + k1 * r2 + k2 * r2 * r2;
        (
            x * g + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x),
            y * g + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y,
        )
    }

    /// The ray (z = 1) of an observed pixel: the forward model inverted by fixed-point
    /// iteration (converges for the mild lenses Kalibr's radtan describes).
    pub fn ray(&self, px: [f64; 2]) -> Vector3<f64> {
        let [fu, fv, cu, cv] = self.k;
        let (xd, yd) = ((px[0] - cu) / fu, (px[1] - cv) / fv);
        let (mut x, mut y) = (xd, yd);
        for _ in 0..50 {
            let (dx, dy) = self.distort(x, y);
            let (ex, ey) = (dx - xd, dy - yd);
            x -= ex;
            y -= ey;
            if ex.abs() < 1e-12 && ey.abs() < 1e-12 {
                break;
            }
        }
        Vector3::new(x, y, 1.0)
    }
}

/// The radial model of conventions.md closest to a radtan camera over a `width`×`height`
/// image: f0 = mean of fu and fv, the same principal point, k1..k3 by least squares on
/// the radial correction 1 − K(r) = |ideal| / |observed| (tangential terms dropped).
pub fn fit_radial(c: &Radtan, width: u32, height: u32) -> RadialCamera {
    let [fu, fv, cu, cv] = c.k;
    let f = 0.5 * (fu + fv);
    // normal equations in scaled unknowns q_i = k_i · f^(2i), ρ = r / f
    let (mut a, mut b) = (Matrix3::<f64>::zeros(), Vector3::<f64>::zeros());
    for v in (0..height).step_by(8) {
        for u in (0..width).step_by(8) {
            let (du, dv) = (u as f64 - cu, v as f64 - cv);
            let r = (du * du + dv * dv).sqrt();
            if r < 1.0 {
                continue;
            }
            let ray = c.ray([u as f64, v as f64]);
            let ideal = (ray.x * ray.x + ray.y * ray.y).sqrt() * f;
            let k = 1.0 - ideal / r;
            let rho2 = (r / f).powi(2);
            let row = Vector3::new(rho2, rho2 * rho2, rho2 * rho2 * rho2);
            a += row * row.transpose();
            b += row * k;
        }
    }
    let q = a.lu().solve(&b).unwrap_or_else(Vector3::zeros);
    let params = crate::camera::RadialParams {
        f,
        cx: cu,
        cy: cv,
        k1: q[0] / f.powi(2),
        k2: q[1] / f.powi(4),
        k3: q[2] / f.powi(6),
    };
    RadialCamera::from_params(f, cu, cv, &params)
}

/// The EuRoC rig as a [`crate::calib::StereoCalibration`] for matching (radial fits of
/// both cameras, Kalibr's extrinsics; baseline in metres).
pub fn euroc_stereo(set: &EurocSet) -> crate::calib::StereoCalibration {
    let t = set.right_to_left();
    let rot = t.fixed_view::<3, 3>(0, 0).into_owned();
    let [w, h] = set.cam0.resolution;
    crate::calib::StereoCalibration {
        left: fit_radial(&Radtan::from_euroc(&set.cam0), w, h),
        right: fit_radial(&Radtan::from_euroc(&set.cam1), w, h),
        baseline: set.baseline_m(),
        rot_rl: crate::so3::orthonormalize(&rot),
    }
}

/// Distance (px, at the right camera's focal length) of a right pixel from the
/// epipolar line of its left pixel, under radtan models and the rig's extrinsics
/// (C_cR^cL, right centre in the left frame).
pub fn epipolar_residual_px(
    left: &Radtan,
    right: &Radtan,
    rot_rl: &Matrix3<f64>,
    baseline: &Vector3<f64>,
    l: [f64; 2],
    r: [f64; 2],
) -> f64 {
    let a = left.ray(l);
    let b = rot_rl * right.ray(r);
    let n = baseline.cross(&a).normalize();
    let s = b.normalize().dot(&n);
    let f = 0.5 * (right.k[0] + right.k[1]);
    f * s / (1.0 - s * s).max(1e-12).sqrt()
}

/// A smooth field over the image, quadratic in normalised coordinates (ū, v̄) =
/// ((u − cx)/f, (v − cy)/f): what a rectified pair's small residual misalignment leaves in
/// the vertical disparity v_R − v_L. A relative rotation ω of one camera moves a point by
/// Δv̄ = −ω_x(1 + v̄²) + ω_z ū + ω_y ū v̄; a focal-length difference adds a term in v̄, a
/// principal-row difference a constant, a residual radial distortion the rest.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Field {
    /// Coefficients of 1, ū, v̄, ū², ū v̄, v̄² (px).
    pub c: [f64; 6],
    centre: [f64; 2],
    f: f64,
}

impl Field {
    /// Robust least squares over `(pixel, value)` pairs: three passes, each dropping the
    /// values beyond 3× the previous pass's RMS about the fit (wrong matches). `None`
    /// with too few values to fit.
    pub fn fit(values: &[([f64; 2], f64)], centre: [f64; 2], f: f64) -> Option<Field> {
        let mut field = Field {
            c: [0.0; 6],
            centre,
            f,
        };
        let mut limit = f64::INFINITY;
        for _ in 0..3 {
            let mut a = nalgebra::SMatrix::<f64, 6, 6>::zeros();
            let mut b = nalgebra::SVector::<f64, 6>::zeros();
            let (mut ss, mut n) = (0.0, 0usize);
            for &(p, v) in values {
                let e = v - field.at(p);
                if e.abs() > limit {
                    continue;
                }
                let j = nalgebra::SVector::<f64, 6>::from(field.terms(p));
                a += j * j.transpose();
                b += j * v;
                ss += e * e;
                n += 1;
            }
            if n < 12 {
                return None;
            }
            field.c = a.cholesky()?.solve(&b).into();
            limit = 3.0 * (ss / n as f64).sqrt();
        }
        Some(field)
    }

    fn terms(&self, p: [f64; 2]) -> [f64; 6] {
        let (u, v) = (
            (p[0] - self.centre[0]) / self.f,
            (p[1] - self.centre[1]) / self.f,
        );
        [1.0, u, v, u * u, u * v, v * v]
    }

    /// The field at pixel p.
    pub fn at(&self, p: [f64; 2]) -> f64 {
        self.terms(p).iter().zip(&self.c).map(|(t, c)| t * c).sum()
    }
}
