//! Calibration from rendered images (src/imaging.rs): a short run of the paper's
//! simulation through the renderer, the front end and the calibrator.

use srecal::document::{Document, HealthState};
use srecal::estimator::Mode;
use srecal::imaging::demo;
use srecal::metrics::{ideal_map_error, map_error};
use srecal::offline::nominal_calibration;

#[test]
fn images_move_the_calibration_toward_the_truth() {
    let epochs = 15;
    let d = demo(1, epochs, Mode::Full, false, false).unwrap();
    let ds = &d.dataset;
    assert_eq!(d.run.docs.len(), epochs);
    assert_eq!(d.run.stats.len(), epochs);

    // every document is valid: it round-trips through the reader (schema, finite
    // numbers), is of its epoch and not a fault
    for (k, doc) in d.run.docs.iter().enumerate() {
        assert_eq!(doc.epoch, k as u64);
        let back = Document::from_json(&doc.to_json()).unwrap();
        assert_eq!(&back, doc);
        assert_ne!(doc.health.state, HealthState::Fault, "epoch {k}");
    }

    // the front end delivers rows from the second epoch on, few of them wrong
    assert_eq!(d.run.stats[0].rows, 0);
    // (a frame where nearly every track is lost happens: the front end restarts)
    let fed = d.run.stats[1..].iter().filter(|s| s.rows >= 20).count();
    assert!(2 * fed >= epochs - 1, "{:?}", d.run.stats);
    let rows: usize = d.run.stats.iter().map(|s| s.rows).sum();
    assert!(rows >= 20 * (epochs - 1), "{rows} rows");
    let [bad, _] = d.outlier_counts();
    assert!(
        (bad as f64) < 0.15 * rows as f64,
        "{bad} outliers of {rows}"
    );

    // the map error falls substantially from the nominal start
    let truth = ds
        .truth
        .as_ref()
        .unwrap()
        .stereo_calibration(ds.info.left, ds.info.right);
    let nominal = nominal_calibration(ds);
    let (w, h) = (ds.info.width, ds.info.height);
    let start = [
        map_error(&nominal.left, &truth.left, w, h),
        map_error(&nominal.right, &truth.right, w, h),
    ];
    let start_ideal = [
        ideal_map_error(&nominal.left, &truth.left, w, h),
        ideal_map_error(&nominal.right, &truth.right, w, h),
    ];
    let e = d.map_errors().unwrap();
    eprintln!(
        "map error nominal ray {start:?} ideal {start_ideal:?} → ray {:.3}/{:.3} ideal {:.3}/{:.3}; rows {rows}, outliers {bad}; {:.1} s",
        e[0], e[1], e[2], e[3], d.seconds
    );
    for i in 0..2 {
        // the ray map carries the focal length, weakly observed over a short run
        assert!(
            e[i] < 0.7 * start[i],
            "side {i}: ray {} from {}",
            e[i],
            start[i]
        );
        let (ei, si) = (e[2 + i], start_ideal[i]);
        assert!(ei < 0.25 * si, "side {i}: ideal-point {ei} from {si}");
    }
}

/// The front end as the live pipeline's feature stage: the synthetic cameras' textured
/// moving pattern (a plane at one disparity) through capture, pairing and the front end
/// (no GPS/INS: no motion) gives rows.
#[test]
fn front_end_feeds_the_live_pipeline() {
    use srecal::capture::synthetic::{self, Pacing, PairOptions, SyntheticConfig};
    use srecal::imaging::FrontEndFeatures;
    use srecal::pipeline::{GnssInput, Inputs, NullSink, Pipeline, Settings, TimeSource};
    use std::sync::Arc;
    use std::sync::atomic::{AtomicU64, Ordering};

    let (left, right) = synthetic::pair(
        SyntheticConfig {
            width: 640,
            height: 480,
            fps: 10.0,
            pacing: Pacing::RealTime,
            start_ns: None,
            ..SyntheticConfig::default()
        },
        PairOptions {
            disparity_px: 8,
            ..PairOptions::default()
        },
    )
    .unwrap();
    let cfg = srecal::config::Config::default();
    let calibrator = srecal::daemon::calibrator(&cfg, None);
    let rows = Arc::new(AtomicU64::new(0));
    let features = FrontEndFeatures::new(calibrator.estimator().calibration().clone(), None)
        .with_counter(rows.clone());
    let p = Pipeline::start(
        Inputs {
            left: Box::new(left),
            right: Box::new(right),
            gnss: GnssInput::None,
            features: Box::new(features),
            calibrator,
            sink: Box::new(NullSink),
            persistence: None,
            nav_tap: None,
        },
        Settings {
            time: TimeSource::Recorded,
            expect_gnss: false,
            frame_size: (640, 480),
            pair_tolerance_ns: 2_000_000,
            ..Settings::default()
        },
    );
    std::thread::sleep(std::time::Duration::from_millis(2500));
    p.stop();
    let summary = p.join();
    let n = rows.load(Ordering::Relaxed);
    eprintln!("{summary}\nrows {n}");
    assert!(summary.epochs >= 5, "{summary}");
    assert!(
        n >= 50 * (summary.epochs - 1),
        "{n} rows over {} epochs",
        summary.epochs
    );
}

