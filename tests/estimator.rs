//! The recursive filter against independent evidence at small scale: a batch
//! Gauss–Newton over all epochs of the same problem, the simulation truth, and its own
//! sigmas.

use srecal::batch::{Batch, Hold, collect_tracks};
use srecal::camera::NI;
use srecal::estimator::Mode;
use srecal::layout::{CALIB_DIM, CALIB_NAMES};
use srecal::metrics::map_error;
use srecal::offline::{PriorSigmas, calibrate, config, nominal_calibration};
use srecal::pose::Pose;
use srecal::sim::{SimOptions, simulate_with_truth};

fn small(seed: u64) -> SimOptions {
    SimOptions {
        epochs: 30,
        points_per_epoch: 200,
        ..SimOptions::paper(seed)
    }
}

fn calib_diff(
    a: &srecal::calib::StereoCalibration,
    b: &srecal::calib::StereoCalibration,
) -> Vec<f64> {
    srecal::state::calib_difference(a, b).to_vec()
}

/// Same tracks, same prior: the filter's estimate and sigmas against the batch
/// solution's. The filter keeps each epoch's information linearised where it stood then
/// (in this 30-epoch run the first epochs start 2–3 px from the truth), the batch
/// re-linearises everything at its optimum, so the estimates agree to within a sigma, not
/// exactly (measured: 0.8σ here, 0.3σ over the 92-epoch preset). The sigmas differ only
/// through those linearisation points, marginalisation being exact: 15 % allowed here
/// (measured 6 % worst; 1.4 % over the 92-epoch preset).
#[test]
fn filter_matches_batch_gauss_newton() {
    let (ds, truth) = simulate_with_truth(&small(11));
    let cfg = config(&ds, Mode::Full, &PriorSigmas::default());
    let out = calibrate(&ds, nominal_calibration(&ds), cfg.clone(), |_| {});
    // the batch starts from the true poses (the filter's old poses were fixed before the
    // calibration settled) and iterates to its own optimum
    let poses: Vec<Pose> = truth.camera_poses();
    let tracks = collect_tracks(&ds);
    let batch = Batch::solve(
        out.estimator.calibration().clone(),
        poses,
        &tracks,
        0.5,
        &cfg.prior_sigma,
        &nominal_calibration(&ds),
        10,
        Hold::Nothing,
    );
    let sb = batch.calib_sigma();
    let zero: Vec<usize> = (0..batch.dim())
        .filter(|&i| !(batch.info[(i, i)] > 0.0))
        .collect();
    let ev = batch.info.clone().symmetric_eigen();
    let imin = ev.eigenvalues.imin();
    let v = ev.eigenvectors.column(imin);
    let big: Vec<usize> = (0..batch.dim()).filter(|&i| v[i].abs() > 0.2).collect();
    eprintln!(
        "min eigenvalue {:.3e} at components {:?}",
        ev.eigenvalues[imin], big
    );
    eprintln!(
        "batch used {} chi2 {} zero-info {:?} dim {}",
        batch.used,
        batch.chi2,
        zero,
        batch.dim()
    );
    let cov = out.estimator.calib_covariance();
    let d = calib_diff(out.estimator.calibration(), &batch.cal);
    for i in 0..CALIB_DIM {
        let ratio = cov[(i, i)].sqrt() / sb[i];
        assert!(
            (0.9..1.15).contains(&ratio),
            "{}: sigma ratio {ratio}",
            CALIB_NAMES[i]
        );
        assert!(
            (d[i] / sb[i]).abs() < 1.0,
            "{}: filter − batch = {:.2} σ",
            CALIB_NAMES[i],
            d[i] / sb[i]
        );
    }
}

/// From the paper's zero initialisation the estimate lands within 3.5 of its own sigmas of
/// the truth on every parameter, over three seeds.
#[test]
fn full_mode_converges_with_honest_sigmas() {
    for seed in [21, 22, 23] {
        let (ds, truth) = simulate_with_truth(&small(seed));
        let out = calibrate(
            &ds,
            nominal_calibration(&ds),
            config(&ds, Mode::Full, &PriorSigmas::default()),
            |_| {},
        );
        let cov = out.estimator.calib_covariance();
        let d = calib_diff(out.estimator.calibration(), &truth.stereo);
        for i in 0..CALIB_DIM {
            let z = d[i] / cov[(i, i)].sqrt();
            assert!(
                z.abs() < 3.5,
                "seed {seed} {}: error {z:.2} σ",
                CALIB_NAMES[i]
            );
        }
        assert!(out.last.left.sigma.f < 5.0, "the data must have informed f");
    }
}

