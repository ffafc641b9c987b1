//! The recursive step-2 estimator: a fixed-size square-root information filter over
//! p = (la (3, m), δθ of C_c^b = Ĉ·Exp(δθ) (3, rad, camera frame), δ ln s (1)) plus the
//! carried GPS/INS error state e = (position error N, E, D in the local level frame (m),
//! roll, pitch, heading errors (rad)) of the most recent epoch. See the module
//! documentation of [`crate::system`] for the model and the treatment of correlations.

use super::handeye::{self, ScaleLeverRow, VectorPair};
use super::track::{ErrorModel, GpsInsTrack, NavSample};
use crate::calib::SystemCalibration;
use crate::chi2;
use crate::dataset::SystemNominal;
use crate::document::{RotationDoc, SystemDoc, SystemSigma};
use crate::estimator::FinalPose;
use crate::layout::CALIB_DIM;
use crate::pose::Pose;
use crate::so3::{self, exp, log, skew};
use nalgebra::{Matrix3, Matrix6, SMatrix, SVector, Vector3, Vector6};

/// Carried GPS/INS error components.
pub const NE: usize = 6;
/// Calibration parameters: la (3), δθ (3), δ ln s.
pub const NP: usize = 7;
const NPERS: usize = NE + NP;
/// Consider columns: step 1's calibration error, whitened (u of [`FinalPose`]). Not
/// estimated: carried along (as a right-hand side is) so that its effect on the estimate,
/// shared by every increment, enters the reported sigmas (Bierman's consider SRIF).
pub const NC: usize = CALIB_DIM;
/// Persistent columns: e, p, the consider columns, the right-hand side.
const PC: usize = NPERS;
const PRHS: usize = NPERS + NC;
/// Working columns: e(t0), e(t1), p, the consider columns, the right-hand side.
const NW: usize = 2 * NE + NP;
const ROWS: usize = NPERS + NE + 6;
const WC: usize = NW;
const RHS: usize = NW + NC;
type Persistent = SMatrix<f64, NPERS, { PRHS + 1 }>;
const _: () = assert!(
    crate::persist::SYSTEM_R_SHAPE.0 == NPERS && crate::persist::SYSTEM_R_SHAPE.1 == PRHS + 1
);
type Working = SMatrix<f64, ROWS, { RHS + 1 }>;
pub type ParamVec = SVector<f64, NP>;
pub type ParamCov = SMatrix<f64, NP, NP>;

/// Parameter names in state order (also the order of `observed`).
pub const PARAM_NAMES: [&str; NP] = [
    "lever_arm.x",
    "lever_arm.y",
    "lever_arm.z",
    "boresight.x",
    "boresight.y",
    "boresight.z",
    "scale",
];

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SystemConfig {
    /// Nominal lever arm / bore-sight from the configuration (`[system]`), if any.
    pub nominal: SystemNominal,
    /// Prior 1σ of the lever arm about 0 when there is no nominal (m).
    pub lever_arm_sigma_m: f64,
    /// Prior 1σ of a nominal lever arm that comes without sigmas (m).
    pub nominal_lever_arm_sigma_m: f64,
    /// Prior 1σ about the hand-eye initialisation when there is no nominal (deg).
    pub rot_sigma_deg: f64,
    /// Prior 1σ of a nominal bore-sight that comes without sigmas (deg).
    pub nominal_rot_sigma_deg: f64,
    /// Prior of the scale s_c (step 1's datum is the nominal baseline, so s ≈ 1) and the
    /// 1σ of ln s.
    pub scale_prior: f64,
    pub scale_sigma: f64,
    /// Time correlation of the GPS/INS errors between epochs.
    pub error_model: ErrorModel,
    /// A parameter counts as observed when its marginal 1σ is below this fraction of its
    /// prior 1σ; an unobserved one is held at its prior mean.
    pub observed_ratio: f64,
    /// χ² gate probability on an epoch's 6-dof innovation (None: no gate).
    pub gate_p: Option<f64>,
    /// Gauss–Newton passes per epoch (re-linearising that epoch's relations).
    pub max_passes: usize,
    /// Initialisation without a nominal bore-sight: at least this many epoch pairs and
    /// every axis of the Procrustes solution determined to this 1σ (deg).
    pub init_min_pairs: usize,
    pub init_max_sigma_deg: f64,
    /// Epoch pairs kept while initialising (oldest dropped beyond), replayed afterwards.
    pub init_capacity: usize,
    /// Largest plausible lever arm (m): de-weights travel directions of rotating epochs
    /// in the hand-eye initialisation.
    pub lever_arm_max_m: f64,
}

impl Default for SystemConfig {
    fn default() -> Self {
        SystemConfig {
            nominal: SystemNominal::default(),
            lever_arm_sigma_m: 1.0,
            nominal_lever_arm_sigma_m: 0.1,
            rot_sigma_deg: 10.0,
            nominal_rot_sigma_deg: 2.0,
            scale_prior: 1.0,
            scale_sigma: 0.05,
            error_model: ErrorModel::DEFAULT,
            observed_ratio: 0.1,
            gate_p: Some(0.9999),
            max_passes: 4,
            init_min_pairs: 20,
            init_max_sigma_deg: 1.0,
            init_capacity: 600,
            lever_arm_max_m: 2.0,
        }
    }
}

/// One step-1 increment with the GPS/INS solution at both ends: everything one update
/// needs.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EpochPair {
    pub t0: f64,
    pub t1: f64,
    pub nav0: NavSample,
    pub nav1: NavSample,
    /// B̂ = C_c,0^n'ᵀ C_c,1^n'.
    pub rot_rel: Matrix3<f64>,
    /// ΔX^c = C_c,0^n'ᵀ (X_L,1 − X_L,0), datum units, in the camera frame at t0.
    pub dx_local: Vector3<f64>,
    /// Covariance of the errors (v_θ, v_X) of the increment (B̂ = B·Exp(v_θ),
    /// ΔX̂^c = ΔX^c + v_X) given step 1's calibration: the part of them that is fresh.
    pub cov: Matrix6<f64>,
    /// Their sensitivity to step 1's whitened calibration error u (shared by all
    /// increments): (v_θ, v_X) = `sens`·u + fresh noise.
    pub sens: SMatrix<f64, 6, NC>,
    /// C_c,1^n' (only for the C_n'^n summary).
    pub rot_c1: Matrix3<f64>,
}

