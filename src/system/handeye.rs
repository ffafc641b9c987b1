//! Closed-form initialisation of step 2, needing no guess.
//!
//! Rotation: A_k X = X B_k with X = C_c^b, A_k = C_b,k−1ᵀ C_b,k, B_k = C_c,k−1ᵀ C_c,k, so
//! the rotation vectors satisfy α_k = X β_k. Together with the travel directions of
//! nearly non-rotating epochs (the body-frame increment of the IMU is X times the
//! camera-frame increment of the left camera, up to the scale and a lever-arm term that
//! vanishes without rotation) this is a weighted orthogonal Procrustes problem,
//! max Σ w_k b_kᵀ X c_k, solved by the SVD of H = Σ w_k c_k b_kᵀ (Park & Martin's
//! closed form with the det(X) = +1 fix): no small-angle assumption anywhere, so it works
//! for a camera in any orientation. Its information matrix about X (right perturbation)
//! tells whether the pairs determine all three axes.
//!
//! Scale and lever arm then follow from Eq. 11 by linear least squares with X fixed:
//! ΔX_GPS,k = s·C_b,k−1 X ΔX^c_k − (C_b,k − C_b,k−1)·la, regularised by their priors.

use crate::so3;
use nalgebra::{Matrix3, Matrix4, SymmetricEigen, Vector3, Vector4};

/// One pair for the Procrustes problem: body-frame vector b, camera-frame vector c with
/// b ≈ X c, and its weight (1/σ² of the vectors' error, σ in the units of the vectors).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct VectorPair {
    pub body: Vector3<f64>,
    pub camera: Vector3<f64>,
    pub weight: f64,
}

/// The Procrustes solution and how well it is determined.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HandEye {
    /// X = C_c^b.
    pub rot_cb: Matrix3<f64>,
    /// Information matrix of δθ in X = X̂·Exp(δθ) (camera frame, rad⁻²).
    pub information: Matrix3<f64>,
    /// Largest 1σ over all directions (rad) implied by `information`.
    pub worst_sigma_rad: f64,
}

/// Weighted orthogonal Procrustes: the rotation X maximising Σ w bᵀ X c. None when
/// there is nothing to fit.
pub fn procrustes(pairs: &[VectorPair]) -> Option<HandEye> {
    let mut h = Matrix3::zeros();
    for p in pairs {
        if p.weight > 0.0 && p.weight.is_finite() {
            h += p.camera * p.body.transpose() * p.weight;
        }
    }
    if !(h.norm() > 0.0) || !h.iter().all(|x| x.is_finite()) {
        return None;
    }
    // nalgebra's tolerance, but bounded: its plain SVD iterates without limit
    let svd = h.try_svd(true, true, 5.0 * f64::EPSILON, 1000)?;
    let (u, vt) = (svd.u?, svd.v_t?);
    let v = vt.transpose();
    let d = (v * u.transpose()).determinant().signum();
    let x = v * Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, d)) * u.transpose();
    let x = so3::orthonormalize(&x);
    // information about δθ (camera frame): the cost Σ w |b − X Exp(δθ) c|²/2 has the
    // Hessian Σ w (|c|² I − c cᵀ) at the solution
    let mut info = Matrix3::zeros();
    for p in pairs {
        if p.weight > 0.0 && p.weight.is_finite() {
            info += (Matrix3::identity() * p.camera.norm_squared()
                - p.camera * p.camera.transpose())
                * p.weight;
        }
    }
    let eig = SymmetricEigen::new(info);
    let min = eig.eigenvalues.min();
    let worst = if min > 0.0 {
        1.0 / min.sqrt()
    } else {
        f64::INFINITY
    };
    Some(HandEye {
        rot_cb: x,
        information: info,
        worst_sigma_rad: worst,
    })
}

/// Park–Martin from rotation pairs alone: (A_k, B_k) with A_k X = X B_k, equal weights.
pub fn hand_eye_rotation(pairs: &[(Matrix3<f64>, Matrix3<f64>)]) -> Option<HandEye> {
    let v: Vec<VectorPair> = pairs
        .iter()
        .map(|(a, b)| VectorPair {
            body: so3::log(a),
            camera: so3::log(b),
            weight: 1.0,
        })
        .collect();
    procrustes(&v)
}

/// One row of the scale / lever-arm least squares (Eq. 11 with X known):
/// `gps_delta` = s·`mapped` − `rot_delta`·la, per-axis variance `var`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ScaleLeverRow {
    pub gps_delta: Vector3<f64>,
    /// C_b,k−1 X ΔX^c_k (datum units).
    pub mapped: Vector3<f64>,
    /// C_b,k − C_b,k−1.
    pub rot_delta: Matrix3<f64>,
    pub var: Vector3<f64>,
}

/// Scale and lever arm by linear least squares with Gaussian priors (mean, 1σ).
pub fn scale_and_lever_arm(
    rows: &[ScaleLeverRow],
    scale_prior: (f64, f64),
    lever_prior: (Vector3<f64>, Vector3<f64>),
) -> Option<(f64, Vector3<f64>)> {
    let mut n = Matrix4::zeros();
    let mut g = Vector4::zeros();
    n[(0, 0)] += 1.0 / scale_prior.1.powi(2);
    g[0] += scale_prior.0 / scale_prior.1.powi(2);
    for i in 0..3 {
        let w = 1.0 / lever_prior.1[i].powi(2);
        n[(i + 1, i + 1)] += w;
        g[i + 1] += lever_prior.0[i] * w;
    }
    for r in rows {
        for axis in 0..3 {
            let w = 1.0 / r.var[axis];
            if !w.is_finite() {
                continue;
            }
            let a = Vector4::new(
                r.mapped[axis],
                -r.rot_delta[(axis, 0)],
                -r.rot_delta[(axis, 1)],
                -r.rot_delta[(axis, 2)],
            );
            n += a * a.transpose() * w;
            g += a * (r.gps_delta[axis] * w);
        }
    }
    let x = n.cholesky()?.solve(&g);
    (x[0] > 0.0 && x.iter().all(|v| v.is_finite())).then(|| (x[0], Vector3::new(x[1], x[2], x[3])))
}
