//! Epoch-pose initialisation from the epoch's own correspondences: points triangulated
//! from the stereo pair at k−1, then a robust Gauss–Newton on the pose at k against
//! their pixels at k. Only a linearisation point: its result is not a measurement.

use crate::calib::StereoCalibration;
use crate::camera::CameraModel;
use crate::dataset::Row;
use crate::pose::Pose;
use crate::reprojection::{Geometry, triangulate};
use crate::so3::{exp, orthonormalize, skew};
use crate::tracks::MAX_ROWS;
use nalgebra::{Matrix6, Vector2, Vector3, Vector6};

/// Constant-velocity prediction of the pose after `b` given `a` before it.
pub fn predict(a: &Pose, b: &Pose) -> Pose {
    Pose {
        rot: orthonormalize(&(b.rot * (a.rot.transpose() * b.rot))),
        pos: b.pos + (b.pos - a.pos),
    }
}

/// Refine `guess` for the epoch of `rows`, of which at most `max_rows` enter, evenly
/// spaced; `None` when too few points agree. `points` is scratch space for the
/// triangulated points.
pub fn solve_pose<C: CameraModel>(
    cal: &StereoCalibration<C>,
    prev: &Pose,
    guess: &Pose,
    rows: &[Row],
    max_rows: usize,
    sigma: f64,
    points: &mut [Vector3<f64>],
) -> Option<Pose> {
    let geo = Geometry {
        min_parallax: 0.05f64.to_radians(),
        max_rel_sigma: 0.5,
        ..Geometry::default()
    };
    let stride = rows.len().div_ceil(max_rows.max(1)).max(1);
    let rows = || rows.iter().step_by(stride);
    let mut n = 0;
    for r in rows().take(points.len().min(MAX_ROWS)) {
        if let Ok((p, _)) = triangulate(
            cal,
            core::slice::from_ref(prev),
            core::slice::from_ref(&r.prev),
            sigma,
            &geo,
        ) {
            points[n] = p;
        } else {
            points[n] = Vector3::from_element(f64::NAN);
        }
        n += 1;
    }
    let mut pose = *guess;
    // Huber threshold: generous at first (the calibration may still be far off), then
    // set twice from the residuals' own median and held, so that the reweighted
    // iteration converges rather than chase a moving threshold
    let mut huber = 50.0 * sigma;
    let mut norms = [0.0; 2 * MAX_ROWS];
    for iteration in 0..10 {
        let (mut h, mut g, mut used) = ([[0.0; 6]; 6], Vector6::zeros(), 0);
        let rt_pose = pose.rot.transpose();
        let rt = cal.rot_rl.transpose();
        // ∂x_c/∂X is the same for every point: form it once per iteration
        let jx = [-rt_pose, -rt * rt_pose];
        for (r, p) in rows().zip(points[..n].iter()) {
            if !p.x.is_finite() {
                continue;
            }
            let y = rt_pose * (p - pose.pos);
            let xr = rt * (y - cal.baseline);
            // the stereo pair at once (see `project_point_pair`)
            let both = cal.left.project_point_pair(&y, &cal.right, &xr);
            for (cam, (jx, pr)) in jx.iter().zip(both).enumerate() {
                let jth = if cam == 0 { skew(&y) } else { rt * skew(&y) };
                let Some((px, jp)) = pr else {
                    continue;
                };
                let e = Vector2::new(r.cur[2 * cam], r.cur[2 * cam + 1]) - px;
                if !e.iter().all(|x| x.is_finite()) {
                    continue; // a bad pixel must not poison the whole epoch's solve
                }
                let (a, b) = (jp * jth, jp * jx);
                let j: [[f64; 6]; 2] = core::array::from_fn(|k| {
                    core::array::from_fn(|c| if c < 3 { a[(k, c)] } else { b[(k, c - 3)] })
                });
                let en = e.norm();
                let w = if en > huber { huber / en } else { 1.0 };
                norms[used] = en;
                // the upper triangle only: the system is symmetric
                for q in 0..6 {
                    let (x, y) = (j[0][q] * w, j[1][q] * w);
                    for p in 0..=q {
                        h[p][q] += j[0][p] * x + j[1][p] * y;
                    }
                    g[q] += x * e.x + y * e.y;
                }
                used += 1;
            }
        }
        let h = Matrix6::from_fn(|p, q| h[p.min(q)][p.max(q)]);
        if used < 20 {
            return None;
        }
        let d = h.cholesky()?.solve(&g);
        if !d.iter().all(|x| x.is_finite()) {
            return None;
        }
        pose.rot = orthonormalize(&(pose.rot * exp(&d.fixed_rows::<3>(0).into())));
        pose.pos += d.fixed_rows::<3>(3);
        if iteration < 2 {
            // 3 × the median |e| is ≈ 3.5σ for inliers at the solution
            let (_, median, _) = norms[..used].select_nth_unstable_by(used / 2, f64::total_cmp);
            huber = (3.0 * *median).clamp(3.0 * sigma, huber);
        }
        // 10⁻⁵ rad moves a pixel by under 0.01 px: far inside what the passes that
        // start from this pose re-linearise (10⁻⁶ took one more iteration of five)
        if d.norm() < 1e-5 {
            break;
        }
    }
    Some(pose)
}