/// Seed 4 of the rendered replica drives through a nearly featureless stretch (epochs
/// 63–68: 8–27 rows, one epoch with no measurement); the poses there rest on a handful of
/// points, and step 2's jump test, whose scale is learnt from ordinary epochs, read them
/// as a knock of the mount (a false DRIFT_BORESIGHT at epoch 73) until it was made to
/// skip pairs around LOW_FEATURES epochs. The whole replica is also held to the front-end
/// issue's bounds: ≤ 2 % wrong rows (measured 0.93 %; 4.27 % by the exact-ray test, see
/// `imaging::is_outlier_within`) and the step-1 map error within 2 × 0.2 px.
#[test]
fn a_featureless_stretch_raises_no_drift_flag() {
    let d = demo(4, 92, Mode::Full, false, false).expect("image run");
    assert!(
        d.run
            .docs
            .iter()
            .any(|doc| doc.health.flags.iter().any(|f| f == "LOW_FEATURES"))
    );
    let drift: Vec<(u64, &String)> = d
        .run
        .docs
        .iter()
        .flat_map(|doc| doc.health.flags.iter().map(move |f| (doc.epoch, f)))
        .filter(|(_, f)| f.starts_with("DRIFT_"))
        .collect();
    assert!(drift.is_empty(), "{drift:?}");

    let rows: usize = d.run.stats.iter().map(|s| s.rows).sum();
    let [strict, wrong] = d.outlier_counts();
    let e = d.map_errors().unwrap();
    eprintln!("rows {rows}, outliers {strict} (exact ray), {wrong} (±0.5 px); map errors {e:.3?}");
    assert!(50 * wrong <= rows, "{wrong} wrong rows of {rows}");
    assert!(e[2] <= 0.4 && e[3] <= 0.4, "ideal-point map errors {e:.3?}");
}

/// The truth test behind the outlier rates: a row made of the true projections of one
/// surface point passes both forms; the same row with one pixel 3 px off fails both.
#[test]
fn the_outlier_test_tells_a_wrong_pixel() {
    use srecal::dataset::Row;
    use srecal::imaging::{is_outlier, is_outlier_within};
    use srecal::render::{RenderOptions, Renderer, Side};
    use srecal::sim::{SimOptions, simulate_with_truth};
    let (_, truth) = simulate_with_truth(&SimOptions {
        epochs: 3,
        ..SimOptions::paper(1)
    });
    let r = Renderer::new(&truth, RenderOptions::default());
    let mut checked = 0;
    for v in (40..440).step_by(40) {
        for u in (40..600).step_by(40) {
            let px = [u as f64 + 0.3, v as f64 + 0.7];
            let Some(x) = r.surface_point(1, Side::Left, px) else {
                continue;
            };
            let (Some(pr), Some(cl), Some(cr)) = (
                r.project(1, Side::Right, &x),
                r.project(2, Side::Left, &x),
                r.project(2, Side::Right, &x),
            ) else {
                continue;
            };
            let row = Row {
                epoch: 2,
                cur: [cl[0], cl[1], cr[0], cr[1]],
                prev: [px[0], px[1], pr[0], pr[1]],
                track: None,
            };
            assert!(!is_outlier(&r, &row), "{row:?}");
            assert!(!is_outlier_within(&r, &row, 0.5), "{row:?}");
            let mut wrong = row;
            wrong.cur[2] += 3.0;
            assert!(is_outlier(&r, &wrong), "{wrong:?}");
            assert!(is_outlier_within(&r, &wrong, 0.5), "{wrong:?}");
            checked += 1;
        }
    }
    assert!(checked > 50, "{checked} points visible in all four views");
}
