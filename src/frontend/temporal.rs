//! Temporal matching: each feature of the previous left image is predicted into the
//! current one from the camera motion between the exposures and its stereo depth
//! (Veth et al. 2006), searched over a small window about the prediction, and refined.

use super::RelativeMotion;
use super::image::{PATCH_LEN, Padded};
use super::sad::{CostMap, Wide};
use super::stereo::{MatchLimits, StereoReject, neighbours_consistent};
use super::subpixel::Refiner;
use crate::calib::StereoCalibration;
use crate::camera::CameraModel;
use nalgebra::Vector3;

/// A feature of one epoch: its measured left and right pixels (what its rows carry for
/// that epoch) and where it is, as a unit left-camera ray and inverse depth.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Feature {
    pub id: u64,
    pub left: [f64; 2],
    pub right: [f64; 2],
    pub ray: Vector3<f64>,
    pub rho: f64,
}

/// Where `f`'s left and right pixels should be now: `None` without a motion (then the
/// search is centred on the old pixels) or when the point leaves the model's region.
pub fn predict(cal: &StereoCalibration, m: &RelativeMotion, f: &Feature) -> Option<[[f64; 2]; 2]> {
    // x_k ∝ R·a + ρ·t: the homogeneous form keeps points at infinity (ρ = 0) finite
    let x = m.rot * f.ray + m.trans * f.rho;
    let xr = cal.rot_rl.transpose() * (x - cal.baseline * f.rho);
    let [l, r] = cal.left.project_point_pair(&x, &cal.right, &xr);
    let ((l, _), (r, _)) = (l?, r?);
    Some([[l.x, l.y], [r.x, r.y]])
}

/// Temporal matcher of the previous left image into the current one.
#[derive(Clone, Debug)]
pub struct TemporalMatcher {
    map: CostMap,
    wide: Wide,
    refiner: Refiner,
}

impl Default for TemporalMatcher {
    fn default() -> Self {
        TemporalMatcher {
            map: CostMap::default(),
            wide: Wide::default(),
            refiner: Refiner::default(),
        }
    }
}

impl TemporalMatcher {
    /// The current left pixel of `f` (whose left pixel was measured in `prev`), searched
    /// within ± `radius` px of `predicted`.
    pub fn track(
        &mut self,
        prev: &Padded,
        cur: &Padded,
        f: &Feature,
        predicted: [f64; 2],
        radius: i32,
        limits: &MatchLimits,
        edge: Option<(i32, i32, f64)>,
    ) -> Result<[f64; 2], StereoReject> {
        let (tx, ty) = (f.left[0].round() as i32, f.left[1].round() as i32);
        if !prev.patch_inside(tx, ty) {
            return Err(StereoReject::NoCurve);
        }
        let (ox, oy) = (f.left[0] - tx as f64, f.left[1] - ty as f64);
        // the patch centre moves like the feature point: search for it
        let (cx, cy) = (
            (predicted[0] - ox).round() as i32,
            (predicted[1] - oy).round() as i32,
        );
        self.wide.load(prev, tx, ty);
        let side = (2 * radius + 1) as usize;
        self.map.reset(cx - radius, cy - radius, side, side);
        self.map.score_rows(
            &self.wide,
            cur,
            cx - radius,
            cx + radius + 1,
            cy - radius,
            cy + radius,
        );
        let best = self.map.best().ok_or(StereoReject::NoCurve)?;
        limits.check(&best)?;
        if let Some((offset, tol, mean)) = edge {
            if !neighbours_consistent(
                prev,
                cur,
                (tx, ty),
                (best.x, best.y),
                offset,
                tol,
                mean * PATCH_LEN as f64,
                1,
                &mut self.wide,
            ) {
                return Err(StereoReject::Discontinuity);
            }
        }
        let p = self
            .refiner
            .refine(prev, tx, ty, cur, best.x, best.y)
            .ok_or(StereoReject::Refine)?;
        Ok([p[0] + ox, p[1] + oy])
    }
}
