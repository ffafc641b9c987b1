//! Small SO(3) helpers on plain nalgebra matrices (right perturbation: C = Ĉ·Exp(δθ)).

use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};

pub fn skew(v: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}

pub fn exp(v: &Vector3<f64>) -> Matrix3<f64> {
    Rotation3::new(*v).into_inner()
}

/// Rotation vector of a rotation matrix (assumed orthonormal).
pub fn log(c: &Matrix3<f64>) -> Vector3<f64> {
    Rotation3::from_matrix_unchecked(*c).scaled_axis()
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

/// Re-orthonormalise after many small updates.
pub fn orthonormalize(c: &Matrix3<f64>) -> Matrix3<f64> {
    exp(&log(c))
}
