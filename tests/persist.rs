//! Persistence: exact round trips, refusal of every kind of bad file, and the real
//! `srecal` binary killed (SIGKILL) at random moments and stopped by SIGTERM.

mod common;
use common::TempDir;
use rand::{Rng, SeedableRng, rngs::StdRng};
use srecal::calib::Nominal;
use srecal::calibrator::{Calibrator, DriftConfig};
use srecal::dataset::Dataset;
use srecal::document::{Document, HealthState};
use srecal::estimator::{Estimator, Mode};
use srecal::offline::{PriorSigmas, config, nominal_calibration, run_from, system_inputs};
use srecal::persist::{self, LoadError, Saved};
use srecal::sim::{SimOptions, simulate};
use srecal::system::{ErrorModel, SystemEstimator};
use std::ops::ControlFlow;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn dataset(epochs: usize, points: usize) -> Dataset {
    simulate(&SimOptions {
        epochs,
        points_per_epoch: points,
        ..SimOptions::paper(7)
    })
}

fn nominal(ds: &Dataset) -> (Nominal, Nominal) {
    (ds.info.left, ds.info.right)
}

/// States captured after `at` epochs' documents during a run over `ds`.
fn states_during(ds: &Dataset, at: &[u64]) -> Vec<Saved> {
    let mut out = Vec::new();
    run_from(ds, calibrator(ds), None, |doc, cal| {
        if at.contains(&doc.epoch) {
            out.push(persist::capture(doc, cal.estimator(), cal.system_estimator()).unwrap());
        }
        ControlFlow::Continue(())
    });
    out
}

fn calibrator(ds: &Dataset) -> Calibrator {
    let cfg = config(ds, Mode::Full, &PriorSigmas::default());
    Calibrator::new(
        nominal_calibration(ds),
        cfg,
        system_inputs(ds, ErrorModel::DEFAULT.into()),
        DriftConfig::default(),
    )
}

#[test]
fn save_and_load_round_trip_bit_exact() {
    let ds = dataset(60, 80);
    let dir = TempDir::new("persist", "roundtrip");
    // step 2 still buffering pairs at epoch 12, running at the end
    let states = states_during(&ds, &[12, 59]);
    let sys = |s: &Saved| {
        s.system
            .clone()
            .expect("the dataset has a GPS/INS solution")
    };
    assert!(!sys(&states[0]).pairs.is_empty() && sys(&states[0]).filter.is_none());
    assert!(sys(&states[1]).filter.is_some());
    for s in &states {
        let path = dir.join("state.json");
        persist::save(&path, s).unwrap();
        let back = persist::load(&path, nominal(&ds)).unwrap();
        assert_eq!(&back, s);
        assert_eq!(back.to_json(), s.to_json());
        // and the estimators rebuilt from it give the same state again
        let cfg = config(&ds, Mode::Full, &PriorSigmas::default());
        let est = Estimator::resume(back.stereo_calibration(), cfg, &back.sqrt_information());
        let restored =
            SystemEstimator::restore(Default::default(), back.system.as_ref().unwrap()).unwrap();
        let again = persist::capture(&back.document, &est, Some(&restored)).unwrap();
        assert_eq!(again.stereo, s.stereo);
        assert_eq!(again.system, s.system);
        if let (Some(e), Some(saved)) = (restored.estimate(), back.document.system.as_ref()) {
            // the document's scale sigma adds step 1's share to step 2's own
            let mut doc = e.to_system_doc();
            assert!(saved.sigma.scale >= doc.sigma.scale);
            doc.sigma.scale = saved.sigma.scale;
            assert_eq!(&doc, saved);
        }
        assert!(!dir.join(".state.json.tmp").exists());
    }
}

#[test]
fn a_non_finite_state_is_not_captured() {
    let ds = dataset(8, 60);
    let mut err = None;
    run_from(&ds, calibrator(&ds), None, |doc, cal| {
        let mut d = doc.clone();
        d.left.sigma.k1 = f64::NAN;
        err = persist::capture(&d, cal.estimator(), cal.system_estimator()).err();
        ControlFlow::Break(())
    });
    let err = err.expect("refused");
    assert!(
        err.contains("document has a number that is not finite"),
        "{err}"
    );
}

