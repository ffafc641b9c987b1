//! Replay readers against the real KITTI raw and EuRoC slices in ../shared/data.

use std::fs;
use std::path::{Path, PathBuf};

use nalgebra::{Matrix3, Rotation3, Vector3};
use srecal::geodesy::Tangent;
use srecal::replay::{euroc, kitti};

fn data_dir() -> Option<PathBuf> {
    let d = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data");
    if d.is_dir() {
        Some(d)
    } else {
        eprintln!("skipping: {} not found", d.display());
        None
    }
}

fn kitti_drive(d: &Path) -> PathBuf {
    d.join("kitti-raw-mini/2011_09_26/2011_09_26_drive_0001_sync")
}

fn tmp(name: &str) -> PathBuf {
    let p = std::env::temp_dir().join(format!("srecal-replay-{}-{name}", std::process::id()));
    let _ = fs::remove_dir_all(&p);
    fs::create_dir_all(&p).unwrap();
    p
}

fn copy_tree(from: &Path, to: &Path, skip_png: bool) {
    fs::create_dir_all(to).unwrap();
    for e in fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        let p = e.path();
        let q = to.join(e.file_name());
        if p.is_dir() {
            copy_tree(&p, &q, skip_png);
        } else if !(skip_png && p.extension().is_some_and(|x| x == "png")) {
            fs::copy(&p, &q).unwrap();
        }
    }
}

fn truncate(p: &Path, keep: usize) {
    let t = fs::read_to_string(p).unwrap();
    fs::write(p, &t[..keep.min(t.len())]).unwrap();
}

#[test]
fn oxts_attitude_matches_frame_change() {
    // C_b^l = C_enu^ned · R_o^enu · C_b^o must equal Rz(ψ)·Ry(θ)·Rx(φ) with the converted angles.
    let c_enu_ned = Matrix3::new(0.0, 1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, -1.0);
    let c_b_o = Matrix3::from_diagonal(&Vector3::new(1.0, -1.0, -1.0));
    let rz = |a: f64| *Rotation3::from_axis_angle(&Vector3::z_axis(), a).matrix();
    let ry = |a: f64| *Rotation3::from_axis_angle(&Vector3::y_axis(), a).matrix();
    let rx = |a: f64| *Rotation3::from_axis_angle(&Vector3::x_axis(), a).matrix();
    for &(r, p, y) in &[
        (0.0357, 0.009, -2.6087),
        (-0.3, 0.4, 1.2),
        (0.2, -0.7, 3.0),
        (0.0, 0.0, 0.0),
        (1.0, 0.3, -0.1),
    ] {
        let c_o_enu = rz(y) * ry(p) * rx(r);
        let want = c_enu_ned * c_o_enu * c_b_o;
        let (phi, theta, psi) = kitti::oxts_attitude(r, p, y);
        assert!((0.0..360.0).contains(&psi));
        let got = rz(psi.to_radians()) * ry(theta.to_radians()) * rx(phi.to_radians());
        assert!((got - want).norm() < 1e-12, "{r} {p} {y}: {got} vs {want}");
    }
    // physical checks: yaw 0 = east = heading 90; front down (OXTS pitch > 0) = nose down
    assert!((kitti::oxts_attitude(0.0, 0.0, 0.0).2 - 90.0).abs() < 1e-12);
    assert!(kitti::oxts_attitude(0.0, 0.1, 0.0).1 < 0.0);
}

#[test]
fn kitti_timestamp_parse() {
    let (d, t) = kitti::parse_timestamp("2011-09-26 13:02:25.964389445").unwrap();
    assert_eq!(d, "2011-09-26");
    assert!((t - (13.0 * 3600.0 + 2.0 * 60.0 + 25.964389445)).abs() < 1e-9);
    assert!(kitti::parse_timestamp("2011-09-26 13:02").is_none());
    assert!(kitti::parse_timestamp("2011-09-26 13:02:2x.5").is_none());
    assert!(kitti::parse_timestamp("").is_none());
}

