//! Filter against batch: runs step 1 (full mode) on the paper preset and a batch
//! Gauss–Newton over all epochs with the same track constraints, then prints per
//! parameter the filter sigma, the batch sigma at the batch solution, their ratio, and
//! the batch information at the truth (the bundle-adjustment bound).
//!
//!     cargo run --release --example batch -- [seed]
//!
//! POINTS / EPOCHS: another density or length than the paper's (850, 92); NOISE: pixel
//! σ (0.5); POSES=truth: the batch holds the poses at the truth and solves the
//! calibration alone (what the poses' own uncertainty does to it); PASSES: the filter's
//! most Gauss–Newton passes per epoch; HOLD_UP_TO: its `hold_up_to` (0: no finished
//! track is held for a second epoch's passes).

use srecal::batch::{Batch, Hold, collect_tracks};
use srecal::estimator::Mode;
use srecal::layout::{CALIB, CALIB_DIM, CALIB_NAMES};
use srecal::metrics::map_error;
use srecal::offline::{PriorSigmas, calibrate, config, nominal_calibration};
use srecal::pose::Pose;
use srecal::sim::{SimOptions, simulate_with_truth};
use srecal::state::State;

fn main() {
    let seed = std::env::args()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(1);
    let env = |k: &str| std::env::var(k).ok().and_then(|s| s.parse::<f64>().ok());
    let o = SimOptions {
        points_per_epoch: env("POINTS").map_or(850, |p| p as usize),
        epochs: env("EPOCHS").map_or(92, |e| e as usize),
        pixel_sigma: env("NOISE").unwrap_or(0.5),
        ..SimOptions::paper(seed)
    };
    let hold = if std::env::var("POSES").is_ok_and(|p| p == "truth") {
        Hold::Poses
    } else {
        Hold::Nothing
    };
    let (ds, truth) = simulate_with_truth(&o);
    let prior = PriorSigmas::default();
    let mut cfg = config(&ds, Mode::Full, &prior);
    if let Some(p) = env("PASSES") {
        cfg.max_passes = (p as usize).max(1);
        cfg.min_passes = cfg.min_passes.min(cfg.max_passes);
    }
    if let Some(t) = env("HOLD_UP_TO") {
        cfg.hold_up_to = t as usize;
    }
    let out = calibrate(&ds, nominal_calibration(&ds), cfg.clone(), |_| {});
    let est = out.estimator;
    let fcov = est.calib_covariance();
    let tracks = collect_tracks(&ds);
    let true_poses: Vec<Pose> = truth.camera_poses();
    let nominal = nominal_calibration(&ds);
    let bound = Batch::solve(
        truth.stereo.clone(),
        true_poses.clone(),
        &tracks,
        ds.info.pixel_sigma,
        &cfg.prior_sigma,
        &nominal,
        0,
        Hold::Nothing,
    );
    let batch = Batch::solve(
        est.calibration().clone(),
        true_poses,
        &tracks,
        ds.info.pixel_sigma,
        &cfg.prior_sigma,
        &nominal,
        10,
        hold,
    );
    let (sb, s0) = (batch.calib_sigma(), bound.calib_sigma());
    let diff = {
        let mut a = State::new(est.calibration().clone());
        a.slots.clear();
        let mut b = State::new(batch.cal.clone());
        b.slots.clear();
        a.minus(&b)
    };
    println!(
        "seed {seed}: {} tracks, batch used {} (chi2/track-dof at solution {:.3})",
        tracks.len(),
        batch.used,
        batch.chi2 / (batch.used as f64 * 13.0)
    );
    println!(
        "{:<8} {:>11} {:>11} {:>7} {:>11} {:>14}",
        "param", "filter sd", "batch sd", "ratio", "BA bound", "filter-batch/sd"
    );
    let mut worst: f64 = 0.0;
    for i in 0..CALIB_DIM {
        let f = fcov[(i, i)].sqrt();
        worst = worst.max(f / sb[i]);
        println!(
            "{:<8} {:>11.3e} {:>11.3e} {:>7.3} {:>11.3e} {:>14.2}",
            CALIB_NAMES[i],
            f,
            sb[i],
            f / sb[i],
            s0[i],
            diff[CALIB + i] / sb[i]
        );
    }
    let (w, h) = (ds.info.width, ds.info.height);
    println!("worst sigma ratio filter/batch: {worst:.3}");
    let (fl, bl, tl) = (
        est.calibration().left.to_params(),
        batch.cal.left.to_params(),
        truth.stereo.left.to_params(),
    );
    println!(
        "left f error vs truth: filter {:+.3} px ({:+.2} sd), batch {:+.3} px ({:+.2} sd)",
        fl.f - tl.f,
        (fl.f - tl.f) / fcov[(0, 0)].sqrt(),
        bl.f - tl.f,
        (bl.f - tl.f) / sb[0]
    );
    println!(
        "map error vs truth (px): filter {:.3}/{:.3}  batch {:.3}/{:.3}",
        map_error(&est.calibration().left, &truth.stereo.left, w, h),
        map_error(&est.calibration().right, &truth.stereo.right, w, h),
        map_error(&batch.cal.left, &truth.stereo.left, w, h),
        map_error(&batch.cal.right, &truth.stereo.right, w, h)
    );
}