/// Covariance of the local increment errors (v_θ, v_X) of `pose0 → pose1` from their
/// joint 12×12 covariance in (δθ0, δX0, δθ1, δX1) (right perturbation C = Ĉ·Exp(δθ)):
/// v_θ = δθ1 − B̂ᵀ δθ0, v_X = [ΔX^c]× δθ0 + Ĉ0ᵀ (δX1 − δX0). A common (drift) error of
/// both poses cancels exactly.
pub fn increment_covariance(
    pose0: &Pose,
    pose1: &Pose,
    cov: &SMatrix<f64, 12, 12>,
) -> Matrix6<f64> {
    let j = increment_jacobian(pose0, pose1);
    let v = j * cov * j.transpose();
    (v + v.transpose()) * 0.5
}

/// ∂(v_θ, v_X)/∂(δθ0, δX0, δθ1, δX1) of [`increment_covariance`].
fn increment_jacobian(pose0: &Pose, pose1: &Pose) -> SMatrix<f64, 6, 12> {
    let b = pose0.rot.transpose() * pose1.rot;
    let dx = pose0.rot.transpose() * (pose1.pos - pose0.pos);
    let mut j = SMatrix::<f64, 6, 12>::zeros();
    j.fixed_view_mut::<3, 3>(0, 0).copy_from(&-b.transpose());
    j.fixed_view_mut::<3, 3>(0, 6)
        .copy_from(&Matrix3::identity());
    j.fixed_view_mut::<3, 3>(3, 0).copy_from(&skew(&dx));
    j.fixed_view_mut::<3, 3>(3, 3)
        .copy_from(&-pose0.rot.transpose());
    j.fixed_view_mut::<3, 3>(3, 9)
        .copy_from(&pose0.rot.transpose());
    j
}

impl EpochPair {
    /// `cov12` and `sens12`: the two poses' error split as in [`FinalPose`].
    pub fn new(
        pose0: &Pose,
        pose1: &Pose,
        cov12: &SMatrix<f64, 12, 12>,
        sens12: &SMatrix<f64, 12, NC>,
        nav0: NavSample,
        nav1: NavSample,
    ) -> Self {
        EpochPair {
            t0: nav0.t,
            t1: nav1.t,
            nav0,
            nav1,
            rot_rel: so3::orthonormalize(&(pose0.rot.transpose() * pose1.rot)),
            dx_local: pose0.rot.transpose() * (pose1.pos - pose0.pos),
            cov: increment_covariance(pose0, pose1, cov12),
            sens: increment_jacobian(pose0, pose1) * sens12,
            rot_c1: pose1.rot,
        }
    }

    /// From what step 1 emits, with the GPS/INS at the two epoch times (None when the
    /// track has no solution at either).
    pub fn from_final_pose(fp: &FinalPose, t0: f64, t1: f64, track: &GpsInsTrack) -> Option<Self> {
        Some(Self::new(
            &fp.pose,
            &fp.next,
            &fp.cov,
            &fp.sens,
            track.at(t0)?,
            track.at(t1)?,
        ))
    }

    fn is_finite(&self) -> bool {
        self.rot_rel.iter().all(|x| x.is_finite())
            && self.dx_local.iter().all(|x| x.is_finite())
            && self.cov.iter().all(|x| x.is_finite())
            && self.sens.iter().all(|x| x.is_finite())
            && self.nav0.rot_bn.iter().all(|x| x.is_finite())
            && self.nav1.rot_bn.iter().all(|x| x.is_finite())
            && self.nav0.pos.iter().all(|x| x.is_finite())
            && self.nav1.pos.iter().all(|x| x.is_finite())
            && self
                .nav0
                .sigma
                .iter()
                .chain(self.nav1.sigma.iter())
                .all(|s| s.is_finite() && *s > 0.0)
    }
}

/// The current result.
#[derive(Clone, Debug)]
pub struct SystemEstimate {
    pub calibration: SystemCalibration,
    /// Reported 1σ in state order: lever arm (m), bore-sight δθ (rad, camera frame),
    /// scale (absolute, s·σ_ln s). For held (unobserved) parameters the prior 1σ; for the
    /// others their marginal including what holding the unobserved ones costs and what
    /// step 1's calibration error, shared by all increments, adds.
    pub sigma: [f64; NP],
    /// Prior 1σ in the same units.
    pub prior_sigma: [f64; NP],
    /// Marginal 1σ from the data and priors alone (no holding, step 1's calibration
    /// taken as exact): what observability is judged by.
    pub marginal_sigma: [f64; NP],
    /// Information the data added, per parameter: 1/σ_marginal² − 1/σ_prior².
    pub information: [f64; NP],
    /// Lever arm xyz, bore-sight xyz, scale.
    pub observed: [bool; NP],
    /// Some parameter is not observed (held at its prior).
    pub low_excitation: bool,
    pub epochs_used: usize,
    pub epochs_rejected: usize,
    /// Mean first-pass χ² (6 dof) of the pairs used since the start or a resume: ≈ 6
    /// when step 1's pose covariances and the GPS/INS error model fit the data (NaN
    /// before the first).
    pub pair_chi2_mean: f64,
}

impl SystemEstimate {
    /// Every value and σ is a number: what may be published.
    pub fn is_finite(&self) -> bool {
        let c = &self.calibration;
        self.sigma.iter().all(|s| s.is_finite())
            && c.lever_arm.iter().all(|x| x.is_finite())
            && c.rot_cb.iter().all(|x| x.is_finite())
            && c.scale.is_finite()
    }

    pub fn to_system_doc(&self) -> SystemDoc {
        let c = &self.calibration;
        SystemDoc {
            lever_arm_m: [c.lever_arm.x, c.lever_arm.y, c.lever_arm.z],
            scale: c.scale,
            rotation_camera_to_body: RotationDoc::from_matrix(&c.rot_cb),
            sigma: SystemSigma {
                lever_arm_m: [self.sigma[0], self.sigma[1], self.sigma[2]],
                scale: self.sigma[6],
                rotvec_deg: [
                    self.sigma[3].to_degrees(),
                    self.sigma[4].to_degrees(),
                    self.sigma[5].to_degrees(),
                ],
            },
        }
    }
}

/// What one `push` did.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum PushOutcome {
    /// Kept for the initialisation (not enough rotation yet).
    Buffered,
    /// Merged; χ² of its 6-dof innovation.
    Updated { chi2: f64 },
    /// Failed the χ² gate (not merged).
    Rejected { chi2: f64 },
    /// Non-finite input or an increment covariance that is not positive definite.
    Invalid,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Phase {
    Initialising,
    Running,
}

