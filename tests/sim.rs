//! The simulator against its specification (the paper's Fig. 8 set-up, conventions.md).

use nalgebra::{Matrix3, Vector2, Vector3};
use srecal::camera::CameraModel;
use srecal::dataset::{Dataset, Row};
use srecal::document::HealthState;
use srecal::geodesy::Tangent;
use srecal::sim::*;
use srecal::so3;
use std::collections::HashMap;
use std::sync::OnceLock;

/// The paper preset (850 points), shared by the tests that only look at it.
fn paper() -> &'static (Dataset, SimTruth) {
    static P: OnceLock<(Dataset, SimTruth)> = OnceLock::new();
    P.get_or_init(|| simulate_with_truth(&SimOptions::paper(1)))
}

fn small(seed: u64) -> SimOptions {
    SimOptions {
        points_per_epoch: 185,
        ..SimOptions::paper(seed)
    }
}

fn rows_per_epoch(d: &Dataset) -> f64 {
    d.rows.len() as f64 / (d.epochs.len() - 1) as f64
}

/// Rows of each track id, in epoch order.
fn tracks(d: &Dataset) -> HashMap<u64, Vec<Row>> {
    let mut m: HashMap<u64, Vec<Row>> = HashMap::new();
    for r in &d.rows {
        m.entry(r.track.expect("every simulated row has a track id"))
            .or_default()
            .push(*r);
    }
    m
}

/// Mean number of consecutive epochs per track (rows + 1).
fn mean_track_length(d: &Dataset) -> f64 {
    let t = tracks(d);
    t.values().map(|rows| (rows.len() + 1) as f64).sum::<f64>() / t.len() as f64
}

#[test]
fn deterministic_for_a_seed() {
    let a = simulate(&small(7));
    assert_eq!(a, simulate(&small(7)));
    assert_ne!(a.rows, simulate(&small(8)).rows);
}

#[test]
fn rows_per_epoch_match_the_request() {
    let d = simulate(&small(2));
    let (big, _) = paper();
    for (d, want) in [(&d, 185.0), (big, 850.0)] {
        let got = rows_per_epoch(d);
        assert!(
            (got / want - 1.0).abs() < 0.10,
            "{got} rows/epoch for {want}"
        );
        assert!(
            d.rows.windows(2).all(|w| w[0].epoch <= w[1].epoch)
                && d.rows.iter().all(|r| r.epoch >= 1)
        );
    }
}

#[test]
fn landmarks_are_seen_in_about_four_epochs() {
    let m = mean_track_length(&paper().0);
    assert!((3.3..5.0).contains(&m), "mean track length {m}");
}

#[test]
fn consecutive_rows_of_a_track_share_pixels() {
    for rows in tracks(&paper().0).values() {
        for w in rows.windows(2) {
            assert_eq!(w[1].epoch, w[0].epoch + 1);
            assert_eq!(w[0].cur, w[1].prev);
        }
    }
}

#[test]
fn rows_cover_the_whole_image() {
    let d = &paper().0;
    let (w, h) = ((d.info.width - 1) as f64, (d.info.height - 1) as f64);
    for cam in [0, 2] {
        let px: Vec<[f64; 2]> = d
            .rows
            .iter()
            .flat_map(|r| [[r.cur[cam], r.cur[cam + 1]], [r.prev[cam], r.prev[cam + 1]]])
            .collect();
        assert!(
            px.iter()
                .all(|p| p[0] > -3.0 && p[0] < w + 3.0 && p[1] > -3.0 && p[1] < h + 3.0)
        );
        for (right, below) in [(false, false), (true, false), (false, true), (true, true)] {
            let n = px
                .iter()
                .filter(|p| (p[0] > w / 2.0) == right && (p[1] > h / 2.0) == below)
                .count();
            assert!(
                n as f64 > 0.1 * px.len() as f64,
                "camera {cam}: quadrant {right} {below} has {n}"
            );
            let corner = [if right { w } else { 0.0 }, if below { h } else { 0.0 }];
            let near = px
                .iter()
                .filter(|p| (p[0] - corner[0]).abs() < 40.0 && (p[1] - corner[1]).abs() < 40.0)
                .count();
            assert!(
                near > 0,
                "camera {cam}: nothing within 40 px of corner {corner:?}"
            );
        }
    }
}

