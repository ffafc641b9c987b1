//! Step 2: system calibration of the stereo rig against a GPS/INS (the paper's
//! Eq. 9–12, conventions.md "System calibration"). Pure and I/O-free.
//!
//! - [`track`]: GPS/INS records → n (NED tangent at the first record, exact geodesy),
//!   C_b^n = C_l^n·C_b^l, interpolated to camera epochs with propagated sigmas.
//! - [`handeye`]: closed-form initialisation (weighted Procrustes / Park–Martin for
//!   C_c^b in any mounting, then linear least squares for scale and lever arm).
//! - [`filter`]: the recursive fixed-size square-root information filter.
//!
//! # Model
//! Unknowns: lever arm la = la_L^b (m), bore-sight X = C_c^b = X̂·Exp(δθ) (δθ in the
//! camera frame, as the document's sigma), and ln s_c. Each epoch pair (k−1, k) from
//! step 1 (a [`crate::estimator::FinalPose`]: the two poses and their joint 12×12
//! covariance) gives six relations:
//! - rotation, relative (hand-eye) form A_k X = X B_k, A_k = C_b,k−1ᵀ C_b,k,
//!   B_k = C_c,k−1ᵀ C_c,k, as the residual Log(B̂ᵀ Xᵀ A X) (3);
//! - position, Eq. 11: ΔX_GPS,k = s·C_n'^n·ΔX_L,k − (C_b,k − C_b,k−1)·la (3), the origin
//!   offset X_0 differenced away.
//!
//! ## The nuisance rotation C_n'^n
//! C_n'^n is not carried as a constant state: Eq. 10 at epoch k−1,
//! C_n'^n = C_b,k−1 X C_c,k−1ᵀ, is substituted into Eq. 11, so the position relation
//! becomes s·C_b,k−1·X·ΔX^c_k with ΔX^c_k = C_c,k−1ᵀ ΔX_L,k, step 1's increment in its
//! own camera frame. Reason: step 1's n' is a chain of relative poses and drifts (its
//! orientation error grows like a random walk); a constant C_n'^n would absorb that drift
//! as a bias, and what step 1 reports (joint covariances of consecutive poses only) does
//! not describe it. The substitution is what a C_n'^n state random-walking with step 1's
//! relative-rotation noise and pinned every epoch by Eq. 10 amounts to, with the
//! GPS/INS attitude error of epoch k−1 as the pinning noise (carried exactly, below).
//! It also makes the bore-sight observable about every axis through the travel
//! direction, which the relative rotations alone determine only poorly about the
//! vehicle's yaw axis (roll/pitch excitation of a car is a few tenths of a degree per
//! epoch). For output, [`filter::SystemEstimator::rot_nprime_to_n`] gives the chordal
//! mean of C_b,k X̂ C_c,kᵀ.
//!
//! ## Correlation between successive increments
//! Successive increments share a pose at both ends of the chain:
//! - GPS/INS: the solution at epoch k enters increments k and k+1 (and the attitude at k
//!   enters both relative rotations and the next position mapping). Treated EXACTLY:
//!   its error e_k (position N, E, D and roll, pitch, heading errors) is a state of the
//!   filter from the epoch it first appears until the increment that shares it has been
//!   merged, then marginalised (fixed size: 6 carried states). Between epochs the error
//!   follows the configured model, white (fresh each epoch: the increments are then the
//!   exact MA(1) process and nothing is double-counted) or first-order Gauss–Markov
//!   (AR(1) with φ = exp(−Δt/τ): the augmented-state fix for time-correlated GPS/INS
//!   errors).
//! - Step 1: increment k uses poses k−1 and k; [`FinalPose`](crate::estimator::FinalPose)
//!   gives their joint error split in two: the part step 1's calibration error explains,
//!   G·u (u ~ N(0, I₁₇) the whitened calibration error, G from step 1's joint factor),
//!   and the rest, with its covariance. The local increment (v_θ, v_X) follows exactly
//!   (a common drift of both poses cancels, [`filter::increment_covariance`]).
//!   - The calibration's part is one error shared by every increment (a focal-length
//!     error stretches the whole trajectory along the line of sight, which the scale and
//!     the lever arm absorb unseen): carried as consider columns of the factor (Bierman),
//!     not estimated, and its effect on the estimate, −R⁻¹R_c·u, enters the reported
//!     sigmas. Treated as fresh noise per increment instead, the scale read 9σ off at 850
//!     points per epoch and the lever arm x 29σ off at 250 (README). One u for all
//!     epochs: each epoch's G is taken at that epoch's calibration uncertainty, so the
//!     larger errors of early epochs count in full, as if perfectly correlated with the
//!     later ones (conservative).
//!   - The rest is treated as independent between successive increments (the
//!     random-walk model of visual odometry): the correlation would need
//!     Cov(pose k−1, pose k+1), which step 1 does not emit. Step 1's increment noise is
//!     several times smaller than the GPS/INS increment noise, so this approximation has
//!     little weight; non-overlapping pairs would throw away half the data to remove it.
//!
//!   Configure the same [`ErrorModel`] in [`TrackConfig`] (interpolated sigmas) and
//!   [`SystemConfig`] (transitions). The track's interpolation allowance (a kink of the
//!   angular rate between records, e.g. a kinematic path entering an arc) is independent
//!   of the records' errors and enters as measurement noise of the pairs using it.
//!
//! ## Observability
//! Per parameter the marginal 1σ is compared with its prior 1σ; below
//! `observed_ratio`·prior it is observed. An unobserved parameter is held at its prior
//! mean (the Gauss–Newton step is solved with it fixed), so it never drifts on weak
//! information; its reported sigma is the prior's, and the others' sigmas include the
//! effect of holding it. `low_excitation` is set while any parameter is unobserved.

pub mod filter;
pub mod handeye;
pub mod track;

pub use filter::{
    EpochPair, PARAM_NAMES, Phase, PushOutcome, SystemConfig, SystemEstimate, SystemEstimator,
    increment_covariance,
};
pub use handeye::{HandEye, VectorPair, hand_eye_rotation, procrustes};
pub use track::{ErrorModel, GpsInsTrack, NavSample, TrackConfig, TrackError};