struct Filter {
    r: Persistent,
    /// Time and 1σ of the carried error state, once there is one.
    carried: Option<(f64, [f64; NE])>,
    la: Vector3<f64>,
    rot_cb: Matrix3<f64>,
    ln_scale: f64,
    prior_la: Vector3<f64>,
    prior_rot: Matrix3<f64>,
    prior_ln_scale: f64,
    prior_sigma: ParamVec,
    /// Σ_k Ĉ_c,k ⊗ C_b,k: vec(Σ_k C_b,k X C_c,kᵀ) = K vec(X).
    kron: SMatrix<f64, 9, 9>,
    used: usize,
    rejected: usize,
    /// Σ of the used pairs' first-pass χ² and their number since the start or resume
    /// (a diagnostic: not persisted).
    chi2_sum: f64,
    chi2_pairs: usize,
}

pub struct SystemEstimator {
    cfg: SystemConfig,
    buffer: Vec<EpochPair>,
    filter: Option<Filter>,
}

/// Householder triangularisation of the first `ncols` columns (the rest follow along).
fn triangularise<const R: usize, const C: usize>(m: &mut SMatrix<f64, R, C>, ncols: usize) {
    for j in 0..ncols.min(R) {
        let mut sigma = 0.0;
        for i in j + 1..R {
            sigma += m[(i, j)] * m[(i, j)];
        }
        if sigma == 0.0 {
            continue;
        }
        let a = m[(j, j)];
        let norm = (a * a + sigma).sqrt();
        let alpha = if a > 0.0 { -norm } else { norm };
        let v0 = a - alpha;
        let beta = 2.0 / (v0 * v0 + sigma);
        for k in j + 1..C {
            let mut s = v0 * m[(j, k)];
            for i in j + 1..R {
                s += m[(i, j)] * m[(i, k)];
            }
            let s = s * beta;
            if s == 0.0 {
                continue;
            }
            m[(j, k)] -= s * v0;
            for i in j + 1..R {
                let vi = m[(i, j)];
                m[(i, k)] -= s * vi;
            }
        }
        m[(j, j)] = alpha;
        for i in j + 1..R {
            m[(i, j)] = 0.0;
        }
    }
}

pub fn upper_inverse<const D: usize>(r: &SMatrix<f64, D, D>) -> Option<SMatrix<f64, D, D>> {
    if (0..D).any(|i| r[(i, i)] == 0.0 || !r[(i, i)].is_finite()) {
        return None;
    }
    r.solve_upper_triangular(&SMatrix::<f64, D, D>::identity())
}

/// Per-channel AR(1) coefficient between two instants.
fn ar_coeff(model: ErrorModel, dt: f64) -> f64 {
    model.correlation(dt).min(1.0 - 1e-12)
}

impl Filter {
    fn p_block(&self) -> (SMatrix<f64, NP, NP>, ParamVec) {
        (
            self.r.fixed_view::<NP, NP>(NE, NE).into_owned(),
            self.r.fixed_view::<NP, 1>(NE, PRHS).into_owned(),
        )
    }

    /// What step 1's calibration error adds to the covariance of the estimate (held
    /// parameters stay at their prior whatever it is): the estimate moves by −R_pp⁻¹·R_pc·u
    /// with the consider columns R_pc and u ~ N(0, I).
    fn consider_covariance(
        &self,
        rpp: &SMatrix<f64, NP, NP>,
        held: &[bool; NP],
    ) -> Option<ParamCov> {
        let s = self.consider_sensitivity(rpp, held)?;
        Some(s * s.transpose())
    }

    /// How the estimate moves with step 1's whitened calibration error u (up to the
    /// sign): column k is R_pp⁻¹ times consider column k, held parameters held.
    fn consider_sensitivity(
        &self,
        rpp: &SMatrix<f64, NP, NP>,
        held: &[bool; NP],
    ) -> Option<SMatrix<f64, NP, NC>> {
        let zero = ParamVec::zeros();
        let mut s = SMatrix::<f64, NP, NC>::zeros();
        for k in 0..NC {
            let col: ParamVec = self.r.fixed_view::<NP, 1>(NE, PC + k).into_owned();
            let (d, _) = constrained_solve(rpp, &col, held, &zero, &self.prior_sigma)?;
            s.set_column(k, &d);
        }
        Some(s)
    }

    /// The prior mean as a δ about the current estimate.
    fn prior_delta(&self) -> ParamVec {
        let mut d = ParamVec::zeros();
        d.fixed_rows_mut::<3>(0)
            .copy_from(&(self.prior_la - self.la));
        d.fixed_rows_mut::<3>(3)
            .copy_from(&log(&(self.rot_cb.transpose() * self.prior_rot)));
        d[6] = self.prior_ln_scale - self.ln_scale;
        d
    }

    fn apply(&mut self, d: &ParamVec) {
        self.la += d.fixed_rows::<3>(0);
        self.rot_cb = so3::orthonormalize(&(self.rot_cb * exp(&d.fixed_rows::<3>(3).into_owned())));
        self.ln_scale += d[6];
    }
}

/// `b ⊟ a` in the state order of the step-2 parameters (bore-sight in the camera frame).
pub fn param_difference(b: &SystemCalibration, a: &SystemCalibration) -> ParamVec {
    let mut d = ParamVec::zeros();
    d.fixed_rows_mut::<3>(0)
        .copy_from(&(b.lever_arm - a.lever_arm));
    d.fixed_rows_mut::<3>(3)
        .copy_from(&log(&(a.rot_cb.transpose() * b.rot_cb)));
    d[6] = (b.scale / a.scale).ln();
    d
}

/// Marginal covariance of p from its (upper-triangular) information factor.
fn marginal(rpp: &SMatrix<f64, NP, NP>) -> Option<ParamCov> {
    let inv = upper_inverse(rpp)?;
    Some(inv * inv.transpose())
}

/// Observed flags from a marginal covariance.
fn observed_flags(cov: &ParamCov, prior_sigma: &ParamVec, ratio: f64) -> [bool; NP] {
    // a NaN variance is no observation
    core::array::from_fn(|i| cov[(i, i)].sqrt() < ratio * prior_sigma[i])
}

