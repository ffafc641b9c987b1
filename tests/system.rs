//! Step 2 (system calibration) against the simulator's truth.
//!
//! Step 1 is not run here: its output is emulated from the TRUE camera poses of
//! `SimTruth` by chaining noisy relative poses, C_k = C_k−1·B_k·Exp(w_θ) and
//! X_k = X_k−1 + C_k−1·(ΔX^c_k + w_X), with w_θ ~ 0.01° and w_X ~ 5 mm (datum units) per
//! axis and epoch: a random walk like a visual odometry's, whose orientation drifts by
//! ~0.25° over 600 epochs. The FinalPose covariances are the exact (linearised) joint
//! covariances of that chain, absolute uncertainty growth included. The GPS/INS is the
//! dataset's gpsins.csv (white: 2/2/4 cm, 0.02/0.02/0.05°, or Gauss–Markov τ = 20 s), or
//! synthetic records of the same kind for the synthetic trajectories.
//!
//! Run with `--nocapture` to see the error / sigma tables.

use nalgebra::{Matrix3, Matrix6, SMatrix, Vector3, Vector6};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use rand_distr::StandardNormal;
use srecal::calib::SystemCalibration;
use srecal::dataset::{GpsIns, SystemNominal};
use srecal::estimator::FinalPose;
use srecal::pose::Pose;
use srecal::sim::{self, GnssNoise, SimOptions, SimTruth, TruePose};
use srecal::so3;
use srecal::system::*;
use std::f64::consts::PI;

const ROT_NOISE_DEG: f64 = 0.01;
const POS_NOISE: f64 = 0.005;
const DEG: f64 = PI / 180.0;

fn gauss(rng: &mut StdRng) -> f64 {
    rng.sample(StandardNormal)
}

fn gauss3(rng: &mut StdRng, s: f64) -> Vector3<f64> {
    Vector3::new(gauss(rng), gauss(rng), gauss(rng)) * s
}

/// Step-1-like output for epochs 0..n: the FinalPose of every consecutive pair.
fn emulate_step1(cameras: &[TruePose], seed: u64) -> Vec<FinalPose> {
    let mut rng = StdRng::seed_from_u64(seed ^ 0x5157_3e11);
    let (qr, qx) = (ROT_NOISE_DEG.to_radians(), POS_NOISE);
    let mut c = cameras[0].rot;
    let mut x = cameras[0].pos;
    let mut p = Matrix6::<f64>::zeros(); // the datum is exact
    let q = Matrix6::from_diagonal(&Vector6::new(
        qr * qr,
        qr * qr,
        qr * qr,
        qx * qx,
        qx * qx,
        qx * qx,
    ));
    let mut out = Vec::with_capacity(cameras.len());
    for k in 1..cameras.len() {
        let b = cameras[k - 1].rot.transpose() * cameras[k].rot;
        let dx = cameras[k - 1].rot.transpose() * (cameras[k].pos - cameras[k - 1].pos);
        let dxn = dx + gauss3(&mut rng, qx);
        let c1 = so3::orthonormalize(&(c * b * so3::exp(&gauss3(&mut rng, qr))));
        let x1 = x + c * dxn;
        // δθ1 = B̂ᵀ δθ0 + w_θ, δX1 = δX0 − C0 [ΔX̂^c]× δθ0 + C0 w_X
        let mut f = Matrix6::<f64>::identity();
        f.fixed_view_mut::<3, 3>(0, 0)
            .copy_from(&(c.transpose() * c1).transpose());
        f.fixed_view_mut::<3, 3>(3, 0)
            .copy_from(&(-c * so3::skew(&dxn)));
        let mut g = Matrix6::<f64>::zeros();
        g.fixed_view_mut::<3, 3>(0, 0)
            .copy_from(&Matrix3::identity());
        g.fixed_view_mut::<3, 3>(3, 3).copy_from(&c);
        let p1 = f * p * f.transpose() + g * q * g.transpose();
        let mut cov = SMatrix::<f64, 12, 12>::zeros();
        cov.fixed_view_mut::<6, 6>(0, 0).copy_from(&p);
        cov.fixed_view_mut::<6, 6>(0, 6)
            .copy_from(&(p * f.transpose()));
        cov.fixed_view_mut::<6, 6>(6, 0).copy_from(&(f * p));
        cov.fixed_view_mut::<6, 6>(6, 6).copy_from(&p1);
        out.push(FinalPose {
            epoch: (k - 1) as u32,
            pose: Pose { rot: c, pos: x },
            next: Pose { rot: c1, pos: x1 },
            cov,
            // the emulated increments carry no calibration error
            sens: SMatrix::zeros(),
        });
        c = c1;
        x = x1;
        p = p1;
    }
    out
}

