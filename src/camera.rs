//! Camera models. The factors and the filter only see [`CameraModel`]: a model maps an
//! observed pixel to a ray and a camera-frame point to an observed pixel, each with its
//! Jacobians with respect to the model's internal (scaled) parameter vector.
//!
//! [`RadialCamera`] is the model of conventions.md (the paper's Eq. 2–3 without
//! decentering): the radial correction is applied to OBSERVED coordinates.

use nalgebra::{Matrix2, Matrix3x2, SMatrix, SVector, Vector2, Vector3};

/// Internal parameters per camera in the estimator state. A model with fewer leaves
/// the extra ones with zero Jacobians; a model with more raises this constant.
pub const NI: usize = 6;
pub type Intrinsics = SVector<f64, NI>;

/// Observed pixel → ray in the camera frame (not unit length; only its direction matters
/// to the factors, its length is of order 1).
pub struct Unprojection {
    pub ray: Vector3<f64>,
    pub d_pixel: Matrix3x2<f64>,
    pub d_param: SMatrix<f64, 3, NI>,
}

/// Camera-frame point → observed pixel.
pub struct Projection {
    pub pixel: Vector2<f64>,
    pub d_point: SMatrix<f64, 2, 3>,
    pub d_param: SMatrix<f64, 2, NI>,
}

pub trait CameraModel: Clone + Send + 'static {
    fn unproject(&self, pixel: &Vector2<f64>) -> Unprojection;
    /// The ray of [`unproject`](Self::unproject) alone, without its Jacobians.
    fn unproject_ray(&self, pixel: &Vector2<f64>) -> Vector3<f64> {
        self.unproject(pixel).ray
    }
    /// `None` when the point is behind the camera or outside the model's valid region.
    fn project(&self, point: &Vector3<f64>) -> Option<Projection>;
    /// The pixel and point Jacobian of [`project`](Self::project) alone: what
    /// triangulation and pose solves need, many times per epoch.
    fn project_point(&self, point: &Vector3<f64>) -> Option<(Vector2<f64>, SMatrix<f64, 2, 3>)> {
        self.project(point).map(|p| (p.pixel, p.d_point))
    }
    /// [`project_point`](Self::project_point) of `p` by `self` and of `q` by `other`, the
    /// same results: the two views of a stereo pair. A model may interleave the two (a
    /// projection is a chain of dependent operations: two at once fill the pipeline).
    #[allow(clippy::type_complexity)]
    fn project_point_pair(
        &self,
        p: &Vector3<f64>,
        other: &Self,
        q: &Vector3<f64>,
    ) -> [Option<(Vector2<f64>, SMatrix<f64, 2, 3>)>; 2] {
        [self.project_point(p), other.project_point(q)]
    }
    /// [`project`](Self::project) of `p` by `self` and of `q` by `other`, as
    /// [`project_point_pair`](Self::project_point_pair).
    fn project_pair(
        &self,
        p: &Vector3<f64>,
        other: &Self,
        q: &Vector3<f64>,
    ) -> [Option<Projection>; 2] {
        [self.project(p), other.project(q)]
    }
    fn params(&self) -> Intrinsics;
    /// Apply a correction δ to the internal parameters (x ← x + δ).
    fn retract(&mut self, delta: &Intrinsics);
}

/// f = f0 + df, c = c0 + dc, K = k1 r² + k2 r⁴ + k3 r⁶ on observed coordinates.
/// Internal parameters: p = (df, dcx, dcy, k1·f0², k2·f0⁴, k3·f0⁶), so that each is an
/// O(1)..O(px) effect and the information matrix stays well conditioned.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RadialCamera {
    pub f0: f64,
    pub cx0: f64,
    pub cy0: f64,
    pub p: Intrinsics,
}

/// The same model in the units of files and output (px, px⁻², px⁻⁴, px⁻⁶).
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct RadialParams {
    pub f: f64,
    pub cx: f64,
    pub cy: f64,
    pub k1: f64,
    pub k2: f64,
    pub k3: f64,
}

impl RadialCamera {
    pub fn nominal(f0: f64, cx0: f64, cy0: f64) -> Self {
        RadialCamera {
            f0,
            cx0,
            cy0,
            p: Intrinsics::zeros(),
        }
    }