/// argmin ‖R δ − z‖ with the held components fixed at `target`, and the covariance of
/// that estimate (held ones at their prior covariance, the others including the effect
/// of holding them).
fn constrained_solve(
    rpp: &SMatrix<f64, NP, NP>,
    z: &ParamVec,
    held: &[bool; NP],
    target: &ParamVec,
    prior_sigma: &ParamVec,
) -> Option<(ParamVec, ParamCov)> {
    // masked system: held columns removed from the data rows, identity rows for them
    let mut m = SMatrix::<f64, { 2 * NP }, { NP + 1 }>::zeros();
    for i in 0..NP {
        let mut rhs = z[i];
        for j in 0..NP {
            if held[j] {
                rhs -= rpp[(i, j)] * target[j];
            } else {
                m[(i, j)] = rpp[(i, j)];
            }
        }
        m[(i, NP)] = rhs;
    }
    for j in 0..NP {
        if held[j] {
            m[(NP + j, j)] = 1.0;
            m[(NP + j, NP)] = target[j];
        }
    }
    triangularise(&mut m, NP);
    let rf: SMatrix<f64, NP, NP> = m.fixed_view::<NP, NP>(0, 0).into_owned();
    let zf: ParamVec = m.fixed_view::<NP, 1>(0, NP).into_owned();
    let inv = upper_inverse(&rf)?;
    let delta = inv * zf;
    // (M'ᵀM')⁻¹: Λ_FF⁻¹ in the free block, identity in the held block
    let lff_inv = inv * inv.transpose();
    let lambda = rpp.transpose() * rpp;
    let mut k = ParamCov::zeros(); // K = Λ_FF⁻¹ Λ_FU (free rows, held columns)
    for i in 0..NP {
        for j in 0..NP {
            if held[i] || !held[j] {
                continue;
            }
            let mut s = 0.0;
            for l in 0..NP {
                if !held[l] {
                    s += lff_inv[(i, l)] * lambda[(l, j)];
                }
            }
            k[(i, j)] = s;
        }
    }
    let su = ParamCov::from_fn(|i, j| {
        if i == j && held[i] {
            prior_sigma[i] * prior_sigma[i]
        } else {
            0.0
        }
    });
    let mut cov = ParamCov::zeros();
    let ksk = k * su * k.transpose();
    for i in 0..NP {
        for j in 0..NP {
            cov[(i, j)] = match (held[i], held[j]) {
                (false, false) => lff_inv[(i, j)] + ksk[(i, j)],
                (true, true) => su[(i, j)],
                (false, true) => -(k * su)[(i, j)],
                (true, false) => -(k * su)[(j, i)],
            };
        }
    }
    Some((delta, cov))
}

/// The two relations of one epoch pair, as residuals (6) of the carried errors at both
/// ends and of δp about the estimate:
/// - rotation, relative (hand-eye) form: Log(B̂ᵀ Xᵀ C_b,0ᵀ C_b,1 X) = −v_θ;
/// - position, Eq. 11 with C_n'^n = C_b,0 X C_c,0ᵀ (Eq. 10 at t0):
///   s·C_b,0 X ΔX̂^c − (C_b,1 − C_b,0)·la − (X_b,1 − X_b,0) = s·C_b,0 X v_X.
///
/// C_b = C̃_b·Exp(−E a) and X_b = X̃_b − C_l^n n are the true GPS/INS quantities.
fn residual(
    f: &Filter,
    pair: &EpochPair,
    e0: &SVector<f64, NE>,
    e1: &SVector<f64, NE>,
    d: &ParamVec,
) -> Vector6<f64> {
    let la = f.la + d.fixed_rows::<3>(0);
    let x = f.rot_cb * exp(&d.fixed_rows::<3>(3).into_owned());
    let s = (f.ln_scale + d[6]).exp();
    let true_nav = |nav: &NavSample, e: &SVector<f64, NE>| {
        let a = Vector3::new(e[3], e[4], e[5]);
        let n = Vector3::new(e[0], e[1], e[2]);
        (
            nav.rot_bn * exp(&-(nav.euler_error_jacobian() * a)),
            nav.pos - nav.rot_ln * n,
        )
    };
    let (cb0, p0) = true_nav(&pair.nav0, e0);
    let (cb1, p1) = true_nav(&pair.nav1, e1);
    let rr = log(&(pair.rot_rel.transpose() * x.transpose() * cb0.transpose() * cb1 * x));
    let rp = cb0 * x * pair.dx_local * s - (cb1 - cb0) * la - (p1 - p0);
    Vector6::new(rr.x, rr.y, rr.z, rp.x, rp.y, rp.z)
}

impl SystemEstimator {
    pub fn new(cfg: SystemConfig) -> Self {
        SystemEstimator {
            buffer: Vec::with_capacity(cfg.init_capacity.max(1)),
            cfg,
            filter: None,
        }
    }

    pub fn config(&self) -> &SystemConfig {
        &self.cfg
    }

    pub fn phase(&self) -> Phase {
        if self.filter.is_some() {
            Phase::Running
        } else {
            Phase::Initialising
        }
    }

    /// Convenience: build the pair from step 1's output and the track, then push it.
    /// None when the track has no solution at either time.
    pub fn push_final_pose(
        &mut self,
        fp: &FinalPose,
        t0: f64,
        t1: f64,
        track: &GpsInsTrack,
    ) -> Option<PushOutcome> {
        Some(self.push(&EpochPair::from_final_pose(fp, t0, t1, track)?))
    }

    pub fn push(&mut self, pair: &EpochPair) -> PushOutcome {
        if !pair.is_finite()
            || pair.cov.cholesky().is_none() && jitter(&pair.cov).cholesky().is_none()
        {
            return PushOutcome::Invalid;
        }
        if self.filter.is_some() {
            return self.update(pair);
        }
        if self.buffer.len() == self.cfg.init_capacity.max(1) {
            self.buffer.remove(0);
        }
        self.buffer.push(*pair);
        if self.try_initialise() {
            let pairs = std::mem::take(&mut self.buffer);
            let mut last = PushOutcome::Buffered;
            for p in &pairs {
                last = self.update(p);
            }
            return last;
        }
        PushOutcome::Buffered
    }

    fn nominal_rot(&self) -> Option<(Matrix3<f64>, Vector3<f64>)> {
        let n = &self.cfg.nominal;
        n.rotvec_camera_to_body_nominal_deg.map(|r| {
            let s = n
                .rotvec_camera_to_body_sigma_deg
                .unwrap_or([self.cfg.nominal_rot_sigma_deg; 3]);
            (
                so3::from_rotvec_deg(r),
                Vector3::new(s[0], s[1], s[2]).map(f64::to_radians),
            )
        })
    }

    fn lever_prior(&self) -> (Vector3<f64>, Vector3<f64>) {
        let n = &self.cfg.nominal;
        match n.lever_arm_nominal_m {
            Some(la) => {
                let s = n
                    .lever_arm_sigma_m
                    .unwrap_or([self.cfg.nominal_lever_arm_sigma_m; 3]);
                (Vector3::from(la), Vector3::from(s))
            }
            None => (
                Vector3::zeros(),
                Vector3::from_element(self.cfg.lever_arm_sigma_m),
            ),
        }
    }

