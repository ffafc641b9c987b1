//! Isolating a detected drift: which of the re-opened groups moved.
//!
//! A change that alarms one group pulls every group correlated with it, and in the few
//! epochs a detection takes they cannot be told apart: a right-camera principal-point
//! shift is, to first order, a stereo rotation, and also a left-camera shift with the
//! rig turned (the poses absorb the turn). So all of them are re-opened. The data after
//! the change do tell them apart, and a group that did not move should get back what it
//! knew: re-opened for nothing it re-converges from scratch, and drags the others'
//! re-convergence with it (a 1 px right cx shift at epoch 300, left intrinsics
//! re-opened with it: the right cx 1.8× less accurate 100 epochs on than before).
//!
//! [`Reopening`] keeps the calibration and its marginal square-root information from
//! before the epochs that alarmed (they may already carry the change), and the process
//! noise the re-opening added. Some epochs later each hypothesis "only the groups G
//! moved" (G a proper subset of the re-opened ones) is tested: what re-opening the others
//! took away, fused back as a measurement of the calibration at its value before, must
//! agree with the estimate now (the innovation's χ² below the 1 − α quantile). Of the
//! hypotheses kept the one that moves the fewest parameters wins (then the smaller χ² over
//! its quantile: the fewest moved is the physically likely one, and the wrong ones are
//! rejected by factors of 10–100 in the drift runs), and its information is what the
//! caller fuses. In a linear Gaussian model, re-opened from that same information, this
//! ends exactly where re-opening only G would have (`tests` below). Approximations here:
//! the filter re-opened its factor a few epochs later than the information kept (those
//! epochs' information about the groups given back is lost); the poses the re-opening
//! shared with the calibration are left out (they have left the window by then); and
//! the innovation's covariance I + L·P·Lᵀ treats the measurement as independent of the
//! estimate now, which holds in the limit of re-opening noise large against what was
//! known (the exact statistic is 1–18 % larger in the drift runs: the test leans, a
//! little, towards "did not move").
//!
//! Pure, and it runs once per detection: it may allocate.

use crate::chi2;
use crate::drift::Group;
use crate::srif::add_noise;
use nalgebra::{DMatrix, SMatrix, SVector, SymmetricEigen};

/// What a re-opening changed, to be undone where the change was not.
#[derive(Clone, Debug)]
pub struct Reopening<const N: usize, const G: usize> {
    /// The epoch whose update was undone and re-opened.
    pub epoch: u32,
    groups: [Group; G],
    reopened: [bool; G],
    /// The calibration's marginal square-root information before (upper triangular).
    r_before: SMatrix<f64, N, N>,
    /// The process noise, 1σ per parameter (0 where none).
    sigma: SVector<f64, N>,
}

/// The hypothesis kept.
#[derive(Clone, Debug)]
pub struct Verdict<const N: usize, const G: usize> {
    /// Per group: whether it moved.
    pub moved: [bool; G],
    /// Square root of the information to fuse back, as rows (rank ≤ N; zero rows pad):
    /// the measurement rows·(c − c_before) ~ N(0, I).
    pub rows: SMatrix<f64, N, N>,
    /// The innovation's χ², its degrees of freedom and its 1 − α quantile.
    pub chi2: f64,
    pub dof: usize,
    pub threshold: f64,
}

impl<const N: usize, const G: usize> Reopening<N, G> {
    pub fn new(
        epoch: u32,
        groups: [Group; G],
        reopened: [bool; G],
        r_before: SMatrix<f64, N, N>,
        sigma: SVector<f64, N>,
    ) -> Self {
        Reopening {
            epoch,
            groups,
            reopened,
            r_before,
            sigma,
        }
    }

    /// A further re-opening before this one was isolated (the test alarmed again while
    /// the estimate re-converged): the information to give back is still what was known
    /// before the first, now about the groups either re-opened.
    pub fn extend(&mut self, epoch: u32, reopened: [bool; G], sigma: &SVector<f64, N>) {
        self.epoch = epoch;
        for (a, b) in self.reopened.iter_mut().zip(reopened) {
            *a |= b;
        }
        self.sigma = self.sigma.zip_map(sigma, f64::max);
    }

    /// Per group: whether it was re-opened.
    pub fn reopened(&self) -> [bool; G] {
        self.reopened
    }