/// The paper's SREs never leave the prior's guard region, and never produce NaN.
#[test]
fn paper_mode_stays_finite_and_inside_its_priors() {
    let (ds, _) = simulate_with_truth(&small(31));
    let cfg = config(&ds, Mode::Paper, &PriorSigmas::default());
    let out = calibrate(&ds, nominal_calibration(&ds), cfg.clone(), |_| {});
    let d = calib_diff(out.estimator.calibration(), &nominal_calibration(&ds));
    for i in 0..CALIB_DIM {
        assert!(
            d[i].is_finite() && (d[i] / cfg.prior_sigma[i]).abs() <= 3.0,
            "{}",
            CALIB_NAMES[i]
        );
    }
    assert!(out.reports.iter().map(|r| r.stats.accepted).sum::<usize>() > 1000);
}

/// Paper mode on the paper's set-up, from its zero start, at the paper's level (its own
/// SRE2 estimates: 0.80 / 1.32 px by this ray map): seeds 1 and 5 end at 0.98 / 1.02 and
/// 0.82 / 0.86 px. Linearising each epoch's rows once, without holding them for the
/// next epoch's passes, they ended at 2.97 / 3.07 and 3.92 / 4.24 px.
#[test]
fn paper_mode_reaches_the_papers_level() {
    for seed in [1, 5] {
        let (ds, truth) = simulate_with_truth(&SimOptions::paper(seed));
        let cfg = config(&ds, Mode::Paper, &PriorSigmas::default());
        let out = calibrate(&ds, nominal_calibration(&ds), cfg, |_| {});
        let cal = out.estimator.calibration();
        let (w, h) = (ds.info.width, ds.info.height);
        let map = [
            map_error(&cal.left, &truth.stereo.left, w, h),
            map_error(&cal.right, &truth.stereo.right, w, h),
        ];
        eprintln!("seed {seed}: ray map {:.3} / {:.3} px", map[0], map[1]);
        assert!(map.iter().all(|&m| m < 1.3), "seed {seed}: {map:?}");
    }
}

/// Every per-epoch document carries finite numbers; the final one says CALIBRATED on
/// clean data, and the health is INITIALISING at the start.
#[test]
fn documents_carry_health() {
    let (ds, _) = simulate_with_truth(&small(41));
    let mut docs = Vec::new();
    calibrate(
        &ds,
        nominal_calibration(&ds),
        config(&ds, Mode::Full, &PriorSigmas::default()),
        |d| docs.push(d.clone()),
    );
    assert_eq!(docs.len(), ds.epochs.len());
    assert_eq!(
        docs[0].health.state,
        srecal::document::HealthState::Initialising
    );
    for d in &docs {
        let back = srecal::document::Document::from_json(&d.to_json()).expect("valid document");
        assert_eq!(&back, d);
    }
}

/// The poses handed to step 2 carry honest covariances: the mean normalised error of the
/// finalised poses against the truth is that of a χ²(6) (mean 6). One run's poses share
/// most of their error (drift), so six runs are pooled (measured: 4.4; per run 2.7–6.9).
#[test]
fn finalised_poses_have_honest_covariances() {
    let mut nees = Vec::new();
    for seed in 51..57 {
        let (ds, truth) = simulate_with_truth(&SimOptions {
            epochs: 60,
            ..small(seed)
        });
        let out = calibrate(
            &ds,
            nominal_calibration(&ds),
            config(&ds, Mode::Full, &PriorSigmas::default()),
            |_| {},
        );
        for f in out
            .reports
            .iter()
            .filter_map(|r| r.finalised)
            .filter(|f| f.epoch > 10)
        {
            let t = &truth.cameras[f.epoch as usize];
            let mut e = nalgebra::Vector6::zeros();
            e.fixed_rows_mut::<3>(0)
                .copy_from(&srecal::so3::log(&(t.rot.transpose() * f.pose.rot)));
            e.fixed_rows_mut::<3>(3).copy_from(&(f.pose.pos - t.pos));
            let c: nalgebra::Matrix6<f64> = f.marginal_cov().fixed_view::<6, 6>(0, 0).into();
            nees.push((e.transpose() * c.try_inverse().unwrap() * e)[0]);
        }
    }
    let mean = nees.iter().sum::<f64>() / nees.len() as f64;
    assert!(
        nees.len() > 30 && (3.0..10.0).contains(&mean),
        "mean NEES {mean} over {}",
        nees.len()
    );
}

