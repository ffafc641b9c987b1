//! Step 1: the recursive stereo auto-calibration. Per epoch, in this order:
//! `open_epoch` (marginalise the oldest pose if the window is full, add the new pose,
//! initialise it), chain rows into tracks, then Gauss–Newton passes that re-linearise
//! the epoch's measurements from the stored pre-epoch factor, gate them, and merge
//! them into the square-root factor. All buffers are allocated in `new`.

use crate::calib::StereoCalibration;
use crate::camera::CameraModel;
use crate::chi2;
use crate::dataset::Row;
use crate::layout::{pose, CALIB, CALIB_DIM, N, NA, POSE_DIM, WINDOW};
use crate::motion;
use crate::so3;
use crate::pose::Pose;
use crate::reprojection::{project_out, residuals, triangulate, Columns, Geometry, Reject};
use crate::sre::{sre_rows, LOCAL};
use crate::srif::{Block, Srif, StateVec, MAX_ROWS};
use crate::state::{Slot, State};
use crate::tracks::{TrackCounts, Tracks, MAX_ROWS as MAX_EPOCH_ROWS};
use nalgebra::{Matrix6, SMatrix, SVector, Vector3};

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Mode {
    /// Null-space-projected reprojection residuals per track (5 rows per 4-view link).
    Full,
    /// The paper's two SREs per 4-view correspondence, Gauss–Helmert whitened.
    Paper,
}

#[derive(Clone, Debug)]
pub struct Config {
    pub mode: Mode,
    pub pixel_sigma: f64,
    pub geometry: Geometry,
    /// Gate probability of the χ² test on each measurement's whitened residual.
    pub gate_p: f64,
    pub min_passes: usize,
    pub max_passes: usize,
    /// Prior 1σ of the calibration block, internal units (layout order).
    pub prior_sigma: SVector<f64, CALIB_DIM>,
    /// Prior 1σ of a new epoch pose about its initialisation: uninformative.
    pub new_pose_sigma: [f64; POSE_DIM],
}

impl Config {
    pub fn new(mode: Mode, pixel_sigma: f64, prior_sigma: SVector<f64, CALIB_DIM>) -> Self {
        Config {
            mode,
            pixel_sigma,
            geometry: Geometry::default(),
            gate_p: 0.999,
            min_passes: 2,
            max_passes: 6,
            prior_sigma,
            new_pose_sigma: [1.0, 1.0, 1.0, 100.0, 100.0, 100.0],
        }
    }
}

/// What happened to one epoch's measurements.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct EpochStats {
    pub epoch: u32,
    pub rows_in: usize,
    pub tracks: TrackCounts,
    /// Measurements (tracks in full mode, correspondences in paper mode) considered.
    pub measurements: usize,
    pub accepted: usize,
    /// Rejections by reason: parallax, depth, triangulation, gate.
    pub rejected: [usize; 4],
    /// χ² and degrees of freedom of the accepted measurements (last pass).
    pub chi2: f64,
    pub dof: usize,
    pub passes: usize,
    /// Whether the pose of this epoch was initialised from its own correspondences.
    pub pose_solved: bool,
}

/// A pose leaving the window, with its marginal covariance (δθ, δX): step 2 input.
#[derive(Clone, Copy, Debug)]
pub struct FinalPose {
    pub epoch: u32,
    pub pose: Pose,
    pub cov: Matrix6<f64>,
}

#[derive(Clone, Copy, Debug)]
pub struct EpochReport {
    pub stats: EpochStats,
    pub pose: Pose,
    pub finalised: Option<FinalPose>,
}

/// Per-measurement scratch of one pass.
struct Scratch {
    block: Block,
    hp: SMatrix<f64, MAX_ROWS, 3>,
    point: [Vector3<f64>; MAX_EPOCH_ROWS],
    chi2: [f64; MAX_EPOCH_ROWS],
    status: [Option<Reject>; MAX_EPOCH_ROWS],
    sre: [SMatrix<f64, 2, { LOCAL + 1 }>; MAX_EPOCH_ROWS],
    ratio: [f64; MAX_EPOCH_ROWS],
    acc: Accumulator,
}