/// Each bad file with the words its message must contain.
#[test]
fn bad_state_files_are_refused_with_their_reason() {
    let ds = dataset(40, 80);
    let good = states_during(&ds, &[39]).remove(0);
    assert!(good.system.as_ref().unwrap().filter.is_some());
    let text = good.to_json();
    let edit = |f: &dyn Fn(&mut serde_json::Value)| {
        let mut v: serde_json::Value = serde_json::from_str(&text).unwrap();
        f(&mut v);
        v.to_string()
    };
    let cases: Vec<(&str, String, &str)> = vec![
        ("truncated", text[..text.len() / 2].to_string(), "truncated"),
        ("empty", String::new(), "truncated"),
        ("garbage", "\u{1}\u{2}garbage".into(), "corrupt, not JSON"),
        (
            "NaN literal",
            text.replacen("\"t\":", "\"t\":NaN,\"x\":", 1),
            "corrupt, not JSON",
        ),
        (
            "overflow",
            text.replacen("\"t\":", "\"t\":1e999,\"x\":", 1),
            "corrupt, not JSON",
        ),
        (
            "a calibration document",
            good.document.to_json(),
            "not a srecal state file",
        ),
        ("no schema", "{\"epoch\": 3}".into(), "no \"schema\""),
        (
            "future version",
            edit(&|v| v["schema"] = "srecal.state/3".into()),
            "written by a newer srecal (srecal.state/3, crate 0.1.0)",
        ),
        (
            "older version",
            edit(&|v| v["schema"] = "srecal.state/1".into()),
            "written by an older srecal (srecal.state/1)",
        ),
        (
            "pair sensitivity size",
            {
                // a state of step 2 still buffering its pairs (epoch 12)
                let early = states_during(&ds, &[12]).remove(0).to_json();
                let mut v: serde_json::Value = serde_json::from_str(&early).unwrap();
                v["system"]["pairs"][0]["sens"]
                    .as_array_mut()
                    .unwrap()
                    .pop();
                v.to_string()
            },
            "system.pairs[0].sens has 101 numbers, expected 102",
        ),
        (
            "null for a number",
            edit(&|v| v["stereo"]["baseline"][1] = serde_json::Value::Null),
            "incomplete or mistyped",
        ),
        (
            "missing field",
            edit(&|v| {
                v.as_object_mut().unwrap().remove("stereo");
            }),
            "missing field `stereo`",
        ),
        (
            "16 rows",
            edit(&|v| {
                v["stereo"]["sqrt_information"]
                    .as_array_mut()
                    .unwrap()
                    .pop();
            }),
            "has 16 rows, expected 17",
        ),
        (
            "short row",
            edit(&|v| {
                v["stereo"]["sqrt_information"][3]
                    .as_array_mut()
                    .unwrap()
                    .pop();
            }),
            "incomplete or mistyped",
        ),
        (
            "lower triangle",
            edit(&|v| v["stereo"]["sqrt_information"][5][2] = 0.5.into()),
            "not upper triangular (entry 5,2",
        ),
        (
            "zero diagonal",
            edit(&|v| v["stereo"]["sqrt_information"][4][4] = 0.0.into()),
            "diagonal entry 4 is 0",
        ),
        (
            "not a rotation",
            edit(&|v| v["stereo"]["rot_rl"][0][0] = 2.0.into()),
            "stereo.rot_rl is not a rotation",
        ),
        (
            "other nominal",
            edit(&|v| v["stereo"]["left"]["f0"] = 700.0.into()),
            "another camera or dataset",
        ),
        (
            "step-2 factor size",
            edit(&|v| {
                v["system"]["filter"]["r"].as_array_mut().unwrap().pop();
            }),
            "system.filter.r has 402 numbers",
        ),
        (
            "document NaN sigma as null",
            edit(&|v| v["document"]["left"]["sigma"]["f"] = serde_json::Value::Null),
            "incomplete or mistyped",
        ),
        (
            "document epoch",
            edit(&|v| v["document"]["epoch"] = 3.into()),
            "document.epoch 3 differs",
        ),
    ];
    let dir = TempDir::new("persist", "bad");
    let path = dir.join("state.json");
    for (name, body, words) in &cases {
        std::fs::write(&path, body).unwrap();
        let e = persist::load(&path, nominal(&ds)).expect_err(name);
        let msg = e.to_string();
        assert!(msg.contains(words), "{name}: {msg:?} lacks {words:?}");
        assert!(!msg.contains('\n'), "{name}: one line");
    }
    std::fs::remove_file(&path).unwrap();
    assert!(matches!(
        persist::load(&path, nominal(&ds)),
        Err(LoadError::Missing)
    ));
}

