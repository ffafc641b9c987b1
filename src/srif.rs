//! Square-root information filter core over the fixed layout of [`crate::layout`].
//!
//! The factor is an upper-triangular R with right-hand side z (stored augmented,
//! `[R | z]`), representing the cost ‖R·δ − z‖² in the error state δ about the current
//! estimate. Rows enter by Householder triangularisation ([`Srif::merge`]) or, an
//! epoch's rows at once, as their Gram matrix ([`Srif::merge_gram`]): nothing here
//! allocates.

use crate::layout::{CALIB, CALIB_DIM, N, NA, POSE_DIM, WINDOW};
use nalgebra::{SMatrix, SVector};

pub type Factor = SMatrix<f64, N, NA>;
pub type StateVec = SVector<f64, N>;

/// Most measurement rows one block may carry (a track of WINDOW epochs: 4·W − 3).
pub const MAX_ROWS: usize = 4 * WINDOW;
pub type Block = SMatrix<f64, MAX_ROWS, NA>;
/// Gram matrix [H | e]ᵀ[H | e] of whitened rows (cost ‖H·δ − e‖²); only the upper
/// triangle is read (writers may fill diagonal blocks whole: fixed-length loops).
pub type Gram = SMatrix<f64, NA, NA>;
/// The information RᵀR of a factor (upper triangle).
pub type Information = SMatrix<f64, N, N>;

#[derive(Clone)]
pub struct Srif {
    pub r: Box<Factor>,
}

impl Srif {
    /// Independent prior with the given 1σ per state (δ = 0 at the prior mean).
    pub fn from_sigmas(sigma: &StateVec) -> Srif {
        let mut r = Box::new(Factor::zeros());
        for i in 0..N {
            r[(i, i)] = 1.0 / sigma[i];
        }
        Srif { r }
    }

    pub fn copy_from(&mut self, other: &Srif) {
        self.r.copy_from(&other.r);
    }

    /// Merge rows `0..m` of `block` (cost ‖A·δ − b‖², b in column N). Columns before
    /// `first_col` must be zero in those rows. The block is destroyed.
    pub fn merge<const M: usize>(
        &mut self,
        block: &mut SMatrix<f64, M, NA>,
        m: usize,
        first_col: usize,
    ) {
        // Column-major storage: a block column is contiguous over its rows, so the inner
        // loops below run over contiguous memory.
        let r = self.r.as_mut_slice();
        let b = block.as_mut_slice();
        for j in first_col..N {
            let bj = &b[j * M..j * M + m];
            let sigma = dot(bj, bj);
            if sigma == 0.0 {
                continue;
            }
            let a = r[j * N + j];
            let norm = (a * a + sigma).sqrt();
            let alpha = if a > 0.0 { -norm } else { norm };
            let v0 = a - alpha;
            let beta = 2.0 / (v0 * v0 + sigma);
            let (head, tail) = b.split_at_mut((j + 1) * M);
            let bj = &head[j * M..j * M + m];
            for l in 0..NA - j - 1 {
                let col = &mut tail[l * M..l * M + m];
                let rl = &mut r[(j + 1 + l) * N + j];
                let s = beta * (v0 * *rl + dot(bj, col));
                if s == 0.0 {
                    continue;
                }
                *rl -= s * v0;
                for (c, x) in col.iter_mut().zip(bj.iter()) {
                    *c -= s * x;
                }
            }
            r[j * N + j] = alpha;
            b[j * M..j * M + m].fill(0.0);
        }
    }

    /// RᵀR (upper triangle): what [`merge_gram`](Self::merge_gram) adds an epoch's rows
    /// to. It depends on R alone, so a [`shift`](Self::shift) leaves it valid.
    pub fn information(&self, out: &mut Information) {
        let r = self.r.as_slice();
        for j in 0..N {
            let rj = &r[j * N..j * N + j + 1];
            for i in 0..=j {
                out[(i, j)] = dot(&r[i * N..i * N + i + 1], &rj[..i + 1]);
            }
        }
    }

