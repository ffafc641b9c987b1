//! Drift detection and the health state machine on simulated bumps (paper preset, full
//! mode). The figures over more seeds and the 27,000-epoch false-alarm run come from
//! `cargo run --release --example drift`.

use srecal::calibrator::{Calibrator, DriftConfig};
use srecal::document::{Document, HealthState};
use srecal::estimator::Mode;
use srecal::offline::{PriorSigmas, config, nominal_calibration, system_inputs};
use srecal::sim::{Bump, GnssNoise, SimOptions, SimTruth, simulate_with_truth};
use srecal::so3;
use srecal::system::ErrorModel;

fn run(seed: u64, epochs: usize, points: usize, bump: Option<Bump>) -> (Vec<Document>, SimTruth) {
    run_mode(Mode::Full, seed, epochs, points, bump)
}

fn run_mode(
    mode: Mode,
    seed: u64,
    epochs: usize,
    points: usize,
    bump: Option<Bump>,
) -> (Vec<Document>, SimTruth) {
    let o = SimOptions {
        epochs,
        points_per_epoch: points,
        bump,
        gnss_noise: GnssNoise::GaussMarkov { tau_s: 20.0 },
        ..SimOptions::paper(seed)
    };
    let (ds, truth) = simulate_with_truth(&o);
    let mut cal = Calibrator::new(
        nominal_calibration(&ds),
        config(&ds, mode, &PriorSigmas::default()),
        system_inputs(&ds, ErrorModel::DEFAULT.into()),
        DriftConfig::default(),
    );
    let docs = ds
        .epochs
        .iter()
        .map(|e| cal.epoch(e.index, e.t, ds.rows_of(e.index), &[]).0)
        .collect();
    (docs, truth)
}

fn first_with(docs: &[Document], flag: &str) -> Option<usize> {
    docs.iter()
        .position(|d| d.health.flags.iter().any(|f| f == flag))
}

fn any_drift_before(docs: &[Document], k: usize) -> bool {
    docs[..k]
        .iter()
        .any(|d| d.health.flags.iter().any(|f| f.starts_with("DRIFT_")))
}

/// The stereo rotation's error (deg) of a document against a truth rotation.
fn rot_error(d: &Document, truth: &nalgebra::Matrix3<f64>) -> f64 {
    let est = so3::from_rotvec_deg(d.stereo.rotation_right_to_left.rotvec_deg);
    so3::log(&(est.transpose() * truth)).norm().to_degrees()
}

#[test]
fn a_stereo_rotation_bump_is_flagged_reopened_and_reconverges() {
    let at = 150;
    let bump = Bump {
        epoch: at,
        rotvec_deg: [0.0, 0.0, 0.1],
        ..Bump::default()
    };
    let (docs, truth) = run(3, 260, 400, Some(bump));
    assert!(
        !any_drift_before(&docs, at as usize),
        "a false alarm before the bump"
    );
    let k = first_with(&docs, "DRIFT_STEREO").expect("the bump is flagged");
    assert!(k >= at as usize && k < at as usize + 15, "flagged at {k}");
    assert_eq!(docs[k].health.state, HealthState::DriftSuspected);
    let drift = docs[k].drift.as_ref().expect("a drift report");
    assert!(drift.groups.iter().any(|g| g == "DRIFT_STEREO") && drift.after.is_none());
    // the report's before-values are the pre-bump calibration
    let old = truth.stereo.rot_rl;
    let new = truth.bumped.as_ref().unwrap().1.rot_rl;
    let before = so3::from_rotvec_deg(drift.before.stereo.rotation_right_to_left.rotvec_deg);
    assert!(so3::log(&(before.transpose() * old)).norm().to_degrees() < 0.02);
    // re-opened: the next epochs re-calibrate, then CALIBRATED again with the new value
    assert_eq!(docs[k + 1].health.state, HealthState::Recalibrating);
    let back = (k + 1..docs.len())
        .find(|&j| docs[j].health.state == HealthState::Calibrated)
        .expect("re-converged");
    assert!(back < at as usize + 100, "CALIBRATED again at {back}");
    // not before the reset tests can alarm again: a second knock would go unnoticed
    let warmup = 2 * srecal::calibrator::DriftConfig::default().window;
    assert!(
        back > k + warmup,
        "CALIBRATED at {back}, tests reset at {k}"
    );
    let closed = docs[back].drift.as_ref().and_then(|d| d.after.as_ref());
    assert!(closed.is_some(), "the report carries the after-values");
    let end = &docs[at as usize + 100];
    let pre = rot_error(&docs[at as usize - 1], &old);
    let post = rot_error(end, &new);
    let sigma = end
        .stereo
        .sigma
        .rotvec_deg
        .iter()
        .fold(0.0f64, |a, &b| a.max(b));
    assert!(
        post < 3.0 * sigma.max(pre),
        "{post} vs pre {pre}, sigma {sigma}"
    );
    assert!(rot_error(end, &old) > 0.05, "the estimate follows the bump");
}