/// Closest points of two lines o + t·d: (parameters, distance).
fn closest(
    o1: &Vector3<f64>,
    d1: &Vector3<f64>,
    o2: &Vector3<f64>,
    d2: &Vector3<f64>,
) -> (f64, f64, f64) {
    let w = o1 - o2;
    let (a, b, c, d, e) = (d1.dot(d1), d1.dot(d2), d2.dot(d2), d1.dot(&w), d2.dot(&w));
    let den = a * c - b * b;
    let (t, s) = ((b * e - c * d) / den, (a * e - b * d) / den);
    (t, s, ((o1 + d1 * t) - (o2 + d2 * s)).norm())
}

/// (centre, direction) of the left and right rays of a pixel quadruple at epoch k, in n'.
fn rays(t: &SimTruth, k: u32, px: &[f64; 4]) -> [(Vector3<f64>, Vector3<f64>); 2] {
    let (pose, cal) = (&t.cameras[k as usize], t.stereo_at(k));
    let l = cal.left.unproject(&Vector2::new(px[0], px[1])).ray;
    let r = cal.right.unproject(&Vector2::new(px[2], px[3])).ray;
    [
        (pose.pos, pose.rot * l),
        (
            pose.pos + pose.rot * cal.baseline,
            pose.rot * cal.rot_rl * r,
        ),
    ]
}

#[test]
fn noise_free_rows_are_consistent_with_the_true_cameras_and_poses() {
    let o = SimOptions {
        pixel_sigma: 0.0,
        bump: Some(Bump {
            epoch: 40,
            rotvec_deg: [0.3, -0.2, 0.1],
            ..Bump::default()
        }),
        ..small(3)
    };
    let (d, t) = simulate_with_truth(&o);
    let s = t.system.scale;
    let mut worst: f64 = 0.0;
    for r in &d.rows {
        let [(ol, dl), (or, dr)] = rays(&t, r.epoch, &r.cur);
        let (tl, sr, gap) = closest(&ol, &dl, &or, &dr);
        assert!(tl > 0.0 && sr > 0.0, "in front of both cameras");
        // the point both current rays see; the previous epoch's rays must pass through it too
        let x = (ol + dl * tl + or + dr * sr) / 2.0;
        worst = worst.max(gap * s);
        for (o, dir) in rays(&t, r.epoch - 1, &r.prev) {
            worst = worst.max((x - o).cross(&dir).norm() / dir.norm() * s);
        }
        let range = (x - ol).norm() * s;
        assert!((15.0 - 1e-6..25.0 + 1e-6).contains(&range), "range {range}");
    }
    assert!(worst < 1e-6, "rays miss by {worst} m");
}

#[test]
fn truth_poses_follow_the_system_calibration() {
    let t = &paper().1;
    assert!(
        (t.cameras[0].rot - Matrix3::identity()).norm() < 1e-12 && t.cameras[0].pos.norm() < 1e-12
    );
    let sys = &t.system;
    for (k, (c, b)) in t.cameras.iter().zip(&t.bodies).enumerate() {
        // conventions, system calibration: X_b = s·C_n'^n·X_L − C_b^n·la + X_0, C_b^n·C_c^b = C_n'^n·C_c^n'
        let x =
            sys.scale * t.rot_nprime_to_n * c.pos - b.rot * sys.lever_arm + t.origin_nprime_in_n;
        assert!((x - b.pos).norm() < 1e-9, "epoch {k}");
        assert!((b.rot * sys.rot_cb - t.rot_nprime_to_n * c.rot).norm() < 1e-12);
        let (rot, pos) = t.trajectory.body(paper().0.epochs[k].t);
        assert!((rot - b.rot).norm() < 1e-15 && (pos - b.pos).norm() < 1e-12);
    }
    let step: f64 = t
        .cameras
        .windows(2)
        .map(|w| (w[1].pos - w[0].pos).norm())
        .sum::<f64>()
        / 91.0
        * sys.scale;
    assert!((1.5..2.0).contains(&step), "{step} m per epoch");
}