    /// Merge rows given by their Gram matrix `g` (upper triangle) into the factor whose
    /// information `p` = RᵀR is given: [R | z] becomes the Cholesky factor of
    /// [R | z]ᵀ[R | z] + g without its last row (the remaining cost). This is the
    /// Householder merge of those rows up to rounding (and the signs of R's rows: the
    /// diagonal comes out positive), with a cost independent of the number of rows, and
    /// its backward error is of the same order: ε·‖aᵢ‖·‖aⱼ‖ on each information entry
    /// for either. Returns false, leaving the factor as it was, if the sum is not
    /// positive definite (non-finite rows).
    pub fn merge_gram(&mut self, p: &Information, g: &Gram) -> bool {
        let mut u = Factor::zeros();
        {
            let (r, u) = (self.r.as_slice(), u.as_mut_slice());
            let z = &r[N * N..];
            for j in 0..N {
                for i in 0..=j {
                    u[j * N + i] = p[(i, j)] + g[(i, j)];
                }
                u[N * N + j] = dot(&r[j * N..j * N + j + 1], &z[..j + 1]) + g[(j, N)];
            }
            // in place, column by column: u[.., j] ← Uᵀ⁻¹ u[.., j] over its upper part
            for j in 0..NA {
                let (head, tail) = u.split_at_mut(j * N);
                let cj = &mut tail[..N];
                let top = j.min(N);
                for i in 0..top {
                    let s = cj[i] - dot(&head[i * N..i * N + i], &cj[..i]);
                    cj[i] = s / head[i * N + i];
                }
                if j < N {
                    let d = cj[j] - dot(&cj[..j], &cj[..j]);
                    if !(d > 0.0) {
                        return false;
                    }
                    cj[j] = d.sqrt();
                } else if !cj.iter().all(|x| x.is_finite()) {
                    return false;
                }
            }
        }
        self.r.copy_from(&u);
        true
    }

    /// δ minimising the cost (back substitution; R is never singular: unused slots keep
    /// their identity prior).
    pub fn solve(&self) -> StateVec {
        let r = &*self.r;
        let mut x = StateVec::zeros();
        for i in (0..N).rev() {
            let mut s = r[(i, N)];
            for j in i + 1..N {
                s -= r[(i, j)] * x[j];
            }
            x[i] = s / r[(i, i)];
        }
        x
    }

    /// The remaining cost ‖z‖² is dropped: after a solve the estimate moved to the minimum.
    /// Re-centre the factor on an estimate moved by `e` (⊟) from where it was centred:
    /// z ← z − R·e. After a full Gauss–Newton step z becomes 0; after a shortened one the
    /// part of the step not taken stays in z instead of being thrown away.
    pub fn shift(&mut self, e: &StateVec) {
        let r = &mut *self.r;
        for i in 0..N {
            let mut s = 0.0;
            for j in i..N {
                s += r[(i, j)] * e[j];
            }
            r[(i, N)] -= s;
        }
    }

    /// Give the unused slot `slot` the prior of a new pose (its block is still the
    /// untouched identity of an unused slot).
    pub fn open_slot(&mut self, slot: usize, sigma: &[f64; POSE_DIM]) {
        for k in 0..POSE_DIM {
            let c = slot * POSE_DIM + k;
            self.r[(c, c)] = 1.0 / sigma[k];
        }
    }

    /// Marginalise pose slot 0 and open an empty newest slot with the given prior sigmas:
    /// dropping the leading block of R is exact marginalisation because it is triangular
    /// and z = 0 (called only after a solve).
    pub fn slide(&mut self, new_slot_sigma: &[f64; POSE_DIM]) {
        let r = &mut *self.r;
        let pn = CALIB - POSE_DIM; // first column of the new newest slot
        for i in 0..pn {
            for c in i..pn {
                r[(i, c)] = r[(i + POSE_DIM, c + POSE_DIM)];
            }
            for c in CALIB..NA {
                r[(i, c)] = r[(i + POSE_DIM, c)];
            }
        }
        for i in pn..CALIB {
            for c in 0..NA {
                r[(i, c)] = 0.0;
            }
            r[(i, i)] = 1.0 / new_slot_sigma[i - pn];
        }
        for i in 0..N {
            for c in pn..CALIB {
                if i != c {
                    r[(i, c)] = 0.0;
                }
            }
        }
    }

    /// Process noise on the states `first..first + sigma.len()` (see [`add_noise`]).
    pub fn add_noise(&mut self, first: usize, sigma: &[f64]) {
        add_noise(&mut self.r, first, sigma);
    }

    /// Marginal covariance of the calibration block: (R_cc^T R_cc)^-1 from the trailing block.
    pub fn calib_covariance(&self) -> SMatrix<f64, CALIB_DIM, CALIB_DIM> {
        let rcc: SMatrix<f64, CALIB_DIM, CALIB_DIM> = self
            .r
            .fixed_view::<CALIB_DIM, CALIB_DIM>(CALIB, CALIB)
            .into();
        let inv = rcc
            .try_inverse()
            .unwrap_or_else(|| SMatrix::from_element(f64::NAN));
        inv * inv.transpose()
    }