#[test]
fn kitti_drive_0001() {
    let Some(d) = data_dir() else { return };
    let k = kitti::read(&kitti_drive(&d)).unwrap_or_else(|e| panic!("{e}"));
    let idx: Vec<u32> = k.frames.iter().map(|f| f.index).collect();
    assert_eq!(idx, vec![0, 1, 2, 3, 4, 5, 25, 45, 65, 85]);
    assert_eq!(k.timestamps, 108);
    assert_eq!(k.missing_images, 98);
    assert_eq!(k.date, "2011-09-26");
    eprintln!(
        "KITTI frames timed from OXTS (no image timestamp line): {:?}",
        k.oxts_timed
    );
    for f in &k.frames {
        assert!(f.left.is_file() && f.right.is_file());
    }
    assert!((k.frames[0].t - (13.0 * 3600.0 + 120.0 + 25.967790592)).abs() < 1e-6);
    for w in k.frames.windows(2) {
        let dt = w[1].t - w[0].t;
        let want = 0.1036 * (w[1].index - w[0].index) as f64;
        assert!(
            (dt - want).abs() < 0.03 * (w[1].index - w[0].index) as f64 + 0.01,
            "dt {dt} vs {want}"
        );
    }

    // calibration
    let c = &k.calib;
    assert!((c.fx - 721.5377).abs() < 1e-3 && (c.fy - 721.5377).abs() < 1e-3);
    assert!((c.cx - 609.5593).abs() < 1e-3 && (c.cy - 172.854).abs() < 1e-3);
    assert!(
        (c.baseline_m - 0.5372).abs() < 1e-3,
        "baseline {}",
        c.baseline_m
    );
    assert_eq!((c.width, c.height), (1242, 375));
    eprintln!(
        "KITTI calib: f {:.4} cx {:.4} cy {:.4} baseline {:.5} m",
        c.fx, c.cx, c.cy, c.baseline_m
    );

    // GPS/INS
    assert_eq!(k.gpsins.len(), 108);
    let (vf, vn, ve) = (
        k.field("vf").unwrap(),
        k.field("vn").unwrap(),
        k.field("ve").unwrap(),
    );
    let tan = Tangent {
        lat: k.gpsins[0].lat_deg,
        lon: k.gpsins[0].lon_deg,
        h: k.gpsins[0].h_m,
    };
    let mut worst_speed: f64 = 0.0;
    let mut worst_course: f64 = 0.0;
    let mut worst_vel_heading: f64 = 0.0;
    let wrap = |a: f64| (a + 540.0).rem_euclid(360.0) - 180.0;
    for (i, w) in k.gpsins.windows(2).enumerate() {
        let (a, b) = (&w[0], &w[1]);
        assert!((0.0..360.0).contains(&a.heading_deg));
        assert!(a.roll_deg.abs() < 10.0 && a.pitch_deg.abs() < 10.0);
        let dt = b.t - a.t;
        assert!(dt > 0.05 && dt < 0.2, "oxts dt {dt}");
        assert!(
            wrap(b.heading_deg - a.heading_deg).abs() < 5.0,
            "heading jump at {i}"
        );
        let d = tan.ned(b.lat_deg, b.lon_deg, b.h_m) - tan.ned(a.lat_deg, a.lon_deg, a.h_m);
        let speed = d.xy().norm() / dt;
        let vf_mean = 0.5 * (k.oxts_raw[i][vf] + k.oxts_raw[i + 1][vf]);
        worst_speed = worst_speed.max((speed - vf_mean).abs());
        // course over ground vs heading (the car drives forward, no big side slip)
        let course = d.y.atan2(d.x).to_degrees();
        let hmean = a.heading_deg + 0.5 * wrap(b.heading_deg - a.heading_deg);
        worst_course = worst_course.max(wrap(course - hmean).abs());
        // OXTS's own velocity direction vs the converted heading
        let vel_dir = k.oxts_raw[i][ve].atan2(k.oxts_raw[i][vn]).to_degrees();
        worst_vel_heading = worst_vel_heading.max(wrap(vel_dir - a.heading_deg).abs());
    }
    let (v0, v1) = (k.oxts_raw[0][vf], k.oxts_raw[107][vf]);
    eprintln!(
        "KITTI oxts: vf {v0:.2} → {v1:.2} m/s; worst |speed(pos) − vf| {worst_speed:.3} m/s; worst |course − heading| {worst_course:.2}°; worst |atan2(ve,vn) − heading| {worst_vel_heading:.2}°; heading {:.2}° → {:.2}°",
        k.gpsins[0].heading_deg, k.gpsins[107].heading_deg
    );
    assert!((v0 - 13.17).abs() < 0.1 && (v1 - 4.61).abs() < 0.1);
    assert!(
        worst_speed < 0.3,
        "speed from positions vs vf: {worst_speed}"
    );
    assert!(worst_course < 5.0, "course vs heading: {worst_course}");
    assert!(
        worst_vel_heading < 3.0,
        "velocity direction vs heading: {worst_vel_heading}"
    );
}

