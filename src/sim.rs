//! Simulator: a replica of the paper's Fig. 8 set-up (Gopaul, Wang & Hu 2016) in the
//! conventions of conventions.md, producing a [`Dataset`] with its truth.
//!
//! The world is simulated in metres in n (the NED tangent frame at the first GPS/INS fix,
//! which is placed at [`REFERENCE`]). The rig's metric baseline is scale × the datum
//! baseline of `calib::paper_truth`, so that step 1 (datum: b_x = 0.65) sees everything
//! shrunk by 1/scale and step 2 must recover scale = 0.983.

use crate::calib::{self, Nominal, StereoCalibration, SystemCalibration};
use crate::camera::{RadialCamera, RadialParams};
use crate::dataset::{Dataset, DatasetInfo, Epoch, GpsIns, Row, Skipped};
use crate::document::{
    CameraDoc, CameraSigma, Document, HealthDoc, HealthState, RotationDoc, SCHEMA, StereoDoc,
    StereoSigma, SystemDoc, SystemSigma,
};
use crate::geodesy::Tangent;
use crate::so3;
use nalgebra::{Matrix3, Vector3};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, Poisson, StandardNormal};
use std::collections::HashMap;

pub const WIDTH: u32 = 640;
pub const HEIGHT: u32 = 480;
/// 50° horizontal field of view on 640 px (the paper).
pub const F0: f64 = 686.2;
pub const CX0: f64 = 319.5;
pub const CY0: f64 = 239.5;
pub const BASELINE_NOMINAL_M: f64 = 0.65;
/// GPS time of epoch 0.
pub const T0: f64 = 1000.0;
/// Geodetic position of the first GPS/INS fix (York University, Toronto); n is its tangent.
pub const REFERENCE: Tangent = Tangent {
    lat: 43.7735,
    lon: -79.5019,
    h: 190.0,
};
/// Landmarks are observed between these distances from the left camera centre (m).
pub const RANGE_M: (f64, f64) = (15.0, 25.0);
pub const GPSINS_RATE_HZ: f64 = 50.0;
/// gpsins.csv starts this long before the first epoch and ends this long after the last.
pub const GPSINS_MARGIN_S: f64 = 1.0;
/// GPS/INS 1σ: north, east, down (m), roll, pitch, heading (deg).
pub const GPSINS_SIGMA: [f64; 6] = [0.02, 0.02, 0.04, 0.02, 0.02, 0.05];

#[derive(Clone, Debug, PartialEq)]
pub struct SimOptions {
    pub seed: u64,
    pub epochs: usize,
    /// Requested mean number of 4-view rows per epoch (over epochs 1..).
    pub points_per_epoch: usize,
    pub pixel_sigma: f64,
    pub outlier_fraction: f64,
    pub bump: Option<Bump>,
    pub rate_hz: f64,
    pub gnss_noise: GnssNoise,
}

/// A knock that changes the installation from epoch `epoch` on.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct Bump {
    pub epoch: u32,
    /// The stereo rotation C_cR^cL becomes C · Exp(rotvec).
    pub rotvec_deg: [f64; 3],
    /// The right camera's principal point moves by this (px).
    pub right_principal_px: [f64; 2],
    /// The bore-sight C_c^b becomes C_c^b · Exp(rotvec): the rig turns on its mount
    /// about its own (left camera) axes; the lever arm stays.
    pub boresight_rotvec_deg: [f64; 3],
}

impl Bump {
    /// The stereo calibration after the bump.
    pub fn stereo(&self, s: &StereoCalibration) -> StereoCalibration {
        let mut b = s.clone();
        b.rot_rl = s.rot_rl * so3::from_rotvec_deg(self.rotvec_deg);
        let mut q = s.right.to_params();
        q.cx += self.right_principal_px[0];
        q.cy += self.right_principal_px[1];
        b.right = RadialCamera::from_params(s.right.f0, s.right.cx0, s.right.cy0, &q);
        b
    }

