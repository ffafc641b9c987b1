//! Step-1 acceptance figures on the paper preset, printed as Markdown tables.
//!
//!     cargo run --release --example acceptance -- [seeds=5]
//!
//! For each seed: full and paper mode from the paper's zero initialisation, full mode
//! with 20 % wrong matches and from a 2° / 5 px initial error; map errors against the
//! truth, the fraction of |error|/σ ≤ 3, and the worst |error|/σ. Then, for seed 1:
//! the filter started at the truth (92 and 21 epochs) against the batch bound, the
//! cost at f × 1.1 with poses re-optimised, and the χ² tail fractions at the truth.

use nalgebra::Vector3;
use srecal::batch::{Batch, Hold, collect_tracks};
use srecal::calib::StereoCalibration;
use srecal::chi2;
use srecal::dataset::Dataset;
use srecal::estimator::{Estimator, Mode};
use srecal::layout::{CALIB_DIM, CALIB_NAMES};
use srecal::metrics::{ideal_map_error, map_error};
use srecal::offline::{PriorSigmas, calibrate, config, nominal_calibration};
use srecal::pose::Pose;
use srecal::reprojection::{Geometry, triangulate};
use srecal::sim::{SimOptions, SimTruth, simulate_with_truth};
use srecal::so3;

struct Run {
    map: (f64, f64),
    ideal: (f64, f64),
    within3: usize,
    worst: f64,
    ms: f64,
    cal: StereoCalibration,
}

fn errors_over_sigma(
    est: &Estimator<srecal::camera::RadialCamera>,
    truth: &StereoCalibration,
) -> Vec<f64> {
    let cov = est.calib_covariance();
    let d = calib_diff(est.calibration(), truth);
    (0..CALIB_DIM).map(|i| d[i] / cov[(i, i)].sqrt()).collect()
}

fn calib_diff(a: &StereoCalibration, b: &StereoCalibration) -> Vec<f64> {
    srecal::state::calib_difference(a, b).to_vec()
}

fn run(ds: &Dataset, truth: &SimTruth, mode: Mode, init: StereoCalibration) -> Run {
    let out = calibrate(ds, init, config(ds, mode, &PriorSigmas::default()), |_| {});
    let z = errors_over_sigma(&out.estimator, &truth.stereo);
    let (w, h) = (ds.info.width, ds.info.height);
    let cal = out.estimator.calibration().clone();
    Run {
        map: (
            map_error(&cal.left, &truth.stereo.left, w, h),
            map_error(&cal.right, &truth.stereo.right, w, h),
        ),
        ideal: (
            ideal_map_error(&cal.left, &truth.stereo.left, w, h),
            ideal_map_error(&cal.right, &truth.stereo.right, w, h),
        ),
        within3: z.iter().filter(|x| x.abs() <= 3.0).count(),
        worst: z.iter().fold(0.0, |a, x| a.max(x.abs())),
        ms: 1e3 * out.seconds / ds.epochs.len() as f64,
        cal,
    }
}

fn perturbed(ds: &Dataset) -> StereoCalibration {
    let mut c = nominal_calibration(ds);
    c.rot_rl = so3::from_rotvec_deg([2.0, 0.0, 0.0]);
    let mut d = srecal::camera::Intrinsics::zeros();
    d[1] = 5.0;
    d[2] = -5.0;
    use srecal::camera::CameraModel;
    c.left.retract(&d);
    c.right.retract(&(-d));
    c
}

fn main() {
    let seeds: u64 = std::env::args()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(5);
    println!(
        "| seed | case | ray map L/R px | ideal-point map L/R px | |err|/σ ≤ 3 | worst |err|/σ | ms/epoch |"
    );
    println!("|---|---|---|---|---|---|---|");
    let (mut n3, mut n) = (0, 0);
    let mut paper_maps = Vec::new();
    for seed in 1..=seeds {
        let (ds, truth) = simulate_with_truth(&SimOptions::paper(seed));
        let (dso, _) = simulate_with_truth(&SimOptions {
            outlier_fraction: 0.2,
            ..SimOptions::paper(seed)
        });
        let full = run(&ds, &truth, Mode::Full, nominal_calibration(&ds));
        let cases = [
            ("full, zero init", full),
            (
                "full, 20 % outliers",
                run(&dso, &truth, Mode::Full, nominal_calibration(&dso)),
            ),
            (
                "full, 2° + 5 px init",
                run(&ds, &truth, Mode::Full, perturbed(&ds)),
            ),
            (
                "paper, zero init",
                run(&ds, &truth, Mode::Paper, nominal_calibration(&ds)),
            ),
        ];
        for (name, r) in &cases {
            println!(
                "| {seed} | {name} | {:.3} / {:.3} | {:.3} / {:.3} | {}/{CALIB_DIM} | {:.2} | {:.2} |",
                r.map.0, r.map.1, r.ideal.0, r.ideal.1, r.within3, r.worst, r.ms
            );
            if name.starts_with("full") {
                n3 += r.within3;
                n += CALIB_DIM;
            }
        }
        let (w, h) = (ds.info.width, ds.info.height);
        let (p, f) = (&cases[3].1.cal, &cases[0].1.cal);
        paper_maps.push((
            cases[3].1.map,
            (
                map_error(&p.left, &f.left, w, h),
                map_error(&p.right, &f.right, w, h),
            ),
        ));
    }
    println!(
        "\nfull mode: {n3}/{n} seed-parameter pairs with |err|/σ ≤ 3 ({:.1} %)",
        100.0 * n3 as f64 / n as f64
    );
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    let pl: Vec<f64> = paper_maps.iter().map(|x| x.0.0).collect();
    let pr: Vec<f64> = paper_maps.iter().map(|x| x.0.1).collect();
    let fl: Vec<f64> = paper_maps.iter().map(|x| x.1.0).collect();
    println!(
        "paper mode: mean map error vs truth L {:.3} R {:.3} px; vs full mode L {:.3} px (the paper's own SRE2: 0.80 / 1.32 px by this metric)",
        mean(&pl),
        mean(&pr),
        mean(&fl)
    );
    at_truth(1);
}

