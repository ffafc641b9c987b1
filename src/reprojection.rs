//! `full` mode: the landmark-free track factor. The point is triangulated from its rays
//! at the current estimate, its reprojection residuals are formed in pixels (so the
//! noise stays Gaussian), and the point is projected out with the left null space of
//! its Jacobian (as in MSCKF): 4m − 3 whitened rows for a track over m epochs.

use crate::calib::StereoCalibration;
use crate::camera::{CameraModel, NI};
use crate::layout::{BASELINE, CALIB, CALIB_DIM, LEFT, N, NA, POSE_DIM, RIGHT, ROT_RL, WINDOW};
use crate::pose::{Pose, View, left_view, right_view};
use crate::so3::skew;
use crate::srif::{Block, Gram, MAX_ROWS, dot};
use nalgebra::{Matrix3, SMatrix, Vector2, Vector3};

/// Why a measurement was not used.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Reject {
    /// Rays too close to parallel to fix the point.
    Parallax,
    /// A depth negative or outside the plausible range.
    Depth,
    /// The point is poorly determined or the solve failed (non-finite, singular).
    Triangulation,
    /// Whitened residual beyond the χ² gate.
    Gate,
}

/// Geometric acceptance limits (datum units, radians).
#[derive(Clone, Copy, Debug)]
pub struct Geometry {
    pub min_parallax: f64,
    pub min_depth: f64,
    pub max_depth: f64,
    /// Largest point 1σ allowed, relative to its range.
    pub max_rel_sigma: f64,
}

impl Default for Geometry {
    fn default() -> Self {
        Geometry {
            min_parallax: 0.2f64.to_radians(),
            min_depth: 1.0,
            max_depth: 200.0,
            max_rel_sigma: 0.05,
        }
    }
}

/// Where the track's columns are: its first epoch's pose block (the others follow
/// contiguously) and the calibration block. `fixed[j]` marks the datum pose.
#[derive(Clone, Copy, Debug)]
pub struct Columns<'a> {
    pub pose0: usize,
    pub fixed: &'a [bool],
}

/// The 2m views of a track: left then right camera of each epoch.
fn views<C: CameraModel>(cal: &StereoCalibration<C>, poses: &[Pose], j: usize) -> [View; 2] {
    [left_view(&poses[j]), right_view(&poses[j], cal)]
}

fn pixel(obs: &[f64; 4], cam: usize) -> Vector2<f64> {
    Vector2::new(obs[2 * cam], obs[2 * cam + 1])
}

fn camera<C: CameraModel>(cal: &StereoCalibration<C>, cam: usize) -> &C {
    if cam == 0 { &cal.left } else { &cal.right }
}

/// Cholesky factor L (lower, row by row: l00, l10, l11, l20, l21, l22) of a symmetric
/// 3 × 3 matrix; `None` unless positive definite. Triangulation factors one per
/// iteration and track: in closed form, not through the general routine.
#[inline(always)]
fn cholesky3(a: &Matrix3<f64>) -> Option<[f64; 6]> {
    let l00 = a[(0, 0)].sqrt();
    let l10 = a[(1, 0)] / l00;
    let l20 = a[(2, 0)] / l00;
    let d1 = a[(1, 1)] - l10 * l10;
    let l11 = d1.sqrt();
    let l21 = (a[(2, 1)] - l20 * l10) / l11;
    let d2 = a[(2, 2)] - l20 * l20 - l21 * l21;
    let l22 = d2.sqrt();
    (a[(0, 0)] > 0.0 && d1 > 0.0 && d2 > 0.0).then_some([l00, l10, l11, l20, l21, l22])
}

/// x with L·Lᵀ·x = b for the factor of [`cholesky3`].
#[inline(always)]
fn solve3(l: &[f64; 6], b: &Vector3<f64>) -> Vector3<f64> {
    let [l00, l10, l11, l20, l21, l22] = *l;
    let y0 = b.x / l00;
    let y1 = (b.y - l10 * y0) / l11;
    let y2 = (b.z - l20 * y0 - l21 * y1) / l22;
    let x2 = y2 / l22;
    let x1 = (y1 - l21 * x2) / l11;
    let x0 = (y0 - l10 * x1 - l20 * x2) / l00;
    Vector3::new(x0, x1, x2)
}

