//! `paper` mode: the two scale restraint equations of a 4-view correspondence
//! (conventions.md, the paper's Eq. 6 and 8), implicit in the 8 pixels and whitened
//! with B·Σ_z·Bᵀ (Gauss–Helmert).
//!
//! λ_b(a) = ((O_a − O_b)·(a×(a×b))) / (b·(a×(a×b))) is the depth along the common ray b
//! of its closest point to ray a. SRE-1: b = L_k, a = R_k, c = L_k−1; SRE-2: b = R_k−1,
//! a = L_k−1, c = R_k; each h = λ_b(a) − λ_b(c).

use crate::calib::StereoCalibration;
use crate::camera::{CameraModel, NI};
use crate::pose::Pose;
use crate::reprojection::{Geometry, Reject};
use crate::so3::skew;
use nalgebra::{Cholesky, Matrix2, Matrix3, RowVector3, SMatrix, Vector2, Vector3};

/// Local columns: pose k−1 (θ, X), pose k (θ, X), then the calibration block in
/// `layout` order.
pub const LOCAL: usize = 12 + 2 * NI + 5;
const P_PREV: usize = 0;
const P_CUR: usize = 6;
const CAL: usize = 12;
pub type Jac3 = SMatrix<f64, 3, LOCAL>;

/// A vector in n' with its Jacobians with respect to the local state and the 8 pixels
/// (dense: the reference the sparse [`ViewJ`] is tested against).
#[cfg(test)]
struct Vec3J {
    v: Vector3<f64>,
    dx: Jac3,
    dz: SMatrix<f64, 3, 8>,
}

/// The whitened, linearised pair of SREs of one correspondence.
pub struct SreRows {
    /// Rows [J | −h] after whitening: cost ‖J·δ + h‖².
    pub rows: SMatrix<f64, 2, { LOCAL + 1 }>,
    pub chi2: f64,
    /// Raw residuals and their Jacobians (for tests and diagnostics).
    pub h: Vector2<f64>,
    pub j: SMatrix<f64, 2, LOCAL>,
    pub b: SMatrix<f64, 2, 8>,
}

/// Depth of the closest point along b to ray a, with gradients w.r.t. a, b, d = O_a − O_b.
fn lambda(a: &Vector3<f64>, b: &Vector3<f64>, d: &Vector3<f64>) -> (f64, [RowVector3<f64>; 3]) {
    let (ab, aa, bb) = (a.dot(b), a.dot(a), b.dot(b));
    let w = a * ab - b * aa;
    let num = d.dot(&w);
    let den = ab * ab - aa * bb;
    let lam = num / den;
    let dn_da = (d * ab + b * d.dot(a) - a * (2.0 * d.dot(b))).transpose();
    let dn_db = (a * d.dot(a) - d * aa).transpose();
    let dd_da = (b * (2.0 * ab) - a * (2.0 * bb)).transpose();
    let dd_db = (a * (2.0 * ab) - b * (2.0 * aa)).transpose();
    (
        (lam),
        [
            (dn_da - dd_da * lam) / den,
            (dn_db - dd_db * lam) / den,
            w.transpose() / den,
        ],
    )
}

fn angle(a: &Vector3<f64>, b: &Vector3<f64>) -> f64 {
    a.cross(b).norm().atan2(a.dot(b))
}