    /// The hypothesis to keep, from the estimate now: `d` = c_now ⊟ c_before and its
    /// covariance `cov_now`. None when only "every re-opened group moved" survives
    /// (nothing to give back), or when the inputs are not finite.
    pub fn decide(
        &self,
        d: &SVector<f64, N>,
        cov_now: &SMatrix<f64, N, N>,
        alpha: f64,
    ) -> Option<Verdict<N, G>> {
        if !d.iter().chain(cov_now.iter()).all(|x| x.is_finite()) {
            return None;
        }
        let all = self.information(&self.reopened);
        let mut best: Option<(usize, f64, Verdict<N, G>)> = None;
        for mask in 0..1u32 << G {
            let moved: [bool; G] = core::array::from_fn(|g| mask & (1 << g) != 0);
            if moved.iter().zip(&self.reopened).any(|(&m, &r)| m && !r) || moved == self.reopened {
                continue; // only proper subsets of what was re-opened
            }
            let Some(v) = self.test(moved, &all, d, cov_now, alpha) else {
                continue;
            };
            let size: usize = (0..G)
                .filter(|&g| moved[g])
                .map(|g| self.groups[g].len)
                .sum();
            let score = v.chi2 / v.threshold;
            if best
                .as_ref()
                .is_none_or(|(s, q, _)| size < *s || (size == *s && score < *q))
            {
                best = Some((size, score, v));
            }
        }
        best.map(|(_, _, v)| v)
    }

    /// The hypothesis that only `moved` moved, if the data do not reject it.
    fn test(
        &self,
        moved: [bool; G],
        all: &SMatrix<f64, N, N>,
        d: &SVector<f64, N>,
        cov_now: &SMatrix<f64, N, N>,
        alpha: f64,
    ) -> Option<Verdict<N, G>> {
        let gain = self.information(&moved) - all;
        let gain = DMatrix::from_column_slice(N, N, gain.as_slice());
        // bounded: nalgebra's unbounded iteration can loop for ever on some inputs
        let eig = SymmetricEigen::try_new(0.5 * (&gain + gain.transpose()), f64::EPSILON, 1000)?;
        let max = eig.eigenvalues.max();
        if !(max > 0.0) {
            return None;
        }
        let mut rows = SMatrix::<f64, N, N>::zeros();
        let mut dof = 0;
        for k in 0..N {
            let l = eig.eigenvalues[k];
            if l > 1e-10 * max {
                for j in 0..N {
                    rows[(dof, j)] = eig.eigenvectors[(j, k)] * l.sqrt();
                }
                dof += 1;
            }
        }
        // innovation ν = rows·(c_before − c_now), Cov(ν) = I + rows·P_now·rowsᵀ
        let l = rows.rows(0, dof);
        let nu = -(l * d);
        let s = DMatrix::<f64>::identity(dof, dof) + l * cov_now * l.transpose();
        let chi2 = (nu.transpose() * s.cholesky()?.solve(&nu))[(0, 0)];
        let threshold = chi2::quantile(dof, 1.0 - alpha);
        (chi2 < threshold).then_some(Verdict {
            moved,
            rows,
            chi2,
            dof,
            threshold,
        })
    }