/// tr((L·Lᵀ)⁻¹) = ‖L⁻¹‖²_F for the factor of [`cholesky3`].
#[inline(always)]
fn inverse_trace3(l: &[f64; 6]) -> f64 {
    let [l00, l10, l11, l20, l21, l22] = *l;
    let (i00, i11, i22) = (1.0 / l00, 1.0 / l11, 1.0 / l22);
    let i10 = -l10 * i00 * i11;
    let i21 = -l21 * i11 * i22;
    let i20 = -(l20 * i00 + l21 * i10) * i22;
    i00 * i00 + i11 * i11 + i22 * i22 + i10 * i10 + i21 * i21 + i20 * i20
}

/// Relative step (to the point's range from its first camera) at which triangulation
/// stops.
const TRIANGULATION_TOL: f64 = 1e-2;

/// The linear midpoint of a track's rays: the point nearest to all of them, the start of
/// triangulation. Refused when no two rays are far enough apart to fix a point.
pub fn midpoint<C: CameraModel>(
    cal: &StereoCalibration<C>,
    poses: &[Pose],
    obs: &[[f64; 4]],
    geo: &Geometry,
) -> Result<Vector3<f64>, Reject> {
    let (mut a, mut b) = (Matrix3::zeros(), Vector3::zeros());
    let mut dirs = [Vector3::zeros(); MAX_ROWS / 2];
    let mut nd = 0;
    for (j, o) in obs.iter().enumerate() {
        for (cam, v) in views(cal, poses, j).iter().enumerate() {
            let d = (v.rot * camera(cal, cam).unproject_ray(&pixel(o, cam))).normalize();
            // the midpoint's normal equations
            let p = Matrix3::identity() - d * d.transpose();
            a += p;
            b += p * v.centre;
            dirs[nd] = d;
            nd += 1;
        }
    }
    // one pair of rays wide enough apart suffices (the first, the stereo pair of the
    // first epoch, mostly is): stop at it rather than take the widest
    let cos_min = geo.min_parallax.cos();
    let wide = (0..nd).any(|i| (i + 1..nd).any(|k| dirs[i].dot(&dirs[k]) < cos_min));
    if !wide {
        return Err(Reject::Parallax);
    }
    Ok(solve3(&cholesky3(&a).ok_or(Reject::Triangulation)?, &b))
}

/// Triangulated point (n') and its reprojection χ² (whitened with `sigma` px):
/// Gauss–Newton on the pixel residuals from the [`midpoint`].
pub fn triangulate<C: CameraModel>(
    cal: &StereoCalibration<C>,
    poses: &[Pose],
    obs: &[[f64; 4]],
    sigma: f64,
    geo: &Geometry,
) -> Result<(Vector3<f64>, f64), Reject> {
    let mut point = midpoint(cal, poses, obs, geo)?;
    // each iteration below revisits every view: form them once
    let none = View {
        rot: Matrix3::zeros(),
        centre: Vector3::zeros(),
    };
    let mut all = [[none; 2]; MAX_ROWS / 4];
    for (j, v) in all.iter_mut().enumerate().take(obs.len()) {
        *v = views(cal, poses, j);
    }
    let all = &all[..obs.len()];
    let mut chi2 = 0.0;
    for iter in 0..8 {
        let (mut h, mut g) = (Matrix3::zeros(), Vector3::zeros());
        chi2 = 0.0;
        let in_range = |x: &Vector3<f64>| x.z > geo.min_depth && x.z < geo.max_depth;
        for (o, vs) in obs.iter().zip(all) {
            let xc = vs.map(|v| v.rot.transpose() * (point - v.centre));
            if !in_range(&xc[0]) {
                return Err(Reject::Depth);
            }
            // both views at once; the right one's is looked at after its depth check
            let both = cal.left.project_point_pair(&xc[0], &cal.right, &xc[1]);
            for (cam, (v, pr)) in vs.iter().zip(both).enumerate() {
                if cam == 1 && !in_range(&xc[1]) {
                    return Err(Reject::Depth);
                }
                let (px, jp) = pr.ok_or(Reject::Triangulation)?;
                let jp = jp * v.rot.transpose();
                let e = pixel(o, cam) - px;
                h += jp.transpose() * jp;
                g += jp.transpose() * e;
                chi2 += e.norm_squared();
            }
        }
        let hc = cholesky3(&h).ok_or(Reject::Triangulation)?;
        let range = (point - poses[0].pos).norm();
        if iter == 0 || iter == 7 {
            // poorly determined point: its largest 1σ against its range
            // the trace bounds the largest eigenvalue: cheap and conservative
            let worst = (inverse_trace3(&hc) * sigma * sigma).sqrt();
            if !(worst < geo.max_rel_sigma * range) {
                return Err(Reject::Triangulation);
            }
        }
        let step = solve3(&hc, &g);
        point += step;
        if !point.iter().all(|x| x.is_finite()) {
            return Err(Reject::Triangulation);
        }
        // converged: a step this small leaves an error far below it (Gauss–Newton on a
        // well-determined point: about step²/range, 10⁻⁶ of the range), so no further
        // pass over the views to confirm it; the χ² at the new point is the model's,
        // χ² − gᵀ·step (H·step = g). What is left hardly matters downstream: the track's
        // rows are projected onto the left null space of the point's Jacobian, which
        // removes a point error to first order.
        if step.norm() < TRIANGULATION_TOL * range {
            chi2 -= g.dot(&step);
            break;
        }
    }
    Ok((point, chi2 / (sigma * sigma)))
}