    pub fn from_params(f0: f64, cx0: f64, cy0: f64, q: &RadialParams) -> Self {
        let p = Intrinsics::from([
            q.f - f0,
            q.cx - cx0,
            q.cy - cy0,
            q.k1 * f0.powi(2),
            q.k2 * f0.powi(4),
            q.k3 * f0.powi(6),
        ]);
        RadialCamera { f0, cx0, cy0, p }
    }

    pub fn to_params(&self) -> RadialParams {
        let p = &self.p;
        RadialParams {
            f: self.f(),
            cx: self.cx0 + p[1],
            cy: self.cy0 + p[2],
            k1: p[3] / self.f0.powi(2),
            k2: p[4] / self.f0.powi(4),
            k3: p[5] / self.f0.powi(6),
        }
    }

    /// Internal-unit sigmas → file-unit sigmas (the map is linear and diagonal).
    pub fn sigma_to_params(&self, s: &Intrinsics) -> RadialParams {
        RadialParams {
            f: s[0],
            cx: s[1],
            cy: s[2],
            k1: s[3] / self.f0.powi(2),
            k2: s[4] / self.f0.powi(4),
            k3: s[5] / self.f0.powi(6),
        }
    }

    /// File-unit sigmas → internal units.
    pub fn sigma_from_params(f0: f64, s: &RadialParams) -> Intrinsics {
        Intrinsics::from([
            s.f,
            s.cx,
            s.cy,
            s.k1 * f0.powi(2),
            s.k2 * f0.powi(4),
            s.k3 * f0.powi(6),
        ])
    }

    pub fn f(&self) -> f64 {
        self.f0 + self.p[0]
    }

    fn centre(&self) -> Vector2<f64> {
        Vector2::new(self.cx0 + self.p[1], self.cy0 + self.p[2])
    }

    /// K(ρ²) and dK/dρ² with ρ = r/f0.
    fn radial(&self, rho2: f64) -> (f64, f64) {
        let (q1, q2, q3) = (self.p[3], self.p[4], self.p[5]);
        let k = rho2 * (q1 + rho2 * (q2 + rho2 * q3));
        let dk = q1 + rho2 * (2.0 * q2 + 3.0 * rho2 * q3);
        (k, dk)
    }

    /// Ideal offsets m = w·(1 − K) of an observed offset w from the principal point, with
    /// ∂m/∂w and ∂m/∂(q1, q2, q3).
    fn ideal(&self, w: &Vector2<f64>) -> (Vector2<f64>, Matrix2<f64>, SMatrix<f64, 2, 3>) {
        let s2 = 1.0 / (self.f0 * self.f0);
        let rho2 = w.norm_squared() * s2;
        let (k, dk) = self.radial(rho2);
        let g = 1.0 - k;
        let m_w = Matrix2::identity() * g - (w * w.transpose()) * (2.0 * dk * s2);
        let m_q = SMatrix::<f64, 2, 3>::from_columns(&[
            -w * rho2,
            -w * rho2 * rho2,
            -w * rho2 * rho2 * rho2,
        ]);
        (w * g, m_w, m_q)
    }

    /// Observed offset w = λ·m from the principal point whose ideal offset is `m`, with
    /// ρ² = |w|²/f0², K(ρ²) and K'(ρ²) there (Newton-type iteration on λ(1 − K(λ²u)) = 1,
    /// u = |m|²/f0²). `None` beyond the fold of the radial map.
    fn distort(&self, m: &Vector2<f64>, s2: f64) -> Option<Distorted> {
        // Projections dominate an epoch's time, and they are chains of dependent
        // divisions: solve for the scale λ (no square root, no division by the radius),
        // start from the inverse series to third order (its error is O(K⁴), under a
        // pixel in the image corners, rather than O(K²)), take Halley steps (cubic: one
        // suffices inside most of the image, two in the corners), and test convergence
        // on the residual before stepping, which costs nothing, rather than on the step
        // after it, which costs one more iteration. |φ/φ'| is the distance to the root:
        // λ to 10⁻¹², w to 10⁻¹² of the radius.
        let (u, series) = self.scale_start(m, s2);
        // near the fold the series may overshoot it: the first-order inverse does not
        self.solve_scale(m, u, series)
            .or_else(|| self.solve_scale(m, u, 1.0 + self.radial(u).0))
    }