/// Camera poses in n' (datum units) of a body trajectory and a system calibration.
fn cameras_of(bodies: &[TruePose], sys: &SystemCalibration) -> Vec<TruePose> {
    let rig: Vec<(Matrix3<f64>, Vector3<f64>)> = bodies
        .iter()
        .map(|b| (b.rot * sys.rot_cb, b.pos + b.rot * sys.lever_arm))
        .collect();
    let (r0, x0) = rig[0];
    rig.iter()
        .map(|(r, x)| TruePose {
            rot: r0.transpose() * r,
            pos: r0.transpose() * (x - x0) / sys.scale,
        })
        .collect()
}

/// GPS/INS records at 50 Hz of a body trajectory, with per-channel first-order
/// Gauss–Markov (tau) or white (tau = None) errors of 1σ `noise · sd` (m, m, m, deg,
/// deg, deg); the records report `sd`.
fn records(
    body: impl Fn(f64) -> (Matrix3<f64>, Vector3<f64>),
    (t0, t1): (f64, f64),
    sd: [f64; 6],
    noise: f64,
    tau: Option<f64>,
    seed: u64,
) -> Vec<GpsIns> {
    let mut rng = StdRng::seed_from_u64(seed ^ 0x9d5c_0a71);
    let dt = 1.0 / sim::GPSINS_RATE_HZ;
    let n = ((t1 - t0) / dt).ceil() as usize;
    let phi = tau.map_or(0.0, |tau| (-dt / tau).exp());
    let mut e = [0.0; 6];
    let r = sim::REFERENCE;
    (0..=n)
        .map(|i| {
            let t = t0 + i as f64 * dt;
            for c in 0..6 {
                let (p, q) = if i == 0 {
                    (0.0, 1.0)
                } else {
                    (phi, (1.0 - phi * phi).sqrt())
                };
                e[c] = p * e[c] + q * noise * sd[c] * gauss(&mut rng);
            }
            let (c_bn, x) = body(t);
            let (lat0, lon0, _) = r.geodetic(&x);
            let c_bl = r.rot_local_to_tangent(lat0, lon0).transpose() * c_bn;
            let (lat, lon, h) = r.geodetic(&(x + Vector3::new(e[0], e[1], e[2])));
            let (ro, pi, he) = sim::dcm_to_euler(&c_bl);
            GpsIns {
                t,
                lat_deg: lat,
                lon_deg: lon,
                h_m: h,
                roll_deg: ro.to_degrees() + e[3],
                pitch_deg: pi.to_degrees() + e[4],
                heading_deg: (he.to_degrees() + e[5]).rem_euclid(360.0),
                sd: Some(sd),
            }
        })
        .collect()
}

struct Run {
    est: SystemEstimate,
    estimator: SystemEstimator,
    /// estimate − truth: lever arm (m), bore-sight Log(X_trueᵀ X̂) (rad), scale
    err: [f64; 7],
}

impl Run {
    fn z(&self, i: usize) -> f64 {
        self.err[i] / self.est.sigma[i]
    }
}

fn run_pairs(
    gps: &[GpsIns],
    times: &[f64],
    fps: &[FinalPose],
    truth: &SystemCalibration,
    cfg: SystemConfig,
    track_cfg: TrackConfig,
) -> Run {
    let track = GpsInsTrack::with_config(gps, track_cfg).unwrap();
    let mut est = SystemEstimator::new(cfg);
    for fp in fps {
        let k = fp.epoch as usize;
        let out = est
            .push_final_pose(fp, times[k], times[k + 1], &track)
            .expect("the GPS/INS covers every epoch");
        assert!(!matches!(out, PushOutcome::Invalid), "epoch {k}: {out:?}");
    }
    let e = est.estimate().expect("initialised");
    let c = &e.calibration;
    let dl = c.lever_arm - truth.lever_arm;
    let dr = so3::log(&(truth.rot_cb.transpose() * c.rot_cb));
    Run {
        err: [dl.x, dl.y, dl.z, dr.x, dr.y, dr.z, c.scale - truth.scale],
        est: e,
        estimator: est,
    }
}

fn print_run(label: &str, r: &Run) {
    let e = &r.est;
    println!(
        "{label}: used {} rejected {} low_excitation {} observed {:?} pair χ²/dof {:.3}",
        e.epochs_used,
        e.epochs_rejected,
        e.low_excitation,
        e.observed,
        e.pair_chi2_mean / 6.0
    );
    for i in 0..7 {
        let (unit, f) = unit(i);
        println!(
            "  {:12} err {:9.3} {unit:4} sigma {:9.3} {unit:4} err/sigma {:6.2}",
            PARAM_NAMES[i],
            r.err[i] * f,
            e.sigma[i] * f,
            r.z(i)
        );
    }
}

fn unit(i: usize) -> (&'static str, f64) {
    match i {
        0..=2 => ("mm", 1e3),
        3..=5 => ("mdeg", 1e3 / DEG),
        _ => ("ppm", 1e6),
    }
}

/// Step 2 configured for white GPS/INS errors (the default assumes Gauss–Markov ones).
fn white_system() -> SystemConfig {
    SystemConfig {
        error_model: ErrorModel::White,
        ..SystemConfig::default()
    }
}

