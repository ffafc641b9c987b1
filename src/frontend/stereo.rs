//! Stereo matching along the epipolar curve of the current calibration estimate.
//!
//! The ray through a pixel of one camera, at inverse depth ρ from 0 (infinity) to
//! 1/min_depth, projects through the other camera's model (with its distortion) onto a
//! curve. The curve is sampled at three inverse depths and interpolated as v(u) (a
//! horizontal rig, conventions.md: the curve runs along u); SAD is scored over a band
//! of ± `band` rows about it, refined to sub-pixel, and checked by matching back from the
//! right image to the left along the reverse curve (left-right consistency).

use super::image::{PATCH_LEN, Padded};
use super::sad::{Best, CostMap, LANES, MAX_COLS, Wide, sad16_rows};
use super::subpixel::Refiner;
use crate::calib::StereoCalibration;
use crate::camera::{CameraModel, RadialCamera};
use nalgebra::{Matrix3, Vector2, Vector3};

/// Rows (±) the stereo discontinuity check searches about a neighbour's expected match.
/// Measured on the replica (frontend_sim, 12 epochs): the match's row only costs a third
/// but lets 4.27 % outlier rows through against 3.97 % with ±1 rows.
pub const STEREO_EDGE_ROWS: i32 = 1;

/// Why a stereo match was not made.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum StereoReject {
    /// The epipolar curve leaves the image or the model's valid region.
    NoCurve,
    /// Best SAD above the limit (occlusion, different surface).
    Cost,
    /// A second, distinct candidate almost as good (repetitive or edge texture).
    Ambiguous,
    /// Matching back from the right image lands elsewhere.
    LeftRight,
    /// Sub-pixel refinement did not converge.
    Refine,
    /// The patch straddles a depth discontinuity ([`neighbours_consistent`]).
    Discontinuity,
}

/// Thresholds of one match.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MatchLimits {
    /// Largest accepted mean absolute difference over the 11×11 patch (grey levels).
    pub max_mean_sad: f64,
    /// Accept only if best < ratio · runner-up.
    pub uniqueness: f64,
}

impl MatchLimits {
    pub fn check(&self, b: &Best) -> Result<(), StereoReject> {
        if b.cost as f64 > self.max_mean_sad * super::image::PATCH_LEN as f64 {
            return Err(StereoReject::Cost);
        }
        if b.cost as f64 >= self.uniqueness * b.runner_up as f64 {
            return Err(StereoReject::Ambiguous);
        }
        Ok(())
    }
}

/// The epipolar curve as three samples (ρ = 0, ρ_max/2, ρ_max).
#[derive(Clone, Copy, Debug)]
struct Curve {
    u: [f64; 3],
    v: [f64; 3],
}

impl Curve {
    /// Pixels in `to` of the ray through `pixel` of `from`: x_to ∝ C·(a − ρ·o), with C the
    /// rotation from→to and o the `to` centre in the `from` frame.
    fn new(
        from: &RadialCamera,
        to: &RadialCamera,
        c: &Matrix3<f64>,
        o: &Vector3<f64>,
        pixel: [f64; 2],
        rho_max: f64,
    ) -> Option<Curve> {
        let a = from
            .unproject_ray(&Vector2::new(pixel[0], pixel[1]))
            .normalize();
        // the nearest depths may look past the model's valid region (an image edge with a
        // strong k1): the curve then ends nearer to infinity rather than not at all
        let mut rho = rho_max;
        for _ in 0..4 {
            let at = |i: usize| c * (a - o * (rho * i as f64 / 2.0));
            // two of the three projections interleaved (each is a chain of divisions)
            let [p0, p1] = to.project_point_pair(&at(0), to, &at(1));
            match (p0, p1, to.project_point(&at(2))) {
                (Some(p0), Some(p1), Some(p2)) => {
                    let (p0, p1, p2) = (p0.0, p1.0, p2.0);
                    return Some(Curve {
                        u: [p0.x, p1.x, p2.x],
                        v: [p0.y, p1.y, p2.y],
                    });
                }
                (None, ..) => return None,
                _ => rho /= 2.0,
            }
        }
        None
    }

    /// v on the curve at u (quadratic through the samples; constant if they coincide).
    fn v_at(&self, u: f64) -> f64 {
        let (x, y) = (&self.u, &self.v);
        if (x[2] - x[0]).abs() < 1.0 || (x[1] - x[0]).abs() < 0.25 || (x[2] - x[1]).abs() < 0.25 {
            return y[1];
        }
        let l0 = (u - x[1]) * (u - x[2]) / ((x[0] - x[1]) * (x[0] - x[2]));
        let l1 = (u - x[0]) * (u - x[2]) / ((x[1] - x[0]) * (x[1] - x[2]));
        let l2 = (u - x[0]) * (u - x[1]) / ((x[2] - x[0]) * (x[2] - x[1]));
        l0 * y[0] + l1 * y[1] + l2 * y[2]
    }

