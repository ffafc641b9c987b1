//! Batch Gauss–Newton over all epochs with the same track factors as the filter: the
//! reference the recursive filter is checked against (estimate and sigmas), and, at the
//! truth, the bundle-adjustment bound (projecting the point out is its exact Schur
//! complement to first order). Offline only: it allocates freely.

use crate::calib::StereoCalibration;
use crate::camera::CameraModel;
use crate::dataset::Dataset;
use crate::layout::{CALIB, CALIB_DIM, N, POSE_DIM, pose};
use crate::pose::Pose;
use crate::reprojection::{Columns, Geometry, project_out, residuals, triangulate};
use crate::srif::{Block, MAX_ROWS, StateVec};
use crate::state::{Slot, State};
use crate::tracks::{Track, Tracks};
use nalgebra::{DMatrix, DVector, SMatrix};

/// Every track the filter would process, in the order it would.
pub fn collect_tracks(ds: &Dataset) -> Vec<Track> {
    let mut t = Tracks::default();
    let mut out = Vec::new();
    for e in &ds.epochs {
        t.advance(e.index, ds.rows_of(e.index));
        out.extend_from_slice(t.finished());
    }
    if let Some(last) = ds.epochs.last() {
        t.advance(last.index + 1, &[]);
        out.extend_from_slice(t.finished());
    }
    out
}

/// What [`Batch::solve`] holds at its starting value.
#[derive(Clone, Copy, PartialEq)]
pub enum Hold {
    Nothing,
    /// Poses only re-solved (e.g. the cost of a scaled calibration).
    Calibration,
    /// The calibration only (e.g. poses at the truth: what the poses' own uncertainty
    /// does to the calibration).
    Poses,
}

/// Batch state: calibration first (CALIB_DIM), then the poses of epochs 1.. (epoch 0 is
/// the datum).
pub struct Batch<C: CameraModel> {
    pub cal: StereoCalibration<C>,
    pub poses: Vec<Pose>,
    /// Information matrix of the last linearisation.
    pub info: DMatrix<f64>,
    pub chi2: f64,
    pub used: usize,
}

impl<C: CameraModel> Batch<C> {
    pub fn dim(&self) -> usize {
        CALIB_DIM + POSE_DIM * (self.poses.len() - 1)
    }

    /// Linearise every track at the current estimate; returns (information, gradient).
    fn linearise(
        &mut self,
        tracks: &[Track],
        sigma: f64,
        prior: &SMatrix<f64, CALIB_DIM, 1>,
    ) -> DVector<f64> {
        let n = self.dim();
        let mut info = DMatrix::zeros(n, n);
        let mut grad = DVector::zeros(n);
        for i in 0..CALIB_DIM {
            info[(i, i)] = 1.0 / (prior[i] * prior[i]);
        }
        let geo = Geometry::default();
        let (mut block, mut hp) = (Block::zeros(), SMatrix::<f64, MAX_ROWS, 3>::zeros());
        let (mut chi2, mut used) = (0.0, 0);
        for t in tracks {
            let m = t.obs().len();
            let e0 = t.first_epoch as usize;
            let poses = &self.poses[e0..e0 + m];
            // robust cost: a rejected track counts at the gate, so that a worse model
            // cannot lower the cost by rejecting more
            let gate = crate::chi2::quantile(4 * m - 3, 0.999);
            let Ok((p, c2)) = triangulate(&self.cal, poses, t.obs(), sigma, &geo) else {
                chi2 += gate;
                continue;
            };
            if c2 > gate {
                chi2 += gate;
                continue;
            }
            let fixed: Vec<bool> = (0..m).map(|j| e0 + j == 0).collect();
            let cols = Columns {
                pose0: 0,
                fixed: &fixed,
            };
            let Ok(rows) = residuals(&self.cal, poses, t.obs(), &p, &cols, &mut block, &mut hp)
            else {
                continue;
            };
            let (out, c) = project_out(&mut block, &mut hp, rows, 0, sigma);
            chi2 += c;
            used += 1;
            // local column → batch column
            let map = |l: usize| -> Option<usize> {
                if l >= CALIB {
                    Some(l - CALIB)
                } else if l < POSE_DIM * m {
                    let e = e0 + l / POSE_DIM;
                    (e > 0).then(|| CALIB_DIM + POSE_DIM * (e - 1) + l % POSE_DIM)
                } else {
                    None
                }
            };
            let cols: Vec<(usize, usize)> = (0..N).filter_map(|l| map(l).map(|g| (l, g))).collect();
            for r in 0..out {
                for &(a, ga) in &cols {
                    let va = block[(r, a)];
                    if va == 0.0 {
                        continue;
                    }
                    grad[ga] += va * block[(r, N)];
                    for &(b, gb) in &cols {
                        info[(ga, gb)] += va * block[(r, b)];
                    }
                }
            }
        }
        self.info = info;
        self.chi2 = chi2;
        self.used = used;
        grad
    }