fn white_track() -> TrackConfig {
    TrackConfig {
        error_model: ErrorModel::White,
        ..TrackConfig::default()
    }
}

fn paper(seed: u64, noise: GnssNoise) -> (srecal::dataset::Dataset, SimTruth) {
    sim::simulate_with_truth(&SimOptions {
        epochs: 600,
        points_per_epoch: 50,
        gnss_noise: noise,
        ..SimOptions::paper(seed)
    })
}

fn paper_run(seed: u64, noise: GnssNoise, model: ErrorModel) -> Run {
    let (ds, truth) = paper(seed, noise);
    let times: Vec<f64> = ds.epochs.iter().map(|e| e.t).collect();
    let fps = emulate_step1(&truth.cameras, seed);
    run_pairs(
        &ds.gpsins,
        &times,
        &fps,
        &truth.system,
        SystemConfig {
            error_model: model,
            ..SystemConfig::default()
        },
        TrackConfig {
            error_model: model,
            ..TrackConfig::default()
        },
    )
}

/// Accumulates |err|/σ statistics over runs.
#[derive(Default)]
struct Stats {
    n: usize,
    sum_z2: [f64; 7],
    max_z: [f64; 7],
    max_err: [f64; 7],
    sum_sigma: [f64; 7],
}

impl Stats {
    fn add(&mut self, r: &Run) {
        self.n += 1;
        for i in 0..7 {
            self.sum_z2[i] += r.z(i).powi(2);
            self.max_z[i] = self.max_z[i].max(r.z(i).abs());
            self.max_err[i] = self.max_err[i].max(r.err[i].abs());
            self.sum_sigma[i] += r.est.sigma[i];
        }
    }

    fn print(&self, label: &str) {
        println!("{label} ({} seeds):", self.n);
        for i in 0..7 {
            let (u, f) = unit(i);
            println!(
                "  {:12} max|err| {:8.3} {u:4} mean sigma {:8.3} {u:4} rms(err/σ) {:5.2} max|err/σ| {:5.2}",
                PARAM_NAMES[i],
                self.max_err[i] * f,
                self.sum_sigma[i] / self.n as f64 * f,
                (self.sum_z2[i] / self.n as f64).sqrt(),
                self.max_z[i]
            );
        }
    }
}

// ------------------------------------------------------------------ GPS/INS track

#[test]
fn track_converts_and_interpolates_exactly() {
    let (ds, truth) = paper(1, GnssNoise::White);
    let traj = truth.trajectory;
    let span = (ds.gpsins[0].t, ds.gpsins.last().unwrap().t);
    // noise-free records of the same trajectory
    let gps = records(|t| traj.body(t), span, sim::GPSINS_SIGMA, 0.0, None, 1);
    let track = GpsInsTrack::new(&gps).unwrap();
    let tan = track.tangent();
    assert_eq!(
        (tan.lat, tan.lon, tan.h),
        (gps[0].lat_deg, gps[0].lon_deg, gps[0].h_m)
    );
    let (mut max_pos, mut max_att, mut far) = (0.0f64, 0.0f64, 0.0f64);
    for e in &ds.epochs {
        let n = track.at(e.t).unwrap();
        let (cb, xb) = traj.body(e.t);
        max_pos = max_pos.max((n.pos - xb).norm());
        let att = so3::log(&(cb.transpose() * n.rot_bn)).norm();
        if n.sigma_interp.iter().all(|s| *s == 0.0) {
            max_att = max_att.max(att);
        } else {
            // next to a kink of the (kinematic) heading rate: the allowance covers it
            assert!(
                att <= n.sigma_interp[5] + 1e-5,
                "t {} {att} {:?}",
                e.t,
                n.sigma_interp
            );
        }
        far = far.max(xb.norm());
    }
    println!(
        "noise-free track: max position error {max_pos:.2e} m, attitude {:.2e} deg over {far:.0} m",
        max_att / DEG
    );
    assert!(max_pos < 1e-3, "{max_pos}");
    // C_l^n matters: 550 m from the origin the local level frame is tilted by ~0.005°
    // against n; without it the attitude error would be of that size
    assert!(far > 500.0 && max_att < 0.001 * DEG, "{}", max_att / DEG);
    // the noisy dataset: errors consistent with the interpolated sigmas
    let track = GpsInsTrack::with_config(&ds.gpsins, white_track()).unwrap();
    let mut z2 = [0.0; 3];
    for e in &ds.epochs {
        let n = track.at(e.t).unwrap();
        let (_, xb) = traj.body(e.t);
        // n of the track is the tangent at the first (noisy) record: 2 cm from truth's
        let d = n.pos - (xb - tan_offset(&track));
        for c in 0..3 {
            z2[c] += (d[c] / n.sigma[c]).powi(2) / ds.epochs.len() as f64;
        }
    }
    println!("position err/sigma rms {:?}", z2.map(f64::sqrt));
    assert!(
        z2.iter().all(|v| v.sqrt() > 0.8 && v.sqrt() < 1.2),
        "{z2:?}"
    );
}