/// Raw (not yet projected) rows of a track at a given point: for each view, the pixel
/// residual e = z − π(x, P) in rows [H_x | e] of `block` (cost ‖H_x·δ − e‖²) and H_P
/// in `hp`. Returns the number of rows (4m).
pub fn residuals<C: CameraModel>(
    cal: &StereoCalibration<C>,
    poses: &[Pose],
    obs: &[[f64; 4]],
    point: &Vector3<f64>,
    cols: &Columns,
    block: &mut Block,
    hp: &mut SMatrix<f64, MAX_ROWS, 3>,
) -> Result<usize, Reject> {
    let rows = 4 * obs.len();
    block.rows_mut(0, rows).fill(0.0);
    for (j, o) in obs.iter().enumerate() {
        let pc = cols.pose0 + j * POSE_DIM;
        let y = poses[j].rot.transpose() * (point - poses[j].pos);
        for cam in 0..2 {
            let row = 4 * j + 2 * cam;
            let (xc, dxc_dth, dxc_dx, dxc_dp) = if cam == 0 {
                (
                    y,
                    skew(&y),
                    -poses[j].rot.transpose(),
                    poses[j].rot.transpose(),
                )
            } else {
                let rt = cal.rot_rl.transpose();
                (
                    rt * (y - cal.baseline),
                    rt * skew(&y),
                    -rt * poses[j].rot.transpose(),
                    rt * poses[j].rot.transpose(),
                )
            };
            let pr = camera(cal, cam).project(&xc).ok_or(Reject::Depth)?;
            let e = pixel(o, cam) - pr.pixel;
            let jp = pr.d_point;
            if !cols.fixed[j] {
                block
                    .fixed_view_mut::<2, 3>(row, pc)
                    .copy_from(&(jp * dxc_dth));
                block
                    .fixed_view_mut::<2, 3>(row, pc + 3)
                    .copy_from(&(jp * dxc_dx));
            }
            let cc = if cam == 0 { LEFT } else { RIGHT };
            block
                .fixed_view_mut::<2, NI>(row, cc)
                .copy_from(&pr.d_param);
            if cam == 1 {
                let rt = cal.rot_rl.transpose();
                let db = -jp * rt;
                block
                    .fixed_view_mut::<2, 2>(row, BASELINE)
                    .copy_from(&db.fixed_columns::<2>(1));
                block
                    .fixed_view_mut::<2, 3>(row, ROT_RL)
                    .copy_from(&(jp * skew(&xc)));
            }
            block[(row, N)] = e.x;
            block[(row + 1, N)] = e.y;
            hp.fixed_view_mut::<2, 3>(row, 0).copy_from(&(jp * dxc_dp));
        }
    }
    Ok(rows)
}