/// Rays and centres of the four views, in the order L_k−1, R_k−1, L_k, R_k (dense).
#[cfg(test)]
fn views<C: CameraModel>(
    cal: &StereoCalibration<C>,
    prev: &Pose,
    cur: &Pose,
    zcur: &[f64; 4],
    zprev: &[f64; 4],
) -> ([Vec3J; 4], [Vec3J; 4]) {
    let mut rays: [Vec3J; 4] = std::array::from_fn(|_| Vec3J {
        v: Vector3::zeros(),
        dx: Jac3::zeros(),
        dz: SMatrix::zeros(),
    });
    let mut centres: [Vec3J; 4] = std::array::from_fn(|_| Vec3J {
        v: Vector3::zeros(),
        dx: Jac3::zeros(),
        dz: SMatrix::zeros(),
    });
    for v in 0..4 {
        let (pose, pc, z, zc) = if v < 2 {
            (prev, P_PREV, zprev, 4)
        } else {
            (cur, P_CUR, zcur, 0)
        };
        let right = v % 2 == 1;
        let cam = if right { &cal.right } else { &cal.left };
        let zi = zc + if right { 2 } else { 0 };
        let un = cam.unproject(&Vector2::new(
            z[if right { 2 } else { 0 }],
            z[if right { 3 } else { 1 }],
        ));
        let c_cam: Matrix3<f64> = if right {
            pose.rot * cal.rot_rl
        } else {
            pose.rot
        };
        let ray = &mut rays[v];
        ray.v = c_cam * un.ray;
        ray.dx
            .fixed_view_mut::<3, 3>(0, pc)
            .copy_from(&(-pose.rot * skew(&(pose.rot.transpose() * ray.v))));
        let pcol = CAL + if right { NI } else { 0 };
        ray.dx
            .fixed_view_mut::<3, NI>(0, pcol)
            .copy_from(&(c_cam * un.d_param));
        ray.dz
            .fixed_view_mut::<3, 2>(0, zi)
            .copy_from(&(c_cam * un.d_pixel));
        let o = &mut centres[v];
        o.v = pose.pos;
        o.dx.fixed_view_mut::<3, 3>(0, pc + 3)
            .copy_from(&Matrix3::identity());
        if right {
            ray.dx
                .fixed_view_mut::<3, 3>(0, CAL + 2 * NI + 2)
                .copy_from(&(-c_cam * skew(&un.ray)));
            o.v += pose.rot * cal.baseline;
            o.dx.fixed_view_mut::<3, 3>(0, pc)
                .copy_from(&(-pose.rot * skew(&cal.baseline)));
            o.dx.fixed_view_mut::<3, 1>(0, CAL + 2 * NI)
                .copy_from(&pose.rot.column(1));
            o.dx.fixed_view_mut::<3, 1>(0, CAL + 2 * NI + 1)
                .copy_from(&pose.rot.column(2));
        }
    }
    (rays, centres)
}

/// λ_b(a) with O_a − O_b, as value and 1×(LOCAL) / 1×8 gradients (dense).
#[cfg(test)]
fn lambda_j(
    rays: &[Vec3J; 4],
    cen: &[Vec3J; 4],
    a: usize,
    b: usize,
) -> (f64, SMatrix<f64, 1, LOCAL>, SMatrix<f64, 1, 8>) {
    let d = cen[a].v - cen[b].v;
    let (lam, g) = lambda(&rays[a].v, &rays[b].v, &d);
    let dx = g[0] * rays[a].dx + g[1] * rays[b].dx + g[2] * (cen[a].dx - cen[b].dx);
    let dz = g[0] * rays[a].dz + g[1] * rays[b].dz;
    (lam, dx, dz)
}

/// One view's ray (n') and centre with the non-zero blocks of their Jacobians: pose θ
/// (ray and, right camera, centre), pose X (the identity, for the centre), the camera's
/// intrinsics, the stereo rotation and baseline (right camera), and the view's two
/// pixels. Only these blocks are formed and multiplied, not 3 × LOCAL matrices.
struct ViewJ {
    ray: Vector3<f64>,
    centre: Vector3<f64>,
    right: bool,
    /// Local column of the view's pose (θ; X at +3).
    pc: usize,
    /// Local column of its camera's intrinsics.
    kc: usize,
    /// Its first pixel coordinate in the 8 pixels.
    zi: usize,
    ray_th: Matrix3<f64>,
    ray_k: SMatrix<f64, 3, NI>,
    ray_z: SMatrix<f64, 3, 2>,
    ray_rot: Matrix3<f64>,
    cen_th: Matrix3<f64>,
    cen_b: SMatrix<f64, 3, 2>,
}