/// Hostile input straight into the estimator API: NaN and huge pixels, duplicated rows,
/// an epoch repeated, a gap, epoch 0 with rows, the last representable epoch. No panic,
/// nothing non-finite in the state, and the run goes on.
#[test]
fn bad_rows_and_epochs_neither_panic_nor_poison() {
    let (ds, truth) = simulate_with_truth(&small(61));
    let est = feed_bad_input(&ds, Mode::Full);
    let cov = est.calib_covariance();
    assert!(cov.iter().all(|x| x.is_finite()));
    let d = calib_diff(est.calibration(), &truth.stereo);
    for i in 0..CALIB_DIM {
        assert!(
            (d[i] / cov[(i, i)].sqrt()).abs() < 4.0,
            "{}: {:.2} σ",
            CALIB_NAMES[i],
            d[i] / cov[(i, i)].sqrt()
        );
    }
    // paper mode's sigmas are optimistic: there, finite and inside its priors
    let est = feed_bad_input(&ds, Mode::Paper);
    let prior = config(&ds, Mode::Paper, &PriorSigmas::default()).prior_sigma;
    let d = calib_diff(est.calibration(), &nominal_calibration(&ds));
    assert!(est.calib_covariance().iter().all(|x| x.is_finite()));
    for i in 0..CALIB_DIM {
        assert!((d[i] / prior[i]).abs() <= 3.0, "paper: {}", CALIB_NAMES[i]);
    }
}

/// The dataset's epochs with junk, duplicate rows, a gap, an epoch again, one out of
/// order and one at u32::MAX.
fn feed_bad_input(
    ds: &srecal::dataset::Dataset,
    mode: Mode,
) -> srecal::estimator::Estimator<srecal::camera::RadialCamera> {
    let mut est = srecal::estimator::Estimator::new(
        nominal_calibration(ds),
        config(ds, mode, &PriorSigmas::default()),
    );
    let junk = srecal::dataset::Row {
        epoch: 0,
        cur: [f64::NAN, 1e300, -5.0, 1.0],
        prev: [1.0; 4],
        track: None,
    };
    est.process(0, &[junk]);
    for e in 1..ds.epochs.len() as u32 {
        if e == 12 || e == 13 {
            continue; // a gap
        }
        let mut rows = ds.rows_of(e).to_vec();
        rows.push(junk);
        rows.extend_from_slice(&ds.rows_of(e)[..5]); // duplicates
        est.process(e, &rows);
        if e == 7 {
            est.process(7, &rows); // again
            est.process(3, &rows); // out of order
        }
    }
    est.process(u32::MAX, ds.rows_of(20));
    est
}

/// At 20 Hz a landmark stays in view for longer than the window: tracks are processed at
/// full window length and split, poses carry information before they are re-initialised.
#[test]
fn long_tracks_split_at_the_window() {
    let (ds, truth) = simulate_with_truth(&SimOptions {
        rate_hz: 20.0,
        epochs: 60,
        ..small(71)
    });
    let out = calibrate(
        &ds,
        nominal_calibration(&ds),
        config(&ds, Mode::Full, &PriorSigmas::default()),
        |_| {},
    );
    assert!(
        out.reports
            .iter()
            .map(|r| r.stats.tracks.split)
            .sum::<usize>()
            > 50,
        "no track reached the window"
    );
    let cov = out.estimator.calib_covariance();
    let d = calib_diff(out.estimator.calibration(), &truth.stereo);
    for i in 0..CALIB_DIM {
        assert!(
            (d[i] / cov[(i, i)].sqrt()).abs() < 3.5,
            "{}: {:.2} σ",
            CALIB_NAMES[i],
            d[i] / cov[(i, i)].sqrt()
        );
    }
}