/// The truth's n origin (REFERENCE) in the track's n (tangent at the first record).
fn tan_offset(track: &GpsInsTrack) -> Vector3<f64> {
    let r = sim::REFERENCE;
    -track.tangent().ned(r.lat, r.lon, r.h)
}

#[test]
fn track_bounds_gaps_and_errors() {
    // heading through north at t = 1 s
    let body = |t: f64| {
        (
            sim::euler_to_dcm(0.01, -0.02, 0.3 * (t - 1.0)),
            Vector3::new(10.0 * t, 2.0 * t, 0.0),
        )
    };
    let mut gps = records(body, (0.0, 10.0), sim::GPSINS_SIGMA, 0.0, None, 1);
    // a 1 s gap from 4.0 to 5.0
    gps.retain(|g| g.t <= 4.0 + 1e-9 || g.t >= 5.0 - 1e-9);
    let track = GpsInsTrack::with_config(&gps, white_track()).unwrap();
    assert!(track.at(-0.001).is_none() && track.at(10.001).is_none());
    assert!(track.at(0.0).is_some() && track.at(10.0).is_some());
    assert!(track.at(4.5).is_none(), "inside the gap");
    assert!(track.at(3.99).is_some() && track.at(5.01).is_some());
    // at a record: that record, with its sigmas
    let n = track.at(gps[10].t).unwrap();
    assert!((n.sigma[0] - 0.02).abs() < 1e-12 && (n.sigma[5] - 0.05 * DEG).abs() < 1e-12);
    // between records of white errors the interpolated sigma is smaller
    let mid = track.at(0.5 * (gps[10].t + gps[11].t)).unwrap();
    assert!(
        mid.sigma[0] < 0.02 * 0.85 && mid.sigma[0] > 0.02 * 0.7,
        "{}",
        mid.sigma[0]
    );
    // Gauss–Markov errors: barely averaged
    let gm = GpsInsTrack::with_config(
        &gps,
        TrackConfig {
            error_model: ErrorModel::GaussMarkov { tau_s: 20.0 },
            ..TrackConfig::default()
        },
    )
    .unwrap();
    let mid = gm.at(0.5 * (gps[10].t + gps[11].t)).unwrap();
    assert!((mid.sigma[0] - 0.02).abs() < 2e-4, "{}", mid.sigma[0]);
    // heading wraps through north (359.x° → 0.x°) without a jump
    for i in 0..50 {
        let t = 0.8 + 0.4 * i as f64 / 50.0;
        let n = track.at(t).unwrap();
        let err = so3::log(&(body(t).0.transpose() * n.rot_bn)).norm();
        assert!(err < 1e-6 && (n.pos - body(t).1).norm() < 1e-6, "{t} {err}");
    }
    // a record at the end of a gap's left side is still a solution (the interval
    // before it holds it)
    let edge = gps.iter().rev().find(|g| g.t <= 4.0 + 1e-9).unwrap().t;
    assert!(track.at(edge).is_some(), "at {edge}, before the gap");
    // bad records are left out and counted, not the whole track
    let mut bad = gps.clone();
    bad[3].t = bad[2].t;
    bad[5].h_m = f64::NAN;
    bad[7].t = bad[1].t; // the clock stepped back
    let track = GpsInsTrack::new(&bad).unwrap();
    assert_eq!((track.dropped(), track.len()), (3, gps.len() - 3));
    assert!(track.at(gps[5].t).is_some());
    bad.iter_mut().for_each(|g| g.h_m = f64::NAN);
    assert_eq!(GpsInsTrack::new(&bad).unwrap_err(), TrackError::Empty);
    assert_eq!(GpsInsTrack::new(&[]).unwrap_err(), TrackError::Empty);
}

/// A 1 Hz logger: no solution between its records by default, every one with `max_gap_s`
/// above its interval. Roll through ±180° (an IMU mounted upside down) interpolates the
/// short way round, so the Euler-error Jacobian is that of the true attitude. Records
/// merely uneven (one missing at a constant rate of turn) get no kink allowance.
#[test]
fn track_slow_loggers_roll_wrap_and_uneven_records() {
    let body = |t: f64| {
        (
            sim::euler_to_dcm(179.9f64.to_radians() + 0.01 * t, 0.01, 0.5 * t),
            Vector3::new(10.0 * t, 0.0, 0.0),
        )
    };
    let slow = records(body, (0.0, 10.0), sim::GPSINS_SIGMA, 0.0, None, 1);
    let slow: Vec<_> = slow
        .into_iter()
        .step_by(sim::GPSINS_RATE_HZ as usize)
        .collect();
    assert!((slow[1].t - slow[0].t - 1.0).abs() < 1e-9);
    let track = GpsInsTrack::new(&slow).unwrap();
    assert!((track.median_interval() - 1.0).abs() < 1e-9);
    assert!(track.at(2.5).is_none());
    let track = GpsInsTrack::with_config(
        &slow,
        TrackConfig {
            max_gap_s: 1.5,
            ..TrackConfig::default()
        },
    )
    .unwrap();
    // roll passes 180° at t ≈ 0.17 s
    let n = track.at(0.5).expect("within max_gap_s");
    let roll_true = 179.9f64.to_radians() + 0.005;
    let wrap = |a: f64| (a + PI).rem_euclid(2.0 * PI) - PI;
    assert!(wrap(n.roll - roll_true).abs() < 1e-3, "roll {}", n.roll);
    let mut fast = records(body, (0.0, 2.0), sim::GPSINS_SIGMA, 0.0, None, 1);
    fast.remove(50); // t = 1.0
    let track = GpsInsTrack::new(&fast).unwrap();
    for t in [0.975, 0.995, 1.005, 1.025] {
        let n = track.at(t).unwrap();
        assert!(
            n.sigma_interp.iter().all(|&x| x == 0.0),
            "{t}: {:?}",
            n.sigma_interp
        );
    }
}