/// Apply the left null space of H_P to rows `0..rows` of `block` (columns `pose0..`
/// onwards, the only non-zero ones), leaving `rows − 3` rows at the top, whitened by
/// 1/σ. Returns the number of rows and their χ².
pub fn project_out(
    block: &mut Block,
    hp: &mut SMatrix<f64, MAX_ROWS, 3>,
    rows: usize,
    pose0: usize,
    sigma: f64,
) -> (usize, f64) {
    // The three reflectors that triangularise H_P, kept as full-length vectors.
    let mut v = [[0.0; MAX_ROWS]; 3];
    let mut beta = [0.0; 3];
    for c in 0..3 {
        let norm2 = dot(
            &hp.column(c).as_slice()[c..rows],
            &hp.column(c).as_slice()[c..rows],
        );
        let a = hp[(c, c)];
        let alpha = if a > 0.0 { -norm2.sqrt() } else { norm2.sqrt() };
        let vnorm2 = norm2 - a * a + (a - alpha) * (a - alpha);
        if vnorm2 == 0.0 {
            continue;
        }
        v[c][c..rows].copy_from_slice(&hp.column(c).as_slice()[c..rows]);
        v[c][c] = a - alpha;
        beta[c] = 2.0 / vnorm2;
        for l in c + 1..3 {
            let col = &mut hp.column_mut(l);
            let col = &mut col.as_mut_slice()[c..rows];
            let s = beta[c] * dot(&v[c][c..rows], col);
            col.iter_mut()
                .zip(&v[c][c..rows])
                .for_each(|(x, vi)| *x -= s * vi);
        }
    }
    // Only the track's pose columns, the calibration and the right-hand side are non-zero.
    let poses = pose0..(pose0 + POSE_DIM * rows / 4).min(CALIB);
    let out = rows - 3;
    let mut chi2 = 0.0;
    for l in poses.chain(CALIB..=N) {
        let col = &mut block.column_mut(l);
        let col = &mut col.as_mut_slice()[..rows];
        for c in 0..3 {
            let s = beta[c] * dot(&v[c][c..rows], &col[c..]);
            col[c..]
                .iter_mut()
                .zip(&v[c][c..rows])
                .for_each(|(x, vi)| *x -= s * vi);
        }
        col.copy_within(3..rows, 0);
        col[..out].iter_mut().for_each(|x| *x /= sigma);
        if l == N {
            chi2 = dot(&col[..out], &col[..out]);
        }
    }
    (out, chi2)
}

/// Columns from the right camera's intrinsics to the right-hand side: a right view's
/// rows touch all of them (intrinsics, baseline, stereo rotation, residual) and nothing
/// else of the calibration.
const RIGHT_COLS: usize = NA - RIGHT;
const _: () = assert!(
    RIGHT == LEFT + NI && BASELINE == RIGHT + NI && ROT_RL == BASELINE + 2 && N == ROT_RL + 3
);

/// `t ± d`: the one place where adding and taking out information differ.
#[inline(always)]
fn acc<const ADD: bool>(t: &mut f64, d: f64) {
    if ADD { *t += d } else { *t -= d }
}

/// One epoch's four whitened rows (the left camera's two, then the right's) by the
/// column blocks they touch, and their point Jacobian (unwhitened): fixed-size blocks, so
/// that their products with each other unroll instead of walking column lists.
#[derive(Clone, Copy)]
struct EpochRows {
    /// Over the epoch's pose (δθ, δX).
    pose: [[f64; POSE_DIM]; 4],
    /// The left rows over the left intrinsics, and their residuals.
    left: [[f64; NI]; 2],
    e: [f64; 2],
    /// The right rows over `RIGHT..NA`.
    right: [[f64; RIGHT_COLS]; 2],
    hp: [[f64; 3]; 4],
}

impl EpochRows {
    const ZERO: EpochRows = EpochRows {
        pose: [[0.0; POSE_DIM]; 4],
        left: [[0.0; NI]; 2],
        e: [0.0; 2],
        right: [[0.0; RIGHT_COLS]; 2],
        hp: [[0.0; 3]; 4],
    };

