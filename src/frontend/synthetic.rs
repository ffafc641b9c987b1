//! A synthetic stereo scene with exact truth, for the front end's tests and bench: a
//! plane textured with smooth value noise, rendered through the calibration's camera
//! models (distortion included) by tracing each observed pixel's ray to the plane.

use crate::calib::StereoCalibration;
use crate::camera::{CameraModel, RadialCamera};
use crate::capture::FrameBuf;
use crate::pose::{Pose, View, left_view, right_view};
use nalgebra::{Vector2, Vector3};

/// Smooth value noise: two octaves of hashed lattice values, C¹ (cubic Hermite) between
/// lattice points; grey levels about 40..215.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Texture {
    pub seed: u64,
    /// Lattice spacing of the coarse octave (world units).
    pub cell: f64,
}

impl Texture {
    pub fn value(&self, x: f64, y: f64) -> f64 {
        let coarse = self.octave(x / self.cell, y / self.cell, self.seed);
        let fine = self.octave(
            x / (0.4 * self.cell),
            y / (0.4 * self.cell),
            self.seed ^ 0x9e37,
        );
        128.0 + 60.0 * coarse + 35.0 * fine
    }

    /// Noise in [−1, 1] at lattice coordinates (x, y).
    fn octave(&self, x: f64, y: f64, seed: u64) -> f64 {
        let (fx, fy) = (x.floor(), y.floor());
        let (ix, iy) = (fx as i64, fy as i64);
        let s = |t: f64| t * t * (3.0 - 2.0 * t);
        let (ax, ay) = (s(x - fx), s(y - fy));
        let v = |dx: i64, dy: i64| lattice(ix + dx, iy + dy, seed);
        let top = v(0, 0) * (1.0 - ax) + v(1, 0) * ax;
        let bottom = v(0, 1) * (1.0 - ax) + v(1, 1) * ax;
        top * (1.0 - ay) + bottom * ay
    }
}

fn lattice(x: i64, y: i64, seed: u64) -> f64 {
    let mut h = (x as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
        ^ (y as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F)
        ^ seed.wrapping_mul(0x1656_67B1_9E37_79F9);
    h ^= h >> 31;
    h = h.wrapping_mul(0xBF58_476D_1CE4_E5B9);
    h ^= h >> 29;
    (h >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
}

/// The plane z = `depth` of the world frame (the left camera frame of the reference
/// pose), textured.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PlaneScene {
    pub texture: Texture,
    pub depth: f64,
}

impl PlaneScene {
    /// The world point an observed pixel of `cam` at `view` sees.
    pub fn surface_point(
        &self,
        cam: &RadialCamera,
        view: &View,
        pixel: [f64; 2],
    ) -> Option<Vector3<f64>> {
        let d = view.rot * cam.unproject(&Vector2::new(pixel[0], pixel[1])).ray;
        let t = (self.depth - view.centre.z) / d.z;
        (t > 0.0 && t.is_finite()).then(|| view.centre + d * t)
    }

    /// The observed pixel of a world point.
    pub fn project(cam: &RadialCamera, view: &View, x: &Vector3<f64>) -> Option<[f64; 2]> {
        let p = cam
            .project(&(view.rot.transpose() * (x - view.centre)))?
            .pixel;
        Some([p.x, p.y])
    }

    /// Renders one camera into `out` (its size is kept), 3×3 samples per pixel.
    pub fn render(&self, cam: &RadialCamera, view: &View, out: &mut FrameBuf) {
        const S: usize = 3;
        let w = out.width as usize;
        for (i, px) in out.data.iter_mut().enumerate() {
            let (u, v) = ((i % w) as f64, (i / w) as f64);
            let mut sum = 0.0;
            for a in 0..S {
                for b in 0..S {
                    let o = |k: usize| (k as f64 + 0.5) / S as f64 - 0.5;
                    sum += self
                        .surface_point(cam, view, [u + o(b), v + o(a)])
                        .map_or(0.0, |x| self.texture.value(x.x, x.y));
                }
            }
            *px = (sum / (S * S) as f64).round().clamp(0.0, 255.0) as u8;
        }
    }

    /// Renders the left and right images of the rig at the left-camera pose `pose`.
    pub fn render_stereo(
        &self,
        cal: &StereoCalibration,
        pose: &Pose,
        left: &mut FrameBuf,
        right: &mut FrameBuf,
    ) {
        self.render(&cal.left, &left_view(pose), left);
        self.render(&cal.right, &right_view(pose, cal), right);
    }
}
