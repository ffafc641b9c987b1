//! Drift detection: a score (Rao) test per parameter group on each epoch's update.
//!
//! With the prior mean c⁻ and information I⁻ = (P⁻)⁻¹ of the calibration's marginal
//! before an epoch, and c⁺, P⁺ after it, u = I⁻(c⁺ − c⁻) is the gradient of the epoch's
//! log-likelihood at the prior mean (= Hᵀ S⁻¹ ν in Kalman terms). If nothing changed,
//! u ~ N(0, I⁻ − I⁻ P⁺ I⁻) — exactly so for a linear Gaussian update. The statistic
//! T_g = u_gᵀ Cov(u)_gg⁻¹ u_g is the locally most powerful test that group g alone moved,
//! with the correlations between groups accounted for; it is χ²(dim g) under "no
//! change". A bump gives a persistent pull, so the last `window` epochs' T_g are summed
//! (χ² with the summed degrees of freedom) and compared with the quantile for the chosen
//! false-alarm probability per epoch and group: the union bound then caps the expected
//! number of false alarms of a run at epochs × groups × α.
//!
//! Pure and allocation-free; the caller owns when to re-open a flagged group.

use crate::chi2;
use nalgebra::{SMatrix, SVector};

/// Longest window (epochs) of the sliding sum.
pub const MAX_WINDOW: usize = 16;
/// Largest group (parameters).
pub const MAX_GROUP: usize = 8;

/// A contiguous block of parameters tested together.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Group {
    pub name: &'static str,
    /// The health flag it raises (several groups may share one).
    pub flag: &'static str,
    pub first: usize,
    pub len: usize,
}

#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct GroupStat {
    /// This epoch's statistic and its degrees of freedom.
    pub t: f64,
    pub dof: usize,
    /// The window's sum, its degrees of freedom and the alarm threshold.
    pub sum: f64,
    pub sum_dof: usize,
    pub threshold: f64,
    pub alarm: bool,
}

#[derive(Clone, Copy, Debug)]
struct History {
    t: [f64; MAX_WINDOW],
    dof: [usize; MAX_WINDOW],
    next: usize,
}

impl Default for History {
    fn default() -> Self {
        History {
            t: [0.0; MAX_WINDOW],
            dof: [0; MAX_WINDOW],
            next: 0,
        }
    }
}

pub struct ScoreTest<const N: usize, const G: usize> {
    groups: [Group; G],
    window: usize,
    /// Epochs after the start or a reset before a group may alarm: the first updates of
    /// a (re-)converging estimate are far from linear, and a linear test misreads them.
    warmup: usize,
    alpha: f64,
    history: [History; G],
}

impl<const N: usize, const G: usize> ScoreTest<N, G> {
    /// `alpha`: false-alarm probability per epoch and group.
    pub fn new(groups: [Group; G], window: usize, warmup: usize, alpha: f64) -> Self {
        assert!(
            (1..=MAX_WINDOW).contains(&window)
                && groups
                    .iter()
                    .all(|g| g.len <= MAX_GROUP && g.first + g.len <= N)
        );
        ScoreTest {
            groups,
            window,
            warmup,
            alpha,
            history: [History::default(); G],
        }
    }

    pub fn groups(&self) -> &[Group; G] {
        &self.groups
    }

    /// One epoch: `info_prior` = I⁻, `cov_post` = P⁺, `delta` = c⁺ ⊟ c⁻, and `shared`
    /// the covariance of the part of `delta` that errors outside the update's own model
    /// explain (step 2: step 1's calibration error, which its consider columns carry and
    /// which pulls every pair of a turn alike; zero where there is none).
    pub fn observe(
        &mut self,
        info_prior: &SMatrix<f64, N, N>,
        cov_post: &SMatrix<f64, N, N>,
        delta: &SVector<f64, N>,
        shared: &SMatrix<f64, N, N>,
    ) -> [GroupStat; G] {
        let u = info_prior * delta;
        let cov_u =
            info_prior - info_prior * cov_post * info_prior + info_prior * shared * info_prior;
        let mut out = [GroupStat::default(); G];
        for (k, g) in self.groups.iter().enumerate() {
            let (t, dof) = statistic(&u, &cov_u, g);
            let h = &mut self.history[k];
            let slot = h.next % MAX_WINDOW;
            h.t[slot] = t;
            h.dof[slot] = dof;
            h.next += 1;
            let n = h.next.min(self.window);
            let (mut sum, mut sum_dof) = (0.0, 0);
            for i in 0..n {
                let s = (h.next - 1 - i) % MAX_WINDOW;
                sum += h.t[s];
                sum_dof += h.dof[s];
            }
            let threshold = if sum_dof > 0 {
                chi2::quantile(sum_dof, 1.0 - self.alpha)
            } else {
                f64::INFINITY
            };
            out[k] = GroupStat {
                t,
                dof,
                sum,
                sum_dof,
                threshold,
                alarm: sum > threshold && h.next > self.warmup,
            };
        }
        out
    }