#[test]
fn a_principal_point_shift_is_flagged_as_intrinsics() {
    let at = 150;
    let bump = Bump {
        epoch: at,
        right_principal_px: [0.0, 1.0],
        ..Bump::default()
    };
    let (docs, truth) = run(4, 230, 400, Some(bump));
    assert!(!any_drift_before(&docs, at as usize));
    let k = first_with(&docs, "DRIFT_INTRINSICS").expect("flagged");
    assert!(k < at as usize + 15, "flagged at {k}");
    let cy = |d: &Document| d.right.cy;
    let new = truth.bumped.as_ref().unwrap().1.right.to_params().cy;
    let end = &docs[at as usize + 60];
    assert!(
        (cy(end) - new).abs() < 3.0 * end.right.sigma.cy.max(0.05),
        "{} vs {new}",
        cy(end)
    );
}

/// A 1 px shift of the right cx is seen first by the stereo group (a rotation about y
/// moves the right image alike); the right intrinsics, significant too, must be re-opened
/// with it, or the rotation absorbs the shift and cx stays wrong (seed 2: 0.57 px after
/// 100 epochs when only the groups past the alarm threshold were re-opened). Once the
/// data tell them apart, the groups that did not move get their information back.
#[test]
fn a_principal_point_shift_reopens_every_suspect_group() {
    let at = 150;
    let bump = Bump {
        epoch: at,
        right_principal_px: [1.0, 0.0],
        ..Bump::default()
    };
    let (docs, truth) = run(2, 251, 850, Some(bump));
    assert!(!any_drift_before(&docs, at as usize));
    let k = first_with(&docs, "DRIFT_INTRINSICS").expect("flagged");
    assert!(k < at as usize + 15, "flagged at {k}");
    assert!(
        docs[k].right.sigma.cx > 5.0 * docs[k - 1].right.sigma.cx,
        "right cx re-opened: σ {} → {}",
        docs[k - 1].right.sigma.cx,
        docs[k].right.sigma.cx
    );
    let new = truth.bumped.as_ref().unwrap().1.right.to_params().cx;
    let end = &docs[at as usize + 100];
    assert!(
        (end.right.cx - new).abs() < 3.0 * end.right.sigma.cx,
        "{} vs {new} ± {}",
        end.right.cx,
        end.right.sigma.cx
    );
    // 30 epochs on, the data tell the right intrinsics from the groups that only moved
    // with them, and those get back what they knew (`srecal::isolation`)
    // (measured: left cx and stereo rotation σ 0.94× their pre-bump values; without it
    // twice as large; right cx σ 0.070 → 0.037 px at the hand-back)
    let (pre, iso) = (&docs[k - 1], &docs[k + 30]);
    let rot = |d: &Document| d.stereo.sigma.rotvec_deg[1];
    assert!(
        iso.left.sigma.cx < 1.1 * pre.left.sigma.cx,
        "left cx σ {}",
        iso.left.sigma.cx
    );
    assert!(rot(iso) < 1.1 * rot(pre), "stereo rotation σ {}", rot(iso));
    let handed = iso.right.sigma.cx / docs[k + 29].right.sigma.cx;
    assert!(handed < 0.7, "right cx σ × {handed} at the hand-back");
    // what moved is not given back, and each camera ends where it now is
    assert!(iso.right.sigma.cx > 1.1 * pre.right.sigma.cx);
    let old = truth.stereo.left.to_params().cx;
    let after = &docs[k + 31];
    assert!((after.right.cx - new).abs() < 3.0 * after.right.sigma.cx);
    assert!((after.left.cx - old).abs() < 3.0 * after.left.sigma.cx);
    // and the hand-back raises no alarm of its own
    assert!(
        docs[k + 1..]
            .iter()
            .all(|d| d.health.state != HealthState::DriftSuspected),
        "detected again"
    );
}

/// Step 1's re-convergence after a stereo bump shows in the poses it finishes with for a
/// while; step 2's jump test must not read it as a knock of the mount (seed 1: a false
/// DRIFT_BORESIGHT at epoch 320 while the test woke a fixed 10 epochs after detection).
#[test]
fn a_stereo_bump_raises_no_boresight_flag() {
    let at = 300;
    let bump = Bump {
        epoch: at,
        rotvec_deg: [0.0, 0.1, 0.0],
        ..Bump::default()
    };
    let (docs, _) = run(1, 340, 850, Some(bump));
    assert!(first_with(&docs, "DRIFT_STEREO").is_some());
    assert_eq!(first_with(&docs, "DRIFT_BORESIGHT"), None);
}