pub struct Estimator<C: CameraModel> {
    cfg: Config,
    state: State<C>,
    srif: Srif,
    pre_srif: Srif,
    pre_state: State<C>,
    tracks: Tracks,
    scratch: Box<Scratch>,
    /// Recent median χ²/dof: widens the gate while the model is still far off.
    gate_scale: f64,
}

impl<C: CameraModel> Estimator<C> {
    pub fn new(initial: StereoCalibration<C>, cfg: Config) -> Self {
        let mut sigma = StateVec::from_element(1.0);
        sigma.fixed_rows_mut::<CALIB_DIM>(CALIB).copy_from(&cfg.prior_sigma);
        let srif = Srif::from_sigmas(&sigma);
        let state = State::new(initial);
        let scratch = Box::new(Scratch {
            block: Block::zeros(),
            hp: SMatrix::zeros(),
            point: [Vector3::zeros(); MAX_EPOCH_ROWS],
            chi2: [0.0; MAX_EPOCH_ROWS],
            status: [None; MAX_EPOCH_ROWS],
            sre: [SMatrix::zeros(); MAX_EPOCH_ROWS],
            ratio: [0.0; MAX_EPOCH_ROWS],
            acc: Accumulator::default(),
        });
        Estimator {
            cfg,
            pre_srif: srif.clone(),
            srif,
            pre_state: state.clone(),
            state,
            tracks: Tracks::default(),
            scratch,
            gate_scale: f64::INFINITY,
        }
    }

    pub fn calibration(&self) -> &StereoCalibration<C> {
        &self.state.cal
    }

    pub fn state(&self) -> &State<C> {
        &self.state
    }

    pub fn config(&self) -> &Config {
        &self.cfg
    }

    /// Marginal covariance of the calibration block (internal units, layout order).
    pub fn calib_covariance(&self) -> SMatrix<f64, CALIB_DIM, CALIB_DIM> {
        self.srif.calib_covariance()
    }

    /// Process epoch `epoch` with its 4-view rows (each referencing epoch − 1).
    pub fn process(&mut self, epoch: u32, rows: &[Row]) -> EpochReport {
        let mut stats = EpochStats { epoch, rows_in: rows.len(), ..EpochStats::default() };
        let finalised = self.open_epoch(epoch, rows, &mut stats);
        if self.cfg.mode == Mode::Full {
            stats.tracks = self.tracks.advance(epoch, rows);
        } else {
            stats.tracks.subsampled = rows.len().saturating_sub(MAX_EPOCH_ROWS);
        }
        self.pre_srif.copy_from(&self.srif);
        self.pre_state.clone_from(&self.state);
        let rows = &rows[..rows.len().min(MAX_EPOCH_ROWS)];
        for pass in 0..self.cfg.max_passes {
            self.srif.copy_from(&self.pre_srif);
            self.srif.shift(&self.state.minus(&self.pre_state));
            let (mut s, accepted_any) = match self.cfg.mode {
                Mode::Full => self.full_pass(),
                Mode::Paper => self.paper_pass(rows),
            };
            s.epoch = stats.epoch;
            stats = EpochStats { rows_in: stats.rows_in, tracks: stats.tracks, pose_solved: stats.pose_solved, passes: pass + 1, ..s };
            let delta = self.srif.solve();
            if !delta.iter().all(|x| x.is_finite()) {
                break; // keep the pre-epoch estimate rather than poison it
            }
            self.state.retract(&delta);
            if std::env::var_os("SRECAL_DEBUG").is_some() {
                let big = (0..N).map(|i| (delta[i] * self.srif.r[(i, i)]).abs()).fold(0.0, f64::max);
                let imax = (0..N).max_by(|&a, &b| (delta[a] * self.srif.r[(a, a)]).abs().total_cmp(&(delta[b] * self.srif.r[(b, b)]).abs())).unwrap();
                eprintln!("epoch {} pass {pass} chi2 {:.1} dof {} max norm step {big:.3} at {imax} delta {:.3e}", epoch, stats.chi2, stats.dof, delta[imax]);
            }
            let converged = (0..N).all(|i| (delta[i] * self.srif.r[(i, i)]).abs() < 0.02);
            if !accepted_any || (converged && pass + 1 >= self.cfg.min_passes) {
                break;
            }
        }
        self.srif.recentre();
        if self.cfg.mode == Mode::Full {
            self.reinit_newest(rows);
        }
        let pose = self.state.slots.last().map_or(Pose::identity(), |s| s.pose);
        EpochReport { stats, pose, finalised }
    }