    /// Forget every group's window and warm up again (after a group has been re-opened,
    /// which changes the model all groups are tested against).
    pub fn reset(&mut self) {
        self.history = [History::default(); G];
    }

    /// Whether every group can alarm: its warm-up since the start or the last reset is over.
    pub fn armed(&self) -> bool {
        self.history.iter().all(|h| h.next > self.warmup)
    }

    /// Test from the next epoch on, without the warm-up: for an estimate that is
    /// converged already (resumed from a saved state), whose first updates are linear.
    pub fn skip_warmup(&mut self) {
        for h in &mut self.history {
            h.next = h.next.max(self.warmup);
        }
    }
}

/// T_g and its rank: the pseudo-inverse keeps the directions the epoch informed (an
/// eigenvalue above 1e-9 of the largest), so an epoch that says nothing about a group
/// gives T = 0 with 0 degrees of freedom rather than noise divided by zero.
fn statistic<const N: usize>(
    u: &SVector<f64, N>,
    cov: &SMatrix<f64, N, N>,
    g: &Group,
) -> (f64, usize) {
    let (mut c, mut ug) = ([[0.0; MAX_GROUP]; MAX_GROUP], [0.0; MAX_GROUP]);
    for i in 0..g.len {
        ug[i] = u[g.first + i];
        for j in 0..g.len {
            let (a, b) = (g.first + i, g.first + j);
            c[i][j] = 0.5 * (cov[(a, b)] + cov[(b, a)]);
        }
    }
    if !(ug.iter().chain(c.iter().flatten()).all(|x| x.is_finite())) {
        return (0.0, 0);
    }
    eigen_quadratic(&c, &ug, g.len)
}

/// uᵀ C⁺ u over the leading n×n of `c` by cyclic Jacobi rotations: allocation-free, and
/// for n ≤ 8 a handful of sweeps.
fn eigen_quadratic(
    c: &[[f64; MAX_GROUP]; MAX_GROUP],
    u: &[f64; MAX_GROUP],
    n: usize,
) -> (f64, usize) {
    let mut a = *c;
    let mut v = [[0.0; MAX_GROUP]; MAX_GROUP];
    for (i, row) in v.iter_mut().enumerate().take(n) {
        row[i] = 1.0;
    }
    for _ in 0..30 {
        let mut off = 0.0;
        for p in 0..n {
            for q in p + 1..n {
                off += a[p][q] * a[p][q];
            }
        }
        if off < 1e-30 * (0..n).map(|i| a[i][i] * a[i][i]).sum::<f64>() {
            break;
        }
        for p in 0..n {
            for q in p + 1..n {
                if a[p][q] == 0.0 {
                    continue;
                }
                let theta = (a[q][q] - a[p][p]) / (2.0 * a[p][q]);
                let t = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
                let t = if theta == 0.0 { 1.0 } else { t };
                let (cs, sn) = (1.0 / (t * t + 1.0).sqrt(), t / (t * t + 1.0).sqrt());
                for k in 0..n {
                    let (akp, akq) = (a[k][p], a[k][q]);
                    a[k][p] = cs * akp - sn * akq;
                    a[k][q] = sn * akp + cs * akq;
                }
                for k in 0..n {
                    let (apk, aqk) = (a[p][k], a[q][k]);
                    a[p][k] = cs * apk - sn * aqk;
                    a[q][k] = sn * apk + cs * aqk;
                }
                for row in v.iter_mut().take(n) {
                    let (vkp, vkq) = (row[p], row[q]);
                    row[p] = cs * vkp - sn * vkq;
                    row[q] = sn * vkp + cs * vkq;
                }
            }
        }
    }
    let max = (0..n).map(|i| a[i][i]).fold(0.0, f64::max);
    let (mut t, mut dof) = (0.0, 0);
    for k in 0..n {
        let lambda = a[k][k];
        if lambda > 1e-9 * max && lambda > 0.0 {
            let proj: f64 = (0..n).map(|i| v[i][k] * u[i]).sum();
            t += proj * proj / lambda;
            dof += 1;
        }
    }
    (t, dof)
}

/// Pairs kept for the robust scale of [`JumpTest`].
pub const JUMP_HISTORY: usize = 64;