    /// The rows of both views of `pose` at `point`, whitened by `s` = 1/σ.
    #[inline(always)]
    fn new<C: CameraModel>(
        cal: &StereoCalibration<C>,
        pose: &Pose,
        o: &[f64; 4],
        point: &Vector3<f64>,
        s: f64,
        geo: &Geometry,
    ) -> Result<EpochRows, Reject> {
        let rt_pose = pose.rot.transpose();
        let y = rt_pose * (point - pose.pos);
        let sy = skew(&y);
        let rt = cal.rot_rl.transpose();
        let xr = rt * (y - cal.baseline);
        let in_range = |x: &Vector3<f64>| x.z > geo.min_depth && x.z < geo.max_depth;
        if !(in_range(&y) && in_range(&xr)) {
            return Err(Reject::Depth);
        }
        let [pl, pr] = cal.left.project_pair(&y, &cal.right, &xr);
        let (pl, pr) = (pl.ok_or(Reject::Depth)?, pr.ok_or(Reject::Depth)?);
        let (el, er) = (pixel(o, 0) - pl.pixel, pixel(o, 1) - pr.pixel);
        // the right camera's point Jacobian w.r.t. the left camera frame
        let jr = pr.d_point * rt;
        let (th_l, th_r) = (pl.d_point * sy, jr * sy);
        let (hp_l, hp_r) = (pl.d_point * rt_pose, jr * rt_pose);
        let rot = pr.d_point * skew(&xr);
        let mut r = EpochRows::ZERO;
        for k in 0..2 {
            for c in 0..3 {
                r.pose[k][c] = th_l[(k, c)] * s;
                r.pose[k][c + 3] = -hp_l[(k, c)] * s;
                r.pose[k + 2][c] = th_r[(k, c)] * s;
                r.pose[k + 2][c + 3] = -hp_r[(k, c)] * s;
                r.hp[k][c] = hp_l[(k, c)];
                r.hp[k + 2][c] = hp_r[(k, c)];
            }
            for c in 0..NI {
                r.left[k][c] = pl.d_param[(k, c)] * s;
                r.right[k][c] = pr.d_param[(k, c)] * s;
            }
            let q = &mut r.right[k];
            q[BASELINE - RIGHT] = -jr[(k, 1)] * s;
            q[BASELINE - RIGHT + 1] = -jr[(k, 2)] * s;
            for c in 0..3 {
                q[ROT_RL - RIGHT + c] = rot[(k, c)] * s;
            }
            q[N - RIGHT] = er[k] * s;
            r.e[k] = el[k] * s;
        }
        Ok(r)
    }

    /// Add the rows' Gram matrix blocks that involve the pose (columns from `pc`) to `g`:
    /// the diagonal block whole, not its upper triangle (a loop of fixed length
    /// vectorises; see [`Gram`]), as in [`TrackFactor::add_calib_gram`].
    #[inline(always)]
    fn add_pose_gram<const ADD: bool>(&self, g: &mut [f64], pc: usize) {
        let p = &self.pose;
        for b in 0..POSE_DIM {
            let col = &mut g[(pc + b) * NA + pc..][..POSE_DIM];
            for (a, t) in col.iter_mut().enumerate() {
                acc::<ADD>(
                    t,
                    p[0][a] * p[0][b] + p[1][a] * p[1][b] + p[2][a] * p[2][b] + p[3][a] * p[3][b],
                );
            }
        }
        for c in 0..NI {
            let (x, y) = (self.left[0][c], self.left[1][c]);
            let col = &mut g[(LEFT + c) * NA + pc..][..POSE_DIM];
            for (a, t) in col.iter_mut().enumerate() {
                acc::<ADD>(t, p[0][a] * x + p[1][a] * y);
            }
        }
        for c in 0..RIGHT_COLS {
            let (x, y) = (self.right[0][c], self.right[1][c]);
            let col = &mut g[(RIGHT + c) * NA + pc..][..POSE_DIM];
            for (a, t) in col.iter_mut().enumerate() {
                acc::<ADD>(t, p[2][a] * x + p[3][a] * y);
            }
        }
        let (x, y) = (self.e[0], self.e[1]);
        let col = &mut g[N * NA + pc..][..POSE_DIM];
        for (a, t) in col.iter_mut().enumerate() {
            acc::<ADD>(t, p[0][a] * x + p[1][a] * y);
        }
    }
}