/// The four views, in the order L_k−1, R_k−1, L_k, R_k; their state Jacobians only
/// with `J` (zero otherwise).
#[inline(always)]
fn views_sparse<C: CameraModel, const J: bool>(
    cal: &StereoCalibration<C>,
    prev: &Pose,
    cur: &Pose,
    zcur: &[f64; 4],
    zprev: &[f64; 4],
) -> [ViewJ; 4] {
    // each view is formed in place (through `array::from_fn` it was formed aside and
    // copied: 2 KB per correspondence and pass)
    let view = |v| view_j::<C, J>(cal, prev, cur, zcur, zprev, v);
    [view(0), view(1), view(2), view(3)]
}

/// View `v` of [`views_sparse`].
#[inline(always)]
fn view_j<C: CameraModel, const J: bool>(
    cal: &StereoCalibration<C>,
    prev: &Pose,
    cur: &Pose,
    zcur: &[f64; 4],
    zprev: &[f64; 4],
    v: usize,
) -> ViewJ {
    let (pose, pc, z, zc) = if v < 2 {
        (prev, P_PREV, zprev, 4)
    } else {
        (cur, P_CUR, zcur, 0)
    };
    let right = v % 2 == 1;
    let cam = if right { &cal.right } else { &cal.left };
    let k = if right { 2 } else { 0 };
    let un = cam.unproject(&Vector2::new(z[k], z[k + 1]));
    let c_cam: Matrix3<f64> = if right {
        pose.rot * cal.rot_rl
    } else {
        pose.rot
    };
    let ray = c_cam * un.ray;
    let mut centre = pose.pos;
    let (mut ray_rot, mut cen_th, mut cen_b) = (
        Matrix3::zeros(),
        Matrix3::zeros(),
        SMatrix::<f64, 3, 2>::zeros(),
    );
    let (mut ray_th, mut ray_k) = (Matrix3::zeros(), SMatrix::<f64, 3, NI>::zeros());
    if right {
        centre += pose.rot * cal.baseline;
    }
    if J {
        if right {
            ray_rot = -c_cam * skew(&un.ray);
            cen_th = -pose.rot * skew(&cal.baseline);
            cen_b.set_column(0, &pose.rot.column(1));
            cen_b.set_column(1, &pose.rot.column(2));
        }
        ray_th = -pose.rot * skew(&(pose.rot.transpose() * ray));
        ray_k = c_cam * un.d_param;
    }
    ViewJ {
        ray,
        centre,
        right,
        pc,
        kc: CAL + if right { NI } else { 0 },
        zi: zc + k,
        ray_th,
        ray_k,
        ray_z: c_cam * un.d_pixel,
        ray_rot,
        cen_th,
        cen_b,
    }
}

/// row[c + k] += g · m.column(k)
#[inline(always)]
fn add_block<const K: usize>(
    row: &mut [f64; LOCAL],
    c: usize,
    g: &RowVector3<f64>,
    m: &SMatrix<f64, 3, K>,
) {
    let p = g * m;
    for k in 0..K {
        row[c + k] += p[k];
    }
}

/// λ_b(a) with O_a − O_b, as value and 1×(LOCAL) / 1×8 gradients, from the blocks (the
/// state gradient zero unless `J`).
#[inline(always)]
fn lambda_sparse<const J: bool>(
    v: &[ViewJ; 4],
    a: usize,
    b: usize,
) -> (f64, [f64; LOCAL], [f64; 8]) {
    let (va, vb) = (&v[a], &v[b]);
    let (lam, g) = lambda(&va.ray, &vb.ray, &(va.centre - vb.centre));
    let mut row = [0.0; LOCAL];
    let mut rz = [0.0; 8];
    for (w, gw) in [(va, &g[0]), (vb, &g[1])] {
        if J {
            add_block(&mut row, w.pc, gw, &w.ray_th);
            add_block(&mut row, w.kc, gw, &w.ray_k);
            if w.right {
                add_block(&mut row, CAL + 2 * NI + 2, gw, &w.ray_rot);
            }
        }
        let pz = gw * w.ray_z;
        rz[w.zi] += pz[0];
        rz[w.zi + 1] += pz[1];
    }
    for (w, sign) in [(va, 1.0), (vb, -1.0)] {
        if !J {
            break;
        }
        let gs = g[2] * sign;
        for k in 0..3 {
            row[w.pc + 3 + k] += gs[k];
        }
        if w.right {
            add_block(&mut row, w.pc, &gs, &w.cen_th);
            add_block(&mut row, CAL + 2 * NI, &gs, &w.cen_b);
        }
    }
    (lam, row, rz)
}