    /// The system calibration after the bump.
    pub fn system(&self, s: &SystemCalibration) -> SystemCalibration {
        SystemCalibration {
            rot_cb: s.rot_cb * so3::from_rotvec_deg(self.boresight_rotvec_deg),
            ..*s
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub enum GnssNoise {
    White,
    /// First-order Gauss–Markov with correlation time `tau_s`, same stationary sigma.
    GaussMarkov {
        tau_s: f64,
    },
}

impl SimOptions {
    /// The paper's set-up: 92 epochs at 7.5 Hz, 850 points per epoch, 0.5 px; GPS/INS
    /// errors correlated over 20 s, as a blended solution's are (and as step 2 assumes by
    /// default, [`crate::system::ErrorModel::DEFAULT`]).
    pub fn paper(seed: u64) -> Self {
        SimOptions {
            seed,
            epochs: 92,
            points_per_epoch: 850,
            pixel_sigma: 0.5,
            outlier_fraction: 0.0,
            bump: None,
            rate_hz: 7.5,
            gnss_noise: GnssNoise::GaussMarkov { tau_s: 20.0 },
        }
    }
}

/// A rotation and a position (a frame's axes and origin in another frame).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TruePose {
    pub rot: Matrix3<f64>,
    pub pos: Vector3<f64>,
}

/// What the simulation knows and the dataset does not.
#[derive(Clone, Debug)]
pub struct SimTruth {
    /// Stereo calibration at epoch 0 (baseline in datum units).
    pub stereo: StereoCalibration,
    /// The bumped calibration and the epoch it holds from, if any.
    pub bumped: Option<(u32, StereoCalibration)>,
    pub system: SystemCalibration,
    /// The bumped system calibration and the epoch it holds from, if any.
    pub bumped_system: Option<(u32, SystemCalibration)>,
    /// Per epoch: C_c,k^n' and X_L,k^n' in datum units (metres / scale).
    pub cameras: Vec<TruePose>,
    /// Per epoch: C_b,k^n and X_b,k^n (m).
    pub bodies: Vec<TruePose>,
    /// C_n'^n = C_c,0^n.
    pub rot_nprime_to_n: Matrix3<f64>,
    /// X_0: the origin of n' (left camera centre at epoch 0) in n (m).
    pub origin_nprime_in_n: Vector3<f64>,
    /// The n frame (tangent at the true first GPS/INS position).
    pub tangent: Tangent,
    pub trajectory: Trajectory,
    /// Landmarks that produced rows, in n (m).
    pub landmarks: Vec<Vector3<f64>>,
}

impl SimTruth {
    /// The true left-camera poses in n' (datum units), as the estimator states them.
    pub fn camera_poses(&self) -> Vec<crate::pose::Pose> {
        self.cameras
            .iter()
            .map(|p| crate::pose::Pose {
                rot: p.rot,
                pos: p.pos,
            })
            .collect()
    }

    /// The stereo calibration in force at `epoch`.
    pub fn stereo_at(&self, epoch: u32) -> &StereoCalibration {
        match &self.bumped {
            Some((k, s)) if epoch >= *k => s,
            _ => &self.stereo,
        }
    }
}

// ---------------------------------------------------------------- trajectory

/// The vehicle: city blocks driven as a geometric path (short straights and 90° arcs of
/// radius [`CORNER_R`], alternately left and right so the route advances), sampled by
/// an along-track distance s(τ) at about 2.3 m per 7.5 Hz epoch. The corners are what make
/// the focal lengths observable: image motion from rotation depends on f, image motion
/// from translation does not (it trades against the free-network scale), and a 90° corner
/// turns the camera ~11° per epoch. The speed through the corners is geometric, not
/// dynamic (the paper's simulation is kinematic too). The base heading of 10° makes the
/// heading wrap through north. Height ±1 m, roll and pitch within ±2° at incommensurate
/// frequencies, so the hand-eye problem of step 2 sees rotations about all three axes.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Trajectory {
    /// Path value at the first GPS/INS fix, so that n has its origin there.
    origin: Vector3<f64>,
}

/// Mean along-track speed (m/s); chosen so a landmark is seen in ~4 consecutive epochs.
const V0: f64 = 13.0;
const DV: f64 = 0.6;
const WS: f64 = 0.45;
const CORNER_R: f64 = 8.0;
/// One period of the route: (length m, curvature 1/m, positive = right turn).
const ROUTE: [(f64, f64); 8] = [
    (10.0, 0.0),
    (CORNER_R * std::f64::consts::FRAC_PI_2, -1.0 / CORNER_R),
    (15.0, 0.0),
    (CORNER_R * std::f64::consts::FRAC_PI_2, 1.0 / CORNER_R),
    (10.0, 0.0),
    (CORNER_R * std::f64::consts::FRAC_PI_2, 1.0 / CORNER_R),
    (15.0, 0.0),
    (CORNER_R * std::f64::consts::FRAC_PI_2, -1.0 / CORNER_R),
];
const PSI0_DEG: f64 = 10.0;

/// Advance (north, east, heading) along `l` metres of curvature `k`.
fn advance((x, y, psi): (f64, f64, f64), l: f64, k: f64) -> (f64, f64, f64) {
    if k == 0.0 {
        (x + l * psi.cos(), y + l * psi.sin(), psi)
    } else {
        let p2 = psi + k * l;
        (
            x + (p2.sin() - psi.sin()) / k,
            y + (psi.cos() - p2.cos()) / k,
            p2,
        )
    }
}

impl Trajectory {
    fn new(t_first_fix: f64) -> Self {
        let mut t = Trajectory {
            origin: Vector3::zeros(),
        };
        t.origin = t.raw_position(t_first_fix - T0);
        t
    }

    /// Along-track distance at τ = t − T0.
    fn distance(tau: f64) -> f64 {
        V0 * tau + DV / WS * (WS * tau).sin()
    }