/// A rotation jump between consecutive epochs that persists: what a knock does to a
/// camera on its mount. The bore-sight's score test sees a knock only slowly (a turn of
/// the camera changes the rotation relation only in turns and the travel direction by a
/// fraction of its noise per epoch), but the epoch pair across the knock carries the
/// whole rotation at once, against increments that are otherwise accurate to a few
/// millidegrees. Each pair's residual e is scaled per axis by the larger of step 1's 1σ
/// of the increment and a robust 1σ of the recent residuals (1.4826 × median absolute
/// value): the GPS/INS attitude errors are measured rather than modelled, because
/// whether they are white or smooth (Gauss–Markov) changes their increments tenfold.
/// A jump alarms one pair later, when the next pair is quiet and the two together still
/// show it: one bad pose gives two opposite jumps, which cancel.
pub struct JumpTest {
    history: [[f64; 3]; JUMP_HISTORY],
    len: usize,
    next: usize,
    /// The previous pair's residual, if it was a jump.
    pending: Option<[f64; 3]>,
    threshold: f64,
}

impl JumpTest {
    pub fn new(alpha: f64) -> Self {
        JumpTest {
            history: [[0.0; 3]; JUMP_HISTORY],
            len: 0,
            next: 0,
            pending: None,
            threshold: chi2::quantile(3, 1.0 - alpha),
        }
    }

    /// One pair's rotation residual (rad) and its model 1σ per axis; true on an alarm.
    pub fn observe(&mut self, e: [f64; 3], sigma: [f64; 3]) -> bool {
        if !e.iter().chain(sigma.iter()).all(|x| x.is_finite()) {
            return false;
        }
        let scale = self.scale(sigma);
        let chi2 = |v: &[f64; 3]| (0..3).map(|i| (v[i] / scale[i]).powi(2)).sum::<f64>();
        let warm = self.len >= JUMP_HISTORY / 2;
        let mut alarm = false;
        if let Some(j) = self.pending.take() {
            let both = [j[0] + e[0], j[1] + e[1], j[2] + e[2]];
            alarm = chi2(&e) < self.threshold && chi2(&both) > self.threshold;
        } else if warm && chi2(&e) > self.threshold {
            self.pending = Some(e);
            return false; // a jump is not part of the noise history
        }
        self.history[self.next] = e;
        self.next = (self.next + 1) % JUMP_HISTORY;
        self.len = (self.len + 1).min(JUMP_HISTORY);
        alarm
    }

    fn scale(&self, sigma: [f64; 3]) -> [f64; 3] {
        let mut out = sigma;
        if self.len < JUMP_HISTORY / 2 {
            return out;
        }
        for (i, o) in out.iter_mut().enumerate() {
            let mut a = [0.0; JUMP_HISTORY];
            for (k, h) in self.history[..self.len].iter().enumerate() {
                a[k] = h[i].abs();
            }
            let a = &mut a[..self.len];
            a.sort_unstable_by(f64::total_cmp);
            *o = o.max(1.4826 * a[self.len / 2]);
        }
        out
    }