/// A track's information with its point projected out: the Schur complement
/// HₓᵀHₓ − HₓᵀH_P (H_PᵀH_P)⁻¹ H_PᵀHₓ of the whitened rows, which is the Gram matrix of
/// the 4m − 3 rows [`project_out`] leaves (NNᵀ = I − H_P(H_PᵀH_P)⁻¹H_Pᵀ for the left null
/// space N), formed from each epoch's few non-zero blocks instead of dense rows (cost
/// ‖H·δ − e‖² as for [`residuals`]). Formed first, added after: its χ² — that of the
/// point-optimal residual to second order, even at a point triangulated before the
/// state's last step — decides whether it is added at all.
pub struct TrackFactor {
    rows: heapless::Vec<EpochRows, WINDOW>,
    /// W = HᵀH_P·L⁻ᵀ by global column (L the Cholesky factor of H_PᵀH_P; unwhitened
    /// H_P: the projector does not depend on its scale).
    w: [[f64; NA]; 3],
    /// The track's columns as runs of consecutive columns: its free poses, then the
    /// calibration with the right-hand side.
    runs: [(usize, usize); WINDOW + 1],
    nruns: usize,
    /// First column of each epoch's pose, `None` for the datum.
    pose_cols: [Option<usize>; WINDOW],
}

impl Default for TrackFactor {
    fn default() -> Self {
        TrackFactor {
            rows: heapless::Vec::new(),
            w: [[0.0; NA]; 3],
            runs: [(0, 0); WINDOW + 1],
            nruns: 0,
            pose_cols: [None; WINDOW],
        }
    }
}

/// What [`TrackFactor::form`] found besides the information.
#[derive(Clone, Copy, Debug)]
pub struct Linearised {
    /// χ² of the projected rows: that of the point-optimal residual, to first order in
    /// the point's distance from its optimum.
    pub chi2: f64,
    /// The Gauss–Newton step of the point alone, (H_PᵀH_P)⁻¹H_Pᵀe: where the next
    /// linearisation should put it.
    pub point_step: Vector3<f64>,
}