// ------------------------------------------------------------------ hand-eye

#[test]
fn hand_eye_closed_form_any_mount() {
    let mut rng = StdRng::seed_from_u64(7);
    let mounts = [
        so3::from_rotvec_deg([0.0, 0.0, 0.0]),
        so3::from_rotvec_deg([180.0, 0.0, 0.0]),
        so3::from_rotvec_deg([0.0, 127.28, 127.28]), // 180° about (0, 1, 1)/√2
        so3::from_rotvec_deg([-60.0, 100.0, 35.0]),
        sim::euler_to_dcm(1.0, -1.2, 2.9),
    ];
    for x in mounts {
        let pairs: Vec<(Matrix3<f64>, Matrix3<f64>)> = (0..30)
            .map(|_| {
                let a = so3::exp(&gauss3(&mut rng, 0.3));
                (a, x.transpose() * a * x)
            })
            .collect();
        let he = hand_eye_rotation(&pairs).unwrap();
        assert!(so3::log(&(x.transpose() * he.rot_cb)).norm() < 1e-9);
        assert!(he.worst_sigma_rad.is_finite());
        // noisy: still close
        let noisy: Vec<_> = pairs
            .iter()
            .map(|(a, b)| (*a * so3::exp(&gauss3(&mut rng, 1e-3)), *b))
            .collect();
        let he = hand_eye_rotation(&noisy).unwrap();
        assert!(so3::log(&(x.transpose() * he.rot_cb)).norm() < 0.1 * DEG);
        // rotations about one axis only: the rotation about it is not determined
        let axis = Vector3::new(0.3, -0.2, 0.9).normalize();
        let flat: Vec<_> = (0..30)
            .map(|_| {
                let a = so3::exp(&(axis * gauss(&mut rng) * 0.3));
                (a, x.transpose() * a * x)
            })
            .collect();
        let he = hand_eye_rotation(&flat).unwrap();
        assert!(he.worst_sigma_rad > 1e6, "{}", he.worst_sigma_rad);
    }
}

/// The paper's run with the camera re-mounted by a large arbitrary rotation (the camera
/// poses re-derived from the bodies), started without any nominal.
#[test]
fn rotated_mount_without_nominal() {
    for (seed, extra) in [(11u64, [120.0, -40.0, 70.0]), (12, [0.0, 180.0, 0.0])] {
        let (ds, truth) = paper(seed, GnssNoise::White);
        let mut sys = truth.system.clone();
        sys.rot_cb = sys.rot_cb * so3::from_rotvec_deg(extra);
        let cams = cameras_of(&truth.bodies, &sys);
        let times: Vec<f64> = ds.epochs.iter().map(|e| e.t).collect();
        let fps = emulate_step1(&cams, seed);
        // the closed form on the first 40 pairs alone
        let track = GpsInsTrack::with_config(&ds.gpsins, white_track()).unwrap();
        let pairs: Vec<EpochPair> = fps[..40]
            .iter()
            .map(|fp| {
                let k = fp.epoch as usize;
                EpochPair::from_final_pose(fp, times[k], times[k + 1], &track).unwrap()
            })
            .collect();
        let he = SystemEstimator::hand_eye_of(&pairs, 2.0).unwrap();
        let init_err = so3::log(&(sys.rot_cb.transpose() * he.rot_cb)).norm() / DEG;
        println!(
            "mount {extra:?}: hand-eye from 40 pairs {init_err:.3}° (claimed worst 1σ {:.3}°)",
            he.worst_sigma_rad / DEG
        );
        assert!(init_err < 1.0, "{init_err}");
        let r = run_pairs(
            &ds.gpsins,
            &times,
            &fps,
            &sys,
            white_system(),
            white_track(),
        );
        print_run(&format!("rotated mount {extra:?} seed {seed}"), &r);
        check_white(&r);
    }
}

// ------------------------------------------------------------------ accuracy