#[test]
fn trajectory_is_a_land_vehicle() {
    let tj = paper().1.trajectory;
    let (mut t, mut turned) = (999.0, (f64::MAX, f64::MIN));
    while t < 1013.2 {
        let v = tj.speed(t);
        assert!((12.0..14.0).contains(&v), "speed {v}");
        let (r, p, h) = tj.euler(t);
        // kinematic city-block corners: at most v / R
        let rate = (tj.euler(t + 1e-4).2 - h).to_degrees() / 1e-4;
        assert!(
            rate.abs() <= (14.0f64 / 8.0).to_degrees()
                && r.abs().to_degrees() <= 2.0
                && p.abs().to_degrees() <= 2.0
        );
        assert!(tj.body(t).1.z.abs() < 1.5);
        turned = (turned.0.min(h.to_degrees()), turned.1.max(h.to_degrees()));
        t += 0.01;
    }
    assert!(turned.1 - turned.0 > 55.0, "heading span {turned:?}");
    assert!(
        tj.body(999.0).1.norm() < 1e-12,
        "n has its origin at the first GPS/INS fix"
    );
}

#[test]
fn outlier_fraction_is_honoured() {
    let clean = simulate(&small(4));
    let d = simulate(&SimOptions {
        outlier_fraction: 0.1,
        ..small(4)
    });
    assert_eq!(d.rows.len(), clean.rows.len());
    let mut bad = 0;
    let mut ids: HashMap<u64, usize> = HashMap::new();
    for r in &d.rows {
        *ids.entry(r.track.unwrap()).or_default() += 1;
    }
    for (r, c) in d.rows.iter().zip(&clean.rows) {
        assert_eq!(r.epoch, c.epoch);
        let moved: Vec<f64> = (0..4)
            .map(|v| {
                let (a, b) = if v < 2 {
                    (&r.cur, &c.cur)
                } else {
                    (&r.prev, &c.prev)
                };
                let i = 2 * (v % 2);
                (a[i] - b[i]).hypot(a[i + 1] - b[i + 1])
            })
            .collect();
        let n = moved.iter().filter(|&&m| m > 0.0).count();
        if n > 0 {
            bad += 1;
            assert_eq!(n, 1, "one view per wrong match");
            assert!(
                moved.iter().all(|&m| m <= 50.0 + 1e-9) && moved.iter().any(|&m| m >= 5.0 - 1e-9)
            );
            assert_eq!(
                ids[&r.track.unwrap()],
                1,
                "a wrong match has a track id of its own"
            );
        }
    }
    let f = bad as f64 / d.rows.len() as f64;
    assert!((f - 0.1).abs() < 0.02, "outlier fraction {f}");
    for rows in tracks(&d).values() {
        for w in rows.windows(2) {
            assert_eq!((w[1].epoch, w[0].cur), (w[0].epoch + 1, w[1].prev));
        }
    }
}

#[test]
fn bump_changes_the_truth_rotation() {
    let bump = Bump {
        epoch: 50,
        rotvec_deg: [0.0, 0.0, 0.2],
        ..Bump::default()
    };
    let o = SimOptions {
        points_per_epoch: 20,
        bump: Some(bump),
        ..SimOptions::paper(5)
    };
    let (d, t) = simulate_with_truth(&o);
    let c0 = t.stereo.rot_rl;
    assert!((so3::log(&c0) - Vector3::new(0.5, -0.25, 0.0).map(f64::to_radians)).norm() < 1e-12);
    assert_eq!(t.stereo_at(49).rot_rl, c0);
    let c1 = c0 * so3::from_rotvec_deg(bump.rotvec_deg);
    assert!((t.stereo_at(50).rot_rl - c1).norm() < 1e-15);
    let doc = d.truth.unwrap().stereo.rotation_right_to_left;
    assert!((so3::from_quat_wxyz(doc.quat_wxyz) - c1).norm() < 1e-12);
    assert!((so3::from_rotvec_deg(doc.rotvec_deg) - c1).norm() < 1e-12);
    let plain = simulate(&SimOptions { bump: None, ..o })
        .truth
        .unwrap()
        .stereo
        .rotation_right_to_left;
    assert!((so3::from_quat_wxyz(plain.quat_wxyz) - c0).norm() < 1e-12);
    assert!(d.info.description.contains("bump epoch 50"));
}