/// Seed `seed`: the filter from the truth against the batch bound; f × 1.1; χ² tails.
fn at_truth(seed: u64) {
    let (ds, truth) = simulate_with_truth(&SimOptions::paper(seed));
    let prior = PriorSigmas::default();
    let cfg = config(&ds, Mode::Full, &prior);
    let true_poses: Vec<Pose> = truth.camera_poses();
    let nominal = nominal_calibration(&ds);
    for epochs in [92usize, 21] {
        let mut sub = ds.clone();
        sub.epochs.truncate(epochs);
        sub.rows.retain(|r| (r.epoch as usize) < epochs);
        let out = calibrate(&sub, truth.stereo.clone(), cfg.clone(), |_| {});
        let tracks = collect_tracks(&sub);
        let bound = Batch::solve(
            truth.stereo.clone(),
            true_poses[..epochs].to_vec(),
            &tracks,
            0.5,
            &cfg.prior_sigma,
            &nominal,
            0,
            Hold::Nothing,
        );
        let sb = bound.calib_sigma();
        let d = calib_diff(out.estimator.calibration(), &truth.stereo);
        let worst = (0..CALIB_DIM)
            .map(|i| (d[i] / sb[i]).abs())
            .fold(0.0, f64::max);
        let arg = (0..CALIB_DIM)
            .max_by(|&a, &b| (d[a] / sb[a]).abs().total_cmp(&(d[b] / sb[b]).abs()))
            .unwrap_or(0);
        println!(
            "started at the truth, {epochs} epochs: worst |estimate − truth| / σ_BA = {worst:.2} ({})",
            CALIB_NAMES[arg]
        );
    }
    let tracks = collect_tracks(&ds);
    let at = Batch::solve(
        truth.stereo.clone(),
        true_poses.clone(),
        &tracks,
        0.5,
        &cfg.prior_sigma,
        &nominal,
        5,
        Hold::Calibration,
    );
    let mut f11 = truth.stereo.clone();
    for c in [&mut f11.left, &mut f11.right] {
        let mut d = srecal::camera::Intrinsics::zeros();
        d[0] = 0.1 * c.f();
        use srecal::camera::CameraModel;
        c.retract(&d);
    }
    let scaled = Batch::solve(
        f11,
        true_poses.clone(),
        &tracks,
        0.5,
        &cfg.prior_sigma,
        &nominal,
        5,
        Hold::Calibration,
    );
    println!(
        "robust cost with poses re-optimised: truth {:.1}, f × 1.1 {:.1} ({} tracks)",
        at.cost(),
        scaled.cost(),
        tracks.len()
    );
    // χ² of every track at the true poses and calibration, against its own χ²(4m − 3)
    let geo = Geometry::default();
    let (mut n, mut t2, mut t3) = (0usize, 0usize, 0usize);
    for t in &tracks {
        let m = t.obs().len();
        let e0 = t.first_epoch as usize;
        if let Ok((_, c)) = triangulate(&truth.stereo, &true_poses[e0..e0 + m], t.obs(), 0.5, &geo)
        {
            n += 1;
            t2 += (c > chi2::quantile(4 * m - 3, 0.99)) as usize;
            t3 += (c > chi2::quantile(4 * m - 3, 0.999)) as usize;
        }
    }
    println!(
        "χ² at the truth over {n} tracks: beyond the 10⁻² point {:.4}, beyond 10⁻³ {:.5}",
        t2 as f64 / n as f64,
        t3 as f64 / n as f64
    );
    let _ = Vector3::<f64>::zeros();
}