#[test]
fn euroc_micro() {
    let Some(d) = data_dir() else { return };
    let e = euroc::read(&d.join("euroc-micro/mav0")).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(e.frames.len(), 40);
    assert_eq!(
        (e.unpaired_cam0, e.unpaired_cam1, e.missing_images),
        (0, 0, 0)
    );
    for w in e.frames.windows(2) {
        assert!(((w[1].t - w[0].t) - 0.05).abs() < 1e-3);
    }
    assert!((e.frames[0].t - 1403715273.262142976).abs() < 1e-6);
    assert_eq!(e.cam0.intrinsics, [458.654, 457.296, 367.215, 248.375]);
    assert_eq!(e.cam1.intrinsics, [457.587, 456.134, 379.999, 255.238]);
    assert_eq!(
        e.cam0.distortion,
        [-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05]
    );
    assert_eq!(
        e.cam1.distortion,
        [-0.28368365, 0.07451284, -0.00010473, -3.55590700e-05]
    );
    assert_eq!(e.cam0.resolution, [752, 480]);
    assert_eq!(e.cam0.distortion_model, "radial-tangential");
    assert_eq!(e.cam0.camera_model, "pinhole");
    assert_eq!(e.cam0.rate_hz, Some(20.0));
    assert!((e.cam0.t_bs[(0, 3)] - -0.0216401454975).abs() < 1e-15);
    assert!((e.cam1.t_bs[(2, 2)] - 0.999517347078).abs() < 1e-15);
    let b = e.baseline_m();
    eprintln!(
        "EuRoC: {} frames, t {:.3}..{:.3} s; baseline (cam1 in cam0) {:.5?} |b| {:.5} m; imu {} rows {:.3}..{:.3} s",
        e.frames.len(),
        e.frames[0].t,
        e.frames[39].t,
        b.as_slice(),
        b.norm(),
        e.imu.rows,
        e.imu.t_first,
        e.imu.t_last
    );
    assert!(
        (b.norm() - 0.110).abs() < 0.002 && b.x > 0.10,
        "baseline {b}"
    );
    assert_eq!(e.imu.rows, 591);
    assert!(e.imu.t_first <= e.frames[0].t && e.imu.t_last >= e.frames[39].t);
}