    /// The K pose states from `col` on split into what the calibration explains and the
    /// rest. With R = [A B; 0 C] (poses, calibration) the calibration error is C⁻¹u,
    /// u ~ N(0, I), and the poses' error is G·u + w with G = −A⁻¹BC⁻¹ and w independent
    /// of u, Cov(w) = A⁻¹A⁻ᵀ: returns (Cov(w), G) for those K states, so that their
    /// marginal covariance is Cov(w) + G·Gᵀ. What step 2 needs to treat the calibration
    /// error as one error shared by all increments, not as fresh noise in each.
    pub fn pose_given_calibration<const K: usize>(
        &self,
        col: usize,
    ) -> (SMatrix<f64, K, K>, SMatrix<f64, K, CALIB_DIM>) {
        let r = &*self.r;
        // M = B·C⁻¹, row by row (x·C = b: forward substitution over C's columns)
        let mut m = SMatrix::<f64, CALIB, CALIB_DIM>::zeros();
        for i in 0..CALIB {
            for j in 0..CALIB_DIM {
                let mut s = r[(i, CALIB + j)];
                for l in 0..j {
                    s -= m[(i, l)] * r[(CALIB + l, CALIB + j)];
                }
                m[(i, j)] = s / r[(CALIB + j, CALIB + j)];
            }
        }
        // Yᵀ: the K rows of A⁻¹, by one forward substitution that serves both
        let y = self.unit_solve::<K, CALIB>(col);
        (y.transpose() * y, -(y.transpose() * m))
    }

    /// Y = A^-T E over the factor's leading M × M block A, E the unit columns
    /// col..col+K: its transpose is those K rows of A⁻¹.
    fn unit_solve<const K: usize, const M: usize>(&self, col: usize) -> SMatrix<f64, M, K> {
        let r = &*self.r;
        let mut y = SMatrix::<f64, M, K>::zeros();
        for k in 0..K {
            for i in 0..M {
                let mut s = if i == col + k { 1.0 } else { 0.0 };
                for j in 0..i {
                    s -= r[(j, i)] * y[(j, k)];
                }
                y[(i, k)] = s / r[(i, i)];
            }
        }
        y
    }
}

/// Process noise on the states `first..first + sigma.len()` of a square-root information
/// factor [R | Z] (n × C: Z the right-hand side and any columns that follow it along,
/// such as consider parameters' columns, or none): x ← x + w with w ~ N(0, diag(σ²)),
/// which re-opens their uncertainty. The square-root time update: stack the noise prior and the factor in the
/// variables (w, x_new) — R·x_old = z with x_old = x_new − E·w —, triangularise, and drop
/// w's rows (marginalise it). Allocates: it runs when a drift has been detected, never
/// per epoch.
pub fn add_noise<const R: usize, const C: usize>(
    r: &mut SMatrix<f64, R, C>,
    first: usize,
    sigma: &[f64],
) {
    let (n, q) = (R, sigma.len());
    assert!(C >= n && first + q <= n);
    let mut m = nalgebra::DMatrix::<f64>::zeros(q + n, q + C);
    for (k, s) in sigma.iter().enumerate() {
        m[(k, k)] = 1.0 / s;
    }
    for i in 0..n {
        for k in 0..q {
            m[(q + i, k)] = -r[(i, first + k)];
        }
        for j in 0..C {
            m[(q + i, q + j)] = r[(i, j)];
        }
    }
    let t = m.qr().unpack_r();
    for i in 0..n {
        // a row may be negated freely: keep the diagonal positive
        let sign = if t[(q + i, q + i)] < 0.0 { -1.0 } else { 1.0 };
        for j in 0..C {
            r[(i, j)] = if j < i { 0.0 } else { sign * t[(q + i, q + j)] };
        }
    }
}