    /// The hand-eye problem of the buffered pairs: rotation vectors of every pair and
    /// travel directions of the (nearly) non-rotating ones.
    pub fn hand_eye_of(pairs: &[EpochPair], lever_arm_max_m: f64) -> Option<handeye::HandEye> {
        let mut v = Vec::with_capacity(2 * pairs.len());
        for p in pairs {
            let a = p.nav0.rot_bn.transpose() * p.nav1.rot_bn;
            let alpha = log(&a);
            let beta = log(&p.rot_rel);
            let att = |n: &NavSample| {
                n.sigma[3] * n.sigma[3] + n.sigma[4] * n.sigma[4] + n.sigma[5] * n.sigma[5]
            };
            let var_rot =
                (att(&p.nav0) + att(&p.nav1) + p.cov.fixed_view::<3, 3>(0, 0).trace()) / 3.0;
            v.push(VectorPair {
                body: alpha,
                camera: beta,
                weight: 1.0 / var_rot.max(1e-16),
            });
            let b = p.nav0.rot_bn.transpose() * (p.nav1.pos - p.nav0.pos);
            let c = p.dx_local;
            let pos = |n: &NavSample| {
                n.sigma[0] * n.sigma[0] + n.sigma[1] * n.sigma[1] + n.sigma[2] * n.sigma[2]
            };
            let var_b =
                (pos(&p.nav0) + pos(&p.nav1)) / 3.0 + (alpha.norm() * lever_arm_max_m).powi(2);
            let var_c = p.cov.fixed_view::<3, 3>(3, 3).trace() / 3.0;
            if b.norm_squared() > 25.0 * var_b && c.norm_squared() > 25.0 * var_c {
                let var_dir = var_b / b.norm_squared() + var_c / c.norm_squared();
                v.push(VectorPair {
                    body: b.normalize(),
                    camera: c.normalize(),
                    weight: 1.0 / var_dir,
                });
            }
        }
        handeye::procrustes(&v)
    }

    fn try_initialise(&mut self) -> bool {
        let (rot0, rot_prior, rot_sigma) = match self.nominal_rot() {
            Some((r, s)) => (r, r, s),
            None => {
                if self.buffer.len() < self.cfg.init_min_pairs.max(1) {
                    return false;
                }
                let Some(he) = Self::hand_eye_of(&self.buffer, self.cfg.lever_arm_max_m) else {
                    return false;
                };
                if !(he.worst_sigma_rad <= self.cfg.init_max_sigma_deg.to_radians()) {
                    return false;
                }
                (
                    he.rot_cb,
                    he.rot_cb,
                    Vector3::from_element(self.cfg.rot_sigma_deg.to_radians()),
                )
            }
        };
        let (la_prior, la_sigma) = self.lever_prior();
        let rows: Vec<ScaleLeverRow> = self
            .buffer
            .iter()
            .map(|p| {
                let var = |c: usize| p.nav0.sigma[c].powi(2) + p.nav1.sigma[c].powi(2);
                ScaleLeverRow {
                    gps_delta: p.nav1.pos - p.nav0.pos,
                    mapped: p.nav0.rot_bn * rot0 * p.dx_local,
                    rot_delta: p.nav1.rot_bn - p.nav0.rot_bn,
                    var: Vector3::new(var(0), var(1), var(2)),
                }
            })
            .collect();
        let (s0, la0) = handeye::scale_and_lever_arm(
            &rows,
            (
                self.cfg.scale_prior,
                self.cfg.scale_prior * self.cfg.scale_sigma,
            ),
            (la_prior, la_sigma),
        )
        .unwrap_or((self.cfg.scale_prior, la_prior));
        let prior_sigma = ParamVec::from_fn(|i, _| match i {
            0..=2 => la_sigma[i],
            3..=5 => rot_sigma[i - 3],
            _ => self.cfg.scale_sigma,
        });
        let mut f = Filter {
            r: Persistent::zeros(),
            carried: None,
            la: la0,
            rot_cb: rot0,
            ln_scale: s0.ln(),
            prior_la: la_prior,
            prior_rot: rot_prior,
            prior_ln_scale: self.cfg.scale_prior.ln(),
            prior_sigma,
            kron: SMatrix::zeros(),
            used: 0,
            rejected: 0,
            chi2_sum: 0.0,
            chi2_pairs: 0,
        };
        let d = f.prior_delta();
        for i in 0..NP {
            f.r[(NE + i, NE + i)] = 1.0 / prior_sigma[i];
            f.r[(NE + i, PRHS)] = d[i] / prior_sigma[i];
        }
        self.filter = Some(f);
        true
    }

    /// Replace the carried error state by the one at `t` (AR(1) transition under the
    /// error model; a fresh independent one for white errors).
    fn advance(&mut self, t: f64, sigma: [f64; NE]) {
        let model = self.cfg.error_model;
        let f = self.filter.as_mut().expect("running");
        let Some((tc, sc)) = f.carried else {
            for i in 0..NE {
                for j in 0..=PRHS {
                    f.r[(i, j)] = 0.0;
                }
                f.r[(i, i)] = 1.0 / sigma[i];
            }
            f.carried = Some((t, sigma));
            return;
        };
        if (t - tc).abs() < 1e-9 {
            return;
        }
        let mut w = Working::zeros();
        load_persistent(&mut w, &f.r);
        ar_rows(&mut w, model, t - tc, &sc, &sigma);
        triangularise(&mut w, NW);
        store_persistent(&mut f.r, &w);
        f.carried = Some((t, sigma));
    }