    /// (north, east, heading) at along-track distance s (before 0: straight back).
    fn pose2d(s: f64) -> (f64, f64, f64) {
        let start = (0.0, 0.0, PSI0_DEG.to_radians());
        if s < 0.0 {
            return advance(start, s, 0.0);
        }
        let period: f64 = ROUTE.iter().map(|r| r.0).sum();
        // a period turns by 0 in all, so it shifts the route by a fixed vector
        let shift = ROUTE.iter().fold(start, |p, &(l, k)| advance(p, l, k));
        let n = (s / period).floor();
        let mut p = (n * (shift.0 - start.0), n * (shift.1 - start.1), start.2);
        let mut rest = s - n * period;
        for &(l, k) in &ROUTE {
            let step = rest.min(l);
            p = advance(p, step, k);
            rest -= step;
            if rest <= 0.0 {
                break;
            }
        }
        p
    }

    fn raw_position(&self, tau: f64) -> Vector3<f64> {
        let (x, y, _) = Self::pose2d(Self::distance(tau));
        Vector3::new(x, y, 1.0 * (0.45 * tau + 0.3).sin())
    }

    /// (roll, pitch, heading) of C_b^n, radians; heading not wrapped.
    pub fn euler(&self, t: f64) -> (f64, f64, f64) {
        let tau = t - T0;
        let deg = f64::to_radians;
        let roll = deg(1.3) * (1.1 * tau + 0.5).sin() + deg(0.6) * (2.7 * tau + 2.0).sin();
        let pitch = deg(1.2) * (0.9 * tau + 1.0).sin() + deg(0.6) * (2.3 * tau + 0.3).sin();
        (roll, pitch, Self::pose2d(Self::distance(tau)).2)
    }

    /// Horizontal speed (m/s) at GPS time t.
    pub fn speed(&self, t: f64) -> f64 {
        V0 + DV * (WS * (t - T0)).cos()
    }

