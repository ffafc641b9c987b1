//! Step 1: the recursive stereo auto-calibration. Per epoch, in this order:
//! `open_epoch` (marginalise the oldest pose if the window is full, add the new pose,
//! initialise it), chain rows into tracks, then Gauss–Newton passes that re-linearise
//! the epoch's measurements from the stored pre-epoch factor, gate them, and merge
//! them into the square-root factor; then the divergence guard, and (full mode) the
//! newest pose re-initialised against the updated estimate and `freeze`: the
//! measurements held for the next epoch's passes (tracks, or paper mode's rows) kept,
//! the others fixed into its base factor.
//! All buffers are allocated in `new`.

use crate::calib::StereoCalibration;
use crate::camera::CameraModel;
use crate::chi2;
use crate::dataset::Row;
use crate::layout::{CALIB, CALIB_DIM, N, NA, POSE_DIM, WINDOW, pose};
use crate::motion;
use crate::pose::Pose;
use crate::reprojection::{Columns, Geometry, Reject, TrackFactor, midpoint};
use crate::so3;
use crate::sre::{LOCAL, Pixels, gauss_helmert_rows};
use crate::srif::{Gram, Information, Srif, StateVec};
use crate::state::{Slot, State, calib_difference};
use crate::tracks::{MAX_ROWS as MAX_EPOCH_ROWS, TrackCounts, Tracks};
use nalgebra::{SMatrix, SVector, Vector3};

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
    /// An epoch whose update takes any calibration parameter further than this many
    /// prior sigmas from the prior mean is undone (and flagged): a divergence guard.
    pub guard_sigmas: f64,
    /// Trust region: a Gauss–Newton step is shortened so that no calibration parameter
    /// moves by more than this many prior sigmas in one pass.
    pub max_step_sigmas: f64,
    /// At most this many of an epoch's rows, evenly spaced, enter the solve of its
    /// initial pose: it is only a linearisation point, which the passes re-linearise, and
    /// six parameters need far fewer than ≈ 850 rows to start Gauss–Newton well inside
    /// its basin. With 256 the acceptance figures at 850 move by ≤ 0.002 px, and paper
    /// mode takes 3.9 passes instead of 3.5, yet −13 % time. Fewer is worse: with 128,
    /// from images (≈ 180 rows an epoch, 90 of them used) the ray map got worse by
    /// 0.1–0.2 px on each of 5 seeds, one parameter ending at 3.1σ.
    pub pose_rows: usize,
    /// Full mode: when at most this many tracks finish in an epoch, they are held for
    /// the next epoch's passes and linearised again there, once the next epoch's tracks
    /// have informed their poses. Linearised once only, at poses fitted to the noise of
    /// their own pixels, they biased the focal length: the filter against the batch
    /// solution of the same data, 250 points an epoch, 200 epochs, seeds 1–4: 1.09σ on
    /// average, 0.30σ held. A held track costs a second linearisation: 160 holds up to
    /// ≈ 450 points an epoch, where the bias matters most, and an epoch with held tracks
    /// then has no more tracks per pass than one at 850 points without (≈ 310 end there;
    /// holding those takes 1.8 × the instructions); 0 holds none. Paper mode holds every
    /// epoch's accepted rows whatever this says: linearised once, its mean ray map over
    /// seeds 1–5 was 3.3 px, held 0.9 px (the paper's own: 0.8 / 1.3), at 2.6 × the time.
    pub hold_up_to: usize,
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
            guard_sigmas: 3.0,
            max_step_sigmas: f64::INFINITY,
            pose_rows: 256,
            hold_up_to: 160,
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
    /// Robust cost of the last pass: prior term plus Σ min(χ², gate) over measurements.
    pub cost: f64,
    pub dof: usize,
    pub passes: usize,
    /// Full mode: the epoch's tracks held for the next epoch's passes.
    pub held: usize,
    /// Whether the pose of this epoch was initialised from its own correspondences.
    pub pose_solved: bool,
    /// The update left the prior's guard region and was undone.
    pub diverged: bool,
}

/// A pose leaving the window (its last measurement has been used) with the next one,
/// and their joint error in (δθ, δX) of both: what step 2 needs for the increment
/// ΔX = X_next − X. The error is `sens`·u + w: u ~ N(0, I₁₇) the calibration's error
/// in whitened form (the calibration error is R_cc⁻¹u), shared by every pose, and w
/// the rest, Cov(w) = `cov`; the marginal covariance is `cov` + `sens`·`sens`ᵀ.
#[derive(Clone, Copy, Debug)]
pub struct FinalPose {
    pub epoch: u32,
    pub pose: Pose,
    pub next: Pose,
    pub cov: SMatrix<f64, 12, 12>,
    pub sens: SMatrix<f64, 12, CALIB_DIM>,
}

impl FinalPose {
    /// The two poses' marginal covariance (the calibration's share included).
    pub fn marginal_cov(&self) -> SMatrix<f64, 12, 12> {
        self.cov + self.sens * self.sens.transpose()
    }
}

#[derive(Clone, Copy, Debug)]
pub struct EpochReport {
    pub stats: EpochStats,
    pub pose: Pose,
    pub finalised: Option<FinalPose>,
}

/// Per-measurement scratch of one pass; the per-measurement buffers hold exactly
/// MAX_EPOCH_ROWS entries, allocated once.
struct Scratch {
    point: Box<[Vector3<f64>]>,
    /// Full mode: each track's point step from its last linearisation.
    step: Box<[Vector3<f64>]>,
    chi2: Box<[f64]>,
    status: Box<[Option<Reject>]>,
    sre: Box<[SMatrix<f64, 2, { LOCAL + 1 }>]>,
    ratio: Box<[f64]>,
    /// Paper mode: adjusted pixels and curvature bias of each correspondence (per epoch).
    zhat: Box<[Pixels]>,
    curvature: Box<[Option<nalgebra::Vector2<f64>>]>,
    /// The pass's rows as one Gram matrix: an epoch's rows touch few columns each, and
    /// merging their sum costs one Cholesky factorisation however many rows there are.
    gram: Gram,
    /// RᵀR of the pre-epoch factor (a pass only shifts z, which leaves it as it is).
    info: Information,
    /// Paper mode: the pass's SRE rows' Gram matrix over their own columns, of the
    /// epoch's rows and of those held from the last epoch.
    sre_gram: SreGram,
    held_sre_gram: SreGram,
    /// Full mode: the track being added, and [`track_quartiles`].
    factor: TrackFactor,
    quartile: [f64; WINDOW + 1],
    /// The nominal gate by degrees of freedom (a track's 4m − 3, or 2): looked up, not
    /// computed per track and pass.
    gate_nominal: [f64; MAX_DOF + 1],
    /// Measurements in `gram`.
    merged: usize,
    /// Full mode: which finished tracks are held for the next epoch (chosen before the
    /// passes).
    hold: Box<[bool]>,
    /// Full mode: the Gram matrices of the tracks held from the last epoch and of those
    /// held now ([`Part`]; `gram` has the others, then their sum for the merge).
    parts: [Gram; 2],
}