    fn update(&mut self, pair: &EpochPair) -> PushOutcome {
        self.advance(pair.t0, records_sigma(&pair.nav0));
        let cfg = self.cfg;
        let f = self.filter.as_mut().expect("running");
        let gate = cfg.gate_p.map(|p| chi2::quantile(6, p));
        let mut d_lin = ParamVec::zeros();
        let mut chi2_first = 0.0;
        let mut w = Working::zeros();
        let target_base = f.prior_delta();
        let s0 = f.carried.map_or(records_sigma(&pair.nav0), |c| c.1);
        let s1 = records_sigma(&pair.nav1);
        for pass in 0..cfg.max_passes.max(1) {
            w.fill(0.0);
            load_persistent(&mut w, &f.r);
            ar_rows(&mut w, cfg.error_model, pair.t1 - pair.t0, &s0, &s1);
            if !measurement_rows(&mut w, f, pair, &d_lin) {
                return PushOutcome::Invalid;
            }
            triangularise(&mut w, NW);
            let chi2: f64 = (NW..ROWS).map(|i| w[(i, RHS)] * w[(i, RHS)]).sum();
            if pass == 0 {
                chi2_first = chi2;
                if gate.is_some_and(|g| !(chi2 <= g)) {
                    f.rejected += 1;
                    return PushOutcome::Rejected { chi2 };
                }
            }
            let rpp: SMatrix<f64, NP, NP> = w.fixed_view::<NP, NP>(2 * NE, 2 * NE).into_owned();
            let zp: ParamVec = w.fixed_view::<NP, 1>(2 * NE, RHS).into_owned();
            let Some(cov) = marginal(&rpp) else {
                return PushOutcome::Invalid;
            };
            let held = observed_flags(&cov, &f.prior_sigma, cfg.observed_ratio).map(|o| !o);
            let Some((d, _)) = constrained_solve(&rpp, &zp, &held, &target_base, &f.prior_sigma)
            else {
                return PushOutcome::Invalid;
            };
            let converged = (0..NP).all(|i| (d[i] - d_lin[i]).abs() <= 1e-4 * cov[(i, i)].sqrt());
            d_lin = d;
            if converged {
                break;
            }
        }
        // the factor of the last pass is linear in δ about the estimate (linearised at
        // its d_lin); commit it and re-centre it on the final step
        let mut pers = Persistent::zeros();
        store_persistent(&mut pers, &w);
        f.r = pers;
        // re-centre on the new estimate: z ← z − R_p δ
        for i in 0..NPERS {
            let mut s = 0.0;
            for j in 0..NP {
                s += f.r[(i, NE + j)] * d_lin[j];
            }
            f.r[(i, PRHS)] -= s;
        }
        f.apply(&d_lin);
        f.carried = Some((pair.t1, s1));
        f.kron += pair.rot_c1.kronecker(&pair.nav1.rot_bn);
        f.used += 1;
        f.chi2_sum += chi2_first;
        f.chi2_pairs += 1;
        PushOutcome::Updated { chi2: chi2_first }
    }

    /// How the estimate moves with step 1's whitened calibration error (the consider
    /// parameters, u ~ N(0, I), the same for every pair): one column per component of u.
    /// Two of these, before and after a pair, give what that error moved the estimate by.
    pub fn consider_sensitivity(&self) -> Option<SMatrix<f64, NP, NC>> {
        let f = self.filter.as_ref()?;
        let rpp = f.p_block().0;
        let cov = marginal(&rpp)?;
        let held = observed_flags(&cov, &f.prior_sigma, self.cfg.observed_ratio).map(|o| !o);
        f.consider_sensitivity(&rpp, &held)
    }

    /// The current estimate (None while initialising).
    pub fn estimate(&self) -> Option<SystemEstimate> {
        let f = self.filter.as_ref()?;
        let (rpp, zp) = f.p_block();
        let cov = marginal(&rpp)?;
        let observed = observed_flags(&cov, &f.prior_sigma, self.cfg.observed_ratio);
        let held = observed.map(|o| !o);
        let target = f.prior_delta();
        let (_, rep) = constrained_solve(&rpp, &zp, &held, &target, &f.prior_sigma)?;
        let rep = rep + f.consider_covariance(&rpp, &held)?;
        let s = f.ln_scale.exp();
        let unit = |i: usize| if i == 6 { s } else { 1.0 };
        // NaN stays NaN (`SystemEstimate::is_finite`), never a σ of 0
        let sig = |c: &ParamCov, i: usize| c[(i, i)].sqrt() * unit(i);
        Some(SystemEstimate {
            calibration: SystemCalibration {
                lever_arm: f.la,
                rot_cb: f.rot_cb,
                scale: s,
            },
            sigma: core::array::from_fn(|i| sig(&rep, i)),
            prior_sigma: core::array::from_fn(|i| f.prior_sigma[i] * unit(i)),
            marginal_sigma: core::array::from_fn(|i| sig(&cov, i)),
            information: core::array::from_fn(|i| {
                1.0 / cov[(i, i)] - 1.0 / (f.prior_sigma[i] * f.prior_sigma[i])
            }),
            observed,
            low_excitation: observed.iter().any(|o| !o),
            epochs_used: f.used,
            epochs_rejected: f.rejected,
            pair_chi2_mean: f.chi2_sum / f.chi2_pairs as f64,
        })
    }

    /// The parameters (lever arm, bore-sight, ln scale) and their marginal square-root
    /// information, for drift monitoring: a difference of two states is
    /// [`param_difference`]. None while initialising.
    pub fn param_state(&self) -> Option<(SystemCalibration, SMatrix<f64, NP, NP>)> {
        let f = self.filter.as_ref()?;
        let cal = SystemCalibration {
            lever_arm: f.la,
            rot_cb: f.rot_cb,
            scale: f.ln_scale.exp(),
        };
        Some((cal, f.p_block().0))
    }

    /// Re-opens parameters `first..first + sigma.len()` (state order, internal units) by
    /// process noise: after a detected drift of the installation.
    pub fn reopen(&mut self, first: usize, sigma: &[f64]) {
        if let Some(f) = self.filter.as_mut() {
            crate::srif::add_noise(&mut f.r, NE + first, sigma);
        }
    }

    /// The carried GPS/INS error state (estimate and marginal 1σ: N, E, D (m), roll,
    /// pitch, heading (rad)) at the time of the last merged epoch: a diagnostic.
    pub fn carried_error(&self) -> Option<(f64, [f64; NE], [f64; NE])> {
        let f = self.filter.as_ref()?;
        let (t, _) = f.carried?;
        let r: SMatrix<f64, NPERS, NPERS> = f.r.fixed_view::<NPERS, NPERS>(0, 0).into_owned();
        let z: SVector<f64, NPERS> = f.r.fixed_view::<NPERS, 1>(0, PRHS).into_owned();
        let inv = upper_inverse(&r)?;
        let x = inv * z;
        let cov = inv * inv.transpose();
        Some((
            t,
            core::array::from_fn(|i| x[i]),
            core::array::from_fn(|i| cov[(i, i)].max(0.0).sqrt()),
        ))
    }

    /// C_n'^n: the chordal mean over the used epochs of C_b,k^n X̂ C_c,k^n'ᵀ (Eq. 10) with
    /// the current bore-sight. Step 2 does not need it (it is eliminated, see the module
    /// documentation); it is what maps step 1's n' into n, e.g. for plots.
    pub fn rot_nprime_to_n(&self) -> Option<Matrix3<f64>> {
        let f = self.filter.as_ref()?;
        if f.used == 0 {
            return None;
        }
        let x = SVector::<f64, 9>::from_column_slice(f.rot_cb.as_slice());
        let m = Matrix3::from_column_slice((f.kron * x).as_slice());
        // nalgebra's SVD panics on NaN; its tolerance here, but bounded (its plain SVD
        // iterates without limit)
        if !m.iter().all(|x| x.is_finite()) {
            return None;
        }
        let svd = m.try_svd(true, true, 5.0 * f64::EPSILON, 1000)?;
        let (u, vt) = (svd.u?, svd.v_t?);
        let d = (u * vt).determinant().signum();
        Some(u * Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, d)) * vt)
    }
}