fn srecal() -> Command {
    Command::new(env!("CARGO_BIN_EXE_srecal"))
}

fn lines(path: &Path) -> Vec<String> {
    // only complete lines: a killed run may have left half of one
    let text = std::fs::read_to_string(path).unwrap_or_default();
    let complete = match text.rfind('\n') {
        Some(i) => &text[..=i],
        None => "",
    };
    complete.lines().map(String::from).collect()
}

#[test]
fn a_corrupt_state_file_is_reported_and_the_prior_used() {
    let dir = TempDir::new("persist", "cli-fallback");
    dataset(6, 60).write(&dir.join("ds")).unwrap();
    let state = dir.join("state.json");
    let bad = "{\"schema\": \"srecal.state/1\", \"epoch\": ";
    std::fs::write(&state, bad).unwrap();
    let out = srecal()
        .arg("calibrate")
        .arg(dir.join("ds"))
        .arg("--state")
        .arg(&state)
        .arg("--resume")
        .arg("--stream")
        .arg(dir.join("s.jsonl"))
        .stdout(Stdio::null())
        .output()
        .unwrap();
    assert!(out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    let line = err
        .lines()
        .find(|l| l.contains("state.json"))
        .expect("a message about the state");
    assert!(
        line.contains("truncated") && line.contains("starting from the configured prior"),
        "{line}"
    );
    // the refused file is kept, not overwritten by the next save
    assert!(line.contains("state.json.rejected"), "{line}");
    let kept = std::fs::read_to_string(dir.join("state.json.rejected")).unwrap();
    assert_eq!(kept, bad);
    let first = Document::from_json(&lines(&dir.join("s.jsonl"))[0]).unwrap();
    assert_eq!(first.epoch, 0, "from the start, with the prior");
    // the run ends by saving a good state over the bad one
    let ds = Dataset::read(&dir.join("ds")).unwrap();
    assert_eq!(persist::load(&state, nominal(&ds)).unwrap().epoch, 5);
}

/// A state saved for another nominal baseline (step 1's datum) is refused and kept
/// aside like any foreign state: it was resumed, its baseline silently the old one.
#[test]
fn a_state_saved_for_another_baseline_is_refused() {
    let dir = TempDir::new("persist", "cli-baseline");
    let mut ds = dataset(6, 60);
    ds.write(&dir.join("ds")).unwrap();
    let state = dir.join("state.json");
    let run = || {
        srecal()
            .arg("calibrate")
            .arg(dir.join("ds"))
            .args(["--state", state.to_str().unwrap(), "--resume"])
            .stdout(Stdio::null())
            .output()
            .unwrap()
    };
    assert!(run().status.success());
    ds.info.baseline_nominal_m[0] = 0.5;
    ds.write(&dir.join("ds")).unwrap();
    let out = run();
    assert!(out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("stereo.baseline x was saved as 0.65 m, the configuration has 0.5 m")
            && err.contains("state.json.rejected"),
        "{err}"
    );
}

/// The resumed run's first document continues the saved one: the next epoch, and the
/// saved estimate (that epoch has no previous pose in the new window: nothing moves but
/// rounding).
fn check_continues(first: &Document, saved: &Saved) {
    assert_eq!(first.epoch, saved.epoch + 1);
    let d = &saved.document;
    let close = |a: &[f64], b: &[f64]| {
        a.iter()
            .zip(b)
            .all(|(x, y)| (x - y).abs() <= 1e-9 * y.abs())
    };
    let cam = |c: &srecal::document::CameraDoc| {
        let (p, s) = (c.params(), c.sigma.params());
        [
            p.f, p.cx, p.cy, p.k1, p.k2, p.k3, s.f, s.cx, s.cy, s.k1, s.k2, s.k3,
        ]
    };
    assert!(close(&cam(&first.left), &cam(&d.left)), "{first:?}\n{d:?}");
    assert!(close(&cam(&first.right), &cam(&d.right)));
    assert!(close(&first.stereo.baseline_m, &d.stereo.baseline_m));
    assert!(close(
        &first.stereo.rotation_right_to_left.quat_wxyz,
        &d.stereo.rotation_right_to_left.quat_wxyz
    ));
    assert!(close(
        &first.stereo.sigma.rotvec_deg,
        &d.stereo.sigma.rotvec_deg
    ));
    assert_eq!(first.system.is_some(), d.system.is_some());
    if let (Some(a), Some(b)) = (&first.system, &d.system) {
        assert!(close(&a.lever_arm_m, &b.lever_arm_m));
        assert!(close(&[a.scale], &[b.scale]));
    }
}

#[test]
fn sigkill_at_random_moments_leaves_a_valid_state_that_resumes() {
    const KILLS: usize = 50;
    let dir = TempDir::new("persist", "kill");
    let ds = dataset(90, 60);
    ds.write(&dir.join("ds")).unwrap();
    let last_epoch = ds.epochs.last().unwrap().index as u64;
    let state = dir.join("state.json");
    let stream = dir.join("s.jsonl");
    let mut rng = StdRng::seed_from_u64(20161);
    let (mut kills, mut checked, mut completed, mut runs) = (0, 0, 0, 0);
    let mut max_epoch = 0;
    while kills < KILLS {
        runs += 1;
        assert!(runs < 4 * KILLS, "runs keep finishing before the kill");
        let before = persist::load(&state, nominal(&ds)).ok();
        if before.as_ref().is_some_and(|s| s.epoch == last_epoch) {
            std::fs::remove_file(&state).unwrap(); // done: start the chain again
            continue;
        }
        let mut child = srecal()
            .arg("calibrate")
            .arg(dir.join("ds"))
            .args(["--state", state.to_str().unwrap()])
            .args(["--save-every-s", "0", "--resume", "--pace-ms", "1"])
            .args(["--stream", stream.to_str().unwrap()])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        std::thread::sleep(Duration::from_micros(rng.gen_range(0..150_000)));
        match child.try_wait().unwrap() {
            Some(status) => {
                assert!(status.success());
                completed += 1;
            }
            None => {
                child.kill().unwrap(); // SIGKILL
                child.wait().unwrap();
                kills += 1;
            }
        }
        // whatever the moment, the file is a complete state, the last or the one before
        if state.exists() || before.is_some() {
            let now = persist::load(&state, nominal(&ds))
                .unwrap_or_else(|e| panic!("after kill {kills}: {e}"));
            assert!(before.as_ref().is_none_or(|b| now.epoch >= b.epoch));
            max_epoch = max_epoch.max(now.epoch);
        }
        if let (Some(b), Some(first)) = (&before, lines(&stream).first()) {
            check_continues(&Document::from_json(first).unwrap(), b);
            checked += 1;
        }
        let _ = std::fs::remove_file(&stream);
    }
    eprintln!("{kills} kills, {completed} completed runs, {checked} resumes checked");
    assert!(checked >= KILLS / 2, "only {checked} resumes were checked");
    assert!(max_epoch > 20, "the chain of runs made progress");
}

#[test]
fn sigterm_saves_and_exits_cleanly() {
    let dir = TempDir::new("persist", "term");
    let ds = dataset(200, 60);
    ds.write(&dir.join("ds")).unwrap();
    let state = dir.join("state.json");
    let stream = dir.join("s.jsonl");
    let child = srecal()
        .arg("calibrate")
        .arg(dir.join("ds"))
        .args(["--state", state.to_str().unwrap()])
        // no periodic save within the test: what is saved is the shutdown's
        .args(["--save-every-s", "3600", "--pace-ms", "20"])
        .args(["--stream", stream.to_str().unwrap()])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let t0 = Instant::now();
    while lines(&stream).len() < 5 {
        assert!(t0.elapsed() < Duration::from_secs(60), "no progress");
        std::thread::sleep(Duration::from_millis(10));
    }
    assert!(!state.exists());
    let pid = child.id() as libc::pid_t;
    assert_eq!(unsafe { libc::kill(pid, libc::SIGTERM) }, 0);
    let out = child.wait_with_output().unwrap();
    assert!(out.status.success(), "{:?}", out.status);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("stopped by a signal after epoch"), "{err}");
    let saved = persist::load(&state, nominal(&ds)).unwrap();
    let last = lines(&stream).last().cloned().unwrap();
    assert_eq!(saved.document, Document::from_json(&last).unwrap());
    assert!(saved.epoch < 199, "stopped early, at epoch {}", saved.epoch);
}