    /// Slide the window and add the pose of `epoch`, initialised by prediction and, when
    /// it works, from the epoch's own correspondences.
    fn open_epoch(&mut self, epoch: u32, rows: &[Row], stats: &mut EpochStats) -> Option<FinalPose> {
        let Some(last) = self.state.slots.last().copied() else {
            // the first epoch of the run is the datum: C = I, X = 0, never estimated
            self.state.slots.push(Slot { epoch, pose: Pose::identity(), fixed: true }).ok();
            return None;
        };
        let mut finalised = None;
        if self.state.slots.len() == WINDOW {
            let old = self.state.slots[0];
            let cov = if old.fixed { Matrix6::zeros() } else { self.srif.block_covariance(pose(0)) };
            finalised = Some(FinalPose { epoch: old.epoch, pose: old.pose, cov });
            self.srif.slide(&self.cfg.new_pose_sigma);
            self.state.slots.remove(0);
        } else {
            self.srif.open_slot(self.state.slots.len(), &self.cfg.new_pose_sigma);
        }
        let n = self.state.slots.len();
        let mut guess = if n >= 2 { motion::predict(&self.state.slots[n - 2].pose, &last.pose) } else { last.pose };
        if last.epoch + 1 == epoch {
            let rows = &rows[..rows.len().min(MAX_EPOCH_ROWS)];
            if let Some(p) = motion::solve_pose(&self.state.cal, &last.pose, &guess, rows, self.cfg.pixel_sigma, &mut self.scratch.point) {
                guess = p;
                stats.pose_solved = true;
            }
        }
        self.state.slots.push(Slot { epoch, pose: guess, fixed: false }).ok();
        None.or(finalised)
    }

    /// In full mode the newest pose has no measurement yet (its tracks are processed
    /// when they end), only the motion solve relative to the previous pose as it was
    /// before this epoch's update. Re-solve it against the updated previous pose and
    /// calibration, so that the next epoch linearises at a consistent point. Its prior is
    /// uninformative, so moving it changes nothing else.
    fn reinit_newest(&mut self, rows: &[Row]) {
        let n = self.state.slots.len();
        if n < 2 || self.state.slots[n - 2].epoch + 1 != self.state.slots[n - 1].epoch {
            return;
        }
        let (old_prev, newest) = (self.pre_state.slots[n - 2].pose, self.state.slots[n - 1].pose);
        let prev = self.state.slots[n - 2].pose;
        let rel_rot = old_prev.rot.transpose() * newest.rot;
        let rel_pos = old_prev.rot.transpose() * (newest.pos - old_prev.pos);
        let mut guess = Pose { rot: so3::orthonormalize(&(prev.rot * rel_rot)), pos: prev.pos + prev.rot * rel_pos };
        if let Some(p) = motion::solve_pose(&self.state.cal, &prev, &guess, rows, self.cfg.pixel_sigma, &mut self.scratch.point) {
            guess = p;
        }
        self.state.slots[n - 1].pose = guess;
    }