/// Paper mode's sigmas are not consistent enough for the score tests (its nominal runs
/// alarm): drift detection is off there, so a bump raises no DRIFT_* flag.
#[test]
fn paper_mode_raises_no_drift_flags() {
    let bump = Bump {
        epoch: 60,
        rotvec_deg: [0.0, 0.3, 0.0],
        ..Bump::default()
    };
    let (docs, _) = run_mode(Mode::Paper, 3, 90, 400, Some(bump));
    assert!(!any_drift_before(&docs, docs.len()));
}

#[test]
fn a_boresight_bump_is_flagged_by_step_2() {
    let at = 300;
    let bump = Bump {
        epoch: at,
        boresight_rotvec_deg: [0.2, 0.0, 0.0],
        ..Bump::default()
    };
    let (docs, _) = run(5, 330, 250, Some(bump));
    assert!(!any_drift_before(&docs, at as usize));
    let k = first_with(&docs, "DRIFT_BORESIGHT").expect("flagged");
    assert!(k < at as usize + 15, "flagged at {k}");
    assert!(first_with(&docs, "DRIFT_STEREO").is_none());
}

#[test]
fn no_false_alarm_over_a_nominal_drive() {
    let (docs, _) = run(1001, 600, 300, None);
    assert!(!any_drift_before(&docs, docs.len()));
    assert!(
        docs.iter()
            .any(|d| d.health.state == HealthState::Calibrated)
    );
}

/// A 90° corner entered at 1.6 rad/s (epoch ≈ 485 of the preset) puts a kink in the
/// GPS/INS angular rate that the track's interpolation allows for; the bore-sight's jump
/// test must allow for it too. With white GPS/INS errors (and the white model) at 250
/// points per epoch it read the corner as a 0.5° knock on this seed before it did.
#[test]
fn a_sharp_corner_is_not_a_knock() {
    let o = SimOptions {
        epochs: 600,
        points_per_epoch: 250,
        gnss_noise: GnssNoise::White,
        ..SimOptions::paper(1014)
    };
    let (ds, _) = simulate_with_truth(&o);
    let mut cal = Calibrator::new(
        nominal_calibration(&ds),
        config(&ds, Mode::Full, &PriorSigmas::default()),
        system_inputs(&ds, ErrorModel::White.into()),
        DriftConfig::default(),
    );
    let docs: Vec<Document> = ds
        .epochs
        .iter()
        .map(|e| cal.epoch(e.index, e.t, ds.rows_of(e.index), &[]).0)
        .collect();
    assert!(
        !any_drift_before(&docs, docs.len()),
        "{:?}",
        first_with(&docs, "DRIFT_BORESIGHT")
    );
}

/// The hand-back after a stereo bump at epoch 300 (seed 1) raises no alarm of its own. It
/// did while this was built, with the newest pose left where it stood before the
/// hand-back: a third of the next epoch's tracks were gated out, and T = 200 for 6 dof.
#[test]
fn the_hand_back_after_a_bump_raises_no_alarm() {
    let at = 300;
    let bump = Bump {
        epoch: at,
        rotvec_deg: [0.0, 0.1, 0.0],
        ..Bump::default()
    };
    let (docs, _) = run(1, 420, 850, Some(bump));
    let suspected: Vec<usize> = (0..docs.len())
        .filter(|&k| docs[k].health.state == HealthState::DriftSuspected)
        .collect();
    assert_eq!(suspected, [at as usize + 1]);
}

/// Epochs delivered again (a replayed frame, a duplicated message) change nothing: the
/// drift windows and the estimate after each original epoch are those of a clean run
/// (each repeat used to add a statistic of 0 on near-full degrees of freedom).
#[test]
fn repeated_epochs_leave_the_drift_windows_alone() {
    let (ds, _) = simulate_with_truth(&SimOptions {
        epochs: 60,
        points_per_epoch: 250,
        ..SimOptions::paper(2)
    });
    let calibrator = || {
        Calibrator::new(
            nominal_calibration(&ds),
            config(&ds, Mode::Full, &PriorSigmas::default()),
            system_inputs(&ds, ErrorModel::DEFAULT.into()),
            DriftConfig::default(),
        )
    };
    let (mut clean, mut repeated) = (calibrator(), calibrator());
    for e in &ds.epochs {
        let rows = ds.rows_of(e.index);
        let a = clean.epoch(e.index, e.t, rows, &[]).0;
        let mut b = repeated.epoch(e.index, e.t, rows, &[]).0;
        if e.index >= 20 && e.index % 5 == 0 {
            for _ in 0..3 {
                repeated.epoch(e.index, e.t, rows, &[]);
            }
            b = repeated.epoch(e.index, e.t, rows, &[]).0;
        }
        for (x, y) in clean.stats.iter().zip(&repeated.stats) {
            assert_eq!((x.sum, x.sum_dof), (y.sum, y.sum_dof), "epoch {}", e.index);
        }
        assert_eq!(a.left, b.left, "epoch {}", e.index);
    }
}