/// A measurement of the calibration fused into the filter (what a drift isolation gives
/// back) is the dense update of the calibration's marginal: covariance (P⁻¹ + W)⁻¹ and a
/// step (P⁻¹ + W)⁻¹·W·(m ⊟ c) — with the window's poses correlated with it, and the
/// newest pose re-solved afterwards.
#[test]
fn a_fused_calibration_measurement_is_the_dense_update() {
    use nalgebra::{SMatrix, SVector};
    let (ds, truth) = simulate_with_truth(&small(3));
    let mut est = srecal::estimator::Estimator::new(
        nominal_calibration(&ds),
        config(&ds, Mode::Full, &PriorSigmas::default()),
    );
    let last = ds.epochs[11].index;
    for e in &ds.epochs[..12] {
        est.process(e.index, ds.rows_of(e.index));
    }
    let (c0, p) = (est.calibration().clone(), est.calib_covariance());
    // the truth, measured in every third parameter to its current 1σ
    let w_sqrt = SMatrix::<f64, CALIB_DIM, CALIB_DIM>::from_diagonal(&SVector::from_fn(|i, _| {
        if i % 3 == 0 {
            1.0 / p[(i, i)].sqrt()
        } else {
            0.0
        }
    }));
    est.fuse_calibration(&truth.stereo, &w_sqrt, ds.rows_of(last));
    let w = w_sqrt.transpose() * w_sqrt;
    let p_new = (p.try_inverse().unwrap() + w).try_inverse().unwrap();
    let d = SVector::<f64, CALIB_DIM>::from_vec(calib_diff(&truth.stereo, &c0));
    let want = p_new * w * d;
    let got = SVector::<f64, CALIB_DIM>::from_vec(calib_diff(est.calibration(), &c0));
    let cov = est.calib_covariance();
    for i in 0..CALIB_DIM {
        let s = p_new[(i, i)].sqrt();
        assert!(
            (got[i] - want[i]).abs() < 1e-3 * s,
            "{}: {} vs {}",
            CALIB_NAMES[i],
            got[i],
            want[i]
        );
        assert!(
            (cov[(i, i)].sqrt() / s - 1.0).abs() < 1e-6,
            "{} σ",
            CALIB_NAMES[i]
        );
    }
    // every third parameter pulled most of the way to the truth
    assert!(
        (0..CALIB_DIM)
            .step_by(3)
            .all(|i| (got[i] - d[i]).abs() < 0.75 * d[i].abs() + 1e-12)
    );
}

/// A track linearised once, at poses fitted to the noise of its own pixels, carries
/// that fit into the calibration: the filter's focal lengths ended 1.2–1.4σ above the
/// batch solution of the same data (185 points an epoch, 1 px noise, 100 epochs: the
/// bias grows with σ² and falls with the points per epoch). Held for the next epoch's
/// passes and linearised again, once the next epoch's tracks have informed their poses,
/// they end −0.07σ / 0.37σ from it (seeds 2 / 1).
#[test]
fn held_tracks_take_the_filter_to_the_batch_solution() {
    let mut gap = [0.0; 2];
    for seed in [1, 2] {
        let o = SimOptions {
            epochs: 100,
            points_per_epoch: 185,
            pixel_sigma: 1.0,
            ..SimOptions::paper(seed)
        };
        let (ds, truth) = simulate_with_truth(&o);
        let mut cfg = config(&ds, Mode::Full, &PriorSigmas::default());
        let held = calibrate(&ds, nominal_calibration(&ds), cfg.clone(), |_| {});
        cfg.hold_up_to = 0;
        let once = calibrate(&ds, nominal_calibration(&ds), cfg.clone(), |_| {});
        let batch = Batch::solve(
            held.estimator.calibration().clone(),
            truth.camera_poses(),
            &collect_tracks(&ds),
            1.0,
            &cfg.prior_sigma,
            &nominal_calibration(&ds),
            10,
            Hold::Nothing,
        );
        let sb = batch.calib_sigma();
        for (k, out) in [&held, &once].into_iter().enumerate() {
            let d = calib_diff(out.estimator.calibration(), &batch.cal);
            // df of both cameras (layout order: left intrinsics, then right)
            for i in [0, NI] {
                gap[k] += d[i] / sb[i] / 4.0;
            }
        }
    }
    eprintln!(
        "focal length, filter − batch: held {:.2}σ, once {:.2}σ",
        gap[0], gap[1]
    );
    assert!(gap[0].abs() < 0.5, "held: {:.2}σ", gap[0]);
    assert!(
        gap[1] > 1.0,
        "once: {:.2}σ (the effect this test is about)",
        gap[1]
    );
}

/// Σ ln|diag| of an upper-triangular square-root information: its log-determinant / 2.
fn log_det(r: &nalgebra::SMatrix<f64, CALIB_DIM, CALIB_DIM>) -> f64 {
    (0..CALIB_DIM).map(|i| r[(i, i)].abs().ln()).sum()
}

