//! The calibrator with a live step 2 (the GPS/INS solution handed over with each epoch,
//! as the daemon's synchroniser does) against the same run with the recorded track.

use srecal::calibrator::{Calibrator, DriftConfig};
use srecal::dataset::GpsIns;
use srecal::estimator::Mode;
use srecal::offline::{PriorSigmas, config, nominal_calibration, system_inputs};
use srecal::sim::{SimOptions, simulate_with_truth};
use srecal::system::{ErrorModel, SystemConfig};

/// Linear interpolation of the recorded solution to `t` (the heading unwrapped).
fn at(records: &[GpsIns], t: f64) -> Option<GpsIns> {
    let i = records.partition_point(|g| g.t <= t);
    let (a, b) = (records.get(i.checked_sub(1)?)?, records.get(i)?);
    let u = (t - a.t) / (b.t - a.t);
    let lerp = |x: f64, y: f64| x + u * (y - x);
    let dh = (b.heading_deg - a.heading_deg + 540.0).rem_euclid(360.0) - 180.0;
    Some(GpsIns {
        t,
        lat_deg: lerp(a.lat_deg, b.lat_deg),
        lon_deg: lerp(a.lon_deg, b.lon_deg),
        h_m: lerp(a.h_m, b.h_m),
        roll_deg: lerp(a.roll_deg, b.roll_deg),
        pitch_deg: lerp(a.pitch_deg, b.pitch_deg),
        heading_deg: a.heading_deg + u * dh,
        sd: a.sd,
    })
}

#[test]
fn live_step_2_matches_the_recorded_track() {
    // white GPS/INS errors, modelled as such: what is compared is the two ways of feeding
    // step 2. The 5 mm beside 3σ below is step 1's scale error, which step 2 takes as
    // exact (README, "Step 2 through the whole chain")
    let o = SimOptions {
        epochs: 300,
        points_per_epoch: 250,
        gnss_noise: srecal::sim::GnssNoise::White,
        ..SimOptions::paper(2)
    };
    let (ds, truth) = simulate_with_truth(&o);
    let cfg = config(&ds, Mode::Full, &PriorSigmas::default());
    let mut recorded = Calibrator::new(
        nominal_calibration(&ds),
        cfg.clone(),
        system_inputs(&ds, ErrorModel::White.into()),
        DriftConfig::default(),
    );
    // live twice: as recorded, and with every time stretched × 2.5 (3 Hz exposures, or
    // 7.5 Hz dropping frames: 0.33 s between the solutions at consecutive epochs, which
    // are the synchroniser's and need no interpolation across that interval)
    let live = || {
        Calibrator::new(
            nominal_calibration(&ds),
            cfg.clone(),
            None,
            DriftConfig::default(),
        )
        .with_live_step2(SystemConfig {
            error_model: ErrorModel::White,
            ..SystemConfig::default()
        })
    };
    let mut live = [(live(), 1.0), (live(), 2.5)];
    let (mut a, mut b) = (None, [None, None]);
    for e in &ds.epochs {
        let rows = ds.rows_of(e.index);
        a = Some(recorded.epoch(e.index, e.t, rows, &[]).0);
        for ((cal, stretch), b) in live.iter_mut().zip(&mut b) {
            let nav = at(&ds.gpsins, e.t).map(|g| GpsIns {
                t: g.t * *stretch,
                ..g
            });
            *b = Some(
                cal.epoch_with_nav(e.index, e.t * *stretch, rows, &[], nav)
                    .0,
            );
        }
    }
    let a = a.unwrap().system.unwrap();
    for b in b {
        live_matches_recorded(&a, &b.unwrap().system.expect("live step 2 runs"), &truth);
    }
}

fn live_matches_recorded(
    a: &srecal::document::SystemDoc,
    b: &srecal::document::SystemDoc,
    truth: &srecal::sim::SimTruth,
) {
    let la = truth.system.lever_arm;
    for i in 0..2 {
        // horizontal lever arm: both near the truth, and near each other
        let (ea, eb) = (a.lever_arm_m[i] - la[i], b.lever_arm_m[i] - la[i]);
        println!(
            "lever arm {i}: recorded {ea:+.4} ± {:.4} m, live {eb:+.4} ± {:.4} m",
            a.sigma.lever_arm_m[i], b.sigma.lever_arm_m[i]
        );
        assert!(
            eb.abs() < 3.0 * b.sigma.lever_arm_m[i] + 0.005,
            "axis {i}: {eb}"
        );
        assert!((ea - eb).abs() < 0.01, "axis {i}: recorded {ea}, live {eb}");
    }
    assert!(
        (a.scale - b.scale).abs() < 2e-3,
        "{} vs {}",
        a.scale,
        b.scale
    );
}