    /// C_b^n and X_b^n (m) at GPS time t.
    pub fn body(&self, t: f64) -> (Matrix3<f64>, Vector3<f64>) {
        let (r, p, h) = self.euler(t);
        (
            euler_to_dcm(r, p, h),
            self.raw_position(t - T0) - self.origin,
        )
    }
}

/// C = Rz(ψ) · Ry(θ) · Rx(φ).
pub fn euler_to_dcm(roll: f64, pitch: f64, heading: f64) -> Matrix3<f64> {
    let rz = so3::exp(&(Vector3::z() * heading));
    let ry = so3::exp(&(Vector3::y() * pitch));
    let rx = so3::exp(&(Vector3::x() * roll));
    rz * ry * rx
}

/// Inverse of [`euler_to_dcm`] (roll, pitch, heading in radians, heading in (−π, π]).
pub fn dcm_to_euler(c: &Matrix3<f64>) -> (f64, f64, f64) {
    let pitch = (-c[(2, 0)]).clamp(-1.0, 1.0).asin();
    (
        c[(2, 1)].atan2(c[(2, 2)]),
        pitch,
        c[(1, 0)].atan2(c[(0, 0)]),
    )
}

// ---------------------------------------------------------------- scene

/// One epoch's rig in n: C_c^n, X_L^n (m) and the C_cR^cL in force.
struct Rig {
    rot: Matrix3<f64>,
    pos: Vector3<f64>,
    rot_rl: Matrix3<f64>,
}

/// Plain 3-vectors and row-major 3×3 matrices for the hot loops: the checks below run for
/// every (sample, epoch) pair, and nalgebra's small types are ~30× slower in debug builds.
type V3 = [f64; 3];
type M3 = [[f64; 3]; 3];

fn m3(c: &Matrix3<f64>) -> M3 {
    [0, 1, 2].map(|i| [c[(i, 0)], c[(i, 1)], c[(i, 2)]])
}

fn mul(m: &M3, v: &V3) -> V3 {
    m.map(|r| r[0] * v[0] + r[1] * v[1] + r[2] * v[2])
}

fn sub(a: &V3, b: &V3) -> V3 {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

fn norm2(a: &V3) -> f64 {
    a[0] * a[0] + a[1] * a[1] + a[2] * a[2]
}

/// A camera for the hot loop: file-unit parameters of the true camera.
struct FastCamera(RadialParams);

impl FastCamera {
    /// Observed pixel of a camera-frame point: the computation of `RadialCamera::project`
    /// (ideal pixel, then Newton on r·(1 − K(r)) = r') without its Jacobians.
    fn project(&self, p: &V3) -> Option<[f64; 2]> {
        let q = &self.0;
        if !(p[2] > 1e-9) {
            return None;
        }
        let m = [q.f * p[0] / p[2], q.f * p[1] / p[2]];
        let target = m[0].hypot(m[1]);
        let mut r = target;
        for _ in 0..30 {
            let r2 = r * r;
            let k = r2 * (q.k1 + r2 * (q.k2 + r2 * q.k3));
            let dk = r2 * (2.0 * q.k1 + r2 * (4.0 * q.k2 + r2 * 6.0 * q.k3));
            let (phi, dphi) = (r * (1.0 - k) - target, 1.0 - k - dk);
            if !(dphi > 1e-6) {
                return None;
            }
            r -= phi / dphi;
            if (phi / dphi).abs() < 1e-13 * target.max(1.0) {
                let s = if target > 1e-12 { r / target } else { 1.0 };
                return Some([q.cx + m[0] * s, q.cy + m[1] * s]);
            }
        }
        None
    }
}

struct Scene {
    rigs: Vec<Rig>,
    /// Per epoch: X_L^n, C_n^c = (C_c^n)ᵀ and C_cL^cR = (C_cR^cL)ᵀ.
    centres: Vec<V3>,
    to_cam: Vec<M3>,
    to_right: Vec<M3>,
    left: FastCamera,
    right: FastCamera,
    /// The right camera from an epoch on, after a bump.
    bumped_right: Option<(usize, FastCamera)>,
    /// Metric baseline b_LR (m).
    baseline: V3,
}

/// Tangents of the half-angles of the sampling cone around the left optical axis. The
/// images' ideal footprints (positive k1 pulls them inwards) lie within ±(322.5, 242.5)
/// px of the axis at f ≥ 684 px, so the cone contains every observable point.
const CONE: (f64, f64) = (0.48, 0.36);

impl Scene {
    fn new(
        o: &SimOptions,
        stereo: &StereoCalibration,
        system: &SystemCalibration,
        traj: &Trajectory,
    ) -> Self {
        let bumped = o
            .bump
            .map(|b| (b.epoch, b.stereo(stereo), b.system(system)));
        let rigs: Vec<Rig> = (0..o.epochs)
            .map(|k| {
                let (c_bn, x_b) = traj.body(epoch_time(o, k));
                let (st, sy) = match &bumped {
                    Some((e, st, sy)) if k as u32 >= *e => (st, sy),
                    _ => (stereo, system),
                };
                Rig {
                    rot: c_bn * sy.rot_cb,
                    pos: x_b + c_bn * sy.lever_arm,
                    rot_rl: st.rot_rl,
                }
            })
            .collect();
        let b = stereo.baseline * system.scale;
        Scene {
            centres: rigs.iter().map(|r| [r.pos.x, r.pos.y, r.pos.z]).collect(),
            to_cam: rigs.iter().map(|r| m3(&r.rot.transpose())).collect(),
            to_right: rigs.iter().map(|r| m3(&r.rot_rl.transpose())).collect(),
            rigs,
            left: FastCamera(stereo.left.to_params()),
            right: FastCamera(stereo.right.to_params()),
            bumped_right: bumped.map(|(e, st, _)| (e as usize, FastCamera(st.right.to_params()))),
            baseline: [b.x, b.y, b.z],
        }
    }

    /// The point in epoch j's left camera frame, if within RANGE_M of its centre.
    fn in_range(&self, j: usize, p: &V3) -> Option<V3> {
        let d = sub(p, &self.centres[j]);
        let r2 = norm2(&d);
        (r2 >= RANGE_M.0 * RANGE_M.0 && r2 <= RANGE_M.1 * RANGE_M.1)
            .then(|| mul(&self.to_cam[j], &d))
    }

    /// Inside epoch j's sampling slab: the cone CONE at RANGE_M from the left camera.
    fn in_slab(&self, j: usize, p: &V3) -> bool {
        self.in_range(j, p).is_some_and(|pc| in_cone(&pc))
    }

    /// Observed pixels (ul, vl, ur, vr) of a point at epoch j, noise-free, or None.
    fn observe(&self, j: usize, p: &V3) -> Option<[f64; 4]> {
        let pl = self.in_range(j, p).filter(in_cone)?;
        let l = in_image(self.left.project(&pl)?)?;
        let right = match &self.bumped_right {
            Some((e, cam)) if j >= *e => cam,
            _ => &self.right,
        };
        let r = in_image(right.project(&mul(&self.to_right[j], &sub(&pl, &self.baseline)))?)?;
        Some([l[0], l[1], r[0], r[1]])
    }
}

fn in_cone(pc: &V3) -> bool {
    pc[2] > 0.0 && pc[0].abs() <= CONE.0 * pc[2] && pc[1].abs() <= CONE.1 * pc[2]
}

fn in_image(px: [f64; 2]) -> Option<[f64; 2]> {
    let inside =
        px[0] >= 0.0 && px[0] <= (WIDTH - 1) as f64 && px[1] >= 0.0 && px[1] <= (HEIGHT - 1) as f64;
    inside.then_some(px)
}

fn epoch_time(o: &SimOptions, k: usize) -> f64 {
    T0 + k as f64 / o.rate_hz
}

// ---------------------------------------------------------------- landmarks

struct Landmark {
    p: V3,
    /// Uniform in [0, 1): thinning a Poisson process by u < λ leaves a Poisson process.
    u: f64,
    /// (epoch, noise-free pixels) of every epoch the landmark is observed in.
    obs: Vec<(u32, [f64; 4])>,
}

impl Landmark {
    /// Rows it produces: pairs of consecutive epochs it is observed in.
    fn rows(&self) -> usize {
        self.obs.windows(2).filter(|w| w[1].0 == w[0].0 + 1).count()
    }
}

/// Axis-aligned box (camera frame) around the slab: |x| ≤ xm, |y| ≤ ym, z ∈ [z0, r1].
fn slab_box() -> (V3, V3) {
    let (a, b) = CONE;
    let r1 = RANGE_M.1;
    let (xm, ym) = (r1 * a / (1.0 + a * a).sqrt(), r1 * b / (1.0 + b * b).sqrt());
    (
        [-xm, -ym, RANGE_M.0 / (1.0 + a * a + b * b).sqrt()],
        [xm, ym, r1],
    )
}

/// A Poisson process of the given density (m⁻³) over the union of the epochs' slabs:
/// sample each slab uniformly (rejection from its box), keep a sample only if no earlier
/// slab contains it, so that overlaps are not counted twice.
fn generate(scene: &Scene, density: f64, rng: &mut StdRng) -> Vec<Landmark> {
    let (lo, hi) = slab_box();
    let volume: f64 = (0..3).map(|i| hi[i] - lo[i]).product();
    let mut out = Vec::new();
    for k in 0..scene.rigs.len() {
        let n = if density > 0.0 {
            Poisson::new(density * volume).unwrap().sample(rng) as usize
        } else {
            0
        };
        let to_n = m3(&scene.rigs[k].rot);
        for _ in 0..n {
            let pc: V3 = [0, 1, 2].map(|i| rng.gen_range(lo[i]..hi[i]));
            let u: f64 = rng.r#gen();
            let r2 = norm2(&pc);
            if r2 < RANGE_M.0 * RANGE_M.0 || r2 > RANGE_M.1 * RANGE_M.1 || !in_cone(&pc) {
                continue;
            }
            let d = mul(&to_n, &pc);
            let p = [0, 1, 2].map(|i| scene.centres[k][i] + d[i]);
            if (0..k).any(|j| scene.in_slab(j, &p)) {
                continue;
            }
            // Observable ⊂ slab, so no epoch before k can observe it.
            let obs = (k..scene.rigs.len())
                .filter_map(|j| Some((j as u32, scene.observe(j, &p)?)))
                .collect();
            out.push(Landmark { p, u, obs });
        }
    }
    out
}

/// Rows per epoch the pilot aims at: enough landmarks to measure the rows per unit
/// density to a few %, few enough to cost little.
const PILOT_ROWS_PER_EPOCH: f64 = 100.0;
/// Rough rows per epoch per unit density (m⁻³) of this trajectory, for the pilot only.
const ROWS_PER_DENSITY: f64 = 1400.0;

/// Landmarks whose rows average `points_per_epoch` per epoch. A pilot process measures
/// the rows per unit density; an independent process of the missing density (+5 %) is
/// added (the union of independent Poisson processes is one of the summed density); the
/// union is then thinned to the target, which leaves a Poisson process again.
fn landmarks(scene: &Scene, o: &SimOptions, rng: &mut StdRng) -> Vec<Landmark> {
    let rows = |lms: &[Landmark]| lms.iter().map(Landmark::rows).sum::<usize>() as f64;
    let goal = (o.points_per_epoch * o.epochs.saturating_sub(1)) as f64;
    let pilot = (o.points_per_epoch as f64).min(PILOT_ROWS_PER_EPOCH) / ROWS_PER_DENSITY;
    let mut lms = generate(scene, pilot, rng);
    let measured = rows(&lms);
    if measured > 0.0 && measured < goal {
        lms.extend(generate(scene, pilot * (1.05 * goal / measured - 1.0), rng));
    }
    let total = rows(&lms);
    let keep = if total > goal { goal / total } else { 1.0 };
    lms.retain(|l| l.u < keep && l.rows() > 0);
    lms
}

// ---------------------------------------------------------------- rows

/// Rows of the landmarks, with noise drawn once per (landmark, epoch, camera) so that
/// consecutive rows share their common epoch's pixels. One track id per consecutive run.
fn make_rows(lms: &[Landmark], sigma: f64, rng: &mut StdRng, next_id: &mut u64) -> Vec<Row> {
    let mut rows = Vec::new();
    for lm in lms {
        let noisy: Vec<(u32, [f64; 4])> = lm
            .obs
            .iter()
            .map(|(e, px)| {
                (
                    *e,
                    px.map(|x| x + sigma * rng.sample::<f64, _>(StandardNormal)),
                )
            })
            .collect();
        let mut id = None;
        for w in noisy.windows(2) {
            if w[1].0 != w[0].0 + 1 {
                id = None;
                continue;
            }
            let track = *id.get_or_insert_with(|| fresh(next_id));
            rows.push(Row {
                epoch: w[1].0,
                cur: w[1].1,
                prev: w[0].1,
                track: Some(track),
            });
        }
    }
    rows.sort_by_key(|r| r.epoch);
    rows
}

fn fresh(next_id: &mut u64) -> u64 {
    *next_id += 1;
    *next_id - 1
}

/// Turns exactly round(fraction · rows) rows into wrong matches: one of the 4 views moved
/// by 5–50 px. Such a row gets its own track id and the rest of its track a new one, so
/// rows sharing an id still share their common-epoch pixels exactly.
fn add_outliers(rows: &mut [Row], fraction: f64, rng: &mut StdRng, next_id: &mut u64) {
    let m = ((fraction.clamp(0.0, 1.0) * rows.len() as f64).round() as usize).min(rows.len());
    let mut bad = vec![false; rows.len()];
    for i in rand::seq::index::sample(rng, rows.len(), m) {
        bad[i] = true;
        let view = rng.gen_range(0..4);
        let px = if view < 2 {
            &mut rows[i].cur
        } else {
            &mut rows[i].prev
        };
        let at = 2 * (view % 2);
        let moved = displace([px[at], px[at + 1]], rng);
        px[at..at + 2].copy_from_slice(&moved);
    }
    // rows are sorted by epoch, so each track is met in its own order
    let mut state: HashMap<u64, (u64, bool)> = HashMap::new();
    for (row, bad) in rows.iter_mut().zip(bad) {
        let Some(old) = row.track else { continue };
        let s = state.entry(old).or_insert((old, false));
        if bad {
            row.track = Some(fresh(next_id));
            s.1 = true;
        } else {
            if s.1 {
                *s = (fresh(next_id), false);
            }
            row.track = Some(s.0);
        }
    }
}

/// A random 5–50 px move that stays in the image (retried, clamped as a last resort).
fn displace(px: [f64; 2], rng: &mut StdRng) -> [f64; 2] {
    let (w, h) = ((WIDTH - 1) as f64, (HEIGHT - 1) as f64);
    let mut cand = px;
    for _ in 0..32 {
        let r = rng.gen_range(5.0..=50.0);
        let a = rng.gen_range(0.0..std::f64::consts::TAU);
        cand = [px[0] + r * a.cos(), px[1] + r * a.sin()];
        if in_image(cand).is_some() {
            return cand;
        }
    }
    [cand[0].clamp(0.0, w), cand[1].clamp(0.0, h)]
}

// ---------------------------------------------------------------- GPS/INS

/// GPS/INS errors of the 6 channels: white, or first-order Gauss–Markov started from its
/// stationary distribution (white is the φ = 0 case).
struct GnssError {
    phi: f64,
    x: [f64; 6],
}

impl GnssError {
    fn new(noise: GnssNoise, dt: f64) -> Self {
        let phi = match noise {
            GnssNoise::White => 0.0,
            GnssNoise::GaussMarkov { tau_s } => (-dt / tau_s).exp(),
        };
        GnssError { phi, x: [0.0; 6] }
    }

    fn step(&mut self, first: bool, rng: &mut StdRng) -> [f64; 6] {
        let q = if first {
            1.0
        } else {
            (1.0 - self.phi * self.phi).sqrt()
        };
        let phi = if first { 0.0 } else { self.phi };
        for i in 0..6 {
            let n: f64 = rng.sample(StandardNormal);
            self.x[i] = phi * self.x[i] + q * GPSINS_SIGMA[i] * n;
        }
        self.x
    }
}

/// 50 Hz samples of the IMU-centre solution. Attitude is reported in the local level frame
/// at the current position, C_b^l = (C_l^n)ᵀ C_b^n (conventions "Attitude from a GPS/INS").
fn gpsins(
    traj: &Trajectory,
    t_start: f64,
    t_end: f64,
    noise: GnssNoise,
    rng: &mut StdRng,
) -> Vec<GpsIns> {
    let dt = 1.0 / GPSINS_RATE_HZ;
    let n = ((t_end - t_start) * GPSINS_RATE_HZ - 1e-9).ceil() as usize;
    let mut err = GnssError::new(noise, dt);
    (0..=n)
        .map(|i| {
            let t = t_start + i as f64 * dt;
            let e = err.step(i == 0, rng);
            let (c_bn, x) = traj.body(t);
            let (lat0, lon0, _) = REFERENCE.geodetic(&x);
            let c_bl = REFERENCE.rot_local_to_tangent(lat0, lon0).transpose() * c_bn;
            let (lat, lon, h) = REFERENCE.geodetic(&(x + Vector3::new(e[0], e[1], e[2])));
            let (r, p, y) = dcm_to_euler(&c_bl);
            GpsIns {
                t,
                lat_deg: lat,
                lon_deg: lon,
                h_m: h,
                roll_deg: r.to_degrees() + e[3],
                pitch_deg: p.to_degrees() + e[4],
                heading_deg: wrap_360(y.to_degrees() + e[5]),
                sd: Some(GPSINS_SIGMA),
            }
        })
        .collect()
}

fn wrap_360(deg: f64) -> f64 {
    let w = deg.rem_euclid(360.0);
    if w >= 360.0 { 0.0 } else { w }
}

// ---------------------------------------------------------------- documents

fn camera_doc(q: &RadialParams) -> CameraDoc {
    CameraDoc {
        f: q.f,
        cx: q.cx,
        cy: q.cy,
        k1: q.k1,
        k2: q.k2,
        k3: q.k3,
        sigma: CameraSigma::default(),
    }
}

fn rotation_doc(c: &Matrix3<f64>) -> RotationDoc {
    RotationDoc {
        quat_wxyz: so3::to_quat_wxyz(c),
        rotvec_deg: so3::rotvec_deg(c),
    }
}

fn truth_document(
    stereo: &StereoCalibration,
    system: &SystemCalibration,
    t: f64,
    epoch: u64,
) -> Document {
    let b = stereo.baseline;
    Document {
        drift: None,
        schema: SCHEMA.to_string(),
        t,
        epoch,
        left: camera_doc(&stereo.left.to_params()),
        right: camera_doc(&stereo.right.to_params()),
        stereo: StereoDoc {
            baseline_m: [b.x, b.y, b.z],
            rotation_right_to_left: rotation_doc(&stereo.rot_rl),
            sigma: StereoSigma {
                baseline_m: [0.0; 3],
                rotvec_deg: [0.0; 3],
            },
        },
        system: Some(SystemDoc {
            lever_arm_m: [system.lever_arm.x, system.lever_arm.y, system.lever_arm.z],
            scale: system.scale,
            rotation_camera_to_body: rotation_doc(&system.rot_cb),
            sigma: SystemSigma {
                lever_arm_m: [0.0; 3],
                scale: 0.0,
                rotvec_deg: [0.0; 3],
            },
        }),
        health: HealthDoc {
            state: HealthState::Calibrated,
            flags: Vec::new(),
        },
    }
}

fn description(o: &SimOptions) -> String {
    let bump = match o.bump {
        Some(b) => format!(
            "epoch {} rotvec_deg {:?} right_principal_px {:?} boresight_rotvec_deg {:?}",
            b.epoch, b.rotvec_deg, b.right_principal_px, b.boresight_rotvec_deg
        ),
        None => "none".to_string(),
    };
    let gnss = match o.gnss_noise {
        GnssNoise::White => "white".to_string(),
        GnssNoise::GaussMarkov { tau_s } => format!("gauss-markov tau {tau_s} s"),
    };
    format!(
        "srecal simulation, preset paper-fig8 (Gopaul et al. 2016): seed {}, {} epochs at {} Hz, {} points/epoch, \
         pixel noise {} px, outliers {}, bump {}, gnss noise {}",
        o.seed,
        o.epochs,
        o.rate_hz,
        o.points_per_epoch,
        o.pixel_sigma,
        o.outlier_fraction,
        bump,
        gnss
    )
}

fn nominal() -> Nominal {
    Nominal {
        f0: F0,
        cx0: CX0,
        cy0: CY0,
    }
}

fn info(o: &SimOptions) -> DatasetInfo {
    DatasetInfo {
        width: WIDTH,
        height: HEIGHT,
        left: nominal(),
        right: nominal(),
        pixel_sigma: o.pixel_sigma,
        baseline_nominal_m: [BASELINE_NOMINAL_M, 0.0, 0.0],
        system: None,
        description: description(o),
    }
}

// ---------------------------------------------------------------- entry points

pub fn simulate(o: &SimOptions) -> Dataset {
    simulate_with_truth(o).0
}

/// Independent random streams, so that e.g. changing the pixel noise leaves the
/// landmarks and the GPS/INS errors unchanged.
fn stream(seed: u64, k: u64) -> StdRng {
    StdRng::seed_from_u64(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15).wrapping_add(k))
}

pub fn simulate_with_truth(o: &SimOptions) -> (Dataset, SimTruth) {
    let stereo = calib::paper_truth(nominal());
    let system = calib::sim_system_truth();
    let t_first = T0 - GPSINS_MARGIN_S;
    let t_last = epoch_time(o, o.epochs.saturating_sub(1));
    let traj = Trajectory::new(t_first);
    let scene = Scene::new(o, &stereo, &system, &traj);

    let lms = landmarks(&scene, o, &mut stream(o.seed, 1));
    let mut next_id = 0;
    let mut rows = make_rows(&lms, o.pixel_sigma, &mut stream(o.seed, 2), &mut next_id);
    add_outliers(
        &mut rows,
        o.outlier_fraction,
        &mut stream(o.seed, 3),
        &mut next_id,
    );
    let gps = gpsins(
        &traj,
        t_first,
        t_last + GPSINS_MARGIN_S,
        o.gnss_noise,
        &mut stream(o.seed, 4),
    );

    let bumped = o.bump.map(|b| (b.epoch, b.stereo(&stereo)));
    let bumped_system = o.bump.map(|b| (b.epoch, b.system(&system)));
    let last_epoch = o.epochs.saturating_sub(1) as u64;
    // truth.json holds what is in force at the last epoch: the bumped values once the
    // bump has happened (the system's too: a bore-sight bump wrote the old one)
    let in_force = |k: u32| (k as u64) <= last_epoch;
    let final_stereo = match &bumped {
        Some((k, s)) if in_force(*k) => s,
        _ => &stereo,
    };
    let final_system = match &bumped_system {
        Some((k, s)) if in_force(*k) => s,
        _ => &system,
    };
    let doc = truth_document(final_stereo, final_system, t_last, last_epoch);
    let dataset = Dataset {
        info: info(o),
        epochs: (0..o.epochs)
            .map(|k| Epoch {
                index: k as u32,
                t: epoch_time(o, k),
            })
            .collect(),
        rows,
        gpsins: gps,
        truth: Some(doc),
        skipped: Skipped::default(),
    };
    let truth = sim_truth(
        &scene,
        &traj,
        o,
        stereo,
        bumped,
        system,
        bumped_system,
        lms.iter().map(|l| Vector3::from(l.p)).collect(),
    );
    (dataset, truth)
}

/// Poses in n' = left camera frame at epoch 0, translations in datum units.
fn sim_truth(
    scene: &Scene,
    traj: &Trajectory,
    o: &SimOptions,
    stereo: StereoCalibration,
    bumped: Option<(u32, StereoCalibration)>,
    system: SystemCalibration,
    bumped_system: Option<(u32, SystemCalibration)>,
    landmarks: Vec<Vector3<f64>>,
) -> SimTruth {
    let (rot0, x0) = scene
        .rigs
        .first()
        .map_or((Matrix3::identity(), Vector3::zeros()), |r| (r.rot, r.pos));
    let cameras = scene
        .rigs
        .iter()
        .map(|r| TruePose {
            rot: rot0.transpose() * r.rot,
            pos: rot0.transpose() * (r.pos - x0) / system.scale,
        })
        .collect();
    let bodies = (0..o.epochs)
        .map(|k| {
            let (rot, pos) = traj.body(epoch_time(o, k));
            TruePose { rot, pos }
        })
        .collect();
    SimTruth {
        stereo,
        bumped,
        system,
        bumped_system,
        cameras,
        bodies,
        rot_nprime_to_n: rot0,
        origin_nprime_in_n: x0,
        tangent: REFERENCE,
        trajectory: *traj,
        landmarks,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::CameraModel;

    #[test]
    fn fast_camera_is_radial_camera_project() {
        let s = calib::paper_truth(nominal());
        for cam in [s.left, s.right] {
            let fast = FastCamera(cam.to_params());
            for i in 0..=20 {
                for j in 0..=20 {
                    let p =
                        [-0.5 + 0.05 * i as f64, -0.38 + 0.038 * j as f64, 1.0].map(|x| x * 17.0);
                    let a = fast.project(&p).unwrap();
                    let b = cam.project(&Vector3::from(p)).unwrap().pixel;
                    assert!(
                        (a[0] - b.x).abs() < 1e-9 && (a[1] - b.y).abs() < 1e-9,
                        "{a:?} {b}"
                    );
                }
            }
            assert!(
                fast.project(&[0.0, 0.0, 5.0])
                    .is_some_and(|px| px == [fast.0.cx, fast.0.cy])
            );
            assert!(fast.project(&[1.0, 1.0, -5.0]).is_none());
        }
    }

    #[test]
    fn euler_round_trip_and_wrap() {
        let (r, p, h) = (0.03, -0.02, 3.0);
        let (r2, p2, h2) = dcm_to_euler(&euler_to_dcm(r, p, h));
        assert!((r - r2).abs() < 1e-14 && (p - p2).abs() < 1e-14 && (h - h2).abs() < 1e-14);
        assert_eq!(wrap_360(-1e-20), 0.0);
        assert!((wrap_360(-10.0) - 350.0).abs() < 1e-12 && wrap_360(370.0) == 10.0);
    }

    #[test]
    fn slab_box_contains_the_slab() {
        let (lo, hi) = slab_box();
        let (a, b) = CONE;
        for &(u, v, r) in &[
            (a, b, 15.0),
            (a, 0.0, 25.0),
            (0.0, b, 25.0),
            (0.0, 0.0, 25.0),
            (-a, -b, 15.0),
        ] {
            let n = (1.0 + u * u + v * v).sqrt();
            let p = [u * r / n, v * r / n, r / n];
            assert!(
                (0..3).all(|i| p[i] >= lo[i] - 1e-12 && p[i] <= hi[i] + 1e-12),
                "{p:?}"
            );
        }
    }
}