    /// The start of [`distort`](Self::distort): u = |m|²/f0² and the series start.
    #[inline(always)]
    fn scale_start(&self, m: &Vector2<f64>, s2: f64) -> (f64, f64) {
        let u = m.norm_squared() * s2;
        let (q1, q2, q3) = (self.p[3], self.p[4], self.p[5]);
        let a2 = 3.0 * q1 * q1 + q2;
        let a3 = q1 * (12.0 * q1 * q1 + 8.0 * q2) + q3;
        (u, 1.0 + u * (q1 + u * (a2 + u * a3)))
    }

    /// The iteration of [`distort`](Self::distort) from the scale `l`.
    fn solve_scale(&self, m: &Vector2<f64>, u: f64, mut l: f64) -> Option<Distorted> {
        for _ in 0..30 {
            match self.scale_step(m, u, l) {
                Scale::Next(n) => l = n,
                Scale::Done(d) => return Some(d),
                Scale::Failed => return None,
            }
        }
        None
    }

    /// One pass of the iteration: converged at `l`, failed, or the next λ.
    #[inline(always)]
    fn scale_step(&self, m: &Vector2<f64>, u: f64, l: f64) -> Scale {
        let (q2, q3) = (self.p[4], self.p[5]);
        let x = l * l * u;
        let (k, dk) = self.radial(x);
        let phi = l * (1.0 - k) - 1.0;
        let dphi = 1.0 - k - 2.0 * x * dk;
        if !(dphi > 1e-6) {
            return Scale::Failed;
        }
        if phi.abs() <= 1e-12 * dphi {
            return Scale::Done(Distorted {
                w: m * l,
                rho2: x,
                k,
                dk,
            });
        }
        // φ'' = −(6·K' + 4·x·K'')·λ·u
        let ddphi = -(6.0 * dk + 4.0 * x * (2.0 * q2 + 6.0 * x * q3)) * l * u;
        let l = l - 2.0 * phi * dphi / (2.0 * dphi * dphi - phi * ddphi);
        if !(l > 0.0) {
            return Scale::Failed;
        }
        Scale::Next(l)
    }

    /// [`distort`](Self::distort) of `m` by `self` and `n` by `other` in lockstep: the
    /// two iterations are independent, and interleaved they overlap in the pipeline.
    #[inline(always)]
    fn distort_pair(
        &self,
        m: &Vector2<f64>,
        other: &Self,
        n: &Vector2<f64>,
        s2: [f64; 2],
    ) -> [Option<Distorted>; 2] {
        let cams = [self, other];
        let pts = [m, n];
        let (ua, la) = self.scale_start(m, s2[0]);
        let (ub, lb) = other.scale_start(n, s2[1]);
        let u = [ua, ub];
        let mut st = [Scale::Next(la), Scale::Next(lb)];
        for _ in 0..30 {
            let mut running = false;
            for i in 0..2 {
                if let Scale::Next(l) = st[i] {
                    st[i] = cams[i].scale_step(pts[i], u[i], l);
                    running |= matches!(st[i], Scale::Next(_));
                }
            }
            if !running {
                break;
            }
        }
        core::array::from_fn(|i| match st[i] {
            Scale::Done(d) => Some(d),
            // out of passes from the series start, or failed there: as `distort`
            _ => {
                let c = cams[i];
                c.solve_scale(pts[i], u[i], 1.0 + c.radial(u[i]).0)
            }
        })
    }

    /// What projecting a camera-frame point shares between [`CameraModel::project`] and
    /// [`CameraModel::project_point`]: the normalised point, the observed offset w, the
    /// inverse of ∂m/∂w, ∂m/∂q and ∂m/∂point.
    fn forward(&self, point: &Vector3<f64>) -> Option<Forward> {
        let n = self.normalise(point)?;
        let d = self.distort(&(n.xn * self.f()), n.s2)?;
        self.forward_from(&n, d)
    }

    /// [`forward`](Self::forward) of `p` by `self` and `q` by `other`, interleaved.
    #[inline(always)]
    fn forward_pair(
        &self,
        p: &Vector3<f64>,
        other: &Self,
        q: &Vector3<f64>,
    ) -> [Option<Forward>; 2] {
        let (Some(np), Some(nq)) = (self.normalise(p), other.normalise(q)) else {
            return [self.forward(p), other.forward(q)];
        };
        let [dp, dq] = self.distort_pair(
            &(np.xn * self.f()),
            other,
            &(nq.xn * other.f()),
            [np.s2, nq.s2],
        );
        [
            dp.and_then(|d| self.forward_from(&np, d)),
            dq.and_then(|d| other.forward_from(&nq, d)),
        ]
    }