/// A bore-sight bump is in truth.json's `system` (it held the bore-sight before it).
#[test]
fn bump_of_the_boresight_is_in_the_truth_document() {
    let bump = Bump {
        epoch: 10,
        boresight_rotvec_deg: [0.2, 0.0, 0.0],
        ..Bump::default()
    };
    let o = SimOptions {
        points_per_epoch: 20,
        epochs: 40,
        bump: Some(bump),
        ..SimOptions::paper(5)
    };
    let (d, t) = simulate_with_truth(&o);
    let (_, bumped) = t.bumped_system.unwrap();
    assert!(
        (so3::log(&(t.system.rot_cb.transpose() * bumped.rot_cb))
            - Vector3::new(0.2f64.to_radians(), 0.0, 0.0))
        .norm()
            < 1e-12
    );
    let doc = d.truth.unwrap().system.unwrap().rotation_camera_to_body;
    assert!((so3::from_quat_wxyz(doc.quat_wxyz) - bumped.rot_cb).norm() < 1e-12);
}

#[test]
fn truth_document_is_the_true_calibration() {
    let (d, t) = paper();
    let doc = d.truth.as_ref().unwrap();
    assert_eq!(
        (doc.schema.as_str(), doc.epoch),
        ("srecal.calibration/1", 91)
    );
    assert_eq!(doc.t, d.epochs[91].t);
    assert!((doc.t - (1000.0 + 91.0 / 7.5)).abs() < 1e-9);
    assert_eq!(doc.stereo.baseline_m, [0.65, 0.01, -0.01]);
    assert_eq!(
        (doc.left.f, doc.left.cx, doc.left.cy),
        (684.2, 322.0, 236.5)
    );
    assert_eq!((doc.right.f, doc.right.k1), (688.2, 5e-7));
    let sys = doc.system.as_ref().unwrap();
    assert_eq!(sys.scale, 0.983);
    assert!(
        (so3::from_quat_wxyz(sys.rotation_camera_to_body.quat_wxyz) - t.system.rot_cb).norm()
            < 1e-12
    );
    assert_eq!(
        (doc.health.state, doc.health.flags.len()),
        (HealthState::Calibrated, 0)
    );
    assert_eq!(d.info.baseline_nominal_m, [0.65, 0.0, 0.0]);
    assert_eq!(
        (
            d.info.width,
            d.info.height,
            d.info.left.f0,
            d.info.right.cx0
        ),
        (640, 480, 686.2, 319.5)
    );
    assert_eq!(d.epochs.len(), 92);
    assert!(
        d.epochs
            .iter()
            .enumerate()
            .all(|(i, e)| e.index == i as u32 && e.t == 1000.0 + i as f64 / 7.5)
    );
}

/// Per-axis RMS (N, E, D in m; roll, pitch, heading in deg) of GPS/INS minus truth, and
/// the lag-one correlation of the north error.
fn gpsins_errors(d: &Dataset, t: &SimTruth) -> ([f64; 6], f64) {
    let tangent: Tangent = t.tangent;
    let mut sum = [0.0; 6];
    let mut north = Vec::new();
    for g in &d.gpsins {
        let (rot, pos) = t.trajectory.body(g.t);
        let e = tangent.ned(g.lat_deg, g.lon_deg, g.h_m) - pos;
        let c_bl = euler_to_dcm(
            g.roll_deg.to_radians(),
            g.pitch_deg.to_radians(),
            g.heading_deg.to_radians(),
        );
        let c_bn = tangent.rot_local_to_tangent(g.lat_deg, g.lon_deg) * c_bl;
        let a = so3::log(&(rot.transpose() * c_bn)).map(f64::to_degrees);
        // body-axis small angles ≈ roll, pitch, heading errors at small roll/pitch
        for (i, x) in [e.x, e.y, e.z, a.x, a.y, a.z].iter().enumerate() {
            sum[i] += x * x;
        }
        north.push(e.x);
    }
    let n = d.gpsins.len() as f64;
    let lag1 = north.windows(2).map(|w| w[0] * w[1]).sum::<f64>()
        / north.iter().map(|x| x * x).sum::<f64>();
    (sum.map(|s| (s / n).sqrt()), lag1)
}