/// The tracks of a full-mode pass, by what happens to them after the epoch.
#[derive(Clone, Copy, PartialEq)]
enum Part {
    /// Held from the last epoch: fixed into the base now.
    Again = 0,
    /// New, held for the next epoch's passes.
    Held = 1,
    /// New, fixed into the base now.
    Fixed = 2,
}

/// Where a track of `part` is summed: `gram`, or its own of `parts`.
fn part_gram<'a>(gram: &'a mut Gram, parts: &'a mut [Gram; 2], part: Part) -> &'a mut Gram {
    match part {
        Part::Fixed => gram,
        p => &mut parts[p as usize],
    }
}

/// The most degrees of freedom of one measurement: a track over the whole window.
const MAX_DOF: usize = 4 * WINDOW - 3;

fn buffer<T: Clone>(v: T) -> Box<[T]> {
    vec![v; MAX_EPOCH_ROWS].into_boxed_slice()
}

/// Per track of a pass: the finished ones and as many held.
fn track_buffer<T: Clone>(v: T) -> Box<[T]> {
    vec![v; 2 * MAX_EPOCH_ROWS].into_boxed_slice()
}

pub struct Estimator<C: CameraModel> {
    cfg: Config,
    state: State<C>,
    srif: Srif,
    pre_srif: Srif,
    pre_state: State<C>,
    /// Where the last Gauss–Newton step was taken from (for backtracking).
    last_state: State<C>,
    /// The prior mean (no pose slots), for the divergence guard.
    prior_mean: State<C>,
    tracks: Tracks,
    /// Full mode: the factor of every measurement but the held tracks, centred at
    /// `base_state`: where the next epoch's passes start.
    base: Srif,
    base_state: State<C>,
    /// Paper mode: the last epoch's accepted rows, held for this epoch's passes, and
    /// that epoch (their pose pair is it and the one before).
    held_rows: Box<heapless::Vec<Row, MAX_EPOCH_ROWS>>,
    held_epoch: u32,
    /// Paper mode: this epoch's rows are held for the next.
    paper_hold: bool,
    /// Paper mode: the passes re-linearised held rows (`Part::Again` is theirs).
    paper_again: bool,
    /// Where the last linearisation was made (the passes' Gram matrices belong there).
    lin_state: State<C>,
    /// The calibration and its marginal square-root information that the epoch's new
    /// measurements updated: the last epoch's, with the held tracks linearised again.
    before_new: (StereoCalibration<C>, SMatrix<f64, CALIB_DIM, CALIB_DIM>),
    scratch: Box<Scratch>,
    /// How much wider than nominal the gates are while the model is still far off.
    gate_scale: f64,
    /// The last pass changed the gate width.
    rescaled: bool,
}