/// Step 2 configured for Gauss–Markov GPS/INS errors (the default) but given white ones
/// of the same size: the increments are far noisier than the model allows, the gate
/// refuses most epochs, and the few that pass are a biased selection. That must show as
/// `OUTLIERS_HIGH`, never as `CALIBRATED`; with the matching (white) model the same run
/// raises no such flag.
#[test]
fn a_gps_ins_error_model_that_does_not_fit_is_flagged() {
    use srecal::document::HealthState;
    use srecal::sim::GnssNoise;
    let o = SimOptions {
        epochs: 150,
        points_per_epoch: 250,
        gnss_noise: GnssNoise::White,
        ..SimOptions::paper(3)
    };
    let (ds, _) = simulate_with_truth(&o);
    let cfg = config(&ds, Mode::Full, &PriorSigmas::default());
    let run = |model: ErrorModel| {
        let mut cal = Calibrator::new(
            nominal_calibration(&ds),
            cfg.clone(),
            system_inputs(&ds, model.into()),
            DriftConfig::default(),
        );
        let mut flagged = 0;
        for e in &ds.epochs {
            let doc = cal.epoch(e.index, e.t, ds.rows_of(e.index), &[]).0;
            if doc.health.flags.iter().any(|f| f == "OUTLIERS_HIGH") {
                flagged += 1;
                assert_ne!(
                    doc.health.state,
                    HealthState::Calibrated,
                    "epoch {}",
                    e.index
                );
            }
        }
        let e = cal.system_estimator().unwrap().estimate().unwrap();
        (flagged, e.epochs_rejected, e.epochs_used)
    };
    let (flagged, rejected, used) = run(ErrorModel::DEFAULT);
    println!(
        "Gauss–Markov model, white errors: {flagged} epochs flagged, {rejected} pairs refused, {used} used"
    );
    assert!(rejected > used, "{rejected} refused, {used} used");
    assert!(flagged > 50, "{flagged}");
    let (flagged, rejected, used) = run(ErrorModel::White);
    println!(
        "white model, white errors: {flagged} epochs flagged, {rejected} pairs refused, {used} used"
    );
    assert_eq!(flagged, 0);
    assert!(rejected * 100 < used, "{rejected} refused, {used} used");
}

/// Step 2 through the whole chain where step 1's calibration is weakest (250 points per
/// epoch, 600 epochs, seed 3: its focal length ends ≈ 1 px = 4σ high). That error
/// stretches every increment alike; counted as fresh noise per increment it put the
/// lever arm x 29σ and the scale 3.5σ off. With step 1's calibration error carried as
/// one shared error (consider columns) they are within 3.3σ and 2.3σ.
#[test]
fn step_1_calibration_error_enters_step_2_sigmas() {
    use srecal::sim::GnssNoise;
    let o = SimOptions {
        epochs: 600,
        points_per_epoch: 250,
        gnss_noise: GnssNoise::GaussMarkov { tau_s: 20.0 },
        ..SimOptions::paper(3)
    };
    let (ds, truth) = simulate_with_truth(&o);
    let mut cal = Calibrator::new(
        nominal_calibration(&ds),
        config(&ds, Mode::Full, &PriorSigmas::default()),
        system_inputs(&ds, ErrorModel::DEFAULT.into()),
        DriftConfig::default(),
    );
    let mut last = None;
    for e in &ds.epochs {
        last = Some(cal.epoch(e.index, e.t, ds.rows_of(e.index), &[]).0);
    }
    let sys = last.unwrap().system.expect("step 2 ran");
    let z_lever_x = (sys.lever_arm_m[0] - truth.system.lever_arm.x) / sys.sigma.lever_arm_m[0];
    let z_scale = (sys.scale - truth.system.scale) / sys.sigma.scale;
    println!("lever arm x {z_lever_x:+.2}σ, scale {z_scale:+.2}σ");
    assert!(z_lever_x.abs() < 4.0, "lever arm x {z_lever_x}σ");
    assert!(z_scale.abs() < 3.0, "scale {z_scale}σ");
}