/// The two SREs of one correspondence before whitening: misclosure h and its Jacobians
/// with respect to the local state (J) and the 8 pixels (B).
struct Linearised {
    h: Vector2<f64>,
    j: SMatrix<f64, 2, LOCAL>,
    b: SMatrix<f64, 2, 8>,
}

/// With `J`, the state Jacobian too (else it is left zero): the Gauss–Helmert foot-point
/// steps before the last need only h and B.
#[inline(always)]
fn linearise<C: CameraModel, const J: bool>(
    cal: &StereoCalibration<C>,
    prev: &Pose,
    cur: &Pose,
    zcur: &[f64; 4],
    zprev: &[f64; 4],
    geo: &Geometry,
) -> Result<Linearised, Reject> {
    const LP: usize = 0;
    const RP: usize = 1;
    const LC: usize = 2;
    const RC: usize = 3;
    let v = views_sparse::<C, J>(cal, prev, cur, zcur, zprev);
    // SRE-1 (b = L_k: a = R_k, c = L_k−1), SRE-2 (b = R_k−1: a = L_k−1, c = R_k)
    let triples = [(RC, LC, LP), (LP, RP, RC)];
    let (mut h, mut j, mut bm) = (
        Vector2::zeros(),
        SMatrix::<f64, 2, LOCAL>::zeros(),
        SMatrix::<f64, 2, 8>::zeros(),
    );
    for (i, &(a, b, c)) in triples.iter().enumerate() {
        // an angle is never below a gate of 0 (the paper preset's): two atan2 spared
        if geo.min_parallax > 0.0
            && (angle(&v[a].ray, &v[b].ray) < geo.min_parallax
                || angle(&v[c].ray, &v[b].ray) < geo.min_parallax)
        {
            return Err(Reject::Parallax);
        }
        let (la, ja, za) = lambda_sparse::<J>(&v, a, b);
        let (lc, jc, zc) = lambda_sparse::<J>(&v, c, b);
        let scale = v[b].ray.norm();
        for l in [la, lc] {
            if !(l * scale > geo.min_depth && l * scale < geo.max_depth) {
                return Err(Reject::Depth);
            }
        }
        h[i] = la - lc;
        if J {
            for k in 0..LOCAL {
                j[(i, k)] = ja[k] - jc[k];
            }
        }
        for k in 0..8 {
            bm[(i, k)] = za[k] - zc[k];
        }
    }
    Ok(Linearised { h, j, b: bm })
}

/// L⁻¹ for L·Lᵀ = σ²·B·Bᵀ, the covariance of the misclosure; and the whitened
/// misclosure's χ² must be finite.
fn whitener(lin: &Linearised, sigma: f64) -> Result<Matrix2<f64>, Reject> {
    let s: Matrix2<f64> = lin.b * lin.b.transpose() * (sigma * sigma);
    let chol = Cholesky::new(s).ok_or(Reject::Triangulation)?;
    let l_inv = chol.l().try_inverse().ok_or(Reject::Triangulation)?;
    if !(l_inv * lin.h).norm_squared().is_finite() {
        return Err(Reject::Triangulation);
    }
    Ok(l_inv)
}

/// The whitened rows of `lin` with misclosure `h`.
#[inline(always)]
fn whitened(lin: Linearised, l_inv: &Matrix2<f64>, h: Vector2<f64>) -> SreRows {
    let mut rows = SMatrix::<f64, 2, { LOCAL + 1 }>::zeros();
    rows.fixed_view_mut::<2, LOCAL>(0, 0)
        .copy_from(&(l_inv * lin.j));
    rows.set_column(LOCAL, &(-(l_inv * h)));
    SreRows {
        rows,
        chi2: (l_inv * h).norm_squared(),
        h,
        j: lin.j,
        b: lin.b,
    }
}