fn jitter(c: &Matrix6<f64>) -> Matrix6<f64> {
    c + Matrix6::identity() * (1e-12 * c.trace().abs() / 6.0 + 1e-30)
}

/// Rows 0..NPERS: the persistent factor over (e(t0), p).
fn load_persistent(w: &mut Working, r: &Persistent) {
    for i in 0..NPERS {
        for j in 0..NE {
            w[(i, j)] = r[(i, j)];
        }
        for j in 0..NP {
            w[(i, 2 * NE + j)] = r[(i, NE + j)];
        }
        for j in 0..NC {
            w[(i, WC + j)] = r[(i, PC + j)];
        }
        w[(i, RHS)] = r[(i, PRHS)];
    }
}

/// After triangularisation: drop e(t0) (the leading block: exact marginalisation) and
/// keep the factor over (e(t1), p).
fn store_persistent(r: &mut Persistent, w: &Working) {
    for i in 0..NPERS {
        for j in 0..=PRHS {
            r[(i, j)] = w[(NE + i, NE + j)];
        }
    }
}

/// The records' part of a sample's sigmas (the interpolation allowance removed): what
/// the carried error state models.
fn records_sigma(n: &NavSample) -> [f64; NE] {
    core::array::from_fn(|c| {
        (n.sigma[c] * n.sigma[c] - n.sigma_interp[c] * n.sigma_interp[c])
            .max(0.0)
            .sqrt()
            .max(1e-6 * n.sigma[c])
    })
}

/// Rows NPERS..NPERS+NE: e1 = φ·(σ1/σ0)·e0 + w, Var(w) = σ1²(1 − φ²), per channel.
fn ar_rows(w: &mut Working, model: ErrorModel, dt: f64, s0: &[f64; NE], s1: &[f64; NE]) {
    let phi = ar_coeff(model, dt);
    for c in 0..NE {
        let q = s1[c] * (1.0 - phi * phi).sqrt();
        let row = NPERS + c;
        w[(row, NE + c)] = 1.0 / q;
        w[(row, c)] = -phi * (s1[c] / s0[c]) / q;
        w[(row, RHS)] = 0.0;
    }
}

/// Rows NPERS+NE..ROWS: the epoch's 6 relations, linearised at (e = 0, δp = `d_lin`) and
/// whitened by the covariance of step 1's increment errors mapped into the residuals.
fn measurement_rows(w: &mut Working, f: &Filter, pair: &EpochPair, d_lin: &ParamVec) -> bool {
    let e0 = SVector::<f64, NE>::zeros();
    let e1 = SVector::<f64, NE>::zeros();
    let r0 = residual(f, pair, &e0, &e1, d_lin);
    let mut j = SMatrix::<f64, 6, NW>::zeros();
    // steps: position errors and la are linear (any step is exact)
    let step = |k: usize| -> f64 {
        match k {
            0..=2 | 6..=8 => 1e-2,
            3..=5 | 9..=11 => 1e-7,
            12..=14 => 1e-2,
            _ => 1e-7,
        }
    };
    for k in 0..NW {
        let h = step(k);
        let eval = |sign: f64| {
            let (mut a0, mut a1, mut dd) = (e0, e1, *d_lin);
            if k < NE {
                a0[k] += sign * h;
            } else if k < 2 * NE {
                a1[k - NE] += sign * h;
            } else {
                dd[k - 2 * NE] += sign * h;
            }
            residual(f, pair, &a0, &a1, &dd)
        };
        let col = (eval(1.0) - eval(-1.0)) / (2.0 * h);
        j.set_column(k, &col);
    }
    // noise: r_R = −v_θ, r_P = s·C̃_b,0 X̂ v_X (at the linearisation point)
    let x = f.rot_cb * exp(&d_lin.fixed_rows::<3>(3).into_owned());
    let s = (f.ln_scale + d_lin[6]).exp();
    let mut t = Matrix6::zeros();
    t.fixed_view_mut::<3, 3>(0, 0)
        .copy_from(&-Matrix3::identity());
    t.fixed_view_mut::<3, 3>(3, 3)
        .copy_from(&(pair.nav0.rot_bn * x * s));
    let mut cov = t * pair.cov * t.transpose();
    // the interpolation allowance of the attitude: independent of the records' errors,
    // so measurement noise here (its sharing with the neighbouring pair is ignored: it is
    // non-zero only next to a kink of the angular rate, where it de-weights both pairs)
    for (col0, nav) in [(3, &pair.nav0), (NE + 3, &pair.nav1)] {
        let ja = j.fixed_columns::<3>(col0).into_owned();
        let si = Matrix3::from_diagonal(&Vector3::new(
            nav.sigma_interp[3].powi(2),
            nav.sigma_interp[4].powi(2),
            nav.sigma_interp[5].powi(2),
        ));
        cov += ja * si * ja.transpose();
    }
    let cov = (cov + cov.transpose()) * 0.5;
    let Some(l) = cov.cholesky().or_else(|| jitter(&cov).cholesky()) else {
        return false;
    };
    let l = l.l();
    let Some(jw) = l.solve_lower_triangular(&j) else {
        return false;
    };
    let rhs = j.fixed_columns::<NP>(2 * NE) * d_lin - r0;
    let Some(rw) = l.solve_lower_triangular(&rhs) else {
        return false;
    };
    // the residuals' share of step 1's calibration error: T·sens·u, moved to the left
    let Some(cw) = l.solve_lower_triangular(&(-(t * pair.sens))) else {
        return false;
    };
    for i in 0..6 {
        for k in 0..NW {
            w[(NPERS + NE + i, k)] = jw[(i, k)];
        }
        for k in 0..NC {
            w[(NPERS + NE + i, WC + k)] = cw[(i, k)];
        }
        w[(NPERS + NE + i, RHS)] = rw[i];
    }
    true
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_nan_variance_is_not_observed() {
        let mut cov = ParamCov::identity() * 1e-6;
        cov[(2, 2)] = f64::NAN;
        let o = observed_flags(&cov, &ParamVec::from_element(1.0), 0.1);
        assert_eq!(o, [true, true, false, true, true, true, true]);
    }

    #[test]
    fn increment_covariance_cancels_a_common_drift() {
        // both poses share a drift (the same absolute error): the local increment has none
        let p0 = Pose {
            rot: so3::from_rotvec_deg([3.0, -20.0, 7.0]),
            pos: Vector3::new(1.0, 2.0, 3.0),
        };
        let p1 = Pose {
            rot: p0.rot * so3::from_rotvec_deg([0.5, 4.0, -1.0]),
            pos: p0.pos + p0.rot * Vector3::new(0.1, -0.05, 1.7),
        };
        // a common left perturbation D of n' (rotation about the origin): in right
        // perturbations δθ_i = C_iᵀ φ and δX_i = φ × X_i
        let mut j = SMatrix::<f64, 12, 3>::zeros();
        j.fixed_view_mut::<3, 3>(0, 0)
            .copy_from(&p0.rot.transpose());
        j.fixed_view_mut::<3, 3>(3, 0).copy_from(&-skew(&p0.pos));
        j.fixed_view_mut::<3, 3>(6, 0)
            .copy_from(&p1.rot.transpose());
        j.fixed_view_mut::<3, 3>(9, 0).copy_from(&-skew(&p1.pos));
        let drift = j * j.transpose() * 1e-4;
        let v = increment_covariance(&p0, &p1, &drift);
        assert!(v.norm() < 1e-16, "{v}");
        // an independent error of the second pose maps one to one (rotation) and through
        // C0ᵀ (position)
        let mut own = SMatrix::<f64, 12, 12>::zeros();
        for i in 6..12 {
            own[(i, i)] = 1e-6;
        }
        let v = increment_covariance(&p0, &p1, &own);
        assert!((v.fixed_view::<3, 3>(0, 0) - Matrix3::identity() * 1e-6).norm() < 1e-18);
        assert!((v.fixed_view::<3, 3>(3, 3) - Matrix3::identity() * 1e-6).norm() < 1e-18);
    }

    #[test]
    fn constrained_solve_holds_and_matches_the_free_solution() {
        let r = SMatrix::<f64, NP, NP>::from_fn(|i, j| {
            if j < i {
                0.0
            } else if i == j {
                2.0 + i as f64
            } else {
                0.3 * ((i + 2 * j) as f64).sin()
            }
        });
        let z = ParamVec::from_fn(|i, _| (i as f64 - 3.0) * 0.7);
        let prior = ParamVec::from_element(0.5);
        let none = [false; NP];
        let (d, cov) = constrained_solve(&r, &z, &none, &ParamVec::zeros(), &prior).unwrap();
        assert!((r * d - z).norm() < 1e-12);
        assert!((cov - marginal(&r).unwrap()).norm() < 1e-12);
        let mut held = [false; NP];
        held[2] = true;
        held[5] = true;
        let target = ParamVec::from_fn(|i, _| i as f64 * 0.1);
        let (d, cov) = constrained_solve(&r, &z, &held, &target, &prior).unwrap();
        assert!((d[2] - target[2]).abs() < 1e-15 && (d[5] - target[5]).abs() < 1e-15);
        assert!((cov[(2, 2)] - 0.25).abs() < 1e-15 && (cov[(5, 5)] - 0.25).abs() < 1e-15);
        // the free part minimises the cost with the held ones fixed: gradient zero there
        let g = r.transpose() * (r * d - z);
        for i in 0..NP {
            if !held[i] {
                assert!(g[i].abs() < 1e-10, "{i} {}", g[i]);
            }
        }
        // holding costs precision: the free sigmas only grow
        let m = marginal(&r).unwrap();
        for i in 0..NP {
            if !held[i] {
                assert!(cov[(i, i)] >= m[(i, i)] * (1.0 - 1e-12));
            }
        }
    }

    #[test]
    fn triangularise_preserves_the_cost() {
        let mut m = SMatrix::<f64, 9, 5>::from_fn(|i, j| ((3 * i + 7 * j) as f64 * 0.37).sin());
        let a = m;
        triangularise(&mut m, 4);
        for i in 0..9 {
            for j in 0..4.min(i) {
                assert_eq!(m[(i, j)], 0.0);
            }
        }
        // AᵀA is invariant under the orthogonal transformation
        assert!((a.transpose() * a - m.transpose() * m).norm() < 1e-12);
    }
}