    /// [`forward_pair`](Self::forward_pair), then `finish` on each camera's result.
    #[inline(always)]
    fn forward_pair_then<T>(
        &self,
        p: &Vector3<f64>,
        other: &Self,
        q: &Vector3<f64>,
        finish: fn(&Self, &Forward) -> T,
    ) -> [Option<T>; 2] {
        let [a, b] = self.forward_pair(p, other, q);
        [a.map(|f| finish(self, &f)), b.map(|f| finish(other, &f))]
    }

    /// The normalised point, 1/z and 1/f0²; `None` behind the camera.
    #[inline(always)]
    fn normalise(&self, point: &Vector3<f64>) -> Option<Normalised> {
        let z = point.z;
        if !(z > 1e-9) {
            return None;
        }
        let iz = 1.0 / z;
        Some(Normalised {
            xn: Vector2::new(point.x * iz, point.y * iz),
            iz,
            s2: 1.0 / (self.f0 * self.f0),
        })
    }

    /// [`forward`](Self::forward) once the observed offset is known.
    #[inline(always)]
    fn forward_from(&self, n: &Normalised, d: Distorted) -> Option<Forward> {
        let (xn, iz, s2) = (n.xn, n.iz, n.s2);
        let Distorted { w, rho2, k, dk } = d;
        let f = self.f();
        // ∂m/∂w = g·I − c·w·wᵀ inverts in closed form (Sherman–Morrison), one division
        let (g, c) = (1.0 - k, 2.0 * dk * s2);
        let d = g - c * w.norm_squared();
        let det = g * d;
        if det == 0.0 {
            return None;
        }
        let id = 1.0 / det;
        let (a, b) = (d * id, c * id);
        let inv = Matrix2::new(
            a + b * w.x * w.x,
            b * w.x * w.y,
            b * w.x * w.y,
            a + b * w.y * w.y,
        );
        let m_q = SMatrix::<f64, 2, 3>::from_columns(&[
            -w * rho2,
            -w * rho2 * rho2,
            -w * rho2 * rho2 * rho2,
        ]);
        let fz = f * iz;
        let dm_dpoint = SMatrix::<f64, 2, 3>::new(fz, 0.0, -fz * xn.x, 0.0, fz, -fz * xn.y);
        Some(Forward {
            xn,
            w,
            inv,
            m_q,
            dm_dpoint,
        })
    }
}

/// The start of [`RadialCamera::forward`].
struct Normalised {
    xn: Vector2<f64>,
    iz: f64,
    s2: f64,
}

/// One pass of the scale iteration of [`RadialCamera::distort`].
#[derive(Clone, Copy)]
enum Scale {
    Next(f64),
    Done(Distorted),
    Failed,
}

/// The result of [`RadialCamera::distort`].
#[derive(Clone, Copy)]
struct Distorted {
    w: Vector2<f64>,
    rho2: f64,
    k: f64,
    dk: f64,
}

struct Forward {
    xn: Vector2<f64>,
    w: Vector2<f64>,
    inv: Matrix2<f64>,
    m_q: SMatrix<f64, 2, 3>,
    dm_dpoint: SMatrix<f64, 2, 3>,
}

impl CameraModel for RadialCamera {
    fn unproject_ray(&self, pixel: &Vector2<f64>) -> Vector3<f64> {
        let s = 1.0 / self.f0;
        let w = pixel - self.centre();
        let rho2 = w.norm_squared() * (1.0 / (self.f0 * self.f0));
        let m = w * (1.0 - self.radial(rho2).0);
        Vector3::new(m.x * s, m.y * s, self.f() * s)
    }

    fn unproject(&self, pixel: &Vector2<f64>) -> Unprojection {
        let s = 1.0 / self.f0;
        let w = pixel - self.centre();
        let (m, m_w, m_q) = self.ideal(&w);
        let ray = Vector3::new(m.x * s, m.y * s, self.f() * s);
        let mut d_pixel = Matrix3x2::zeros();
        d_pixel.fixed_view_mut::<2, 2>(0, 0).copy_from(&(m_w * s));
        let mut d_param = SMatrix::<f64, 3, NI>::zeros();
        d_param[(2, 0)] = s;
        d_param.fixed_view_mut::<2, 2>(0, 1).copy_from(&(-m_w * s));
        d_param.fixed_view_mut::<2, 3>(0, 3).copy_from(&(m_q * s));
        Unprojection {
            ray,
            d_pixel,
            d_param,
        }
    }