/// The two SREs of one correspondence, whitened. `sigma`: pixel noise (px).
pub fn sre_rows<C: CameraModel>(
    cal: &StereoCalibration<C>,
    prev: &Pose,
    cur: &Pose,
    zcur: &[f64; 4],
    zprev: &[f64; 4],
    sigma: f64,
    geo: &Geometry,
) -> Result<SreRows, Reject> {
    let lin = linearise::<C, true>(cal, prev, cur, zcur, zprev, geo)?;
    let l_inv = whitener(&lin, sigma)?;
    let h = lin.h;
    Ok(whitened(lin, &l_inv, h))
}

/// The 8 pixels of a correspondence: current (ul, vl, ur, vr) then previous.
pub type Pixels = [f64; 8];

fn split(z: &Pixels) -> ([f64; 4], [f64; 4]) {
    (
        core::array::from_fn(|j| z[j]),
        core::array::from_fn(|j| z[4 + j]),
    )
}

/// A proper Gauss–Helmert linearisation of one correspondence at 0.5 px noise: h and B
/// are evaluated at the adjusted pixels ẑ (the foot point z − Σ Bᵀ (B Σ Bᵀ)⁻¹ w, moved
/// `projections` times towards the current estimate), the misclosure is
/// w = h(x, ẑ) + B (z − ẑ), and the second-order bias ½σ²·tr(P_T ∇²_z h) of that
/// estimator (P_T: the tangent space of h = 0) is subtracted. Linearising at the
/// observed pixels instead correlates the Jacobians with the noise, which at this noise
/// level drags the calibration tens of pixels off. `curvature` caches the bias term
/// (it changes little within an epoch): computed when `None`.
#[allow(clippy::too_many_arguments)]
pub fn gauss_helmert_rows<C: CameraModel>(
    cal: &StereoCalibration<C>,
    prev: &Pose,
    cur: &Pose,
    z: &Pixels,
    zhat: &mut Pixels,
    projections: usize,
    curvature: &mut Option<Vector2<f64>>,
    sigma: f64,
    geo: &Geometry,
) -> Result<SreRows, Reject> {
    // each step whitens once: the rows only for the last
    for it in 0..=projections {
        let (zc, zp) = split(zhat);
        let lin = if it < projections {
            linearise::<C, false>(cal, prev, cur, &zc, &zp, geo)?
        } else {
            linearise::<C, true>(cal, prev, cur, &zc, &zp, geo)?
        };
        let l_inv = whitener(&lin, sigma)?;
        let dz = nalgebra::SVector::<f64, 8>::from_fn(|j, _| z[j] - zhat[j]);
        let w = lin.h + lin.b * dz;
        let v = -(lin.b.transpose() * (l_inv.transpose() * (l_inv * w))) * (sigma * sigma);
        let foot: Pixels = core::array::from_fn(|j| z[j] + v[j]);
        if it < projections {
            *zhat = foot;
            continue;
        }
        if curvature.is_none() {
            *curvature = Some(curvature_bias(cal, prev, cur, zhat, &lin.b, sigma)?);
        }
        let wc = w - curvature.unwrap_or_default();
        let s = whitened(lin, &l_inv, wc);
        *zhat = foot;
        if !s.chi2.is_finite() {
            return Err(Reject::Triangulation);
        }
        return Ok(s);
    }
    Err(Reject::Triangulation)
}

/// The rays' rotations and the centres of the four views (order L_k−1, R_k−1, L_k, R_k),
/// as [`views`] forms them: all of h that does not depend on the pixels.
struct Frames {
    rot: [Matrix3<f64>; 4],
    centre: [Vector3<f64>; 4],
}

impl Frames {
    fn new<C: CameraModel>(cal: &StereoCalibration<C>, prev: &Pose, cur: &Pose) -> Self {
        let pose = |v: usize| if v < 2 { prev } else { cur };
        Frames {
            rot: core::array::from_fn(|v| {
                if v % 2 == 1 {
                    pose(v).rot * cal.rot_rl
                } else {
                    pose(v).rot
                }
            }),
            centre: core::array::from_fn(|v| {
                let p = pose(v);
                if v % 2 == 1 {
                    p.pos + p.rot * cal.baseline
                } else {
                    p.pos
                }
            }),
        }
    }