    /// Integer u range of the curve widened by `band`.
    fn u_span(&self, band: i32) -> (i32, i32) {
        let lo = self.u[0].min(self.u[2]).floor() as i32 - band;
        let hi = self.u[0].max(self.u[2]).ceil() as i32 + band;
        (lo, hi)
    }
}

/// Scores `tpl` along `curve` in `img` and returns the best candidate.
fn search_curve(
    map: &mut CostMap,
    tpl: &Wide,
    img: &Padded,
    curve: &Curve,
    band: i32,
    window: Option<(i32, i32)>,
) -> Option<Best> {
    let (mut ua, mut ub) = curve.u_span(band);
    if let Some((lo, hi)) = window {
        (ua, ub) = (ua.max(lo), ub.min(hi));
    }
    if ua > ub {
        return None;
    }
    // more columns than the map holds (a long focal length, a wide baseline): keep the
    // end towards infinity (u[0]), where most of a road scene's points are, not the
    // nearest depths (the map clips its far end)
    let cols = MAX_COLS as i32;
    if ub - ua + 1 > cols {
        if curve.u[0] >= curve.u[2] {
            ua = ub - cols + 1;
        } else {
            ub = ua + cols - 1;
        }
    }
    let v_of = |u: i32| curve.v_at(u as f64);
    let (mut vlo, mut vhi) = (f64::INFINITY, f64::NEG_INFINITY);
    for u in [ua, (ua + ub) / 2, ub] {
        vlo = vlo.min(v_of(u));
        vhi = vhi.max(v_of(u));
    }
    if !(vlo.is_finite() && vhi.is_finite()) {
        return None;
    }
    let y0 = vlo.floor() as i32 - band;
    let rows = (vhi.ceil() as i32 + band - y0 + 1) as usize;
    map.reset(ua, y0, (ub - ua + 1) as usize, rows);
    let (ua, ub) = map.x_range();
    let mut xs = ua;
    while xs < ub {
        let xe = (xs + LANES as i32).min(ub);
        let (va, vb, vm) = (v_of(xs), v_of(xe - 1), v_of((xs + xe) / 2));
        let lo = va.min(vb).min(vm).round() as i32 - band;
        let hi = va.max(vb).max(vm).round() as i32 + band;
        map.score_rows(tpl, img, xs, xe, lo, hi);
        xs = xe;
    }
    map.best()
}

/// Epipolar matcher of left pixels into the right image.
#[derive(Clone, Debug)]
pub struct StereoMatcher {
    map: CostMap,
    wide: Wide,
    refiner: Refiner,
}

/// A stereo match: the right pixel of a left pixel.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StereoMatch {
    pub right: [f64; 2],
    pub cost: u16,
}

impl Default for StereoMatcher {
    fn default() -> Self {
        StereoMatcher {
            map: CostMap::default(),
            wide: Wide::default(),
            refiner: Refiner::default(),
        }
    }
}