    fn retract(&mut self, d: &DVector<f64>) {
        let mut s = State::new(self.cal.clone());
        let mut v = StateVec::zeros();
        v.fixed_rows_mut::<CALIB_DIM>(CALIB)
            .copy_from(&d.rows(0, CALIB_DIM));
        s.retract(&v);
        self.cal = s.cal;
        for (k, p) in self.poses.iter_mut().enumerate().skip(1) {
            let mut st = State::new(self.cal.clone());
            st.slots
                .push(Slot {
                    epoch: k as u32,
                    pose: *p,
                    fixed: false,
                })
                .ok();
            let mut v = StateVec::zeros();
            v.fixed_rows_mut::<POSE_DIM>(pose(0))
                .copy_from(&d.rows(CALIB_DIM + POSE_DIM * (k - 1), POSE_DIM));
            st.retract(&v);
            *p = st.slots[0].pose;
        }
    }

    /// Gauss–Newton from (cal, poses); `prior` is the calibration prior 1σ (internal
    /// units) about `prior_mean`, as in the filter.
    pub fn solve(
        cal: StereoCalibration<C>,
        poses: Vec<Pose>,
        tracks: &[Track],
        sigma: f64,
        prior: &SMatrix<f64, CALIB_DIM, 1>,
        prior_mean: &StereoCalibration<C>,
        iterations: usize,
        hold: Hold,
    ) -> Batch<C> {
        let mut b = Batch {
            cal,
            poses,
            info: DMatrix::zeros(0, 0),
            chi2: 0.0,
            used: 0,
        };
        for _ in 0..iterations {
            let mut g = b.linearise(tracks, sigma, prior);
            // prior pull towards its mean, in the calibration block
            let mut s = State::new(b.cal.clone());
            s.slots.clear();
            let mut m = State::new(prior_mean.clone());
            m.slots.clear();
            let e = s.minus(&m);
            for i in 0..CALIB_DIM {
                g[i] -= e[CALIB + i] / (prior[i] * prior[i]);
            }
            let Some(ch) = b.info.clone().cholesky() else {
                break;
            };
            let mut d = ch.solve(&g);
            // a held block's step is zero, the other block re-solved alone
            let n = b.dim();
            let free = match hold {
                Hold::Nothing => None,
                Hold::Calibration => Some((CALIB_DIM, n - CALIB_DIM)),
                Hold::Poses => Some((0, CALIB_DIM)),
            };
            if let Some((f0, nf)) = free {
                let ip = b.info.view((f0, f0), (nf, nf)).into_owned();
                let Some(cp) = ip.cholesky() else { break };
                let dp = cp.solve(&g.rows(f0, nf).into_owned());
                d.fill(0.0);
                d.rows_mut(f0, nf).copy_from(&dp);
            }
            b.retract(&d);
            if d.amax() < 1e-10 {
                break;
            }
        }
        b.linearise(tracks, sigma, prior);
        b
    }

    /// Robust cost of the last linearisation: Σ min(χ², gate) over all tracks.
    pub fn cost(&self) -> f64 {
        self.chi2
    }

    /// Marginal 1σ of the calibration block (internal units).
    pub fn calib_sigma(&self) -> SMatrix<f64, CALIB_DIM, 1> {
        let cov = self
            .info
            .clone()
            .cholesky()
            .map(|c| c.inverse())
            .unwrap_or_else(|| DMatrix::from_element(self.dim(), self.dim(), f64::NAN));
        SMatrix::from_fn(|i, _| cov[(i, i)].sqrt())
    }
}