    /// The ray of view `v` (n') at the pixels `z`.
    #[inline(always)]
    fn ray<C: CameraModel>(
        &self,
        cal: &StereoCalibration<C>,
        z: &Pixels,
        v: usize,
    ) -> Vector3<f64> {
        let (cam, k) = if v % 2 == 1 {
            (&cal.right, 2)
        } else {
            (&cal.left, 0)
        };
        let o = if v < 2 { 4 } else { 0 };
        self.rot[v] * cam.unproject_ray(&Vector2::new(z[o + k], z[o + k + 1]))
    }

    /// The four λ of h, in [`LAMBDAS`] order, from the four rays.
    #[inline(always)]
    fn lambdas(&self, rays: &[Vector3<f64>; 4]) -> [f64; 4] {
        core::array::from_fn(|i| self.lambda(rays, LAMBDAS[i]))
    }

    #[inline(always)]
    fn lambda(&self, rays: &[Vector3<f64>; 4], (a, b): (usize, usize)) -> f64 {
        let (ra, rb) = (&rays[a], &rays[b]);
        let d = self.centre[a] - self.centre[b];
        let (ab, aa, bb) = (ra.dot(rb), ra.dot(ra), rb.dot(rb));
        d.dot(&(ra * ab - rb * aa)) / (ab * ab - aa * bb)
    }

    /// h of [`sre_rows`] (same arithmetic) without Jacobians or gates: what the
    /// curvature's finite differences evaluate 21 times per correspondence.
    fn h<C: CameraModel>(&self, cal: &StereoCalibration<C>, z: &Pixels) -> Vector2<f64> {
        let rays: [Vector3<f64>; 4] = core::array::from_fn(|v| self.ray(cal, z, v));
        h_of(&self.lambdas(&rays))
    }
}

/// The λ_b(a) of h as (a, b), views in the order L_k−1, R_k−1, L_k, R_k: SRE-1 is
/// λ(R_k, L_k) − λ(L_k−1, L_k), SRE-2 λ(L_k−1, R_k−1) − λ(R_k, R_k−1).
const LAMBDAS: [(usize, usize); 4] = [(3, 2), (0, 2), (0, 1), (3, 1)];

fn h_of(l: &[f64; 4]) -> Vector2<f64> {
    Vector2::new(l[0] - l[1], l[2] - l[3])
}

/// The view whose ray pixel `i` of [`Pixels`] (current L, R, then previous L, R) moves.
const VIEW_OF_PIXEL: [usize; 8] = [2, 2, 3, 3, 0, 0, 1, 1];