impl StereoMatcher {
    /// Matches the left pixel `pixel` (sub-pixel; its patch is the one centred on the
    /// nearest integer pixel, and the match carries the same fractional offset). With
    /// `expected` (a predicted right pixel), only ± `window` px of the curve about it are
    /// searched, and the check back only as far about the left pixel.
    pub fn match_left(
        &mut self,
        left: &Padded,
        right: &Padded,
        q: &StereoSearch<'_>,
        pixel: [f64; 2],
        expected: Option<[f64; 2]>,
    ) -> Result<StereoMatch, StereoReject> {
        let (cal, limits) = (q.calib, &q.limits);
        let (lx, ly) = (pixel[0].round() as i32, pixel[1].round() as i32);
        if !left.patch_inside(lx, ly) {
            return Err(StereoReject::NoCurve);
        }
        let (ox, oy) = (pixel[0] - lx as f64, pixel[1] - ly as f64);
        let around = |u: f64| {
            let c = u.round() as i32;
            (c - q.window, c + q.window)
        };
        self.wide.load(left, lx, ly);
        let c_lr = cal.rot_rl.transpose();
        let centre = [lx as f64, ly as f64];
        let fwd = Curve::new(
            &cal.left,
            &cal.right,
            &c_lr,
            &cal.baseline,
            centre,
            q.rho_max,
        )
        .ok_or(StereoReject::NoCurve)?;
        let window = expected.map(|e| around(e[0] - ox));
        let best = search_curve(&mut self.map, &self.wide, right, &fwd, q.band, window)
            .ok_or(StereoReject::NoCurve)?;
        limits.check(&best)?;

        // left-right consistency: the right patch, searched along its own curve in the left
        self.wide.load(right, best.x, best.y);
        let o_left_in_right = -(c_lr * cal.baseline);
        let found = [best.x as f64, best.y as f64];
        let rev = Curve::new(
            &cal.right,
            &cal.left,
            &cal.rot_rl,
            &o_left_in_right,
            found,
            q.rho_max,
        )
        .ok_or(StereoReject::NoCurve)?;
        let window = expected.map(|_| around(lx as f64));
        let back = search_curve(&mut self.map, &self.wide, left, &rev, q.band, window)
            .ok_or(StereoReject::LeftRight)?;
        if (back.x - lx).abs() > 1 || (back.y - ly).abs() > 1 || limits.check(&back).is_err() {
            return Err(StereoReject::LeftRight);
        }

        if let Some((offset, tol, mean)) = q.edge {
            if !neighbours_consistent(
                left,
                right,
                (lx, ly),
                (best.x, best.y),
                offset,
                tol,
                mean * PATCH_LEN as f64,
                STEREO_EDGE_ROWS,
                &mut self.wide,
            ) {
                return Err(StereoReject::Discontinuity);
            }
        }
        let r = self
            .refiner
            .refine(left, lx, ly, right, best.x, best.y)
            .ok_or(StereoReject::Refine)?;
        Ok(StereoMatch {
            right: [r[0] + ox, r[1] + oy],
            cost: best.cost,
        })
    }
}

/// What one stereo search needs besides the images.
#[derive(Clone, Copy, Debug)]
pub struct StereoSearch<'a> {
    pub calib: &'a StereoCalibration,
    /// 1 / nearest depth searched (per baseline unit).
    pub rho_max: f64,
    /// Rows searched either side of the epipolar curve.
    pub band: i32,
    /// Half-width (px) of the stretch of curve searched about an expected match.
    pub window: i32,
    pub limits: MatchLimits,
    /// The depth-discontinuity check (offset px, tolerance px, largest mean SAD of a
    /// neighbour), if any.
    pub edge: Option<(i32, i32, f64)>,
}

/// Depth-discontinuity check of a match of the integer pixel (ax, ay) of `a` at the
/// integer pixel (bx, by) of `b`: the patches `offset` px left and right of (ax, ay)
/// (and above and below it) must match best, over ±7 px horizontally and ±1 row about
/// the same displacement, within `tol` px of it. A patch that straddles an occlusion
/// edge follows the foreground on one side and the background on the other, so its
/// halves move differently (in stereo: different disparities; in time: different
/// image motions); one whose best match there costs more than `max_cost` (its own
/// displacement lies beyond the ±7 px searched) fails too. A shifted patch that leaves
/// either image is not checked. `wide` is the caller's template buffer (the matchers'
/// own: no 4 KB zeroing per call).
#[allow(clippy::too_many_arguments)]
pub fn neighbours_consistent(
    a: &Padded,
    b: &Padded,
    (ax, ay): (i32, i32),
    (bx, by): (i32, i32),
    offset: i32,
    tol: i32,
    max_cost: f64,
    rows: i32,
    wide: &mut Wide,
) -> bool {
    let half = (LANES / 2) as i32;
    // offset < 0: the horizontal neighbours only (half the cost)
    let shifts = [(-offset, 0), (offset, 0), (0, -offset), (0, offset)];
    let (offset, shifts) = if offset < 0 {
        (-offset, &[(offset, 0), (-offset, 0)][..])
    } else {
        (offset, &shifts[..])
    };
    let _ = offset;
    for &(sx, sy) in shifts {
        let (px, py) = (ax + sx, ay + sy);
        let (qx, qy) = (bx + sx, by + sy);
        if !a.patch_inside(px, py)
            || !b.patch_inside(qx - half, qy - 1)
            || !b.patch_inside(qx + half - 1, qy + 1)
        {
            continue;
        }
        wide.load(a, px, py);
        let (mut best, mut bdx) = (u16::MAX, 0i32);
        // the first strict minimum in row-major order: a row's own minimum (a vector
        // reduction), located only when it improves on the rows before
        sad16_rows(wide, b, qx - half, qy - rows, qy + rows, |_, out| {
            let m = out.iter().copied().fold(u16::MAX, u16::min);
            if m < best {
                let at = (0..LANES).fold(0u32, |a, i| a | ((out[i] == m) as u32) << i);
                best = m;
                bdx = at.trailing_zeros() as i32 - half;
            }
        });
        if bdx.abs() > tol || best as f64 > max_cost {
            return false;
        }
    }
    true
}
