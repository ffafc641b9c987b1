//! Epoch poses of the left camera in the free network n'.

use crate::calib::StereoCalibration;
use crate::camera::CameraModel;
use nalgebra::{Matrix3, Vector3};

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pose {
    /// C_c^n': left camera to n'.
    pub rot: Matrix3<f64>,
    /// X_L in n' (datum units).
    pub pos: Vector3<f64>,
}

impl Pose {
    pub fn identity() -> Pose {
        Pose {
            rot: Matrix3::identity(),
            pos: Vector3::zeros(),
        }
    }
}

/// One camera's view at one epoch: orientation and centre in n'.
#[derive(Clone, Copy, Debug)]
pub struct View {
    pub rot: Matrix3<f64>,
    pub centre: Vector3<f64>,
}

pub fn left_view(p: &Pose) -> View {
    View {
        rot: p.rot,
        centre: p.pos,
    }
}

pub fn right_view<C: CameraModel>(p: &Pose, cal: &StereoCalibration<C>) -> View {
    View {
        rot: p.rot * cal.rot_rl,
        centre: p.pos + p.rot * cal.baseline,
    }
}