/// The brief's limits: lever arm ≤ 2 cm (x, y; z is checked against its sigma only, see
/// below), bore-sight ≤ 0.05°, scale ≤ 500 ppm, |err|/σ ≤ 3 for all.
fn check_white(r: &Run) {
    assert!(r.est.observed.iter().all(|o| *o) && !r.est.low_excitation);
    for i in 0..7 {
        assert!(r.z(i).abs() <= 3.0, "{}: err/σ {}", PARAM_NAMES[i], r.z(i));
    }
    assert!(
        r.err[0].abs() <= 0.02 && r.err[1].abs() <= 0.02,
        "{:?}",
        r.err
    );
    // The vertical lever arm is only seen through roll and pitch (±2° here) against 2 cm
    // white positions at 7.5 Hz: σ ≈ 5.5 cm, so 2 cm is out of reach (it is still well
    // inside the prior and reported honestly).
    assert!(r.est.sigma[2] < 0.07, "{}", r.est.sigma[2]);
    for i in 3..6 {
        assert!(
            r.err[i].abs() <= 0.05 * DEG,
            "{}: {}",
            PARAM_NAMES[i],
            r.err[i] / DEG
        );
    }
    assert!(r.err[6].abs() <= 500e-6, "{}", r.err[6]);
    // the pairs' innovations fit the noise model (600 pairs: the mean's 1σ is 0.024)
    let chi2 = r.est.pair_chi2_mean / 6.0;
    assert!((chi2 - 1.0).abs() < 0.1, "pair χ²/dof {chi2}");
}

#[test]
fn paper_white_noise_accuracy_and_sigmas() {
    let mut stats = Stats::default();
    for seed in 1..=6 {
        let r = paper_run(seed, GnssNoise::White, ErrorModel::White);
        print_run(&format!("white seed {seed}"), &r);
        check_white(&r);
        // the 0.9999 gate on 599 epochs: a rejection now and then is expected
        assert!(r.est.epochs_rejected <= 2, "{}", r.est.epochs_rejected);
        stats.add(&r);
    }
    stats.print("white GPS/INS, white model");
    for i in 0..7 {
        let rms = (stats.sum_z2[i] / stats.n as f64).sqrt();
        assert!(rms < 2.0, "{}: rms err/σ {rms}", PARAM_NAMES[i]);
    }
}

#[test]
fn nprime_to_n_summary_and_document() {
    let (ds, truth) = paper(3, GnssNoise::White);
    let times: Vec<f64> = ds.epochs.iter().map(|e| e.t).collect();
    let fps = emulate_step1(&truth.cameras, 3);
    let r = run_pairs(
        &ds.gpsins,
        &times,
        &fps,
        &truth.system,
        white_system(),
        white_track(),
    );
    let m = r.estimator.rot_nprime_to_n().unwrap();
    let err = so3::log(&(truth.rot_nprime_to_n.transpose() * m)).norm() / DEG;
    // emulated step 1 drifts ~0.25° (1σ) in orientation over the run; the mean is within
    assert!(err < 0.75, "{err}");
    let doc = r.est.to_system_doc();
    let c = &r.est.calibration;
    assert_eq!(
        doc.lever_arm_m,
        [c.lever_arm.x, c.lever_arm.y, c.lever_arm.z]
    );
    assert_eq!(doc.scale, c.scale);
    let q = doc.rotation_camera_to_body.quat_wxyz;
    assert!(q[0] >= 0.0);
    assert!(
        so3::log(&(so3::from_quat_wxyz(q).transpose() * truth.system.rot_cb)).norm() < 0.05 * DEG
    );
    assert!((doc.sigma.rotvec_deg[1] - r.est.sigma[4] / DEG).abs() < 1e-12);
    assert_eq!(doc.sigma.scale, r.est.sigma[6]);
    assert_eq!(doc.sigma.lever_arm_m[2], r.est.sigma[2]);
    // serialises as a document's system block
    let json = serde_json::to_string(&doc).unwrap();
    assert!(json.contains("rotation_camera_to_body") && json.contains("rotvec_deg"));
}

/// Gauss–Markov GPS/INS errors (τ = 20 s). The white model treats the slowly varying
/// attitude errors as averaging out over the epochs and is over-confident about the
/// bore-sight; the augmented (AR(1)) error state models them and its sigmas are honest.
#[test]
fn gauss_markov_errors_report() {
    let noise = GnssNoise::GaussMarkov { tau_s: 20.0 };
    let model = ErrorModel::GaussMarkov { tau_s: 20.0 };
    let (mut naive, mut gm) = (Stats::default(), Stats::default());
    for seed in 21..=26 {
        let r = paper_run(seed, noise, ErrorModel::White);
        naive.add(&r);
        let r = paper_run(seed, noise, model);
        print_run(&format!("gauss-markov seed {seed}, GM model"), &r);
        gm.add(&r);
        assert!(r.est.observed.iter().all(|o| *o));
        for i in 0..7 {
            assert!(r.z(i).abs() <= 3.0, "{}: err/σ {}", PARAM_NAMES[i], r.z(i));
        }
        assert!(r.err[0].abs() <= 0.02 && r.err[1].abs() <= 0.02);
        assert!(r.err[6].abs() <= 500e-6);
    }
    naive.print("gauss-markov GPS/INS, white model");
    gm.print("gauss-markov GPS/INS, gauss-markov model");
    // the bore-sight is limited by the mean of the GM attitude errors over the run,
    // ≈ σ·√(2τ/T)·0.87: ~0.03° in heading, ~0.012° in roll and pitch
    assert!(gm.sum_sigma[4] / gm.n as f64 > 0.02 * DEG);
    assert!(naive.sum_sigma[4] / (naive.n as f64) < 0.01 * DEG);
}