    /// The information the calibration would have had if only the groups `open` had been
    /// re-opened.
    fn information(&self, open: &[bool; G]) -> SMatrix<f64, N, N> {
        let mut r = self.r_before;
        for (g, _) in self.groups.iter().zip(open).filter(|(_, o)| **o) {
            // one parameter at a time: independent noise, and a zero σ adds none
            for i in (g.first..g.first + g.len).filter(|&i| self.sigma[i] > 0.0) {
                add_noise(&mut r, i, &[self.sigma[i]]);
            }
        }
        r.transpose() * r
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand::rngs::StdRng;
    use rand_distr::{Distribution, StandardNormal};

    type M5 = SMatrix<f64, 5, 5>;
    type V5 = SVector<f64, 5>;

    const GROUPS: [Group; 3] = [
        Group {
            name: "a",
            flag: "A",
            first: 0,
            len: 2,
        },
        Group {
            name: "b",
            flag: "B",
            first: 2,
            len: 2,
        },
        Group {
            name: "c",
            flag: "C",
            first: 4,
            len: 1,
        },
    ];
    const SIGMA: f64 = 10.0;

    /// Information after process noise of SIGMA on the groups `open` (covariance form:
    /// independent of the square-root arithmetic under test).
    fn reopened(info: &M5, open: [bool; 3]) -> M5 {
        let mut p = info.try_inverse().unwrap();
        for (grp, _) in GROUPS.iter().zip(open).filter(|(_, o)| *o) {
            for i in grp.first..grp.first + grp.len {
                p[(i, i)] += SIGMA * SIGMA;
            }
        }
        p.try_inverse().unwrap()
    }

    struct Run {
        reopening: Reopening<5, 3>,
        c_before: V5,
        info_before: M5,
        /// Post-change data: their information and Hᵀy.
        info_post: M5,
        hty_post: V5,
    }

    /// Linear Gaussian data before and after a jump `w` (rows with correlated groups),
    /// every group re-opened at the change.
    fn run(w: V5, seed: u64) -> Run {
        let mut rng = StdRng::seed_from_u64(seed);
        let mut n = || -> f64 { StandardNormal.sample(&mut rng) };
        let mut data = |rows: usize, x: &V5| {
            let mix = M5::from_fn(|i, j| if i == j { 1.0 } else { 0.4 });
            let h = nalgebra::DMatrix::<f64>::from_fn(rows, 5, |_, _| n()) * mix;
            let y = &h * x + nalgebra::DVector::from_fn(rows, |_, _| 0.3 * n());
            let h = h / 0.3;
            let y = y / 0.3;
            let info = M5::from_fn(|i, j| h.column(i).dot(&h.column(j)));
            let hty = V5::from_fn(|i, _| h.column(i).dot(&y));
            (info, hty)
        };
        let x_old = V5::zeros();
        let (info_before, hty) = data(300, &x_old);
        let c_before = info_before.try_inverse().unwrap() * hty;
        let (info_post, hty_post) = data(60, &(x_old + w));
        let r = info_before.cholesky().unwrap().l().transpose();
        let reopening = Reopening::new(7, GROUPS, [true; 3], r, V5::repeat(SIGMA));
        Run {
            reopening,
            c_before,
            info_before,
            info_post,
            hty_post,
        }
    }

    /// The posterior (mean, information) from the pre-change estimate re-opened on
    /// `open`, and the post-change data.
    fn posterior(r: &Run, open: [bool; 3]) -> (V5, M5) {
        let prior = reopened(&r.info_before, open);
        let info = prior + r.info_post;
        let mean = info.try_inverse().unwrap() * (prior * r.c_before + r.hty_post);
        (mean, info)
    }

    /// Given back, the information makes the estimate what re-opening only the group
    /// that moved would have given, to rounding.
    #[test]
    fn giving_back_equals_reopening_only_what_moved() {
        for seed in 0..5 {
            let r = run(V5::new(0.0, 0.0, 3.0, -2.0, 0.0), seed);
            let (c_now, info_now) = posterior(&r, [true; 3]);
            let p_now = info_now.try_inverse().unwrap();
            let v = r
                .reopening
                .decide(&(c_now - r.c_before), &p_now, 1e-3)
                .expect("a hypothesis");
            assert_eq!(v.moved, [false, true, false], "seed {seed}");
            assert!(v.chi2 < v.threshold && v.dof == 3);
            let back = v.rows.transpose() * v.rows;
            let info = info_now + back;
            let mean = info.try_inverse().unwrap() * (info_now * c_now + back * r.c_before);
            let (want_mean, want_info) = posterior(&r, [false, true, false]);
            assert!(
                (info - want_info).norm() < 1e-9 * want_info.norm(),
                "seed {seed}"
            );
            assert!((mean - want_mean).norm() < 1e-9 * (1.0 + want_mean.norm()));
        }
    }

    /// Nothing moved: everything comes back, and the estimate is the one never re-opened.
    #[test]
    fn a_false_alarm_gives_everything_back() {
        let r = run(V5::zeros(), 3);
        let (c_now, info_now) = posterior(&r, [true; 3]);
        let v = r
            .reopening
            .decide(
                &(c_now - r.c_before),
                &info_now.try_inverse().unwrap(),
                1e-3,
            )
            .unwrap();
        assert_eq!(v.moved, [false; 3]);
        let info = info_now + v.rows.transpose() * v.rows;
        let (_, want) = posterior(&r, [false; 3]);
        assert!((info - want).norm() < 1e-9 * want.norm());
    }

    /// Every group moved: nothing is given back.
    #[test]
    fn when_every_group_moved_nothing_comes_back() {
        let r = run(V5::new(2.0, 0.0, -3.0, 0.0, 2.5), 4);
        let (c_now, info_now) = posterior(&r, [true; 3]);
        let p_now = info_now.try_inverse().unwrap();
        assert!(
            r.reopening
                .decide(&(c_now - r.c_before), &p_now, 1e-3)
                .is_none()
        );
        let nan = V5::repeat(f64::NAN);
        assert!(r.reopening.decide(&nan, &p_now, 1e-3).is_none());
    }

    /// A second re-opening before the isolation widens what is tested and given back.
    #[test]
    fn a_further_reopening_extends_the_groups() {
        let mut re = Reopening::<5, 3>::new(
            1,
            GROUPS,
            [true, false, false],
            M5::identity(),
            V5::new(SIGMA, SIGMA, 0.0, 0.0, 0.0),
        );
        re.extend(9, [false, false, true], &V5::new(0.0, 0.0, 0.0, 0.0, SIGMA));
        assert_eq!((re.epoch, re.reopened()), (9, [true, false, true]));
        assert_eq!(re.sigma, V5::new(SIGMA, SIGMA, 0.0, 0.0, SIGMA));
    }
}