#[test]
fn gpsins_is_the_true_trajectory_with_its_noise() {
    let (d, _) = paper();
    let g = &d.gpsins;
    assert!((g[0].t - 999.0).abs() < 1e-9 && g.last().unwrap().t >= d.epochs[91].t + 1.0 - 1e-9);
    assert!(g.windows(2).all(|w| (w[1].t - w[0].t - 0.02).abs() < 1e-9));
    assert!(
        g.iter()
            .all(|x| (0.0..360.0).contains(&x.heading_deg) && x.sd == Some(GPSINS_SIGMA))
    );
    assert!(
        g.iter().any(|x| x.heading_deg > 330.0) && g.iter().any(|x| x.heading_deg < 30.0),
        "wraps through north"
    );
    // white errors (the default is Gauss–Markov, below)
    let (d, t) = &simulate_with_truth(&SimOptions {
        points_per_epoch: 10,
        gnss_noise: GnssNoise::White,
        ..SimOptions::paper(1)
    });
    let (rms, lag1) = gpsins_errors(d, t);
    let pos = (rms[0].powi(2) + rms[1].powi(2) + rms[2].powi(2)).sqrt();
    assert!(rms[..3].iter().all(|&r| r < 0.05) && pos < 0.06, "{rms:?}");
    for i in 0..6 {
        assert!(
            (rms[i] / GPSINS_SIGMA[i] - 1.0).abs() < 0.2,
            "channel {i}: {} vs {}",
            rms[i],
            GPSINS_SIGMA[i]
        );
    }
    assert!(lag1.abs() < 0.2, "white noise is uncorrelated: {lag1}");

    let (d, t) = paper();
    assert_eq!(
        SimOptions::paper(1).gnss_noise,
        GnssNoise::GaussMarkov { tau_s: 20.0 }
    );
    let (rms, lag1) = gpsins_errors(d, t);
    assert!(
        lag1 > 0.9 && rms[0] < 0.06,
        "Gauss–Markov: lag-1 correlation {lag1}, rms {rms:?}"
    );
}

#[test]
fn writes_a_dataset_folder() {
    let d = simulate(&SimOptions {
        points_per_epoch: 50,
        epochs: 10,
        ..SimOptions::paper(9)
    });
    let dir = std::env::temp_dir().join(format!("srecal-sim-test-{}", std::process::id()));
    d.write(&dir).unwrap();
    for f in [
        "dataset.toml",
        "epochs.csv",
        "tracks.csv",
        "gpsins.csv",
        "truth.json",
    ] {
        assert!(dir.join(f).is_file(), "{f}");
    }
    let tracks = std::fs::read_to_string(dir.join("tracks.csv")).unwrap();
    assert!(tracks.starts_with("epoch,ul,vl,ur,vr,ul_prev,vl_prev,ur_prev,vr_prev,track"));
    assert_eq!(tracks.lines().count(), d.rows.len() + 1);
    std::fs::remove_dir_all(&dir).unwrap();
}

/// `cargo test --release --test sim -- --ignored --nocapture` prints the statistics.
#[test]
#[ignore]
fn report() {
    for seed in 1..=3 {
        let t = std::time::Instant::now();
        let d = simulate(&SimOptions::paper(seed));
        let el = t.elapsed();
        println!(
            "seed {seed}: {:.1} rows/epoch, mean track length {:.3}, {el:?}",
            rows_per_epoch(&d),
            mean_track_length(&d)
        );
    }
}