/// ½σ²·tr(P_T ∇²_z h) by central second differences: the trace over all 8 pixel axes
/// minus that over the 2 directions normal to h = 0 (the rows of B).
fn curvature_bias<C: CameraModel>(
    cal: &StereoCalibration<C>,
    prev: &Pose,
    cur: &Pose,
    z: &Pixels,
    b: &SMatrix<f64, 2, 8>,
    sigma: f64,
) -> Result<Vector2<f64>, Reject> {
    let frames = Frames::new(cal, prev, cur);
    // what the gates of sre_rows, opened wide, still refuse
    let finite = |h: Vector2<f64>| -> Result<Vector2<f64>, Reject> {
        if h.iter().all(|x| x.is_finite()) {
            Ok(h)
        } else {
            Err(Reject::Depth)
        }
    };
    let h = |zz: &Pixels| finite(frames.h(cal, zz));
    let rays: [Vector3<f64>; 4] = core::array::from_fn(|v| frames.ray(cal, z, v));
    let lams = frames.lambdas(&rays);
    let h0 = finite(h_of(&lams))?;
    let e = 0.05; // px: well inside the curvature scale, well above rounding
    let second = |dir: &[f64; 8]| -> Result<Vector2<f64>, Reject> {
        let zp: Pixels = core::array::from_fn(|i| z[i] + e * dir[i]);
        let zm: Pixels = core::array::from_fn(|i| z[i] - e * dir[i]);
        Ok((h(&zp)? - h0 * 2.0 + h(&zm)?) / (e * e))
    };
    // along a pixel axis only that pixel's ray moves, and only the two λ that use it:
    // the same arithmetic as `second`, with the rest of h taken from the centre point
    let moved = |i: usize, zi: f64| -> Result<Vector2<f64>, Reject> {
        let v = VIEW_OF_PIXEL[i];
        let mut zz = *z;
        zz[i] = zi;
        let mut r = rays;
        r[v] = frames.ray(cal, &zz, v);
        let mut l = lams;
        for (k, &(a, b)) in LAMBDAS.iter().enumerate() {
            if a == v || b == v {
                l[k] = frames.lambda(&r, (a, b));
            }
        }
        finite(h_of(&l))
    };
    let mut trace = Vector2::zeros();
    for j in 0..8 {
        trace += (moved(j, z[j] + e)? - h0 * 2.0 + moved(j, z[j] - e)?) / (e * e);
    }
    let q = b.transpose().qr().q();
    for j in 0..2 {
        trace -= second(&core::array::from_fn(|i| q[(i, j)]))?;
    }
    Ok(trace * (0.5 * sigma * sigma))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::calib::{Nominal, paper_truth};

    /// The sparse Jacobian blocks give the dense reference's λ and gradients.
    #[test]
    fn sparse_jacobians_match_dense() {
        let cal = paper_truth(Nominal {
            f0: 686.2,
            cx0: 319.5,
            cy0: 239.5,
        });
        let prev = Pose {
            rot: crate::so3::exp(&Vector3::new(-0.02, 0.01, 0.03)),
            pos: Vector3::new(0.3, 0.1, -0.4),
        };
        let cur = Pose {
            rot: crate::so3::exp(&Vector3::new(0.01, 0.03, -0.02)),
            pos: Vector3::new(0.1, -0.05, 1.5),
        };
        let (zc, zp) = ([310.0, 190.0, 288.0, 191.0], [305.0, 195.0, 284.0, 196.0]);
        let (rays, cen) = views(&cal, &prev, &cur, &zc, &zp);
        let v = views_sparse::<_, true>(&cal, &prev, &cur, &zc, &zp);
        for a in 0..4 {
            for b in 0..4 {
                if a == b {
                    continue;
                }
                let (l0, j0, z0) = lambda_j(&rays, &cen, a, b);
                let (l1, j1, z1) = lambda_sparse::<true>(&v, a, b);
                assert_eq!(l0, l1);
                for k in 0..LOCAL {
                    assert!(
                        (j0[k] - j1[k]).abs() <= 1e-12 * (1.0 + j0.abs().max()),
                        "{a} {b} {k}"
                    );
                }
                for k in 0..8 {
                    assert!(
                        (z0[k] - z1[k]).abs() <= 1e-12 * (1.0 + z0.abs().max()),
                        "{a} {b} z{k}"
                    );
                }
            }
        }
    }

    /// The Jacobian-free h the curvature term uses is sre_rows' h, to the bit.
    #[test]
    fn frames_h_is_sre_rows_h() {
        let cal = paper_truth(Nominal {
            f0: 686.2,
            cx0: 319.5,
            cy0: 239.5,
        });
        let prev = Pose::identity();
        let cur = Pose {
            rot: crate::so3::exp(&Vector3::new(0.01, 0.03, -0.02)),
            pos: Vector3::new(0.1, -0.05, 1.5),
        };
        let open = Geometry {
            min_parallax: 0.0,
            min_depth: f64::MIN,
            max_depth: f64::MAX,
            max_rel_sigma: f64::MAX,
        };
        let frames = Frames::new(&cal, &prev, &cur);
        for k in 0..20 {
            let t = k as f64;
            let z: Pixels = [
                300.0 + 7.0 * t,
                200.0 - 3.0 * t,
                280.0 + 7.0 * t,
                201.0 - 3.0 * t,
                295.0 + 6.0 * t,
                205.0 - 2.0 * t,
                276.0 + 6.0 * t,
                206.0 - 2.0 * t,
            ];
            let (c, p) = split(&z);
            let want = sre_rows(&cal, &prev, &cur, &c, &p, 0.5, &open).unwrap().h;
            assert_eq!(frames.h(&cal, &z), want);
        }
    }
}