#[test]
fn kitti_malformed() {
    let Some(d) = data_dir() else { return };
    let src = kitti_drive(&d);
    let root = tmp("kitti");
    let drive = root.join("2011_09_26/2011_09_26_drive_0001_sync");
    copy_tree(&src, &drive, true);
    fs::copy(
        src.parent().unwrap().join("calib_cam_to_cam.txt"),
        drive.parent().unwrap().join("calib_cam_to_cam.txt"),
    )
    .unwrap();
    let ok = kitti::read(&drive).unwrap();
    assert_eq!((ok.frames.len(), ok.gpsins.len()), (0, 108)); // no images copied

    let oxts50 = drive.join("oxts/data/0000000050.txt");
    truncate(&oxts50, 60);
    let e = kitti::read(&drive).unwrap_err();
    eprintln!("{e}");
    assert_eq!(e.file, oxts50);
    assert_eq!(e.line, Some(1));
    assert!(
        e.to_string()
            .contains("0000000050.txt:1: expected 30 values")
    );

    fs::remove_file(&oxts50).unwrap();
    let e = kitti::read(&drive).unwrap_err();
    assert_eq!(e.file, oxts50);

    fs::copy(src.join("oxts/data/0000000050.txt"), &oxts50).unwrap();
    let ts = drive.join("oxts/timestamps.txt");
    truncate(&ts, 30 * 3 + 15);
    let e = kitti::read(&drive).unwrap_err();
    eprintln!("{e}");
    assert_eq!((e.file.clone(), e.line), (ts.clone(), Some(4)));
    fs::copy(src.join("oxts/timestamps.txt"), &ts).unwrap();

    // frames must come in time order (OXTS records out of order are the track's to skip)
    let img_ts = drive.join("image_00/timestamps.txt");
    let text = fs::read_to_string(&img_ts).unwrap();
    let first = text.lines().next().unwrap().to_string();
    let second = text.lines().nth(1).unwrap().to_string();
    fs::write(&img_ts, text.replacen(&second, &first, 1)).unwrap();
    let e = kitti::read(&drive).unwrap_err();
    assert_eq!((e.file.clone(), e.line), (img_ts.clone(), Some(2)), "{e}");
    assert!(
        e.to_string().contains("a time after the previous line's"),
        "{e}"
    );
    fs::copy(src.join("image_00/timestamps.txt"), &img_ts).unwrap();

    // what every reader requires of the geometry (a huge size sized frame buffers from it)
    let calib = drive.parent().unwrap().join("calib_cam_to_cam.txt");
    let good = fs::read_to_string(&calib).unwrap();
    for (from, to, says) in [
        (
            "S_rect_00: 1.242000e+03 3.750000e+02",
            "S_rect_00: 1e12 1e12",
            "image size",
        ),
        ("-3.875744e+02", "3.875744e+02", "baseline x -0.537"),
    ] {
        fs::write(&calib, good.replacen(from, to, 1)).unwrap();
        let e = srecal::daemon::replay(&drive, false, false, Box::new(srecal::pipeline::NullSink))
            .err()
            .expect("refused");
        assert!(
            e.to_string().contains("calib_cam_to_cam.txt") && e.to_string().contains(says),
            "{e}"
        );
    }
    fs::write(&calib, &good).unwrap();

    let text = fs::read_to_string(&calib).unwrap();
    let cut = text.find("P_rect_01").unwrap() + 40;
    fs::write(&calib, &text[..cut]).unwrap();
    let e = kitti::read(&drive).unwrap_err();
    eprintln!("{e}");
    assert_eq!(e.file, calib);
    assert!(e.to_string().contains("P_rect_01"));

    let e = kitti::read(&root.join("nope")).unwrap_err();
    assert!(e.to_string().contains("nope") && e.to_string().contains("directory"));
    fs::remove_dir_all(&root).unwrap();
}