    fn project_point(&self, point: &Vector3<f64>) -> Option<(Vector2<f64>, SMatrix<f64, 2, 3>)> {
        Some(self.pixel_and_d_point(&self.forward(point)?))
    }

    fn project_point_pair(
        &self,
        p: &Vector3<f64>,
        other: &Self,
        q: &Vector3<f64>,
    ) -> [Option<(Vector2<f64>, SMatrix<f64, 2, 3>)>; 2] {
        self.forward_pair_then(p, other, q, Self::pixel_and_d_point)
    }

    fn project(&self, point: &Vector3<f64>) -> Option<Projection> {
        Some(self.projection(&self.forward(point)?))
    }

    fn project_pair(
        &self,
        p: &Vector3<f64>,
        other: &Self,
        q: &Vector3<f64>,
    ) -> [Option<Projection>; 2] {
        self.forward_pair_then(p, other, q, Self::projection)
    }

    fn params(&self) -> Intrinsics {
        self.p
    }

    fn retract(&mut self, delta: &Intrinsics) {
        self.p += delta;
    }
}

impl RadialCamera {
    /// [`CameraModel::project_point`] once [`forward`](Self::forward) is done.
    #[inline(always)]
    fn pixel_and_d_point(&self, fw: &Forward) -> (Vector2<f64>, SMatrix<f64, 2, 3>) {
        (self.centre() + fw.w, fw.inv * fw.dm_dpoint)
    }