    /// χ² threshold of a measurement with `dof` degrees of freedom.
    fn gate(&self, dof: usize) -> f64 {
        chi2::quantile(dof, self.cfg.gate_p) * self.gate_scale.max(1.0)
    }


    fn full_pass(&mut self) -> (EpochStats, bool) {
        let mut st = EpochStats::default();
        let sigma = self.cfg.pixel_sigma;
        let tracks = self.tracks.finished();
        let mut nr = 0;
        for (i, t) in tracks.iter().enumerate() {
            st.measurements += 1;
            let Some(s0) = self.state.slot_of(t.first_epoch) else {
                self.scratch.status[i] = Some(Reject::Triangulation);
                continue;
            };
            let m = t.obs().len();
            let poses: [Pose; WINDOW] = core::array::from_fn(|j| self.state.slots.get(s0 + j).map_or(Pose::identity(), |s| s.pose));
            self.scratch.status[i] = match triangulate(&self.state.cal, &poses[..m], t.obs(), sigma, &self.cfg.geometry) {
                Ok((p, c)) => {
                    if std::env::var_os("SRECAL_DEBUG").is_some() && c / ((4 * m - 3) as f64) > 4.0 {
                        eprintln!("  track first {} len {m} chi2/dof {:.1} slot0 {s0} newest {}", t.first_epoch, c / ((4 * m - 3) as f64), self.state.slots.last().unwrap().epoch);
                    }
                    self.scratch.point[i] = p;
                    self.scratch.chi2[i] = c;
                    self.scratch.ratio[nr] = c / (4 * m - 3) as f64;
                    nr += 1;
                    None
                }
                Err(e) => Some(e),
            };
        }
        self.gate_scale = median(&mut self.scratch.ratio[..nr]).unwrap_or(self.gate_scale);
        self.scratch.acc.rows = 0;
        for (i, t) in tracks.iter().enumerate() {
            if let Some(e) = self.scratch.status[i] {
                st.rejected[e as usize] += 1;
                continue;
            }
            let m = t.obs().len();
            let dof = 4 * m - 3;
            if self.scratch.chi2[i] > self.gate(dof) {
                st.rejected[Reject::Gate as usize] += 1;
                continue;
            }
            let s0 = self.state.slot_of(t.first_epoch).unwrap_or(0);
            let poses: [Pose; WINDOW] = core::array::from_fn(|j| self.state.slots.get(s0 + j).map_or(Pose::identity(), |s| s.pose));
            let fixed: [bool; WINDOW] = core::array::from_fn(|j| self.state.slots.get(s0 + j).is_some_and(|s| s.fixed));
            let cols = Columns { pose0: pose(s0), fixed: &fixed[..m] };
            let sc = &mut *self.scratch;
            let point = sc.point[i];
            match residuals(&self.state.cal, &poses[..m], t.obs(), &point, &cols, &mut sc.block, &mut sc.hp) {
                Ok(rows) => {
                    let (out, c2) = project_out(&mut sc.block, &mut sc.hp, rows, pose(s0), sigma);
                    sc.acc.add(&mut self.srif, &sc.block, out, pose(s0));
                    st.accepted += 1;
                    st.chi2 += c2;
                    st.dof += out;
                }
                Err(e) => st.rejected[e as usize] += 1,
            }
        }
        self.scratch.acc.flush(&mut self.srif);
        (st, st.accepted > 0)
    }