impl TrackFactor {
    /// Linearise the track at `point`. Refused like a triangulation: a view out of the
    /// depth range, a point whose largest 1σ exceeds `geo.max_rel_sigma` of its range.
    /// The factor holds nothing usable after an error.
    #[allow(clippy::too_many_arguments)]
    pub fn form<C: CameraModel>(
        &mut self,
        cal: &StereoCalibration<C>,
        poses: &[Pose],
        obs: &[[f64; 4]],
        point: &Vector3<f64>,
        cols: &Columns,
        sigma: f64,
        geo: &Geometry,
    ) -> Result<Linearised, Reject> {
        let s = 1.0 / sigma;
        // filled as formed, not zeroed first: 4.7 KB per track and pass otherwise
        self.rows.clear();
        let mut nr = 0;
        for (j, o) in obs.iter().enumerate() {
            self.pose_cols[j] = (!cols.fixed[j]).then_some(cols.pose0 + POSE_DIM * j);
            if let Some(pc) = self.pose_cols[j] {
                if nr > 0 && self.runs[nr - 1].1 == pc {
                    self.runs[nr - 1].1 += POSE_DIM;
                } else {
                    self.runs[nr] = (pc, pc + POSE_DIM);
                    nr += 1;
                }
            }
            self.rows
                .push(EpochRows::new(cal, &poses[j], o, point, s, geo)?)
                .ok();
        }
        self.runs[nr] = (CALIB, NA);
        self.nruns = nr + 1;
        let mut a = Matrix3::<f64>::zeros();
        let mut ee = 0.0;
        let lo = self.runs[0].0;
        // the poses' columns of W are the epochs' own, the calibration's their sum (kept
        // here until the end rather than stored into W epoch by epoch)
        self.w.iter_mut().for_each(|w| w[lo..CALIB].fill(0.0));
        let mut wc = [[0.0; CALIB_DIM + 1]; 3];
        for (r, pc) in self.rows.iter().zip(self.pose_cols) {
            for h in &r.hp {
                for p in 0..3 {
                    for q in 0..3 {
                        a[(p, q)] += h[p] * h[q];
                    }
                }
            }
            for (t, w) in wc.iter_mut().enumerate() {
                let h = [r.hp[0][t], r.hp[1][t], r.hp[2][t], r.hp[3][t]];
                if let Some(pc) = pc {
                    let p = &r.pose;
                    for (c, x) in self.w[t][pc..pc + POSE_DIM].iter_mut().enumerate() {
                        *x = p[0][c] * h[0] + p[1][c] * h[1] + p[2][c] * h[2] + p[3][c] * h[3];
                    }
                }
                for (c, x) in w[..NI].iter_mut().enumerate() {
                    *x += r.left[0][c] * h[0] + r.left[1][c] * h[1];
                }
                for (c, x) in w[NI..].iter_mut().enumerate() {
                    *x += r.right[0][c] * h[2] + r.right[1][c] * h[3];
                }
                w[CALIB_DIM] += r.e[0] * h[0] + r.e[1] * h[1];
            }
            ee += r.e[0] * r.e[0] + r.e[1] * r.e[1];
            ee += r.right[0][N - RIGHT].powi(2) + r.right[1][N - RIGHT].powi(2);
        }
        for (w, c) in self.w.iter_mut().zip(&wc) {
            w[CALIB..].copy_from_slice(c);
        }
        let l = cholesky3(&a).ok_or(Reject::Triangulation)?;
        // poorly determined point: its largest 1σ against its range (the trace bounds
        // the largest eigenvalue: cheap and conservative)
        let worst = (inverse_trace3(&l) * sigma * sigma).sqrt();
        if !(worst < geo.max_rel_sigma * (point - poses[0].pos).norm()) {
            return Err(Reject::Triangulation);
        }
        let [l00, l10, l11, l20, l21, l22] = l;
        // forward substitution, column by column of W: the correction is W·Wᵀ (by the
        // diagonal's reciprocals: three divisions per track, not per column)
        let (i00, i11, i22) = (1.0 / l00, 1.0 / l11, 1.0 / l22);
        let [w0, w1, w2] = &mut self.w;
        for &(r0, r1) in &self.runs[..self.nruns] {
            for g in r0..r1 {
                w0[g] *= i00;
                w1[g] = (w1[g] - l10 * w0[g]) * i11;
                w2[g] = (w2[g] - l20 * w0[g] - l21 * w1[g]) * i22;
            }
        }
        let chi2 = ee - (w0[N] * w0[N] + w1[N] * w1[N] + w2[N] * w2[N]);
        // column N of W is L⁻¹H_Pᵀe/σ: the point's step is σ·L⁻ᵀ of it
        let x2 = w2[N] * i22;
        let x1 = (w1[N] - l21 * x2) * i11;
        let x0 = (w0[N] - l10 * x1 - l20 * x2) * i00;
        let point_step = Vector3::new(x0, x1, x2) * sigma;
        if !(chi2.is_finite() && point_step.iter().all(|x| x.is_finite())) {
            return Err(Reject::Triangulation);
        }
        Ok(Linearised { chi2, point_step })
    }

    /// Add the formed information to `gram` (upper triangle).
    pub fn add_to(&self, gram: &mut Gram) {
        self.accumulate::<true>(gram);
    }

    /// Take the formed information out of `gram` again (a track added before the
    /// pass's gate was known, and refused by it): exactly what [`add_to`](Self::add_to)
    /// added, to rounding.
    pub fn subtract_from(&self, gram: &mut Gram) {
        self.accumulate::<false>(gram);
    }

