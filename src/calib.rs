//! The calibration quantities of step 1 (stereo) and step 2 (system), as values.

use crate::camera::{CameraModel, RadialCamera, RadialParams};
use crate::so3;
use nalgebra::{Matrix3, Vector2, Vector3};

/// Step 1: both cameras, the baseline (right centre in the left frame, datum units: x is
/// held at its nominal) and the right-to-left rotation C_cR^cL.
#[derive(Clone, Debug)]
pub struct StereoCalibration<C: CameraModel = RadialCamera> {
    pub left: C,
    pub right: C,
    pub baseline: Vector3<f64>,
    pub rot_rl: Matrix3<f64>,
}

/// Step 2: lever arm la_L^b (m), bore-sight C_c^b, scale s_c (metres per datum unit).
#[derive(Clone, Debug)]
pub struct SystemCalibration {
    pub lever_arm: Vector3<f64>,
    pub rot_cb: Matrix3<f64>,
    pub scale: f64,
}

/// Nominal intrinsics of one camera (from dataset.toml or the configuration).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Nominal {
    pub f0: f64,
    pub cx0: f64,
    pub cy0: f64,
}

impl Nominal {
    pub fn camera(&self) -> RadialCamera {
        RadialCamera::nominal(self.f0, self.cx0, self.cy0)
    }
}

/// The paper's simulation truth (Tables 3–5) in this project's conventions.
///
/// The paper's camera frame has z pointing backwards and the baseline along y; with
/// x_ours = y_paper, y_ours = x_paper, z_ours = −z_paper (a proper rotation):
/// - intrinsics carry over unchanged (its image x is our u): left df −2, dcx 2.5,
///   dcy −3; right df 2, dcx −2, dcy 1; k1 5e−7, k2 4e−13, k3 4.5e−19 for both;
/// - baseline (paper x 0.01, y 0.65 free, z "−0.1", a misprint for −0.01 given every
///   estimate in Table 5 is −0.012..−0.013) → ours (0.65, 0.01, −0.01) m. Its z keeps
///   the paper's sign, which the axis map above would turn to +0.01 (as it does the
///   rotation's z): the simulated rig is the paper's mirrored in that one component (a
///   reviewer's parity argument; the paper's own axes are ambiguous, its road test reads
///   x as horizontal). No figure here depends on it: the baseline does not enter the
///   map error, and the paper's SRE2 baseline is mapped alike;
/// - relative rotation angles (paper −0.25°, 0.5°, 0°) → rotation vector
///   (0.5°, −0.25°, 0°), taking the paper's small Euler angles as a rotation vector.
pub fn paper_truth(nominal: Nominal) -> StereoCalibration {
    let k = |df: f64, dcx: f64, dcy: f64| RadialParams {
        f: nominal.f0 + df,
        cx: nominal.cx0 + dcx,
        cy: nominal.cy0 + dcy,
        k1: 5.0e-7,
        k2: 4.0e-13,
        k3: 4.5e-19,
    };
    let cam = |q: RadialParams| RadialCamera::from_params(nominal.f0, nominal.cx0, nominal.cy0, &q);
    StereoCalibration {
        left: cam(k(-2.0, 2.5, -3.0)),
        right: cam(k(2.0, -2.0, 1.0)),
        baseline: Vector3::new(0.65, 0.01, -0.01),
        rot_rl: so3::from_rotvec_deg([0.5, -0.25, 0.0]),
    }
}

/// The paper's own SRE2 estimates (Tables 3–5), mapped like [`paper_truth`].
pub fn paper_sre2(nominal: Nominal) -> StereoCalibration {
    let cam = |df: f64, dcx: f64, dcy: f64, k1: f64, k2: f64, k3: f64| {
        let q = RadialParams {
            f: nominal.f0 + df,
            cx: nominal.cx0 + dcx,
            cy: nominal.cy0 + dcy,
            k1,
            k2,
            k3,
        };
        RadialCamera::from_params(nominal.f0, nominal.cx0, nominal.cy0, &q)
    };
    StereoCalibration {
        left: cam(-2.318, 2.432, -3.061, 5.06e-7, 3.92e-13, 3.72e-18),
        right: cam(2.078, -2.029, 1.233, 5.06e-7, 3.60e-13, 5.82e-18),
        baseline: Vector3::new(0.65, 0.007, -0.012),
        rot_rl: so3::from_rotvec_deg([0.494, -0.260, 0.002]),
    }
}

/// Nominal system truth of the simulator: a forward-looking rig on the roof.
pub fn sim_system_truth() -> SystemCalibration {
    // camera z → body x, camera x → body y, camera y → body z, then a small bore-sight error
    let mount = Matrix3::new(0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0);
    SystemCalibration {
        lever_arm: Vector3::new(-0.06, 0.325, -0.05),
        rot_cb: mount * so3::from_rotvec_deg([0.445, -0.195, -0.4]),
        scale: 0.983,
    }
}

/// The left-camera ray (unit) of a stereo pair and the inverse depth along it (per
/// baseline unit), from the two rays' closest approach; ρ = 0 for rays that do not
/// converge in front (a far point, or noise beyond its parallax).
pub fn ray_and_inverse_depth(
    cal: &StereoCalibration,
    left: [f64; 2],
    right: [f64; 2],
) -> (Vector3<f64>, f64) {
    let a = cal
        .left
        .unproject_ray(&Vector2::new(left[0], left[1]))
        .normalize();
    let r = (cal.rot_rl * cal.right.unproject_ray(&Vector2::new(right[0], right[1]))).normalize();
    let b = &cal.baseline;
    // λ a − μ r = b in least squares, unit a and r
    let c = a.dot(&r);
    let det = 1.0 - c * c;
    if !(det > 1e-12) {
        return (a, 0.0);
    }
    let lambda = (a.dot(b) - c * r.dot(b)) / det;
    let rho = if lambda > 0.0 { 1.0 / lambda } else { 0.0 };
    (a, rho)
}