    pub fn reset(&mut self) {
        self.pending = None;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand::rngs::StdRng;
    use rand_distr::{Distribution, StandardNormal};

    const GROUPS: [Group; 2] = [
        Group {
            name: "a",
            flag: "A",
            first: 0,
            len: 3,
        },
        Group {
            name: "b",
            flag: "B",
            first: 3,
            len: 2,
        },
    ];

    /// Linear Gaussian epochs y = H c + e, Kalman-updated; a shift of c[4] from epoch 100.
    fn run(shift: f64) -> Vec<[GroupStat; 2]> {
        let mut rng = StdRng::seed_from_u64(7);
        let mut n = || -> f64 { StandardNormal.sample(&mut rng) };
        let mut p = SMatrix::<f64, 5, 5>::identity() * 4.0;
        let mut c = SVector::<f64, 5>::zeros();
        let mut test = ScoreTest::<5, 2>::new(GROUPS, 4, 4, 1e-6);
        let mut out = Vec::new();
        for k in 0..200 {
            let truth =
                SVector::<f64, 5>::from_fn(|i, _| if i == 4 && k >= 100 { shift } else { 0.0 });
            let h = SMatrix::<f64, 4, 5>::from_fn(|_, _| n());
            let y = h * truth + SVector::<f64, 4>::from_fn(|_, _| n());
            let s = h * p * h.transpose() + SMatrix::<f64, 4, 4>::identity();
            let gain = p * h.transpose() * s.try_inverse().unwrap();
            let c_post = c + gain * (y - h * c);
            let p_post = p - gain * h * p;
            let none = SMatrix::zeros();
            out.push(test.observe(&p.try_inverse().unwrap(), &p_post, &(c_post - c), &none));
            c = c_post;
            p = p_post;
        }
        out
    }

    /// An error shared by every epoch's measurements (y = H c + e + F b, b drawn once
    /// per run and ignored by the update: step 1's calibration error in step 2) pulls the
    /// updates alike; declared through `shared`, the statistic is χ² again. Mean over 60
    /// runs × 40 epochs per group against its degrees of freedom.
    #[test]
    fn a_declared_shared_error_keeps_the_statistic_chi2() {
        let mut rng = StdRng::seed_from_u64(11);
        let mut n = || -> f64 { StandardNormal.sample(&mut rng) };
        let (mut with, mut without, mut count) = ([0.0; 2], [0.0; 2], 0.0);
        for _ in 0..60 {
            let b = SVector::<f64, 2>::from_fn(|_, _| n());
            let mut p = SMatrix::<f64, 5, 5>::identity() * 4.0;
            let mut c = SVector::<f64, 5>::zeros();
            // the estimate's sensitivity to b: c = c(b = 0) + S·b
            let mut sens = SMatrix::<f64, 5, 2>::zeros();
            let mut declared = ScoreTest::<5, 2>::new(GROUPS, 1, 0, 1e-6);
            let mut plain = ScoreTest::<5, 2>::new(GROUPS, 1, 0, 1e-6);
            for _ in 0..40 {
                let h = SMatrix::<f64, 4, 5>::from_fn(|_, _| n());
                let f = SMatrix::<f64, 4, 2>::from_fn(|_, _| n());
                let y = f * b + SVector::<f64, 4>::from_fn(|_, _| n());
                let s = h * p * h.transpose() + SMatrix::<f64, 4, 4>::identity();
                let gain = p * h.transpose() * s.try_inverse().unwrap();
                let c_post = c + gain * (y - h * c);
                let p_post = p - gain * h * p;
                let sens_post = sens + gain * (f - h * sens);
                let d = sens_post - sens;
                let info = p.try_inverse().unwrap();
                let a = declared.observe(&info, &p_post, &(c_post - c), &(d * d.transpose()));
                let z = plain.observe(&info, &p_post, &(c_post - c), &SMatrix::zeros());
                for g in 0..2 {
                    with[g] += a[g].t;
                    without[g] += z[g].t;
                }
                count += 1.0;
                (c, p, sens) = (c_post, p_post, sens_post);
            }
        }
        for g in 0..2 {
            let dof = GROUPS[g].len as f64;
            let (w, o) = (with[g] / count, without[g] / count);
            // the runs' draws of b correlate their epochs: a wide tolerance
            assert!((w - dof).abs() < 0.15 * dof, "{g}: declared {w} vs {dof}");
            assert!(o > 1.3 * dof, "{g}: undeclared {o} vs {dof}");
        }
    }

    #[test]
    fn statistic_is_chi2_without_change() {
        let stats = run(0.0);
        for g in 0..2 {
            let mean = stats.iter().map(|s| s[g].t).sum::<f64>() / 200.0;
            let dof = GROUPS[g].len as f64;
            // χ²(dof) mean over 200 draws: ± 3·sqrt(2·dof/200)
            assert!(
                (mean - dof).abs() < 3.0 * (2.0 * dof / 200.0).sqrt(),
                "{g}: {mean}"
            );
            assert!(
                stats
                    .iter()
                    .all(|s| !s[g].alarm && s[g].dof == GROUPS[g].len)
            );
        }
    }

    #[test]
    fn a_shift_alarms_its_own_group_quickly() {
        let stats = run(3.0);
        let first = (100..200).find(|&k| stats[k][1].alarm).unwrap();
        assert!(first <= 104, "{first}");
        assert!(stats[..100].iter().all(|s| !s[0].alarm && !s[1].alarm));
    }

    #[test]
    fn a_persistent_jump_alarms_and_a_bad_pose_does_not() {
        let mut rng = StdRng::seed_from_u64(9);
        let sigma = [1e-4; 3];
        let mut noise = || -> [f64; 3] {
            core::array::from_fn(|_| {
                let g: f64 = StandardNormal.sample(&mut rng);
                1e-4 * g
            })
        };
        let mut test = JumpTest::new(1e-9);
        for _ in 0..200 {
            assert!(!test.observe(noise(), sigma));
        }
        // one bad pose: a jump and its opposite
        let n = noise();
        assert!(!test.observe([n[0] + 0.003, n[1], n[2]], sigma));
        let n = noise();
        assert!(!test.observe([n[0] - 0.003, n[1], n[2]], sigma));
        for _ in 0..10 {
            assert!(!test.observe(noise(), sigma));
        }
        // a knock: one jump, then quiet increments
        let n = noise();
        assert!(!test.observe([n[0], n[1] + 0.0035, n[2]], sigma));
        assert!(test.observe(noise(), sigma));
    }

    #[test]
    fn pseudo_inverse_drops_uninformed_directions() {
        let mut c = [[0.0; MAX_GROUP]; MAX_GROUP];
        c[0][0] = 4.0;
        c[1][1] = 1e-20;
        let u = [2.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0];
        let (t, dof) = eigen_quadratic(&c, &u, 2);
        assert_eq!(dof, 1);
        assert!((t - 1.0).abs() < 1e-12);
    }
}
