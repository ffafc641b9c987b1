//! The dataset folder and the calibration document: round trips and every rejection.

use srecal::calib::{Nominal, paper_truth};
use srecal::camera::{CameraModel, RadialParams};
use srecal::dataset::{Dataset, DatasetInfo, Epoch, GpsIns, Row, Skipped, SystemNominal};
use srecal::document::*;
use srecal::so3;
use std::path::PathBuf;

/// A fresh, empty folder per test (tests run in parallel).
fn fresh_dir(name: &str) -> PathBuf {
    let dir =
        std::env::temp_dir().join(format!("srecal-test-dataset-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

const TOML: &str = "description = \"unit test\"\n\
    [camera]\nwidth = 640\nheight = 480\nf0 = 686.2\ncx0 = 319.5\ncy0 = 239.5\npixel_sigma = 0.5\n\
    [stereo]\nbaseline_nominal_m = 0.65\n";
const EPOCHS: &str = "epoch,t\n0,0.0\n1,0.1\n2,0.2\n";
const TRACKS: &str = "epoch,ul,vl,ur,vr,ul_prev,vl_prev,ur_prev,vr_prev\n\
    1,10,20,5,20,11,21,6,21\n\
    2,12,22,7,22,10,20,5,20\n";

/// A folder holding the valid base files with some replaced (`Some`) or removed (`None`).
fn folder(name: &str, changes: &[(&str, Option<&str>)]) -> PathBuf {
    let dir = fresh_dir(name);
    for (file, text) in [
        ("dataset.toml", TOML),
        ("epochs.csv", EPOCHS),
        ("tracks.csv", TRACKS),
    ] {
        std::fs::write(dir.join(file), text).unwrap();
    }
    for (file, text) in changes {
        match text {
            Some(t) => std::fs::write(dir.join(file), t).unwrap(),
            None => std::fs::remove_file(dir.join(file)).unwrap(),
        }
    }
    dir
}

fn read(name: &str, changes: &[(&str, Option<&str>)]) -> Dataset {
    let dir = folder(name, changes);
    let d = Dataset::read(&dir).unwrap_or_else(|e| panic!("{e}"));
    std::fs::remove_dir_all(dir).unwrap();
    d
}

fn error(name: &str, changes: &[(&str, Option<&str>)]) -> String {
    let dir = folder(name, changes);
    let message = match Dataset::read(&dir) {
        Ok(_) => panic!("{name}: expected an error"),
        Err(e) => e.to_string(),
    };
    std::fs::remove_dir_all(dir).unwrap();
    message
}

fn assert_contains(message: &str, parts: &[&str]) {
    for p in parts {
        assert!(message.contains(p), "{message:?} lacks {p:?}");
    }
}

fn document(system: bool) -> Document {
    let truth = paper_truth(Nominal {
        f0: 686.2,
        cx0: 319.5,
        cy0: 239.5,
    });
    let sigma = RadialParams {
        f: 0.4,
        cx: 0.1,
        cy: 0.1,
        k1: 3e-9,
        k2: 5e-14,
        k3: 2e-19,
    };
    Document {
        drift: None,
        schema: SCHEMA.to_string(),
        t: 123.4,
        epoch: 91,
        left: CameraDoc::new(&truth.left.to_params(), &sigma),
        right: CameraDoc::new(&truth.right.to_params(), &sigma),
        stereo: StereoDoc {
            baseline_m: truth.baseline.into(),
            rotation_right_to_left: RotationDoc::from_matrix(&truth.rot_rl),
            sigma: StereoSigma {
                baseline_m: [0.0, 0.001, 0.001],
                rotvec_deg: [0.005, 0.005, 0.002],
            },
        },
        system: system.then(|| SystemDoc {
            lever_arm_m: [-0.06, 0.325, -0.05],
            scale: 0.983,
            rotation_camera_to_body: RotationDoc::from_matrix(&so3::from_rotvec_deg([
                90.0, 0.4, 89.0,
            ])),
            sigma: SystemSigma {
                lever_arm_m: [0.01; 3],
                scale: 0.001,
                rotvec_deg: [0.02; 3],
            },
        }),
        health: HealthDoc {
            state: HealthState::DriftSuspected,
            flags: vec!["LOW_EXCITATION".into()],
        },
    }
}

fn dataset() -> Dataset {
    let row = |epoch, x: f64, track| Row {
        epoch,
        cur: [x, 0.1 + 0.2, x / 3.0, 479.0],
        prev: [x + 1e-9, 1.0 / 7.0, 5e-324, -0.0],
        track,
    };
    Dataset {
        info: DatasetInfo {
            width: 640,
            height: 480,
            left: Nominal {
                f0: 686.2,
                cx0: 319.5,
                cy0: 239.5,
            },
            right: Nominal {
                f0: 690.1,
                cx0: 321.25,
                cy0: 238.0,
            },
            pixel_sigma: 0.3,
            baseline_nominal_m: [0.65, 0.001, -1e-17],
            system: Some(SystemNominal {
                lever_arm_nominal_m: Some([-0.06, 0.325, -0.05]),
                rotvec_camera_to_body_nominal_deg: None,
                lever_arm_sigma_m: Some([0.1, 0.1, 0.2]),
                rotvec_camera_to_body_sigma_deg: None,
            }),
            description: "a \"quoted\"\nline, ünïcode".into(),
        },
        epochs: (0..4)
            .map(|i| Epoch {
                index: i,
                t: 1e9 + i as f64 / 3.0,
            })
            .collect(),
        rows: vec![
            row(1, 10.5, Some(7)),
            row(1, 300.25, Some(8)),
            row(3, 1.0 / 3.0, Some(u64::MAX)),
        ],
        gpsins: (0..3)
            .map(|i| GpsIns {
                t: 1e9 - 0.5 + i as f64 * 0.01,
                lat_deg: 52.123456789012345,
                lon_deg: -13.4 + i as f64 * 1e-7,
                h_m: 48.3,
                roll_deg: 0.1,
                pitch_deg: -0.2,
                heading_deg: 359.99999999,
                sd: Some([0.02, 0.02, 0.05, 0.01, 0.01, 0.1 + i as f64]),
            })
            .collect(),
        truth: Some(document(true)),
        skipped: Skipped::default(),
    }
}

// ---------------------------------------------------------------- dataset round trips

#[test]
fn write_then_read_is_exact() {
    let dir = fresh_dir("round-trip");
    let d = dataset();
    d.write(&dir).unwrap();
    let back = Dataset::read(&dir).unwrap();
    assert_eq!(back, d);
    assert_eq!(back.rows_of(1).len(), 2);
    assert_eq!(back.rows_of(3)[0].track, Some(u64::MAX));
    assert!(
        back.rows_of(2).is_empty() && back.rows_of(0).is_empty() && back.rows_of(99).is_empty()
    );
    let names: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert!(
        names.iter().all(|n| !n.to_string_lossy().ends_with(".tmp")),
        "{names:?}"
    );
    std::fs::remove_dir_all(dir).unwrap();
}

#[test]
fn optional_parts_round_trip_and_stale_files_are_removed() {
    let dir = fresh_dir("round-trip-optional");
    dataset().write(&dir).unwrap();
    let mut d = dataset();
    d.info.system = None;
    d.info.description.clear();
    d.truth = None;
    d.gpsins.clear();
    d.rows[1].track = None; // one row without an id: no track column at all
    d.write(&dir).unwrap();
    assert!(!dir.join("gpsins.csv").exists() && !dir.join("truth.json").exists());
    let tracks = std::fs::read_to_string(dir.join("tracks.csv")).unwrap();
    assert!(
        tracks.starts_with("epoch,ul,vl,ur,vr,ul_prev,vl_prev,ur_prev,vr_prev\n"),
        "{tracks}"
    );
    for r in &mut d.rows {
        r.track = None;
    }
    assert_eq!(Dataset::read(&dir).unwrap(), d);

    // gpsins without sd columns when one row lacks them
    d.gpsins = dataset().gpsins;
    d.gpsins[0].sd = None;
    d.write(&dir).unwrap();
    for g in &mut d.gpsins {
        g.sd = None;
    }
    assert_eq!(Dataset::read(&dir).unwrap(), d);
    std::fs::remove_dir_all(dir).unwrap();
}

#[test]
fn toml_variants() {
    let toml = "[camera]\nwidth = 640\nheight = 480\nf0 = 686\ncx0 = 319.5\ncy0 = 239\npixel_sigma = 1\n\
        [left]\ncx0 = 300.0\n[right]\nf0 = 700.5\n\
        [stereo]\nbaseline_nominal_m = [0.65, 0.01, 0]\n\
        [prior]\nanything = [1, 2]\n";
    let d = read("toml-variants", &[("dataset.toml", Some(toml))]);
    assert_eq!(
        d.info.left,
        Nominal {
            f0: 686.0,
            cx0: 300.0,
            cy0: 239.0
        }
    );
    assert_eq!(
        d.info.right,
        Nominal {
            f0: 700.5,
            cx0: 319.5,
            cy0: 239.0
        }
    );
    assert_eq!(d.info.baseline_nominal_m, [0.65, 0.01, 0.0]);
    assert_eq!(d.info.system, None);
    assert_eq!(d.info.description, "");

    let d = read("toml-scalar-baseline", &[]);
    assert_eq!(d.info.baseline_nominal_m, [0.65, 0.0, 0.0]);
    assert_eq!(d.info.description, "unit test");
}

#[test]
fn csv_tolerates_whitespace_crlf_blank_lines_and_header_only() {
    let epochs = "\r\n epoch , t \r\n0, 0.0\r\n\r\n1 ,0.1\r\n  \r\n2,0.2\r\n  ";
    let tracks =
        "epoch,ul,vl,ur,vr,ul_prev,vl_prev,ur_prev,vr_prev,track\r\n2, 1,2,3,4,5,6,7,8 , 5\r\n\r\n";
    let d = read(
        "crlf",
        &[("epochs.csv", Some(epochs)), ("tracks.csv", Some(tracks))],
    );
    assert_eq!(d.epochs.len(), 3);
    assert_eq!(
        d.rows,
        vec![Row {
            epoch: 2,
            cur: [1.0, 2.0, 3.0, 4.0],
            prev: [5.0, 6.0, 7.0, 8.0],
            track: Some(5)
        }]
    );

    let d = read(
        "header-only",
        &[(
            "tracks.csv",
            Some("epoch,ul,vl,ur,vr,ul_prev,vl_prev,ur_prev,vr_prev\n"),
        )],
    );
    assert!(d.rows.is_empty());
    assert_eq!(d.skipped, Skipped::default());
    assert!(d.gpsins.is_empty() && d.truth.is_none());
}

#[test]
fn unusable_rows_are_skipped_and_counted_and_the_rest_sorted() {
    let tracks = "epoch,ul,vl,ur,vr,ul_prev,vl_prev,ur_prev,vr_prev,track\n\
        2,1,1,1,1,1,1,1,1,1\n\
        1,NaN,1,1,1,1,1,1,1,2\n\
        1,1,1,1,1,1,1,1,inf,3\n\
        1,2,2,2,2,2,2,2,2,\n\
        0,1,1,1,1,1,1,1,1,4\n\
        5,1,1,1,1,1,1,1,1,5\n\
        7,1,1,1,1,1,1,1,1,6\n\
        2,3,3,3,3,3,3,3,3,7\n";
    let epochs = "epoch,t\n0,0\n1,1\n2,2\n5,5\n";
    let d = read(
        "skipped",
        &[("tracks.csv", Some(tracks)), ("epochs.csv", Some(epochs))],
    );
    // epoch 0 has no predecessor, 5 lacks epoch 4, 7 is unknown
    assert_eq!(
        d.skipped,
        Skipped {
            nonfinite: 2,
            unknown_epoch: 3
        }
    );
    let order: Vec<_> = d.rows.iter().map(|r| (r.epoch, r.track)).collect();
    assert_eq!(order, vec![(1, None), (2, Some(1)), (2, Some(7))]);
}

// ---------------------------------------------------------------- dataset errors

const TRACKS_HEADER: &str = "epoch,ul,vl,ur,vr,ul_prev,vl_prev,ur_prev,vr_prev\n";
const GPS_HEADER: &str = "t,lat_deg,lon_deg,h_m,roll_deg,pitch_deg,heading_deg\n";

#[test]
fn missing_and_empty_files() {
    assert_contains(
        &error("no-toml", &[("dataset.toml", None)]),
        &["dataset.toml", "missing"],
    );
    assert_contains(
        &error("no-epochs", &[("epochs.csv", None)]),
        &["epochs.csv", "missing"],
    );
    assert_contains(
        &error("no-tracks", &[("tracks.csv", None)]),
        &["tracks.csv", "missing"],
    );
    assert_contains(
        &error("zero-byte-tracks", &[("tracks.csv", Some(""))]),
        &["tracks.csv: empty file"],
    );
    assert_contains(
        &error("blank-epochs", &[("epochs.csv", Some(" \n\r\n"))]),
        &["epochs.csv: empty file"],
    );
    assert_contains(
        &error("zero-byte-gps", &[("gpsins.csv", Some(""))]),
        &["gpsins.csv: empty file"],
    );
}

#[test]
fn wrong_or_missing_headers() {
    let m = error(
        "tracks-header",
        &[(
            "tracks.csv",
            Some("\nepoch,ul,vl,ur,vr,ul_prev,vl_prev,ur_prev\n"),
        )],
    );
    assert_contains(&m, &["tracks.csv line 2: expected the header", "track"]);
    let m = error(
        "epochs-no-header",
        &[("epochs.csv", Some("0,0.0\n1,0.1\n"))],
    );
    assert_contains(
        &m,
        &["epochs.csv line 1: expected the header \"epoch,t\", found \"0,0.0\""],
    );
    let m = error("gps-header", &[("gpsins.csv", Some("t,lat,lon,h\n"))]);
    assert_contains(&m, &["gpsins.csv line 1: expected the header"]);
    let m = error(
        "gps-partial-sd",
        &[(
            "gpsins.csv",
            Some("t,lat_deg,lon_deg,h_m,roll_deg,pitch_deg,heading_deg,sd_n_m\n"),
        )],
    );
    assert_contains(&m, &["gpsins.csv line 1"]);
}

#[test]
fn bad_fields_name_line_and_column() {
    let tracks = format!("{TRACKS_HEADER}1,1,1,1,1,1,1,1,1\n\n1,1,1,abc,1,1,1,1,1\n");
    let m = error("tracks-abc", &[("tracks.csv", Some(&tracks))]);
    assert_eq!(
        m,
        "tracks.csv line 4, column 4 (ur): expected a number, found \"abc\""
    );

    let tracks = format!("{TRACKS_HEADER}-1,1,1,1,1,1,1,1,1\n");
    let m = error("tracks-negative-epoch", &[("tracks.csv", Some(&tracks))]);
    assert_contains(&m, &["tracks.csv line 2, column 1 (epoch)", "\"-1\""]);

    let tracks = "epoch,ul,vl,ur,vr,ul_prev,vl_prev,ur_prev,vr_prev,track\n1,1,1,1,1,1,1,1,1,x7\n";
    let m = error("tracks-bad-id", &[("tracks.csv", Some(tracks))]);
    assert_contains(&m, &["tracks.csv line 2, column 10 (track)", "\"x7\""]);

    let m = error(
        "epochs-nan",
        &[("epochs.csv", Some("epoch,t\n0,0\n1,NaN\n"))],
    );
    assert_contains(
        &m,
        &["epochs.csv line 3, column 2 (t): expected a finite number"],
    );

    let m = error(
        "epochs-order",
        &[("epochs.csv", Some("epoch,t\n0,0\n2,1\n2,2\n"))],
    );
    assert_contains(
        &m,
        &["epochs.csv line 4, column 1 (epoch)", "strictly increasing"],
    );

    let gps = format!("{GPS_HEADER}0,52,13,40,0,0,0\n0.1,52,13,40,-inf,0,0\n");
    let m = error("gps-inf", &[("gpsins.csv", Some(&gps))]);
    assert_contains(
        &m,
        &["gpsins.csv line 3, column 5 (roll_deg): expected a finite number"],
    );
}

/// Values that parse but cannot be: each names its line, column and range.
#[test]
fn implausible_values_name_line_and_column() {
    let cases: [(&str, String, &str); 7] = [
        (
            "epochs.csv",
            "epoch,t\n0,1000\n1,900\n".into(),
            "epochs.csv line 3, column 2 (t): t 900 after t 1000 of epoch 0: exposure times must increase",
        ),
        (
            "epochs.csv",
            "epoch,t\n0,0\n1,2e10\n".into(),
            "epochs.csv line 3, column 2 (t): expected a time in seconds in [0, 10000000000], found 20000000000",
        ),
        (
            "epochs.csv",
            "epoch,t\n".into(),
            "epochs.csv: no epochs: the file has its header only",
        ),
        (
            "gpsins.csv",
            format!("{GPS_HEADER}0,95,13,40,0,0,0\n"),
            "gpsins.csv line 2, column 2 (lat_deg): expected a latitude in [-90, 90], found 95",
        ),
        (
            "gpsins.csv",
            format!("{GPS_HEADER}0,52,13,40,0,91,0\n"),
            "gpsins.csv line 2, column 6 (pitch_deg): expected a pitch (deg) in [-90, 90]",
        ),
        (
            "gpsins.csv",
            format!("{GPS_HEADER},sd_n_m,sd_e_m,sd_d_m,sd_roll_deg,sd_pitch_deg,sd_heading_deg\n0,52,13,40,0,0,0,0.02,0.02,-1,0.1,0.1,0.1\n")
                .replacen("\n,", ",", 1),
            "gpsins.csv line 2, column 10 (sd_d_m): expected a standard deviation in [0, 1000000], found -1",
        ),
        (
            "tracks.csv",
            format!("{TRACKS_HEADER}7,1,1,1,1,1,1,1,1\n1,NaN,1,1,1,1,1,1,1\n"),
            "tracks.csv: none of its 2 rows is usable: 1 with a pixel that is not a finite number, 1 for an epoch",
        ),
    ];
    for (i, (file, text, want)) in cases.iter().enumerate() {
        let m = error(&format!("implausible-{i}"), &[(file, Some(text))]);
        assert_contains(&m, &[want]);
    }
}

#[test]
fn wrong_field_counts() {
    let truncated = format!("{TRACKS_HEADER}1,1,1,1,1,1,1,1,1\n2,1,1,1,1,1");
    let m = error("truncated", &[("tracks.csv", Some(&truncated))]);
    assert_contains(
        &m,
        &["tracks.csv line 3, column 7 (vl_prev): missing", "6 of 9"],
    );

    let long = format!("{TRACKS_HEADER}1,1,1,1,1,1,1,1,1,1\n");
    assert_contains(
        &error("too-long", &[("tracks.csv", Some(&long))]),
        &["tracks.csv line 2: expected 9 fields, found 10"],
    );

    let m = error("epochs-short", &[("epochs.csv", Some("epoch,t\n0,0\n1\n"))]);
    assert_contains(&m, &["epochs.csv line 3, column 2 (t): missing"]);

    // cut inside the last field: "0.25" → "0.2" would read as a valid number
    for (name, text) in [
        ("cut-epochs", "epoch,t\n0,0\n1,0.2"),
        ("cut-header", "epoch,t"),
    ] {
        let m = error(name, &[("epochs.csv", Some(text))]);
        let line = text.split('\n').count();
        assert_contains(
            &m,
            &[&format!(
                "epochs.csv line {line}: the last line has no line end"
            )],
        );
    }
}

#[test]
fn bad_toml_names_the_key_and_range() {
    let with = |from: &str, to: &str| TOML.replace(from, to);
    let cases = [
        (
            with("f0 = 686.2", "f0 = -1"),
            "dataset.toml: [camera] f0: expected a finite number > 0, found -1",
        ),
        (
            with("pixel_sigma = 0.5", "pixel_sigma = 0"),
            "[camera] pixel_sigma: expected a finite number > 0",
        ),
        (
            with("pixel_sigma = 0.5", "pixel_sigma = nan"),
            "[camera] pixel_sigma: expected a finite number > 0",
        ),
        (
            with("pixel_sigma = 0.5", "pixel_sigma = inf"),
            "[camera] pixel_sigma: expected a finite number > 0",
        ),
        (
            with("width = 640", "width = 0"),
            "[camera] width: expected an integer in [16, 16384], found 0",
        ),
        (
            with("width = 640", "width = 4000000000"),
            "[camera] width: expected an integer in [16, 16384], found 4000000000",
        ),
        (
            with("cx0 = 319.5", "cx0 = 700"),
            "left principal point (700, 239.5) is outside the 640×480 image",
        ),
        (
            with("baseline_nominal_m = 0.65", "baseline_nominal_m = -0.65"),
            "baseline x -0.65 m: expected (0, 5]",
        ),
        (
            format!("{TOML}unknown_key = 1\n"),
            "[stereo] unknown_key: unknown key; expected one of baseline_nominal_m",
        ),
        (
            format!("{TOML}[system]\nlever_arm_sigma = [0.1, 0.1, 0.1]\n"),
            "[system] lever_arm_sigma: unknown key",
        ),
        (
            with("height = 480", "height = 480.5"),
            "[camera] height: expected an integer",
        ),
        (with("width = 640\n", ""), "[camera] width: missing"),
        (
            with("cx0 = 319.5", "cx0 = \"centre\""),
            "[camera] cx0: expected a finite number",
        ),
        (
            with(
                "baseline_nominal_m = 0.65",
                "baseline_nominal_m = [0.65, 0]",
            ),
            "[stereo] baseline_nominal_m: expected an array of 3",
        ),
        (
            with("[stereo]\nbaseline_nominal_m = 0.65\n", ""),
            "dataset.toml: missing table [stereo]",
        ),
        (
            format!("{TOML}[left]\nf0 = 0\n"),
            "[left] f0: expected a finite number > 0, found 0",
        ),
        (
            format!("{TOML}[system]\nlever_arm_sigma_m = [0.1, -0.1, 0.1]\n"),
            "[system] lever_arm_sigma_m: expected an array of 3 finite numbers > 0",
        ),
        (
            // "surveyed, hold it" would be infinite information
            format!("{TOML}[system]\nrotvec_camera_to_body_sigma_deg = [0, 0, 0]\n"),
            "[system] rotvec_camera_to_body_sigma_deg: expected an array of 3 finite numbers > 0",
        ),
        (
            with("description = \"unit test\"", "description = 3"),
            "dataset.toml: description: expected a string",
        ),
        (with("f0 = 686.2", "f0 = = 686.2"), "dataset.toml line 5: "),
    ];
    for (i, (toml, expected)) in cases.iter().enumerate() {
        assert_contains(
            &error(&format!("toml-{i}"), &[("dataset.toml", Some(toml))]),
            &[expected],
        );
    }
}

#[test]
fn bad_truth_is_an_error() {
    let foreign = document(false)
        .to_json()
        .replace(SCHEMA, "other.calibration/2");
    let m = error("truth-foreign", &[("truth.json", Some(&foreign))]);
    assert_contains(&m, &["truth.json", "other.calibration/2"]);
    let m = error(
        "truth-broken",
        &[(
            "truth.json",
            Some("{\"schema\": \"srecal.calibration/1\",\n \"t\": }"),
        )],
    );
    assert_contains(&m, &["truth.json", "line 2"]);
}

// ---------------------------------------------------------------- document

#[test]
fn document_round_trips() {
    for doc in [document(true), document(false)] {
        let line = doc.to_json();
        assert!(!line.contains('\n'));
        assert_eq!(Document::from_json(&line).unwrap(), doc);
        assert_eq!(Document::from_json(&doc.to_json_pretty()).unwrap(), doc);
    }
    assert!(document(false).to_json().contains("\"system\":null"));
    assert!(
        document(true)
            .to_json()
            .contains("\"state\":\"DRIFT_SUSPECTED\"")
    );
}

#[test]
fn foreign_or_missing_schema_is_rejected() {
    let foreign = document(true)
        .to_json()
        .replace(SCHEMA, "srecal.calibration/2");
    let m = Document::from_json(&foreign).unwrap_err().to_string();
    assert_contains(&m, &["srecal.calibration/2", SCHEMA]);
    // a foreign document is reported as such, not as a missing field
    let m = Document::from_json("{\"schema\": \"kalibr\", \"cam0\": {}}").unwrap_err();
    assert!(matches!(m, DocumentError::Schema { .. }), "{m}");
    let m = Document::from_json("{\"t\": 1}").unwrap_err();
    assert!(matches!(m, DocumentError::Schema { found: None }), "{m}");
    assert!(matches!(
        Document::from_json("[1, 2]").unwrap_err(),
        DocumentError::Json(_)
    ));
}

#[test]
fn documents_with_null_system_and_unknown_fields_parse() {
    let text = r#"{
      "schema": "srecal.calibration/1", "producer": {"name": "srecal", "version": "9"},
      "t": 0, "epoch": 0,
      "left":  {"f": 684.2, "cx": 322.0, "cy": 236.5, "k1": 5e-7, "k2": 4e-13, "k3": 4.5e-19, "p1": 0,
                "sigma": {"f": 0.4, "cx": 0.1, "cy": 0.1, "k1": 3e-9, "k2": 5e-14, "k3": 2e-19}},
      "right": {"f": 688.2, "cx": 317.5, "cy": 240.5, "k1": 5e-7, "k2": 4e-13, "k3": 4.5e-19,
                "sigma": {"f": 0.4, "cx": 0.1, "cy": 0.1, "k1": 3e-9, "k2": 5e-14, "k3": 2e-19}},
      "stereo": {"baseline_m": [0.65, 0.01, -0.01], "baseline_m_metric": [0.639, 0.0098, -0.0098],
                 "rotation_right_to_left": {"quat_wxyz": [1, 0, 0, 0], "rotvec_deg": [0, 0, 0]},
                 "sigma": {"baseline_m": [0, 0.001, 0.001], "rotvec_deg": [0.005, 0.005, 0.002]}},
      "system": null,
      "health": {"state": "CONVERGING", "flags": ["LOW_EXCITATION"], "since": 12.5}
    }"#;
    let doc = Document::from_json(text).unwrap();
    assert_eq!(doc.system, None);
    assert_eq!(doc.health.state, HealthState::Converging);
    assert_eq!(
        doc.stereo.rotation_right_to_left.to_matrix(),
        nalgebra::Matrix3::identity()
    );
    // an absent `system` reads as null too
    let without: String = text.replace("\"system\": null,", "");
    assert_eq!(Document::from_json(&without).unwrap(), doc);
}

#[test]
fn document_to_calibration_values() {
    let nominal = Nominal {
        f0: 686.2,
        cx0: 319.5,
        cy0: 239.5,
    };
    let truth = paper_truth(nominal);
    let doc = document(true);
    let cal = doc.stereo_calibration(nominal, nominal);
    assert!((cal.left.params() - truth.left.params()).norm() < 1e-9);
    assert!((cal.right.params() - truth.right.params()).norm() < 1e-9);
    assert_eq!(cal.baseline, truth.baseline);
    assert!((cal.rot_rl - truth.rot_rl).norm() < 1e-15);
    let rot = &doc.stereo.rotation_right_to_left;
    assert!(rot.quat_wxyz[0] >= 0.0);
    assert!((so3::from_rotvec_deg(rot.rotvec_deg) - truth.rot_rl).norm() < 1e-12);
    let sys = doc.system_calibration().unwrap();
    assert_eq!(sys.scale, 0.983);
    assert!(document(false).system_calibration().is_none());
}

#[test]
fn document_numbers_are_read_exactly() {
    let awkward = [
        0.9999881009056377,
        1.0 / 3.0,
        2.0 / 3.0 * 1e-19,
        1e300,
        5e-324,
        f64::MAX,
        -f64::MIN_POSITIVE,
        0.1 + 0.2,
    ];
    let mut doc = document(true);
    doc.t = 1e9 + 1.0 / 3.0;
    doc.epoch = u64::MAX;
    doc.left.k1 = awkward[0];
    doc.left.k2 = awkward[1];
    doc.left.k3 = awkward[2];
    doc.left.sigma.f = awkward[3];
    doc.right.sigma.k3 = awkward[4];
    doc.stereo.baseline_m = [awkward[5], awkward[6], awkward[7]];
    // strings that look like numbers, with escaped quotes and backslashes
    doc.health.flags = vec![
        "X\"1.5\\".into(),
        "\\".into(),
        "ünï-3e4 \"\"".into(),
        "".into(),
    ];
    for text in [doc.to_json(), doc.to_json_pretty()] {
        assert_eq!(Document::from_json(&text).unwrap(), doc, "{text}");
    }
}