/// OUTLIERS_HIGH says the recent pairs were mostly refused: once no pair has come for a
/// while (the GPS/INS log ended), it is dropped rather than kept to the end of the run.
#[test]
fn outliers_high_ends_when_the_pairs_do() {
    let o = SimOptions {
        epochs: 300,
        points_per_epoch: 250,
        gnss_noise: srecal::sim::GnssNoise::White,
        ..SimOptions::paper(3)
    };
    let (mut ds, _) = simulate_with_truth(&o);
    let t_end = ds.epochs[150].t;
    ds.gpsins.retain(|g| g.t <= t_end);
    let mut cal = Calibrator::new(
        nominal_calibration(&ds),
        config(&ds, Mode::Full, &PriorSigmas::default()),
        system_inputs(&ds, ErrorModel::DEFAULT.into()), // Gauss–Markov: does not fit
        DriftConfig::default(),
    );
    let flagged: Vec<bool> = ds
        .epochs
        .iter()
        .map(|e| {
            let doc = cal.epoch(e.index, e.t, ds.rows_of(e.index), &[]).0;
            doc.health.flags.iter().any(|f| f == "OUTLIERS_HIGH")
        })
        .collect();
    assert!(
        flagged[..150].iter().any(|&f| f),
        "raised while the pairs came"
    );
    assert!(!flagged[299], "still raised 150 epochs after the last pair");
}

/// A live run restarted (the daemon resumes its state): step 2 goes on from the saved
/// lever arm, bore-sight and scale in the new run's frames (its n frame is the new
/// first fix's, step 1's n' the new datum) instead of starting afresh — which held
/// CALIBRATED back until the next turns and lost the saved step 2 at the first save.
#[test]
fn a_restarted_live_step_2_continues_its_calibration() {
    let o = SimOptions {
        epochs: 300,
        points_per_epoch: 250,
        ..SimOptions::paper(3)
    };
    let (ds, _) = simulate_with_truth(&o);
    let cfg = config(&ds, Mode::Full, &PriorSigmas::default());
    let live = || {
        Calibrator::new(
            nominal_calibration(&ds),
            cfg.clone(),
            None,
            DriftConfig::default(),
        )
        .with_live_step2(SystemConfig::default())
    };
    let feed = |cal: &mut Calibrator, e: &srecal::dataset::Epoch| {
        let nav = at(&ds.gpsins, e.t);
        cal.epoch_with_nav(e.index, e.t, ds.rows_of(e.index), &[], nav)
            .0
    };
    // the first run, saved after epoch 200 (the daemon saves after an epoch)
    let mut first = live();
    let (mut saved, mut at_save) = (None, None);
    for e in ds.epochs.iter().filter(|e| e.index <= 200) {
        let d = feed(&mut first, e);
        if e.index == 200 {
            let s = srecal::persist::capture(&d, first.estimator(), first.system_estimator());
            (saved, at_save) = (Some(s.unwrap()), d.system);
        }
    }
    let (saved, at_save) = (saved.unwrap(), at_save.expect("step 2 ran by epoch 200"));
    let mut resumed =
        srecal::persist::resume_calibrator(&saved, cfg.clone(), None, DriftConfig::default())
            .with_live_step2(SystemConfig::default())
            .continuing_live_step2(saved.system.as_ref().unwrap());
    let mut docs = Vec::new();
    for e in ds.epochs.iter().filter(|e| e.index > 200) {
        docs.push(feed(&mut resumed, e));
    }
    // at once: no re-initialisation from turns
    let early = docs[5]
        .system
        .as_ref()
        .expect("step 2 goes on after the restart");
    for i in 0..3 {
        let d = (early.lever_arm_m[i] - at_save.lever_arm_m[i]).abs();
        assert!(
            d < 0.5 * at_save.sigma.lever_arm_m[i] + 1e-3,
            "lever arm {i}: moved {d}"
        );
    }
    assert!((early.scale - at_save.scale).abs() < at_save.sigma.scale);
    // and it ends where the uninterrupted run does, within its sigmas
    let mut whole = live();
    let whole_end = ds.epochs.iter().map(|e| feed(&mut whole, e)).last();
    let whole_end = whole_end.unwrap().system.unwrap();
    let end = docs.last().unwrap().system.clone().unwrap();
    for i in 0..3 {
        let d = (end.lever_arm_m[i] - whole_end.lever_arm_m[i]).abs();
        assert!(
            d < end.sigma.lever_arm_m[i],
            "lever arm {i}: {d} from the run without restart"
        );
    }
    assert!((end.scale - whole_end.scale).abs() < end.sigma.scale);
}