impl<C: CameraModel> Estimator<C> {
    pub fn new(initial: StereoCalibration<C>, cfg: Config) -> Self {
        let mut sigma = StateVec::from_element(1.0);
        sigma
            .fixed_rows_mut::<CALIB_DIM>(CALIB)
            .copy_from(&cfg.prior_sigma);
        let srif = Srif::from_sigmas(&sigma);
        let state = State::new(initial);
        let prior_mean = state.clone();
        let scratch = Box::new(Scratch {
            point: track_buffer(Vector3::zeros()),
            step: track_buffer(Vector3::zeros()),
            chi2: track_buffer(0.0),
            status: track_buffer(None),
            sre: track_buffer(SMatrix::zeros()),
            ratio: track_buffer(0.0),
            zhat: track_buffer([0.0; 8]),
            curvature: track_buffer(None),
            gram: Gram::zeros(),
            info: Information::zeros(),
            sre_gram: SreGram::default(),
            held_sre_gram: SreGram::default(),
            factor: TrackFactor::default(),
            quartile: track_quartiles(),
            gate_nominal: core::array::from_fn(|dof| chi2::quantile(dof.max(1), cfg.gate_p)),
            merged: 0,
            hold: buffer(false),
            parts: [Gram::zeros(); 2],
        });
        Estimator {
            cfg,
            base: srif.clone(),
            base_state: state.clone(),
            held_rows: Box::default(),
            held_epoch: 0,
            paper_hold: false,
            paper_again: false,
            lin_state: state.clone(),
            before_new: (state.cal.clone(), SMatrix::zeros()),
            pre_srif: srif.clone(),
            srif,
            pre_state: state.clone(),
            last_state: state.clone(),
            prior_mean,
            state,
            tracks: Tracks::default(),
            scratch,
            gate_scale: f64::INFINITY,
            rescaled: false,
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

    /// The calibration's marginal square-root information (upper triangular): with the
    /// calibration last in the layout it is the trailing block of R. With
    /// [`calibration`](Self::calibration) it is all a restart needs.
    pub fn calib_sqrt_information(&self) -> SMatrix<f64, CALIB_DIM, CALIB_DIM> {
        self.srif
            .r
            .fixed_view::<CALIB_DIM, CALIB_DIM>(CALIB, CALIB)
            .into()
    }

    /// The calibration and its marginal square-root information that the last epoch's
    /// new measurements updated: the epoch before's, with the tracks held from it
    /// linearised again (the same when none were held). A test of the epoch's
    /// innovation compares with these: the re-linearisation's own pull is no innovation.
    pub fn before_new_measurements(
        &self,
    ) -> (&StereoCalibration<C>, &SMatrix<f64, CALIB_DIM, CALIB_DIM>) {
        (&self.before_new.0, &self.before_new.1)
    }

    /// Starts from a saved calibration and its square-root information (as given by
    /// [`calib_sqrt_information`](Self::calib_sqrt_information)) instead of the prior.
    pub fn resume(
        initial: StereoCalibration<C>,
        cfg: Config,
        r_cc: &SMatrix<f64, CALIB_DIM, CALIB_DIM>,
    ) -> Self {
        let mut e = Self::new(initial, cfg);
        e.srif
            .r
            .fixed_view_mut::<CALIB_DIM, CALIB_DIM>(CALIB, CALIB)
            .copy_from(&r_cc.upper_triangle());
        e.pre_srif.copy_from(&e.srif);
        e.base.copy_from(&e.srif);
        e
    }

    /// Undoes the last epoch's update (after a [`fuse_calibration`](Self::fuse_calibration),
    /// returns to the fused estimate) and re-opens the calibration parameters by process
    /// noise of 1σ `sigma` (internal units, layout order; 0 leaves a parameter as it is):
    /// when that update revealed a drift, its pull must not stay on the parameters that
    /// did not move. Its measurements are not used again, nor the tracks held from the
    /// epoch before (they may already see the change), and the live tracks restart at
    /// this epoch: a track that spans the change mixes two cameras in one landmark, and
    /// such rows pull the re-opened parameters astray.
    /// `rows` are the rows the last [`process`](Self::process) was given (they only
    /// re-initialise the newest pose), `stats` what it reported (kept: they describe the
    /// epoch's data).
    pub fn reopen_after_drift(
        &mut self,
        rows: &[Row],
        sigma: &SVector<f64, CALIB_DIM>,
        stats: &mut EpochStats,
    ) {
        self.srif.copy_from(&self.pre_srif);
        self.state.clone_from(&self.pre_state);
        let mut i = 0;
        while i < CALIB_DIM {
            let run = (i..CALIB_DIM).take_while(|&j| sigma[j] > 0.0).count();
            if run > 0 {
                self.srif
                    .add_noise(CALIB + i, &sigma.as_slice()[i..i + run]);
            }
            i += run.max(1);
        }
        self.tracks.restart();
        self.held_rows.clear();
        if self.cfg.mode == Mode::Full {
            stats.pose_solved |= self.reinit_newest(&rows[..rows.len().min(MAX_EPOCH_ROWS)]);
        }
        self.base.copy_from(&self.srif);
        self.base_state.clone_from(&self.state);
    }

    /// Fuses a measurement of the calibration, rows·(c ⊟ mean) ~ N(0, I) (internal
    /// units, layout order; zero rows add nothing), and moves the estimate to the new
    /// minimum: what a drift's re-opening took from groups that did not move, given
    /// back ([`crate::isolation`]). `epoch_rows` are the rows the last
    /// [`process`](Self::process) was given: full mode re-solves the newest pose with
    /// them, which nothing ties to the calibration yet (left where it was, the next
    /// epoch's tracks met it off by the move, and a third of them were gated out).
    pub fn fuse_calibration(
        &mut self,
        mean: &StereoCalibration<C>,
        rows: &SMatrix<f64, CALIB_DIM, CALIB_DIM>,
        epoch_rows: &[Row],
    ) {
        let d = SVector::<f64, CALIB_DIM>::from(calib_difference(&self.state.cal, mean));
        let mut block = SMatrix::<f64, CALIB_DIM, NA>::zeros();
        block
            .fixed_view_mut::<CALIB_DIM, CALIB_DIM>(0, CALIB)
            .copy_from(rows);
        block.set_column(N, &(-(rows * d)));
        if !block.iter().all(|x| x.is_finite()) {
            return;
        }
        // the base is centred where `process` left the estimate: here
        self.base.merge(&mut block.clone(), CALIB_DIM, CALIB);
        self.srif.merge(&mut block, CALIB_DIM, CALIB);
        let delta = self.srif.solve();
        if delta.iter().all(|x| x.is_finite()) {
            // reinit_newest keeps the newest pose's motion from the previous one as it was
            self.pre_state.clone_from(&self.state);
            self.state.retract(&delta);
            self.srif.shift(&delta);
            if self.cfg.mode == Mode::Full {
                self.reinit_newest(&epoch_rows[..epoch_rows.len().min(MAX_EPOCH_ROWS)]);
            }
        }
        // what a later undo returns to: the fused estimate (a consistent pair)
        self.pre_srif.copy_from(&self.srif);
        self.pre_state.clone_from(&self.state);
    }

    /// Process epoch `epoch` with its 4-view rows (each referencing epoch − 1).
    pub fn process(&mut self, epoch: u32, rows: &[Row]) -> EpochReport {
        if let Some(last) = self.state.slots.last().filter(|s| s.epoch >= epoch) {
            // an epoch again, or out of order: it cannot be placed, and nothing changes
            let mut stats = EpochStats {
                epoch,
                rows_in: rows.len(),
                ..EpochStats::default()
            };
            stats.tracks.invalid = rows.len();
            // nothing new: a drift test of this epoch must see no innovation
            self.before_new = (self.state.cal.clone(), self.calib_sqrt_information());
            return EpochReport {
                stats,
                pose: last.pose,
                finalised: None,
            };
        }
        let mut stats = EpochStats {
            epoch,
            rows_in: rows.len(),
            ..EpochStats::default()
        };
        // The new pose is linearised at once by SRE rows (paper mode) or by tracks that
        // reached the window length now (full mode); only then must it be solved before
        // the passes. Otherwise full mode solves it once, after the update.
        let needed = match self.cfg.mode {
            Mode::Full => {
                stats.tracks = self.tracks.advance(epoch, rows);
                let ends_now = |t: &crate::tracks::Track| {
                    t.first_epoch as usize + t.obs().len() == epoch as usize + 1
                };
                self.tracks.finished().iter().any(ends_now)
            }
            Mode::Paper => {
                stats.tracks.subsampled = rows.len().saturating_sub(MAX_EPOCH_ROWS);
                true
            }
        };
        self.before_new = (self.state.cal.clone(), self.calib_sqrt_information());
        // the pose pair that leaves now, given the calibration, from the whole factor:
        // the base lacks the held measurements, which inform it too
        let leaving = (self.state.slots.len() == WINDOW)
            .then(|| self.srif.pose_given_calibration::<12>(pose(0)));
        // the held measurements are linearised again: their rows leave the factor
        let moved = self.state.minus(&self.base_state);
        self.srif.copy_from(&self.base);
        self.srif.shift(&moved);
        let finalised = self.open_epoch(epoch, rows, needed, leaving, &mut stats);
        let rows = &rows[..rows.len().min(MAX_EPOCH_ROWS)];
        self.choose_held(rows);
        self.update(rows, &mut stats);
        stats.held = self.freeze(rows, stats.diverged);
        let pose = self.state.slots.last().map_or(Pose::identity(), |s| s.pose);
        EpochReport {
            stats,
            pose,
            finalised,
        }
    }

    /// The epoch's update once its pose is open: the Gauss–Newton passes, the divergence
    /// guard, and (full mode) the newest pose re-initialised.
    fn update(&mut self, rows: &[Row], stats: &mut EpochStats) {
        self.gauss_newton(rows, stats);
        if !self.inside_guard() {
            // back to the epoch's base: without its tracks, nor the ones held into it
            self.srif.copy_from(&self.pre_srif);
            self.state.clone_from(&self.pre_state);
            stats.diverged = true;
        }
        if self.cfg.mode == Mode::Full {
            stats.pose_solved |= self.reinit_newest(rows);
        }
    }

    /// Gauss–Newton passes from the stored pre-epoch factor: each pass re-linearises every
    /// measurement of the epoch at the current estimate. A pass whose robust cost rose
    /// (the model is strongly nonlinear far from the solution, the SREs above all) is
    /// undone and the previous step halved.
    fn gauss_newton(&mut self, rows: &[Row], stats: &mut EpochStats) {
        self.pre_srif.copy_from(&self.srif);
        self.pre_state.clone_from(&self.state);
        self.pre_srif.information(&mut self.scratch.info);
        let mut last_cost = f64::INFINITY;
        let mut step = StateVec::zeros();
        let mut scale = 1.0;
        let mut solved = false;
        stats.passes = 0;
        for pass in 0..self.cfg.max_passes + 4 {
            let mut s = self.linearise(rows, stats);
            s.passes = pass + 1;
            stats.passes = pass + 1;
            let cost = s.cost;
            if std::mem::take(&mut self.rescaled) {
                last_cost = f64::INFINITY;
            }
            if cost > last_cost * (1.0 + 1e-9) && scale > 1.0 / 16.0 {
                // undo and halve: back to the point the step was taken from
                scale *= 0.5;
                self.state.clone_from(&self.last_state);
                self.state.retract(&(step * scale));
                solved = false;
                continue;
            }
            *stats = s;
            // the Gauss–Newton decrement ‖Rδ‖² = ‖z‖²: the χ² this step can still gain
            let decrement = self.srif.r.column(N).norm_squared();
            let delta = self.trust_region(self.srif.solve());
            if !delta.iter().all(|x| x.is_finite()) {
                break; // keep the current estimate rather than poison it
            }
            self.last_state.clone_from(&self.state);
            self.state.retract(&delta);
            // the factor follows the estimate (a later pass re-linearises anyway)
            self.srif.shift(&delta);
            (step, scale, last_cost, solved) = (delta, 1.0, cost, true);
            let converged = decrement < 1.0f64.max(1e-3 * stats.dof as f64);
            if stats.accepted == 0
                || (converged && pass + 1 >= self.cfg.min_passes)
                || pass + 1 >= self.cfg.max_passes
            {
                break;
            }
        }
        if !solved {
            // ended on an undone pass: take the plain step from the restored point
            let passes = stats.passes;
            *stats = self.linearise(rows, stats);
            stats.passes = passes + 1;
            let delta = self.srif.solve();
            if delta.iter().all(|x| x.is_finite()) {
                self.state.retract(&delta);
                self.srif.shift(&delta);
            }
        }
    }

    fn trust_region(&self, delta: StateVec) -> StateVec {
        let worst = (0..CALIB_DIM)
            .map(|i| (delta[CALIB + i] / self.cfg.prior_sigma[i]).abs())
            .fold(0.0, f64::max);
        if worst > self.cfg.max_step_sigmas {
            delta * (self.cfg.max_step_sigmas / worst)
        } else {
            delta
        }
    }

    /// Whether every calibration parameter is finite and within `guard_sigmas` prior
    /// sigmas of the prior mean.
    fn inside_guard(&self) -> bool {
        let mut cal = self.state.clone();
        cal.slots.clear();
        let d = cal.minus(&self.prior_mean);
        (0..CALIB_DIM)
            .all(|i| (d[CALIB + i] / self.cfg.prior_sigma[i]).abs() <= self.cfg.guard_sigmas)
    }

    /// One linearisation of the epoch's measurements into the factor.
    fn linearise(&mut self, rows: &[Row], stats: &EpochStats) -> EpochStats {
        self.srif.copy_from(&self.pre_srif);
        self.srif.shift(&self.state.minus(&self.pre_state));
        let prior_cost = self.srif.r.column(N).norm_squared();
        let first = stats.passes == 0;
        self.lin_state.clone_from(&self.state);
        self.scratch.gram.fill(0.0);
        self.scratch.merged = 0;
        let mut s = match self.cfg.mode {
            Mode::Full => self.full_pass(first),
            Mode::Paper => self.paper_pass(rows, first),
        };
        // with nothing to add the factor stays as it is, bit for bit; a non-finite sum
        // (never from rows that passed the checks) leaves the pass without its rows
        if self.scratch.merged > 0 {
            self.srif.merge_gram(&self.scratch.info, &self.scratch.gram);
        }
        s.cost += prior_cost;
        EpochStats {
            epoch: stats.epoch,
            rows_in: stats.rows_in,
            tracks: stats.tracks,
            pose_solved: stats.pose_solved,
            passes: stats.passes,
            diverged: false,
            ..s
        }
    }

    /// Slide the window and add the pose of `epoch`, initialised by prediction and, when
    /// it works, from the epoch's own correspondences.
    fn open_epoch(
        &mut self,
        epoch: u32,
        rows: &[Row],
        solve: bool,
        leaving: Option<(SMatrix<f64, 12, 12>, SMatrix<f64, 12, CALIB_DIM>)>,
        stats: &mut EpochStats,
    ) -> Option<FinalPose> {
        let Some(last) = self.state.slots.last().copied() else {
            // the first epoch of the run is the datum: C = I, X = 0, never estimated
            self.state
                .slots
                .push(Slot {
                    epoch,
                    pose: Pose::identity(),
                    fixed: true,
                })
                .ok();
            return None;
        };
        let mut finalised = None;
        if let Some((mut cov, mut sens)) = leaving {
            let (old, next) = (self.state.slots[0], self.state.slots[1]);
            if old.fixed {
                // the datum is exact: its block is the untouched identity of a fixed slot
                cov.rows_mut(0, POSE_DIM).fill(0.0);
                cov.columns_mut(0, POSE_DIM).fill(0.0);
                sens.rows_mut(0, POSE_DIM).fill(0.0);
            }
            // a pair spanning a break (`next` a new datum) has no measured increment
            finalised = (!next.fixed).then_some(FinalPose {
                epoch: old.epoch,
                pose: old.pose,
                next: next.pose,
                cov,
                sens,
            });
            self.srif.slide(&self.cfg.new_pose_sigma);
            self.state.slots.remove(0);
        } else {
            self.srif
                .open_slot(self.state.slots.len(), &self.cfg.new_pose_sigma);
        }
        let n = self.state.slots.len();
        let mut guess = if n >= 2 {
            motion::predict(&self.state.slots[n - 2].pose, &last.pose)
        } else {
            last.pose
        };
        if solve && last.epoch.checked_add(1) == Some(epoch) {
            let rows = &rows[..rows.len().min(MAX_EPOCH_ROWS)];
            if let Some(p) = motion::solve_pose(
                &self.state.cal,
                &last.pose,
                &guess,
                rows,
                self.cfg.pose_rows,
                self.cfg.pixel_sigma,
                &mut self.scratch.point,
            ) {
                guess = p;
                stats.pose_solved = true;
            }
        }
        // Without rows for it (none, or the previous epoch is missing) nothing will tie
        // this pose to the previous one: it starts a new datum, as the first epoch does.
        // Left free, it and the poses after it would float on their per-epoch priors,
        // re-counted each epoch as absolute information (sigmas several times too small,
        // the calibration's with them).
        let linked = last.epoch.checked_add(1) == Some(epoch) && !rows.is_empty();
        self.state
            .slots
            .push(Slot {
                epoch,
                pose: guess,
                fixed: !linked,
            })
            .ok();
        finalised
    }

    /// In full mode the newest pose has (almost always) no measurement yet — its tracks
    /// are processed when they end — only the motion solve relative to the previous pose
    /// as it was before this epoch's update. Re-solve it against the updated previous pose
    /// and calibration, so that the next epoch linearises at a consistent point.
    fn reinit_newest(&mut self, rows: &[Row]) -> bool {
        let n = self.state.slots.len();
        if n < 2
            || self.state.slots[n - 1].fixed
            || self.state.slots[n - 2].epoch.checked_add(1) != Some(self.state.slots[n - 1].epoch)
        {
            return false;
        }
        let (old_prev, newest) = (
            self.pre_state.slots[n - 2].pose,
            self.state.slots[n - 1].pose,
        );
        let prev = self.state.slots[n - 2].pose;
        let rel_rot = old_prev.rot.transpose() * newest.rot;
        let rel_pos = old_prev.rot.transpose() * (newest.pos - old_prev.pos);
        let mut solved = false;
        let mut guess = Pose {
            rot: so3::orthonormalize(&(prev.rot * rel_rot)),
            pos: prev.pos + prev.rot * rel_pos,
        };
        if let Some(p) = motion::solve_pose(
            &self.state.cal,
            &prev,
            &guess,
            rows,
            self.cfg.pose_rows,
            self.cfg.pixel_sigma,
            &mut self.scratch.point,
        ) {
            guess = p;
            solved = true;
        }
        // the factor follows the move (it only matters when full-length tracks already
        // informed this pose; otherwise its prior is uninformative)
        let mut moved = StateVec::zeros();
        moved
            .fixed_rows_mut::<3>(pose(n - 1))
            .copy_from(&so3::log(&(newest.rot.transpose() * guess.rot)));
        moved
            .fixed_rows_mut::<3>(pose(n - 1) + 3)
            .copy_from(&(guess.pos - newest.pos));
        self.srif.shift(&moved);
        self.state.slots[n - 1].pose = guess;
        solved
    }

    /// Choose what of the epoch is held for the next epoch's passes. Full mode: the new
    /// tracks whose poses stay in the window (when it is full its oldest pose leaves
    /// next), when there are at most `hold_up_to` of them. Paper mode: its rows (those
    /// the passes accept, `freeze` keeps).
    fn choose_held(&mut self, rows: &[Row]) {
        if self.cfg.mode == Mode::Paper {
            self.paper_hold = !rows.is_empty() && self.consecutive(1);
            return;
        }
        let nf = self.tracks.finished().len();
        let hold = nf <= self.cfg.hold_up_to;
        let leaving = self.state.slots.len() == WINDOW;
        for (i, t) in self.tracks.finished().iter().enumerate() {
            let s0 = self.state.slots_of(t.first_epoch, t.obs().len());
            self.scratch.hold[i] = hold && s0.is_some_and(|s| !(leaving && s == 0));
        }
    }

    /// Whether the slots `back` and `back` − 1 from the newest hold consecutive epochs.
    fn consecutive(&self, back: usize) -> bool {
        let s = &self.state.slots;
        s.len() > back
            && s[s.len() - 1 - back].epoch.checked_add(1) == Some(s[s.len() - back].epoch)
    }

    /// Full mode: the part of the pass track `i` belongs to.
    fn part(&self, i: usize) -> Part {
        if i >= self.tracks.finished().len() {
            Part::Again
        } else if self.scratch.hold[i] {
            Part::Held
        } else {
            Part::Fixed
        }
    }

    /// After the passes: the base factor of the next epoch (this epoch's with every
    /// measurement of its passes but the ones held now, from the last pass's Gram
    /// matrices), the estimate before the new measurements (with the re-linearised held
    /// ones only: what a test of the epoch's innovation compares with), and what is held.
    /// After a divergence nothing of the passes is in the factor, and nothing is held.
    /// Returns how many are held.
    fn freeze(&mut self, rows: &[Row], diverged: bool) -> usize {
        let nf = self.tracks.finished().len();
        if diverged {
            self.scratch.hold[..nf].fill(false);
            self.paper_hold = false;
        }
        let (again, held) = match self.cfg.mode {
            Mode::Full => (
                self.tracks.in_pass() > nf,
                self.scratch.hold[..nf].contains(&true),
            ),
            Mode::Paper => (self.paper_again, self.paper_hold),
        };
        let lin = self.lin_state.minus(&self.pre_state);
        if again && !diverged {
            self.base.copy_from(&self.pre_srif);
            self.base.shift(&lin);
            let sc = &*self.scratch;
            if self
                .base
                .merge_gram(&sc.info, &sc.parts[Part::Again as usize])
            {
                let mut mid = self.lin_state.clone();
                mid.retract(&self.base.solve());
                let r = self.base.r.fixed_view::<CALIB_DIM, CALIB_DIM>(CALIB, CALIB);
                self.before_new = (mid.cal, r.into());
            }
        }
        if held {
            self.base.copy_from(&self.pre_srif);
            self.base.shift(&lin);
            let sc = &mut *self.scratch;
            sc.gram -= &sc.parts[Part::Held as usize];
            self.base.merge_gram(&sc.info, &sc.gram);
            self.base.shift(&self.state.minus(&self.lin_state));
        } else {
            self.base.copy_from(&self.srif);
        }
        self.base_state.clone_from(&self.state);
        if self.cfg.mode == Mode::Paper {
            self.held_rows.clear();
            self.paper_again = false;
            if held {
                self.held_epoch = self.state.slots[self.state.slots.len() - 1].epoch;
                let gate = self.gate(2);
                for (i, r) in rows.iter().enumerate() {
                    if self.scratch.status[i].is_none() && self.scratch.chi2[i] <= gate {
                        self.held_rows.push(*r).ok();
                    }
                }
            }
            return self.held_rows.len();
        }
        let hold = &self.scratch.hold;
        self.tracks.hold(|i| hold[i]);
        self.tracks.in_pass() - nf
    }

    /// χ² threshold of a measurement with `dof` degrees of freedom.
    fn gate(&self, dof: usize) -> f64 {
        self.scratch.gate_nominal[dof] * self.gate_scale.max(1.0)
    }

    /// Full mode's pass: each finished track linearised at its point (the rays' midpoint
    /// on an epoch's first pass, then where the last pass's point step took it), its χ²
    /// gated, its information added. That χ² is the point-optimal residual's to first
    /// order in the point's error (the point is projected out), so the point needs no
    /// Gauss–Newton of its own. While the gate is being re-estimated (an epoch's first
    /// pass, and later ones while it may still narrow) it needs every track's χ² before
    /// any is gated: the tracks are added as they come, and the few that the new gate
    /// refuses are taken out again.
    fn full_pass(&mut self, first: bool) -> EpochStats {
        let regate = first || gate_may_narrow(self.gate_scale);
        let window = self.state.window();
        let mut nr = 0;
        let nf = self.tracks.finished().len();
        let parts = [
            self.tracks.in_pass() > nf,
            self.scratch.hold[..nf].contains(&true),
        ];
        for (g, used) in self.scratch.parts.iter_mut().zip(parts) {
            if used {
                g.fill(0.0);
            }
        }
        for i in 0..self.tracks.in_pass() {
            // refused ones get a fresh start while the gate is still being found
            let restart = first || (regate && self.scratch.status[i].is_some());
            if self.linearise_track(i, restart, &window) {
                let m = self.tracks.get(i).obs().len();
                let gate = self.gate(4 * m - 3);
                let part = self.part(i);
                let sc = &mut *self.scratch;
                if regate {
                    sc.ratio[nr] = sc.chi2[i] / sc.quartile[m];
                    nr += 1;
                } else if sc.chi2[i] > gate {
                    continue;
                }
                sc.factor
                    .add_to(part_gram(&mut sc.gram, &mut sc.parts, part));
                sc.merged += 1;
            }
        }
        if regate {
            update_gate_scale(
                &mut self.gate_scale,
                &mut self.rescaled,
                &mut self.scratch.ratio[..nr],
                first,
            );
            for i in 0..self.tracks.in_pass() {
                let m = self.tracks.get(i).obs().len();
                let refused =
                    self.scratch.status[i].is_none() && self.scratch.chi2[i] > self.gate(4 * m - 3);
                if refused && self.linearise_track(i, false, &window) {
                    let part = self.part(i);
                    let sc = &mut *self.scratch;
                    sc.factor
                        .subtract_from(part_gram(&mut sc.gram, &mut sc.parts, part));
                    sc.merged -= 1;
                }
            }
        }
        let sc = &mut *self.scratch;
        for (g, used) in sc.parts.iter().zip(parts) {
            if used {
                sc.gram += g;
            }
        }
        self.pass_stats()
    }

    /// Linearise finished track `i` into the scratch factor at its point (from the
    /// midpoint of its rays when `restart`, else where it was), recording its χ² and
    /// point step, or why it was refused. Whether it was linearised. `window`: the
    /// state's [`State::window`].
    fn linearise_track(
        &mut self,
        i: usize,
        restart: bool,
        (poses, fixed): &([Pose; WINDOW], [bool; WINDOW]),
    ) -> bool {
        let t = self.tracks.get(i);
        let m = t.obs().len();
        let sc = &mut *self.scratch;
        let Some(s0) = self.state.slots_of(t.first_epoch, m) else {
            sc.status[i] = Some(Reject::Triangulation);
            return false;
        };
        let poses = &poses[s0..s0 + m];
        if restart {
            match midpoint(&self.state.cal, poses, t.obs(), &self.cfg.geometry) {
                Ok(p) => (sc.point[i], sc.status[i]) = (p, None),
                Err(e) => sc.status[i] = Some(e),
            }
        }
        if sc.status[i].is_some() {
            return false;
        }
        let cols = Columns {
            pose0: pose(s0),
            fixed: &fixed[s0..s0 + m],
        };
        match sc.factor.form(
            &self.state.cal,
            poses,
            t.obs(),
            &sc.point[i],
            &cols,
            self.cfg.pixel_sigma,
            &self.cfg.geometry,
        ) {
            Ok(lin) => (sc.chi2[i], sc.step[i]) = (lin.chi2, lin.point_step),
            Err(e) => sc.status[i] = Some(e),
        }
        sc.status[i].is_none()
    }

    /// The pass's statistics from each track's status and χ², once the gate is settled;
    /// and each point moved by its step, for the next pass. The tracks held from the last
    /// epoch count in the cost only: the other figures describe the epoch's own
    /// measurements (the held ones were counted in the epoch they ended).
    fn pass_stats(&mut self) -> EpochStats {
        let mut st = EpochStats::default();
        let nf = self.tracks.finished().len();
        for i in 0..self.tracks.in_pass() {
            let dof = 4 * self.tracks.get(i).obs().len() - 3;
            let gate = self.gate(dof);
            let sc = &mut *self.scratch;
            let refused = match sc.status[i] {
                Some(e) => Some(e),
                None => {
                    sc.point[i] += sc.step[i];
                    (sc.chi2[i] > gate).then_some(Reject::Gate)
                }
            };
            if i >= nf {
                st.cost += if refused.is_some() { gate } else { sc.chi2[i] };
                continue;
            }
            st.measurements += 1;
            if let Some(e) = refused {
                st.rejected[e as usize] += 1;
                st.cost += gate;
            } else {
                st.accepted += 1;
                st.cost += sc.chi2[i];
                st.chi2 += sc.chi2[i];
                st.dof += dof;
            }
        }
        st
    }

    fn paper_pass(&mut self, rows: &[Row], first: bool) -> EpochStats {
        let mut st = EpochStats::default();
        let n = self.state.slots.len();
        // the epoch's rows when its pose pair is consecutive; the held ones while their
        // pair is in the window (also across a gap after them)
        let own = if self.consecutive(1) { rows.len() } else { 0 };
        let held_pair = (!self.held_rows.is_empty())
            .then(|| {
                self.held_epoch
                    .checked_sub(1)
                    .and_then(|e| self.state.slots_of(e, 2))
            })
            .flatten();
        if held_pair.is_none() {
            self.held_rows.clear(); // their poses are gone: nothing to re-linearise
        }
        let nh = self.held_rows.len();
        self.paper_again = nh > 0;
        let nr_all = own + nh;
        let mut nr = 0;
        for i in 0..nr_all {
            let (r, a, b) = match held_pair {
                Some(h) if i >= own => (self.held_rows[i - own], h, h + 1),
                _ => (rows[i], n - 2, n - 1),
            };
            let (prev, cur) = (self.state.slots[a], self.state.slots[b]);
            let z: Pixels = core::array::from_fn(|j| if j < 4 { r.cur[j] } else { r.prev[j - 4] });
            if first {
                // each epoch starts from the observations, projects twice, then follows
                self.scratch.zhat[i] = z;
                self.scratch.curvature[i] = None;
            }
            self.scratch.status[i] = match gauss_helmert_rows(
                &self.state.cal,
                &prev.pose,
                &cur.pose,
                &z,
                &mut self.scratch.zhat[i],
                if first { 2 } else { 0 },
                &mut self.scratch.curvature[i],
                self.cfg.pixel_sigma,
                &self.cfg.geometry,
            ) {
                Ok(s) => {
                    self.scratch.sre[i] = s.rows;
                    self.scratch.chi2[i] = s.chi2;
                    self.scratch.ratio[nr] = s.chi2 / PAPER_QUARTILE;
                    nr += 1;
                    None
                }
                Err(e) => Some(e),
            };
        }
        update_gate_scale(
            &mut self.gate_scale,
            &mut self.rescaled,
            &mut self.scratch.ratio[..nr],
            first,
        );
        let gate = self.gate(2);
        self.scratch.sre_gram.clear();
        self.scratch.held_sre_gram.clear();
        for i in 0..nr_all {
            let is_own = i < own;
            let refused = match self.scratch.status[i] {
                Some(e) => Some(e),
                None => (self.scratch.chi2[i] > gate).then_some(Reject::Gate),
            };
            if !is_own {
                st.cost += if refused.is_some() {
                    gate
                } else {
                    self.scratch.chi2[i]
                };
            } else {
                st.measurements += 1;
                if let Some(e) = refused {
                    st.rejected[e as usize] += 1;
                    st.cost += gate;
                } else {
                    st.cost += self.scratch.chi2[i];
                    st.accepted += 1;
                    st.chi2 += self.scratch.chi2[i];
                    st.dof += 2;
                }
            }
            if refused.is_none() {
                let sc = &mut *self.scratch;
                if is_own {
                    &mut sc.sre_gram
                } else {
                    &mut sc.held_sre_gram
                }
                .push(&sc.sre[i]);
                sc.merged += 1;
            }
        }
        let sc = &mut *self.scratch;
        if own > 0 {
            let part = if self.paper_hold {
                sc.parts[Part::Held as usize].fill(0.0);
                &mut sc.parts[Part::Held as usize]
            } else {
                &mut sc.gram
            };
            sc.sre_gram.add_to(
                part,
                pose(n - 2),
                pose(n - 1),
                self.state.slots[n - 2].fixed,
            );
            if self.paper_hold {
                sc.gram += &sc.parts[Part::Held as usize];
            }
        }
        if let Some(h) = held_pair.filter(|_| nh > 0) {
            let again = &mut sc.parts[Part::Again as usize];
            again.fill(0.0);
            sc.held_sre_gram
                .add_to(again, pose(h), pose(h + 1), self.state.slots[h].fixed);
            sc.gram += &sc.parts[Part::Again as usize];
        }
        st
    }
}

/// How much wider than nominal the gate must be: while the model is far off every
/// residual is large and an absolute gate would reject everything. `r` holds each
/// measurement's χ² over the lower quartile of its nominal distribution; their lower
/// quartile is used, not the median, so that even a majority of wrong matches cannot
/// widen the gate for themselves.
fn gate_scale(r: &mut [f64]) -> Option<f64> {
    if r.len() < 3 {
        return None;
    }
    r.sort_unstable_by(|a, b| a.total_cmp(b));
    Some(r[r.len() / 4])
}

/// Lower quartile of the χ² of a track over m epochs (4m − 3 dof), by m. Per track, not
/// one χ²/dof figure: that quartile rises from 0.53 (5 dof) to 0.81 (29 dof), and a
/// mixture of track lengths read as one held the gate ≈ 15 % above nominal for ever.
fn track_quartiles() -> [f64; WINDOW + 1] {
    core::array::from_fn(|m| {
        if m < 2 {
            1.0
        } else {
            chi2::quantile(4 * m - 3, 0.25)
        }
    })
}

/// What paper mode divides its χ² (2 dof) by for [`gate_scale`]: 2 × 0.65, its width
/// as measured since it was written. Its rows' χ² is not χ²-distributed (the
/// Gauss–Helmert whitening is first order), so their exact quartile is no better.
const PAPER_QUARTILE: f64 = 1.3;

/// Whether [`update_gate_scale`] may still narrow a gate of this width after the
/// first pass (it never narrows below nominal, and only by 10 % or more).
fn gate_may_narrow(scale: f64) -> bool {
    0.9 * scale.max(1.0) > 1.0
}

/// Re-estimate the gate width: always on an epoch's first pass, afterwards only when
/// the model got clearly better (then cost comparisons restart: the gate changed).
fn update_gate_scale(scale: &mut f64, rescaled: &mut bool, ratio: &mut [f64], first: bool) {
    if let Some(g) = gate_scale(ratio) {
        let g = g.max(1.0);
        if first || (gate_may_narrow(*scale) && g < 0.9 * scale.max(1.0)) {
            *rescaled = !first;
            *scale = g;
        }
    }
}

/// Correspondences accumulated per [`SreGram::push`] batch.
const SRE_BATCH: usize = 4;
const SRE_COLS: usize = LOCAL + 1;

/// The Gram matrix of a pass's SRE rows (cost ‖J·δ + h‖²) over their local columns (pose
/// k−1, pose k, the calibration, the right-hand side, as [`crate::sre`] lays them out).
/// Every correspondence of an epoch touches the same columns, so the rows are summed
/// densely there, SRE_BATCH correspondences per sweep over the accumulator (one load
/// and store of it per batch rather than per row pair, contiguous and SIMD-friendly),
/// and scattered into the pass's Gram matrix once.
struct SreGram {
    /// Upper triangle, by column: `g[b][a]` for a ≤ b.
    g: [[f64; SRE_COLS]; SRE_COLS],
    batch: [[f64; SRE_COLS]; 2 * SRE_BATCH],
    n: usize,
}

impl Default for SreGram {
    fn default() -> Self {
        SreGram {
            g: [[0.0; SRE_COLS]; SRE_COLS],
            batch: [[0.0; SRE_COLS]; 2 * SRE_BATCH],
            n: 0,
        }
    }
}

impl SreGram {
    fn clear(&mut self) {
        self.g = [[0.0; SRE_COLS]; SRE_COLS];
        self.n = 0;
    }

    fn push(&mut self, rows: &SMatrix<f64, 2, SRE_COLS>) {
        for k in 0..2 {
            for (l, x) in self.batch[2 * self.n + k].iter_mut().enumerate() {
                *x = rows[(k, l)];
            }
        }
        self.n += 1;
        if self.n == SRE_BATCH {
            self.flush();
        }
    }

    fn flush(&mut self) {
        // a partial batch is completed with zero rows
        for r in &mut self.batch[2 * self.n..] {
            *r = [0.0; SRE_COLS];
        }
        let rows = &self.batch;
        for (b, col) in self.g.iter_mut().enumerate() {
            let x: [f64; 2 * SRE_BATCH] = core::array::from_fn(|r| rows[r][b]);
            for (a, t) in col[..=b].iter_mut().enumerate() {
                let mut s = *t;
                for r in 0..2 * SRE_BATCH {
                    s += rows[r][a] * x[r];
                }
                *t = s;
            }
        }
        self.n = 0;
    }

    /// Add the accumulated Gram matrix to `gram` (upper triangle), pose k−1 at `cp`,
    /// pose k at `cc`; the datum pose has no columns.
    fn add_to(&mut self, gram: &mut Gram, cp: usize, cc: usize, prev_fixed: bool) {
        if self.n > 0 {
            self.flush();
        }
        debug_assert_eq!(CALIB + LOCAL - 12, N);
        let global = |l: usize| match l {
            0..6 => cp + l,
            6..12 => cc + l - 6,
            _ => CALIB + l - 12,
        };
        let first = if prev_fixed { 6 } else { 0 };
        let g = gram.as_mut_slice();
        for b in first..SRE_COLS {
            let gb = global(b);
            // local columns map to ascending global ones in three runs
            for (r0, r1) in [(0, 6), (6, 12), (12, SRE_COLS)] {
                let (r0, r1) = (r0.max(first), r1.min(b + 1));
                if r0 >= r1 {
                    continue;
                }
                let ga = global(r0);
                for (t, x) in g[gb * NA + ga..gb * NA + ga + r1 - r0]
                    .iter_mut()
                    .zip(&self.g[b][r0..r1])
                {
                    *t += x;
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The batched Gram matrix of SRE rows is that of the rows laid out densely (with a
    /// partial last batch, with and without the datum pose), to rounding.
    #[test]
    fn sre_rows_gram_matches_dense() {
        for prev_fixed in [false, true] {
            let (cp, cc) = (pose(3), pose(4));
            let mut want = SMatrix::<f64, NA, NA>::zeros();
            let mut acc = SreGram::default();
            acc.clear();
            for c in 0..(3 * SRE_BATCH + 1) {
                let src = SMatrix::<f64, 2, { LOCAL + 1 }>::from_fn(|i, j| {
                    ((i * 31 + j * 7 + c * 13) as f64 * 0.37).sin()
                });
                let mut dense = SMatrix::<f64, 2, NA>::zeros();
                for k in 0..2 {
                    for l in 0..=LOCAL {
                        let c = match l {
                            0..6 if prev_fixed => continue,
                            0..6 => cp + l,
                            6..12 => cc + l - 6,
                            _ => CALIB + l - 12,
                        };
                        dense[(k, c)] = src[(k, l)];
                    }
                }
                want += dense.transpose() * dense;
                acc.push(&src);
            }
            let mut g = Gram::zeros();
            acc.add_to(&mut g, cp, cc, prev_fixed);
            for j in 0..NA {
                for i in 0..=j {
                    assert!((g[(i, j)] - want[(i, j)]).abs() < 1e-13, "{i} {j}");
                }
            }
        }
    }
}