/// Step 1's calibration error distorts its whole trajectory alike (a focal-length
/// error scales it), so one error is shared by every increment. Emulated here as a
/// scale error ε = σ_ε·u of the chain about the datum, u ~ N(0, 1) per seed, declared
/// (or not) as the increments' sensitivity to u. Declared, step 2's sigmas carry it
/// (consider columns) and the scale is honest; undeclared, the same increments read as
/// independent and step 2 reports its own σ ≈ 70 ppm for an error of σ_ε = 1000 ppm.
#[test]
fn a_shared_step1_error_enters_the_sigmas() {
    const SIGMA_EPS: f64 = 1e-3;
    let noise = GnssNoise::GaussMarkov { tau_s: 20.0 };
    let (mut declared, mut undeclared) = (Stats::default(), Stats::default());
    for seed in 41..=46 {
        let (ds, truth) = paper(seed, noise);
        let times: Vec<f64> = ds.epochs.iter().map(|e| e.t).collect();
        let u: f64 = gauss(&mut StdRng::seed_from_u64(seed));
        let eps = SIGMA_EPS * u;
        let x0 = truth.cameras[0].pos;
        let mut fps = emulate_step1(&truth.cameras, seed);
        for fp in &mut fps {
            fp.pose.pos = x0 + (fp.pose.pos - x0) * (1.0 + eps);
            fp.next.pos = x0 + (fp.next.pos - x0) * (1.0 + eps);
        }
        let run = |fps: &[FinalPose]| {
            run_pairs(
                &ds.gpsins,
                &times,
                fps,
                &truth.system,
                SystemConfig::default(),
                TrackConfig::default(),
            )
        };
        let plain = run(&fps);
        undeclared.add(&plain);
        for fp in &mut fps {
            fp.sens
                .fixed_view_mut::<3, 1>(3, 0)
                .copy_from(&((fp.pose.pos - x0) * SIGMA_EPS));
            fp.sens
                .fixed_view_mut::<3, 1>(9, 0)
                .copy_from(&((fp.next.pos - x0) * SIGMA_EPS));
        }
        let r = run(&fps);
        print_run(
            &format!("shared scale error {:+.0} ppm, declared", eps * 1e6),
            &r,
        );
        // considered, not estimated: the estimate is the same, only its sigmas grow
        assert_eq!(r.err, plain.err);
        for i in 0..7 {
            assert!(r.z(i).abs() <= 3.0, "{}: err/σ {}", PARAM_NAMES[i], r.z(i));
        }
        // the shared error dominates the scale's sigma, and only it
        assert!(r.est.sigma[6] > 0.8 * SIGMA_EPS, "{}", r.est.sigma[6]);
        assert!(r.est.marginal_sigma[6] < 0.2 * SIGMA_EPS);
        declared.add(&r);
    }
    undeclared.print("shared scale error, undeclared");
    declared.print("shared scale error, declared");
    assert!(undeclared.max_z[6] > 5.0, "{}", undeclared.max_z[6]);
}

// ------------------------------------------------------------------ excitation

/// A synthetic run: body trajectory `body` sampled at 7.5 Hz for `secs`, white GPS/INS.
fn synthetic(
    body: impl Fn(f64) -> (Matrix3<f64>, Vector3<f64>) + Copy,
    secs: f64,
    cfg: SystemConfig,
    seed: u64,
) -> (Option<Run>, SystemEstimator) {
    let truth = srecal::calib::sim_system_truth();
    let times: Vec<f64> = (0..(secs * 7.5) as usize)
        .map(|k| 1000.0 + k as f64 / 7.5)
        .collect();
    let bodies: Vec<TruePose> = times
        .iter()
        .map(|&t| {
            let (rot, pos) = body(t);
            TruePose { rot, pos }
        })
        .collect();
    let cams = cameras_of(&bodies, &truth);
    let fps = emulate_step1(&cams, seed);
    let gps = records(
        body,
        (times[0] - 1.0, times[times.len() - 1] + 1.0),
        sim::GPSINS_SIGMA,
        1.0,
        None,
        seed,
    );
    // white records: the matching model
    let track = GpsInsTrack::with_config(&gps, white_track()).unwrap();
    let mut est = SystemEstimator::new(SystemConfig {
        error_model: ErrorModel::White,
        ..cfg
    });
    for fp in &fps {
        let k = fp.epoch as usize;
        est.push_final_pose(fp, times[k], times[k + 1], &track)
            .unwrap();
    }
    let Some(e) = est.estimate() else {
        return (None, est);
    };
    let c = &e.calibration;
    let dl = c.lever_arm - truth.lever_arm;
    let dr = so3::log(&(truth.rot_cb.transpose() * c.rot_cb));
    let run = Run {
        err: [dl.x, dl.y, dl.z, dr.x, dr.y, dr.z, c.scale - truth.scale],
        est: e,
        estimator: SystemEstimator::new(SystemConfig::default()),
    };
    (Some(run), est)
}