/// Dot product with eight independent partial sums: a plain `sum()` is one serial chain
/// of additions (floating point is not reassociated), this lets the compiler use SIMD.
#[inline]
pub fn dot(a: &[f64], b: &[f64]) -> f64 {
    let mut acc = [0.0; 8];
    let (ca, cb) = (a.chunks_exact(8), b.chunks_exact(8));
    let tail: f64 = ca
        .remainder()
        .iter()
        .zip(cb.remainder())
        .map(|(x, y)| x * y)
        .sum();
    for (x, y) in ca.zip(cb) {
        for k in 0..8 {
            acc[k] += x[k] * y[k];
        }
    }
    acc.iter().sum::<f64>() + tail
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::DMatrix;
    use rand::{Rng, SeedableRng};

    /// Process noise adds its variance to the covariance and keeps the estimate.
    #[test]
    fn add_noise_adds_variance_and_keeps_the_solution() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(5);
        let mut f = Srif::from_sigmas(&StateVec::from_element(0.7));
        let mut block = SMatrix::<f64, 90, NA>::from_fn(|_, _| rng.gen_range(-1.0..1.0));
        f.merge(&mut block, 90, 0);
        let dense = |f: &Srif| {
            let r = DMatrix::from_fn(N, N, |i, j| f.r[(i, j)]);
            let inv = r.clone().try_inverse().unwrap();
            (&inv * inv.transpose(), f.solve())
        };
        let (p0, x0) = dense(&f);
        let sigma = [0.3, 0.01, 2.0];
        f.add_noise(CALIB + 4, &sigma);
        let (p1, x1) = dense(&f);
        for i in 0..N {
            assert!((x1[i] - x0[i]).abs() < 1e-9 * (1.0 + x0[i].abs()));
            for j in 0..N {
                let mut want = p0[(i, j)];
                if i == j && (CALIB + 4..CALIB + 7).contains(&i) {
                    want += sigma[i - CALIB - 4].powi(2);
                }
                assert!(
                    (p1[(i, j)] - want).abs() < 1e-9 * (1.0 + want.abs()),
                    "{i} {j}"
                );
            }
            assert!(f.r[(i, i)] > 0.0);
        }
    }

    /// The split of a pose block by the calibration reproduces the dense covariance: the
    /// marginal is Cov(w) + G·Gᵀ, the cross-covariance with the calibration G·C⁻ᵀ.
    #[test]
    fn pose_given_calibration_matches_the_dense_covariance() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(9);
        let mut f = Srif::from_sigmas(&StateVec::from_element(0.7));
        let mut block = SMatrix::<f64, 90, NA>::from_fn(|_, _| rng.gen_range(-1.0..1.0));
        f.merge(&mut block, 90, 0);
        let r = DMatrix::from_fn(N, N, |i, j| f.r[(i, j)]);
        let inv = r.try_inverse().unwrap();
        let p = &inv * inv.transpose();
        let c_inv = inv
            .view((CALIB, CALIB), (CALIB_DIM, CALIB_DIM))
            .into_owned();
        let col = POSE_DIM;
        let (w, g) = f.pose_given_calibration::<12>(col);
        let marginal = w + g * g.transpose();
        let cross = DMatrix::from_fn(12, CALIB_DIM, |i, j| g.row(i).dot(&c_inv.row(j)));
        for i in 0..12 {
            for j in 0..12 {
                let want = p[(col + i, col + j)];
                assert!(
                    (marginal[(i, j)] - want).abs() < 1e-9 * (1.0 + want.abs()),
                    "{i} {j}"
                );
            }
            for j in 0..CALIB_DIM {
                let want = p[(col + i, CALIB + j)];
                assert!(
                    (cross[(i, j)] - want).abs() < 1e-9 * (1.0 + want.abs()),
                    "{i} c{j}"
                );
            }
        }
        // the calibration explains part of the poses' uncertainty, not all of it
        assert!(w.trace() > 0.0 && (g * g.transpose()).trace() > 0.0);
    }

    /// Merging random rows equals the normal-equation solution of the stacked system.
    #[test]
    fn merge_matches_normal_equations() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(3);
        let sig = StateVec::from_fn(|i, _| 0.5 + i as f64 * 0.01);
        let mut f = Srif::from_sigmas(&sig);
        let mut info = DMatrix::<f64>::zeros(N, N);
        let mut rhs = DMatrix::<f64>::zeros(N, 1);
        for i in 0..N {
            info[(i, i)] = 1.0 / (sig[i] * sig[i]);
        }
        for _ in 0..20 {
            let first = rng.gen_range(0..N);
            let m = rng.gen_range(1..MAX_ROWS);
            let mut b = Block::zeros();
            for i in 0..m {
                for c in first..NA {
                    b[(i, c)] = rng.gen_range(-1.0..1.0);
                }
                for c in 0..N {
                    for d in 0..N {
                        info[(c, d)] += b[(i, c)] * b[(i, d)];
                    }
                    rhs[c] += b[(i, c)] * b[(i, N)];
                }
            }
            f.merge(&mut b, m, first);
        }
        let x = info.clone().cholesky().unwrap().solve(&rhs);
        let y = f.solve();
        for i in 0..N {
            assert!((x[i] - y[i]).abs() < 1e-9 * (1.0 + x[i].abs()));
        }
        let r: DMatrix<f64> = DMatrix::from_fn(N, N, |i, j| f.r[(i, j)]);
        assert!((r.transpose() * &r - &info).norm() < 1e-9 * info.norm());
        let cov = info.try_inverse().unwrap();
        let cc = f.calib_covariance();
        for i in 0..CALIB_DIM {
            assert!(
                (cc[(i, i)] - cov[(CALIB + i, CALIB + i)]).abs()
                    < 1e-9 * cov[(CALIB + i, CALIB + i)]
            );
        }
    }

    /// Rows merged as a Gram matrix give the factor the Householder merge gives: the same
    /// information, right-hand side (up to the rows' signs) and solution.
    #[test]
    fn merge_gram_matches_householder() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(8);
        let sig = StateVec::from_fn(|i, _| 0.5 + i as f64 * 0.01);
        let (mut a, mut b) = (Srif::from_sigmas(&sig), Srif::from_sigmas(&sig));
        let mut p = Information::zeros();
        for round in 0..6 {
            let mut g = Gram::zeros();
            for _ in 0..5 {
                let first = rng.gen_range(0..N);
                let m = rng.gen_range(1..MAX_ROWS);
                let mut blk = Block::zeros();
                for i in 0..m {
                    for c in first..NA {
                        // rows of very different scales, as whitened rows are
                        blk[(i, c)] = rng.gen_range(-1.0..1.0) * 10f64.powi(c as i32 % 5);
                    }
                }
                for j in 0..NA {
                    for i in 0..=j {
                        g[(i, j)] += (0..m).map(|r| blk[(r, i)] * blk[(r, j)]).sum::<f64>();
                    }
                }
                a.merge(&mut blk, m, first);
            }
            b.information(&mut p);
            assert!(b.merge_gram(&p, &g));
            let (ra, rb) = (
                DMatrix::from_fn(N, NA, |i, j| a.r[(i, j)]),
                DMatrix::from_fn(N, NA, |i, j| b.r[(i, j)]),
            );
            let (ia, ib) = (ra.transpose() * &ra, rb.transpose() * &rb);
            for j in 0..NA {
                for i in 0..NA {
                    let scale = (ia[(i, i)] * ia[(j, j)]).sqrt();
                    assert!(
                        (ia[(i, j)] - ib[(i, j)]).abs() < 1e-12 * scale,
                        "{round}: {i} {j}"
                    );
                }
            }
            let (xa, xb) = (a.solve(), b.solve());
            for i in 0..N {
                assert!(
                    (xa[i] - xb[i]).abs() < 1e-9 * (1.0 + xa[i].abs()),
                    "{round}: x {i}"
                );
                assert!(b.r[(i, i)] > 0.0);
            }
            // the next round shifts first, as a Gauss–Newton pass does
            let e = StateVec::from_fn(|i, _| 0.01 * i as f64);
            a.shift(&e);
            b.shift(&e);
        }
        let mut nan = Gram::zeros();
        nan[(3, 3)] = f64::NAN;
        let before = b.r.clone();
        assert!(!b.merge_gram(&p, &nan));
        assert_eq!(*b.r, *before);
    }

    /// Sliding equals the Schur complement (marginal) of the leading pose block.
    #[test]
    fn slide_is_marginalisation() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(4);
        let mut f = Srif::from_sigmas(&StateVec::from_element(1.0));
        let mut b = Block::zeros();
        for i in 0..MAX_ROWS {
            for c in 0..N {
                b[(i, c)] = rng.gen_range(-1.0..1.0);
            }
        }
        f.merge(&mut b, MAX_ROWS, 0);
        let full: DMatrix<f64> = DMatrix::from_fn(N, N, |i, j| f.r[(i, j)]);
        let cov = (full.transpose() * &full).try_inverse().unwrap();
        f.slide(&[2.0; POSE_DIM]);
        let r: DMatrix<f64> = DMatrix::from_fn(N, N, |i, j| f.r[(i, j)]);
        let cov2 = (r.transpose() * &r).try_inverse().unwrap();
        // old slot s+1 is new slot s; calibration stays put
        for i in 0..CALIB - POSE_DIM {
            assert!((cov2[(i, i)] - cov[(i + 6, i + 6)]).abs() < 1e-9 * cov[(i + 6, i + 6)]);
        }
        for i in CALIB..N {
            assert!((cov2[(i, i)] - cov[(i, i)]).abs() < 1e-9 * cov[(i, i)]);
        }
        let pn = CALIB - POSE_DIM;
        assert!((cov2[(pn, pn)] - 4.0).abs() < 1e-12);
    }
}