    /// The views' Gram matrix blocks within the calibration and right-hand side, summed
    /// over the track's epochs before they meet `g`: every epoch's rows touch the same
    /// calibration columns, and one load and store of each entry per track is a
    /// fraction of one per epoch.
    #[inline(always)]
    fn add_calib_gram<const ADD: bool>(&self, g: &mut [f64]) {
        let rows = &self.rows[..];
        for c in 0..NI {
            let mut s = [0.0; NI];
            for r in rows {
                let l = &r.left;
                for (a, x) in s.iter_mut().enumerate() {
                    *x += l[0][a] * l[0][c] + l[1][a] * l[1][c];
                }
            }
            let col = &mut g[(LEFT + c) * NA + LEFT..][..NI];
            col.iter_mut().zip(s).for_each(|(t, x)| acc::<ADD>(t, x));
        }
        let (mut s, mut ee) = ([0.0; NI], 0.0);
        for r in rows {
            let (l, e) = (&r.left, &r.e);
            for (a, x) in s.iter_mut().enumerate() {
                *x += l[0][a] * e[0] + l[1][a] * e[1];
            }
            ee += e[0] * e[0] + e[1] * e[1];
        }
        let col = &mut g[N * NA + LEFT..][..NI];
        col.iter_mut().zip(s).for_each(|(t, x)| acc::<ADD>(t, x));
        acc::<ADD>(&mut g[N * NA + N], ee);
        for c in 0..RIGHT_COLS {
            let mut s = [0.0; RIGHT_COLS];
            for r in rows {
                let q = &r.right;
                for (a, x) in s.iter_mut().enumerate() {
                    *x += q[0][a] * q[0][c] + q[1][a] * q[1][c];
                }
            }
            let col = &mut g[(RIGHT + c) * NA + RIGHT..][..RIGHT_COLS];
            col.iter_mut().zip(s).for_each(|(t, x)| acc::<ADD>(t, x));
        }
    }

    #[inline(always)]
    fn accumulate<const ADD: bool>(&self, gram: &mut Gram) {
        let g = gram.as_mut_slice();
        for (r, pc) in self.rows.iter().zip(self.pose_cols) {
            if let Some(pc) = pc {
                r.add_pose_gram::<ADD>(g, pc);
            }
        }
        self.add_calib_gram::<ADD>(g);
        // −W·Wᵀ over one triangle from the track's first column: W is zero in the columns
        // it does not touch (the datum, poses after its last), which leaves them as they
        // are, and one contiguous segment per column vectorises where runs would not
        let lo = self.runs[0].0;
        let [w0, w1, w2] = &self.w;
        for &(b0, b1) in &self.runs[..self.nruns] {
            for gb in b0..b1 {
                let (x, y, z) = (w0[gb], w1[gb], w2[gb]);
                let t = &mut g[gb * NA + lo..=gb * NA + gb];
                let n = t.len();
                let (p, q, r) = (&w0[lo..lo + n], &w1[lo..lo + n], &w2[lo..lo + n]);
                for i in 0..n {
                    acc::<ADD>(&mut t[i], -(p[i] * x + q[i] * y + r[i] * z));
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The closed-form 3 × 3 Cholesky, solve and trace of the inverse agree with the
    /// general routines to rounding, and refuse what is not positive definite.
    #[test]
    fn cholesky3_matches_nalgebra() {
        for k in 0..50 {
            let t = k as f64;
            let b = Matrix3::from_fn(|i, j| {
                ((i * 3 + j) as f64 * 0.7 + t).sin() * 10f64.powi(j as i32 - 1)
            });
            let a = b.transpose() * b + Matrix3::identity() * 1e-3;
            let rhs = Vector3::new(t.cos(), 1.0, -2.0 * t.sin());
            let l = cholesky3(&a).unwrap();
            let ch = a.cholesky().unwrap();
            let (x, want) = (solve3(&l, &rhs), ch.solve(&rhs));
            assert!(
                (x - want).norm() <= 1e-10 * want.norm(),
                "{k}: {x} vs {want}"
            );
            let tr = ch.inverse().trace();
            assert!((inverse_trace3(&l) - tr).abs() <= 1e-10 * tr, "{k}");
        }
        let mut a = Matrix3::identity();
        a[(2, 2)] = -1.0;
        assert!(cholesky3(&a).is_none());
        a[(2, 2)] = f64::NAN;
        assert!(cholesky3(&a).is_none());
    }
}