fn nominal_cfg() -> (SystemConfig, [f64; 3]) {
    let truth = srecal::calib::sim_system_truth();
    let la = truth.lever_arm + Vector3::new(0.03, -0.04, 0.05);
    let rot = so3::rotvec_deg(&(truth.rot_cb * so3::from_rotvec_deg([0.3, -0.2, 0.4])));
    (
        SystemConfig {
            nominal: SystemNominal {
                lever_arm_nominal_m: Some([la.x, la.y, la.z]),
                rotvec_camera_to_body_nominal_deg: Some(rot),
                lever_arm_sigma_m: Some([0.1; 3]),
                rotvec_camera_to_body_sigma_deg: Some([1.0; 3]),
            },
            ..SystemConfig::default()
        },
        [la.x, la.y, la.z],
    )
}

#[test]
fn straight_and_level_reports_unobserved_lever_arm() {
    let heading = 30.0 * DEG;
    let body = move |t: f64| {
        let d = 13.0 * (t - 999.0);
        (
            sim::euler_to_dcm(0.0, 0.0, heading),
            Vector3::new(d * heading.cos(), d * heading.sin(), 0.0),
        )
    };
    // without nominals there is nothing to start from: no rotation at all
    let (none, est) = synthetic(body, 40.0, SystemConfig::default(), 5);
    assert!(none.is_none() && est.phase() == Phase::Initialising);
    let (cfg, la_nominal) = nominal_cfg();
    let (r, _) = synthetic(body, 40.0, cfg, 5);
    let r = r.unwrap();
    print_run("straight and level", &r);
    let e = &r.est;
    assert!(e.low_excitation);
    // lever arm: nothing rotates, so no axis is observed; held exactly at the nominal
    assert_eq!(&e.observed[..3], &[false, false, false]);
    assert_eq!(
        [
            e.calibration.lever_arm.x,
            e.calibration.lever_arm.y,
            e.calibration.lever_arm.z
        ],
        la_nominal
    );
    assert!(e.sigma[..3].iter().all(|s| (*s - 0.1).abs() < 1e-12));
    // bore-sight about the travel direction (camera z ≈ body x) is not observed either;
    // the other two axes and the scale are (travel direction and length)
    assert_eq!(&e.observed[3..], &[true, true, false, true]);
    for i in [3, 4, 6] {
        assert!(r.z(i).abs() <= 3.0, "{}: {}", PARAM_NAMES[i], r.z(i));
    }
}

#[test]
fn level_turning_reports_unobserved_vertical_lever_arm() {
    // a figure eight, perfectly level: yaw only, at a varying rate (a constant-rate
    // circle would be degenerate: there the along-track lever arm is a bore-sight yaw
    // and the radial one a scale)
    let (a, b, w) = (60.0, 30.0, 0.1);
    let body = move |t: f64| {
        let p = w * (t - 999.0);
        let heading = (2.0 * b * (2.0 * p).cos()).atan2(a * p.cos());
        (
            sim::euler_to_dcm(0.0, 0.0, heading),
            Vector3::new(a * p.sin(), b * (2.0 * p).sin(), 0.0),
        )
    };
    let (cfg, la_nominal) = nominal_cfg();
    let (r, _) = synthetic(body, 60.0, cfg, 6);
    let r = r.unwrap();
    print_run("level turning", &r);
    let e = &r.est;
    assert!(e.low_excitation);
    assert_eq!(e.observed, [true, true, false, true, true, true, true]);
    assert_eq!(e.calibration.lever_arm.z, la_nominal[2]);
    for i in [0, 1, 3, 4, 5, 6] {
        assert!(r.z(i).abs() <= 3.0, "{}: {}", PARAM_NAMES[i], r.z(i));
    }
    assert!(r.err[0].abs() < 0.02 && r.err[1].abs() < 0.02);
    // the same without nominals: the hand-eye start uses the travel directions for the
    // axis the yaw-only rotations leave open
    let (r, _) = synthetic(body, 60.0, SystemConfig::default(), 6);
    let r = r.unwrap();
    print_run("level turning, no nominal", &r);
    assert_eq!(r.est.observed, [true, true, false, true, true, true, true]);
    assert_eq!(r.est.calibration.lever_arm.z, 0.0);
    for i in [0, 1, 3, 4, 5, 6] {
        assert!(r.z(i).abs() <= 3.0, "{}: {}", PARAM_NAMES[i], r.z(i));
    }
}