    /// [`CameraModel::project`] once [`forward`](Self::forward) is done.
    #[inline(always)]
    fn projection(&self, fw: &Forward) -> Projection {
        let mut d_param = SMatrix::<f64, 2, NI>::zeros();
        d_param.set_column(0, &(fw.inv * fw.xn));
        d_param[(0, 1)] = 1.0;
        d_param[(1, 2)] = 1.0;
        d_param
            .fixed_view_mut::<2, 3>(0, 3)
            .copy_from(&(-fw.inv * fw.m_q));
        let (pixel, d_point) = self.pixel_and_d_point(fw);
        Projection {
            pixel,
            d_point,
            d_param,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn truth() -> RadialCamera {
        let q = RadialParams {
            f: 684.2,
            cx: 322.0,
            cy: 236.5,
            k1: 5e-7,
            k2: 4e-13,
            k3: 4.5e-19,
        };
        RadialCamera::from_params(686.2, 319.5, 239.5, &q)
    }

    #[test]
    fn params_round_trip() {
        let c = truth();
        let q = c.to_params();
        assert!((q.k2 - 4e-13).abs() < 1e-25 && (q.f - 684.2).abs() < 1e-12);
    }

    #[test]
    fn project_inverts_unproject() {
        let c = truth();
        for &(u, v) in &[
            (0.0, 0.0),
            (639.0, 479.0),
            (319.5, 239.5),
            (100.0, 400.0),
            (600.0, 20.0),
        ] {
            let px = Vector2::new(u, v);
            let ray = c.unproject(&px).ray;
            let back = c.project(&(ray * 17.0)).unwrap().pixel;
            assert!((back - px).norm() < 1e-9, "{px} -> {back}");
        }
    }

    fn perturbed(c: &RadialCamera, i: usize, h: f64) -> RadialCamera {
        let mut d = Intrinsics::zeros();
        d[i] = h;
        let mut c2 = *c;
        c2.retract(&d);
        c2
    }

    #[test]
    fn unproject_jacobians_match_central_differences() {
        let c = truth();
        let px = Vector2::new(57.0, 431.0);
        let un = c.unproject(&px);
        for i in 0..NI {
            let h = 1e-5;
            let d = (perturbed(&c, i, h).unproject(&px).ray
                - perturbed(&c, i, -h).unproject(&px).ray)
                / (2.0 * h);
            assert!(
                (d - un.d_param.column(i)).norm() < 1e-8 * (1.0 + d.norm()),
                "param {i}"
            );
        }
        for j in 0..2 {
            let mut e = Vector2::zeros();
            e[j] = 1e-4;
            let d = (c.unproject(&(px + e)).ray - c.unproject(&(px - e)).ray) / 2e-4;
            assert!((d - un.d_pixel.column(j)).norm() < 1e-9, "pixel {j}");
        }
        assert_eq!(c.unproject_ray(&px), un.ray);
    }

    #[test]
    fn project_jacobians_match_central_differences() {
        let c = truth();
        let x = Vector3::new(-6.1, 4.2, 14.0);
        let pr = c.project(&x).unwrap();
        for i in 0..NI {
            let h = 1e-5;
            let d = (perturbed(&c, i, h).project(&x).unwrap().pixel
                - perturbed(&c, i, -h).project(&x).unwrap().pixel)
                / (2.0 * h);
            assert!(
                (d - pr.d_param.column(i)).norm() < 1e-6 * (1.0 + d.norm()),
                "param {i}: {d} vs {}",
                pr.d_param.column(i)
            );
        }
        for j in 0..3 {
            let mut e = Vector3::zeros();
            e[j] = 1e-5;
            let d =
                (c.project(&(x + e)).unwrap().pixel - c.project(&(x - e)).unwrap().pixel) / 2e-5;
            let (px, jp) = c.project_point(&x).unwrap();
            assert_eq!((px, jp), (pr.pixel, pr.d_point));
            assert!(
                (d - pr.d_point.column(j)).norm() < 1e-6 * (1.0 + d.norm()),
                "point {j}"
            );
        }
    }

    impl RadialCamera {
        /// dφ/dr of r(1 − K(r²/f0²)) at `r` px.
        fn slope(&self, r: f64, s2: f64) -> f64 {
            let x = r * r * s2;
            let (k, dk) = self.radial(x);
            1.0 - k - 2.0 * x * dk
        }
    }

    /// The distortion inverse (series start, Halley steps, residual test) lands on the
    /// root of ρ(1 − K(ρ)) = ρ' to 10⁻¹¹ of the radius, from the centre to 90 % of the
    /// fold or 1.5 times the image corner's radius, for barrel and pincushion models;
    /// beyond the fold there is none.
    #[test]
    fn distort_matches_bisection_to_the_fold() {
        let q = |k1: f64, k2: f64, k3: f64| RadialParams {
            f: 684.2,
            cx: 322.0,
            cy: 236.5,
            k1,
            k2,
            k3,
        };
        for c in [
            truth(),
            RadialCamera::from_params(686.2, 319.5, 239.5, &q(-4e-7, 1e-13, 0.0)),
            RadialCamera::from_params(686.2, 319.5, 239.5, &q(1.5e-6, 0.0, 0.0)),
        ] {
            let s2 = 1.0 / (c.f0 * c.f0);
            let ideal = |r: f64| r * (1.0 - c.radial(r * r * s2).0);
            // the fold: where the ideal radius stops growing (or 2000 px)
            let mut fold = 1.0;
            while fold < 2000.0 && c.slope(fold + 1.0, s2) > 1e-3 {
                fold += 1.0;
            }
            let top = (0.9 * fold).min(600.0);
            for i in 0..=200 {
                let r_true = top * i as f64 / 200.0;
                let t = ideal(r_true);
                // bisection on the monotone branch
                let (mut lo, mut hi) = (0.0, fold + 1.0);
                for _ in 0..200 {
                    let mid = 0.5 * (lo + hi);
                    if ideal(mid) < t { lo = mid } else { hi = mid }
                }
                let m = Vector2::new(0.6, -0.8) * t;
                let d = c.distort(&m, s2).expect("inside the fold");
                let want = Vector2::new(0.6, -0.8) * (0.5 * (lo + hi));
                assert!(
                    (d.w - want).norm() <= 1e-11 * t.max(1.0),
                    "r {r_true}: {} vs {want}",
                    d.w
                );
                assert!((d.rho2 - d.w.norm_squared() * s2).abs() <= 1e-12 * (1.0 + d.rho2));
            }
            if fold < 2000.0 {
                let beyond = Vector2::new(0.6, -0.8) * (1.01 * ideal(fold + 1.0));
                assert!(c.distort(&beyond, s2).is_none());
            }
        }
    }

    #[test]
    fn behind_camera_is_rejected() {
        assert!(truth().project(&Vector3::new(0.0, 0.0, -1.0)).is_none());
    }
}