    fn paper_pass(&mut self, rows: &[Row]) -> (EpochStats, bool) {
        let mut st = EpochStats::default();
        let n = self.state.slots.len();
        if n < 2 || self.state.slots[n - 2].epoch + 1 != self.state.slots[n - 1].epoch {
            return (st, false);
        }
        let (prev, cur) = (self.state.slots[n - 2], self.state.slots[n - 1]);
        let mut nr = 0;
        for (i, r) in rows.iter().enumerate() {
            st.measurements += 1;
            self.scratch.status[i] =
                match sre_rows(&self.state.cal, &prev.pose, &cur.pose, &r.cur, &r.prev, self.cfg.pixel_sigma, &self.cfg.geometry) {
                    Ok(s) => {
                        self.scratch.sre[i] = s.rows;
                        self.scratch.chi2[i] = s.chi2;
                        self.scratch.ratio[nr] = s.chi2 / 2.0;
                        nr += 1;
                        None
                    }
                    Err(e) => Some(e),
                };
        }
        self.gate_scale = median(&mut self.scratch.ratio[..nr]).unwrap_or(self.gate_scale);
        let gate = self.gate(2);
        self.scratch.acc.rows = 0;
        let (cp, cc) = (pose(n - 2), pose(n - 1));
        for i in 0..rows.len() {
            if let Some(e) = self.scratch.status[i] {
                st.rejected[e as usize] += 1;
                continue;
            }
            if self.scratch.chi2[i] > gate {
                st.rejected[Reject::Gate as usize] += 1;
                continue;
            }
            let src = &self.scratch.sre[i];
            let mut local = [[0.0; NA]; 2];
            for (k, row) in local.iter_mut().enumerate() {
                for l in 0..6 {
                    if !prev.fixed {
                        row[cp + l] = src[(k, l)];
                    }
                    row[cc + l] = src[(k, 6 + l)];
                }
                for l in 0..CALIB_DIM {
                    row[CALIB + l] = src[(k, 12 + l)];
                }
                row[N] = src[(k, LOCAL)];
            }
            self.scratch.acc.add_rows(&mut self.srif, &local, cp);
            st.accepted += 1;
            st.chi2 += self.scratch.chi2[i];
            st.dof += 2;
        }
        self.scratch.acc.flush(&mut self.srif);
        (st, st.accepted > 0)
    }
}

/// The median χ²/dof of a pass sets how wide the gate is: while the model is far off
/// every residual is large, and an absolute gate would reject everything.
fn median(r: &mut [f64]) -> Option<f64> {
    if r.len() < 10 {
        return None;
    }
    r.sort_unstable_by(|a, b| a.total_cmp(b));
    Some(r[r.len() / 2])
}

/// Batches whitened rows into blocks of up to MAX_ROWS before triangularisation.
struct Accumulator {
    block: Block,
    rows: usize,
    first: usize,
}

impl Default for Accumulator {
    fn default() -> Self {
        Accumulator { block: Block::zeros(), rows: 0, first: 0 }
    }
}

impl Accumulator {
    fn block(&mut self) -> &mut Block {
        &mut self.block
    }

    fn add(&mut self, srif: &mut Srif, src: &Block, m: usize, first: usize) {
        if self.rows + m > MAX_ROWS {
            self.flush(srif);
        }
        let r0 = self.rows;
        if r0 == 0 {
            self.first = first;
        }
        self.first = self.first.min(first);
        let b = self.block();
        for i in 0..m {
            for l in 0..NA {
                b[(r0 + i, l)] = if l < first { 0.0 } else { src[(i, l)] };
            }
        }
        self.rows += m;
    }

    fn add_rows(&mut self, srif: &mut Srif, src: &[[f64; NA]; 2], first: usize) {
        if self.rows + 2 > MAX_ROWS {
            self.flush(srif);
        }
        let r0 = self.rows;
        if r0 == 0 {
            self.first = first;
        }
        self.first = self.first.min(first);
        let b = self.block();
        for (i, row) in src.iter().enumerate() {
            for l in 0..NA {
                b[(r0 + i, l)] = row[l];
            }
        }
        self.rows += 2;
    }

    fn flush(&mut self, srif: &mut Srif) {
        if self.rows > 0 {
            let (m, first) = (self.rows, self.first);
            srif.merge(self.block(), m, first);
            self.rows = 0;
        }
    }
}