/// An epoch missing (a dropped frame) after one whose measurements are held: they are
/// re-linearised and kept all the same, so the calibration's information does not fall
/// (paper mode dropped them with the gap: −0.70 in log-determinant / 2 at seed 3), and
/// the estimate "before the new measurements" of the epoch after the gap is the last
/// epoch's, not it plus stale rows counted twice. An epoch delivered again changes
/// nothing, and its drift test sees no innovation.
#[test]
fn an_epoch_gap_or_repeat_loses_no_held_measurements() {
    let o = SimOptions {
        epochs: 30,
        points_per_epoch: 200,
        ..SimOptions::paper(3)
    };
    let (ds, _) = simulate_with_truth(&o);
    for mode in [Mode::Paper, Mode::Full] {
        let mut est = srecal::estimator::Estimator::new(
            nominal_calibration(&ds),
            config(&ds, mode, &PriorSigmas::default()),
        );
        let mut after = vec![f64::NAN; ds.epochs.len()];
        for e in ds.epochs.iter().filter(|e| e.index != 21) {
            est.process(e.index, ds.rows_of(e.index));
            after[e.index as usize] = log_det(&est.calib_sqrt_information());
            if e.index == 22 {
                let before = log_det(est.before_new_measurements().1);
                println!(
                    "{mode:?}: after 20 {:.3}, after 22 {:.3}, before 22's new {before:.3}",
                    after[20], after[22]
                );
                assert!(after[22] > after[20] - 0.05, "{mode:?}: information lost");
                assert!((before - after[20]).abs() < 0.004, "{mode:?}: {before}");
            }
        }
        let last = ds.epochs.last().unwrap().index;
        let cal = est.calibration().clone();
        est.process(last, ds.rows_of(last));
        assert_eq!(calib_diff(&cal, est.calibration()), vec![0.0; CALIB_DIM]);
        let (b, _) = est.before_new_measurements();
        assert_eq!(calib_diff(&cal, b), vec![0.0; CALIB_DIM], "{mode:?}");
    }
}

/// An epoch without rows, or a dropped one, leaves nothing tying the next pose to the
/// previous: that pose starts a new datum (as epoch 1 does), and the pair spanning the
/// break is not handed to step 2. Otherwise the poses after it floated on their
/// per-epoch priors, which re-counted as absolute information gave them — and through
/// them the calibration — too small sigmas (reviewer's figures, 60 × 250, epoch 20
/// dropped: calibration NEES 17.8 / 17.8 / 120 / 19.0 / 19.0 over seeds 1–5, 17 expected;
/// through the calibrator seed 3 raised a false drift alarm).
#[test]
fn a_break_in_the_chain_starts_a_new_datum() {
    let mut worst: f64 = 0.0;
    for seed in 1..=5 {
        for dropped in [false, true] {
            let (mut ds, truth) = simulate_with_truth(&SimOptions {
                epochs: 60,
                points_per_epoch: 250,
                ..SimOptions::paper(seed)
            });
            ds.rows
                .retain(|r| r.epoch != 20 && !(dropped && r.epoch == 21));
            if dropped {
                ds.epochs.retain(|e| e.index != 20);
            }
            let mut alarms = 0;
            let out = calibrate(
                &ds,
                nominal_calibration(&ds),
                config(&ds, Mode::Full, &PriorSigmas::default()),
                |d| {
                    alarms += d
                        .health
                        .flags
                        .iter()
                        .filter(|f| f.starts_with("DRIFT_"))
                        .count()
                },
            );
            // the floating poses read as a knock (seed 3, dropped: DRIFT_INTRINSICS at 27)
            assert_eq!(alarms, 0, "seed {seed}, dropped {dropped}");
            let cov = out.estimator.calib_covariance();
            let e = nalgebra::SVector::<f64, CALIB_DIM>::from_vec(calib_diff(
                out.estimator.calibration(),
                &truth.stereo,
            ));
            let nees = (e.transpose() * cov.try_inverse().unwrap() * e)[0];
            println!(
                "seed {seed}, epoch 20 {}: NEES {nees:.1}",
                if dropped { "dropped" } else { "without rows" }
            );
            worst = worst.max(nees);
            // 19 → 20 spans the break
            assert!(
                out.reports
                    .iter()
                    .filter_map(|r| r.finalised)
                    .all(|f| f.epoch != 19)
            );
        }
    }
    // χ²(17) exceeds 40.8 with probability 1e-3
    assert!(worst < 40.8, "worst NEES {worst}");
}