impl SystemEstimator {
    /// Everything needed to continue after a restart ([`crate::persist`]).
    pub fn snapshot(&self) -> crate::persist::SystemState {
        use crate::persist::{PairState, SystemFilterState, flat9};
        crate::persist::SystemState {
            pairs: self.buffer.iter().map(PairState::of).collect(),
            filter: self.filter.as_ref().map(|f| SystemFilterState {
                r: f.r.as_slice().to_vec(),
                carried: f.carried,
                lever_arm: f.la.into(),
                rot_cb: flat9(&f.rot_cb),
                ln_scale: f.ln_scale,
                prior_lever_arm: f.prior_la.into(),
                prior_rot_cb: flat9(&f.prior_rot),
                prior_ln_scale: f.prior_ln_scale,
                prior_sigma: f.prior_sigma.into(),
                kron: f.kron.as_slice().to_vec(),
                used: f.used,
                rejected: f.rejected,
            }),
        }
    }

    /// This estimator for a run whose n frame (the tangent frame of its first GPS/INS
    /// solution) and n' frame (step 1's new datum) are new, as a live restart's are: the
    /// calibration (lever arm, bore-sight, scale) and its information are kept — none
    /// depends on either frame — and what does is dropped: the carried GPS/INS error
    /// state (its rows come first in the factor, so dropping them is exact
    /// marginalisation), C_n'^n's sum, and the pairs buffered while initialising.
    pub fn in_new_frames(mut self) -> Self {
        self.buffer.clear();
        if let Some(f) = self.filter.as_mut() {
            f.r.rows_mut(0, NE).fill(0.0);
            f.carried = None;
            f.kron = SMatrix::zeros();
        }
        self
    }

    /// The estimator a snapshot describes, continuing under `cfg` (today's
    /// configuration: the priors already merged are in the snapshot).
    pub fn restore(cfg: SystemConfig, s: &crate::persist::SystemState) -> Result<Self, String> {
        use crate::persist::mat9;
        s.check()?;
        let mut e = SystemEstimator::new(cfg);
        e.buffer.extend(s.pairs.iter().map(|p| p.pair()));
        e.filter = s.filter.as_ref().map(|f| Filter {
            r: Persistent::from_column_slice(&f.r),
            carried: f.carried,
            la: Vector3::from(f.lever_arm),
            rot_cb: mat9(&f.rot_cb),
            ln_scale: f.ln_scale,
            prior_la: Vector3::from(f.prior_lever_arm),
            prior_rot: mat9(&f.prior_rot_cb),
            prior_ln_scale: f.prior_ln_scale,
            prior_sigma: ParamVec::from(f.prior_sigma),
            kron: SMatrix::from_column_slice(&f.kron),
            used: f.used,
            rejected: f.rejected,
            chi2_sum: 0.0,
            chi2_pairs: 0,
        });
        Ok(e)
    }
}