#[test]
fn euroc_malformed() {
    let Some(d) = data_dir() else { return };
    let src = d.join("euroc-micro/mav0");
    let root = tmp("euroc");
    let mav0 = root.join("mav0");
    copy_tree(&src, &mav0, true);
    let ok = euroc::read(&mav0).unwrap();
    assert_eq!((ok.frames.len(), ok.missing_images), (0, 40)); // no images copied

    let yaml = mav0.join("cam1/sensor.yaml");
    let text = fs::read_to_string(&yaml).unwrap();
    let cut = text.find("0.999598781151").unwrap();
    truncate(&yaml, cut);
    let e = euroc::read(&mav0).unwrap_err();
    eprintln!("{e}");
    assert_eq!(e.file, yaml);
    fs::copy(src.join("cam1/sensor.yaml"), &yaml).unwrap();

    let yaml0 = mav0.join("cam0/sensor.yaml");
    fs::write(
        &yaml0,
        text_replace(&src.join("cam0/sensor.yaml"), "457.296", "4x7"),
    )
    .unwrap();
    let e = euroc::read(&mav0).unwrap_err();
    eprintln!("{e}");
    assert_eq!(e.file, yaml0);
    assert!(e.line.is_some());
    fs::copy(src.join("cam0/sensor.yaml"), &yaml0).unwrap();

    fs::write(
        &yaml0,
        text_replace(&src.join("cam0/sensor.yaml"), "458.654", "-458.654"),
    )
    .unwrap();
    let e = srecal::daemon::replay(&mav0, false, false, Box::new(srecal::pipeline::NullSink))
        .err()
        .expect("refused");
    assert!(e.to_string().contains("left f0 -458.654"), "{e}");
    fs::copy(src.join("cam0/sensor.yaml"), &yaml0).unwrap();

    let csv = mav0.join("cam0/data.csv");
    let text = fs::read_to_string(&csv).unwrap();
    let cut = text.lines().take(5).map(|l| l.len() + 1).sum::<usize>() + 10;
    truncate(&csv, cut);
    let e = euroc::read(&mav0).unwrap_err();
    eprintln!("{e}");
    assert_eq!((e.file.clone(), e.line), (csv.clone(), Some(6)));
    fs::copy(src.join("cam0/data.csv"), &csv).unwrap();

    let imu = mav0.join("imu0/data.csv");
    let text = fs::read_to_string(&imu).unwrap();
    truncate(&imu, text.len() - 30);
    let e = euroc::read(&mav0).unwrap_err();
    eprintln!("{e}");
    assert_eq!(e.file, imu);

    fs::remove_dir_all(mav0.join("cam1")).unwrap();
    let e = euroc::read(&mav0).unwrap_err();
    assert!(e.file.ends_with("cam1"));
    fs::remove_dir_all(&root).unwrap();
}

/// Text files saved with a UTF-8 byte-order mark read as without one.
#[test]
fn byte_order_marks_are_dropped() {
    let Some(d) = data_dir() else { return };
    let with_bom = |dir: &Path| {
        for e in walk(dir) {
            if e.extension()
                .is_some_and(|x| x == "txt" || x == "csv" || x == "yaml")
            {
                let t = fs::read_to_string(&e).unwrap();
                fs::write(&e, format!("\u{feff}{t}")).unwrap();
            }
        }
    };
    let root = tmp("bom");
    let drive = root.join("2011_09_26/2011_09_26_drive_0001_sync");
    copy_tree(&kitti_drive(&d), &drive, false);
    for f in [
        "calib_cam_to_cam.txt",
        "calib_imu_to_velo.txt",
        "calib_velo_to_cam.txt",
    ] {
        let from = kitti_drive(&d).parent().unwrap().join(f);
        if from.exists() {
            fs::copy(from, drive.parent().unwrap().join(f)).unwrap();
        }
    }
    let plain = kitti::read(&drive).unwrap_or_else(|e| panic!("{e}"));
    with_bom(&root);
    let k = kitti::read(&drive).unwrap_or_else(|e| panic!("with BOMs: {e}"));
    assert_eq!(k.frames.len(), plain.frames.len());
    assert_eq!(k.frames[0].t, plain.frames[0].t);

    let mav0 = root.join("mav0");
    copy_tree(&d.join("euroc-micro/mav0"), &mav0, false);
    with_bom(&mav0);
    let e = euroc::read(&mav0).unwrap_or_else(|e| panic!("with BOMs: {e}"));
    assert_eq!((e.frames.len(), e.missing_images), (40, 0));
    assert_eq!(e.cam0.intrinsics, [458.654, 457.296, 367.215, 248.375]);
    fs::remove_dir_all(&root).unwrap();
}

fn walk(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    for e in fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() {
            out.extend(walk(&p));
        } else {
            out.push(p);
        }
    }
    out
}

fn text_replace(p: &Path, a: &str, b: &str) -> String {
    fs::read_to_string(p).unwrap().replacen(a, b, 1)
}