/// A knock while srecal was down (the right principal point moved +0.3 px, 7σ): the
/// resumed calibration is tested from its first epoch, so the drift shows within a few
/// epochs instead of passing as CALIBRATED through the monitor's 16-epoch warm-up (it
/// alarmed at epoch 216 before); without a knock the resumed run raises nothing.
#[test]
fn a_resumed_calibration_is_tested_for_drift_from_its_first_epoch() {
    for knock in [0.0, 0.3] {
        let ds = simulate(&SimOptions {
            epochs: 240,
            points_per_epoch: 250,
            bump: Some(srecal::sim::Bump {
                epoch: 200,
                right_principal_px: [0.0, knock],
                ..Default::default()
            }),
            ..SimOptions::paper(4)
        });
        let saved = states_during(&ds, &[199]).remove(0);
        let cal = persist::resume_calibrator(
            &saved,
            config(&ds, Mode::Full, &PriorSigmas::default()),
            system_inputs(&ds, ErrorModel::DEFAULT.into()),
            DriftConfig::default(),
        );
        let mut first_alarm = None;
        run_from(&ds, cal, Some(&saved), |doc, _| {
            if first_alarm.is_none() && doc.health.flags.iter().any(|f| f.starts_with("DRIFT_")) {
                first_alarm = Some(doc.epoch);
            }
            ControlFlow::Continue(())
        });
        println!("knock {knock} px: first drift flag at {first_alarm:?}");
        if knock == 0.0 {
            assert_eq!(first_alarm, None);
        } else {
            assert!(first_alarm.is_some_and(|e| e < 208), "{first_alarm:?}");
        }
    }
}

