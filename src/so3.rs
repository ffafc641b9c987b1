//! Small SO(3) helpers on plain nalgebra matrices (right perturbation: C = Ĉ·Exp(δθ)).

use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};

pub fn skew(v: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}

pub fn exp(v: &Vector3<f64>) -> Matrix3<f64> {
    Rotation3::new(*v).into_inner()
}

/// Rotation vector of a rotation matrix (assumed orthonormal). Through the quaternion
/// and atan2, so that tiny rotations (the error states) keep full relative precision.
pub fn log(c: &Matrix3<f64>) -> Vector3<f64> {
    let q = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(*c));
    let (w, v) = if q.w < 0.0 {
        (-q.w, -q.imag())
    } else {
        (q.w, q.imag())
    };
    let n = v.norm();
    if n < 1e-300 {
        return Vector3::zeros();
    }
    v * (2.0 * n.atan2(w) / n)
}

/// Unit quaternion [w, x, y, z] with w ≥ 0 (the file convention).
pub fn to_quat_wxyz(c: &Matrix3<f64>) -> [f64; 4] {
    let q = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(*c));
    let s = if q.w < 0.0 { -1.0 } else { 1.0 };
    [s * q.w, s * q.i, s * q.j, s * q.k]
}

pub fn from_quat_wxyz(q: [f64; 4]) -> Matrix3<f64> {
    let q = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(q[0], q[1], q[2], q[3]));
    q.to_rotation_matrix().into_inner()
}

pub fn rotvec_deg(c: &Matrix3<f64>) -> [f64; 3] {
    let v = log(c).map(f64::to_degrees);
    [v.x, v.y, v.z]
}

pub fn from_rotvec_deg(v: [f64; 3]) -> Matrix3<f64> {
    exp(&Vector3::new(v[0], v[1], v[2]).map(f64::to_radians))
}

/// Re-orthonormalise after a composition: rounding errors would otherwise grow
/// geometrically through chains like C_k = C_k−1·C_k−2ᵀ·C_k−1.
pub fn orthonormalize(c: &Matrix3<f64>) -> Matrix3<f64> {
    exp(&log(c))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn log_inverts_exp_from_tiny_to_large_angles() {
        for &a in &[1e-12, 1e-8, 1e-6, 1e-3, 0.5, 3.0] {
            let v = Vector3::new(0.3, -0.5, 0.8).normalize() * a;
            let back = log(&exp(&v));
            assert!((back - v).norm() <= 1e-9 * a, "{a}: {back}");
        }
    }
}