/// A run saved while it re-calibrates after a drift resumes re-calibrating: its drift
/// flag and report stay until the group re-converges, and the report then gets its
/// after-values (a resume forgot the drift: CALIBRATED could return with the flag gone
/// and the report never closed).
#[test]
fn a_run_saved_while_recalibrating_resumes_recalibrating() {
    let ds = simulate(&SimOptions {
        epochs: 260,
        points_per_epoch: 250,
        bump: Some(srecal::sim::Bump {
            epoch: 120,
            rotvec_deg: [0.0, 0.1, 0.0],
            ..Default::default()
        }),
        ..SimOptions::paper(2)
    });
    let mut saved = None;
    run_from(&ds, calibrator(&ds), None, |doc, cal| {
        if doc.health.state == HealthState::Recalibrating {
            saved = Some(persist::capture(doc, cal.estimator(), cal.system_estimator()).unwrap());
            return ControlFlow::Break(());
        }
        ControlFlow::Continue(())
    });
    let saved = saved.expect("the bump is detected and re-calibrated");
    let flags = saved.document.health.flags.clone();
    assert!(flags.iter().any(|f| f.starts_with("DRIFT_")), "{flags:?}");
    let cal = persist::resume_calibrator(
        &saved,
        config(&ds, Mode::Full, &PriorSigmas::default()),
        system_inputs(&ds, ErrorModel::DEFAULT.into()),
        DriftConfig::default(),
    );
    let mut docs = Vec::new();
    run_from(&ds, cal, Some(&saved), |doc, _| {
        docs.push(doc.clone());
        ControlFlow::Continue(())
    });
    let first = &docs[0];
    assert_eq!(
        first.health.state,
        HealthState::Recalibrating,
        "{:?}",
        first.health
    );
    assert!(
        flags
            .iter()
            .all(|f| !f.starts_with("DRIFT_") || first.health.flags.contains(f))
    );
    let closed = docs
        .iter()
        .find(|d| d.drift.as_ref().is_some_and(|r| r.after.is_some()))
        .expect("the drift report is closed once re-converged");
    let report = closed.drift.as_ref().unwrap();
    assert_eq!(
        Some(report.detected_epoch),
        saved.document.drift.as_ref().map(|d| d.detected_epoch)
    );
    assert!(closed.health.state != HealthState::Recalibrating);
    println!(
        "saved at {}, re-converged at {} ({:?})",
        saved.epoch, closed.epoch, closed.health
    );
}
