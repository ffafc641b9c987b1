//! Image-level simulation: the rendered images and the truth queries agree with the true
//! camera model and the true stereo calibration.

use nalgebra::{Vector2, Vector3};
use srecal::camera::CameraModel;
use srecal::render::{GlassCorner, RenderOptions, Renderer, Side};
use srecal::sim::{Bump, SimOptions, SimTruth, simulate_with_truth};
use std::sync::OnceLock;

const EPOCHS: usize = 40;
/// The rig is knocked from this epoch on: the images must follow the bumped truth.
const BUMP: u32 = 20;

fn world() -> &'static (SimTruth, Renderer) {
    static W: OnceLock<(SimTruth, Renderer)> = OnceLock::new();
    W.get_or_init(|| {
        let o = SimOptions {
            epochs: EPOCHS,
            points_per_epoch: 30,
            bump: Some(Bump {
                epoch: BUMP,
                rotvec_deg: [0.3, 0.0, -0.2],
                right_principal_px: [1.5, -1.0],
                ..Bump::default()
            }),
            ..SimOptions::paper(3)
        };
        let (_, truth) = simulate_with_truth(&o);
        let r = Renderer::new(&truth, RenderOptions::default());
        (truth, r)
    })
}

/// Pixels over the whole image, its four extreme corners included.
fn probe_pixels() -> Vec<[f64; 2]> {
    let mut px = vec![
        [0.0, 0.0],
        [639.0, 0.0],
        [0.0, 479.0],
        [639.0, 479.0],
        [-0.4, 479.4],
    ];
    for i in 0..9 {
        for j in 0..7 {
            px.push([3.3 + 79.1 * i as f64, 1.7 + 79.3 * j as f64]);
        }
    }
    px
}

#[test]
fn surface_points_project_back_to_their_pixels() {
    let (_, r) = world();
    let mut seen = 0;
    for k in [0, 9, 23, 39] {
        for side in [Side::Left, Side::Right] {
            for px in probe_pixels() {
                let Some(p) = r.surface_point(k, side, px) else {
                    continue;
                };
                seen += 1;
                let back = r
                    .project(k, side, &p)
                    .unwrap_or_else(|| panic!("epoch {k} {side:?} {px:?}: own point hidden"));
                let err = (back[0] - px[0]).hypot(back[1] - px[1]);
                assert!(err < 0.01, "epoch {k} {side:?} {px:?} -> {back:?}");
            }
        }
    }
    // the street fills the images, their corners included (distortion shows there)
    assert!(
        seen >= 8 * 66,
        "only {seen} of {} probes hit the scene",
        8 * 68
    );
    for k in [0, 9, 23, 39] {
        for side in [Side::Left, Side::Right] {
            for c in &probe_pixels()[..4] {
                assert!(r.surface_point(k, side, *c).is_some(), "{k} {side:?} {c:?}");
            }
        }
    }
}

#[test]
fn right_camera_agrees_with_the_true_stereo_calibration() {
    let (truth, r) = world();
    let poses = truth.camera_poses();
    let mut compared = 0;
    for k in [0u32, 17, 38] {
        let cal = truth.stereo_at(k);
        let pose = &poses[k as usize];
        for px in probe_pixels() {
            let Some(p) = r.surface_point(k, Side::Left, px) else {
                continue;
            };
            // the same point through SimTruth's own frames: n' (datum units), C_cR^cL, b_LR
            let p_left = pose.rot.transpose() * (r.to_nprime(&p) - pose.pos);
            let left = cal.left.project(&p_left).unwrap().pixel;
            assert!(
                (left - Vector2::from(px)).norm() < 0.01,
                "{k} {px:?}: {left}"
            );
            let p_right = cal.rot_rl.transpose() * (p_left - cal.baseline);
            let Some(right) = r.project(k, Side::Right, &p) else {
                continue; // outside the right image or hidden from it
            };
            let expected = cal.right.project(&p_right).unwrap().pixel;
            assert!(
                (Vector2::from(right) - expected).norm() < 1e-6,
                "{k} {px:?}: {right:?} vs {expected}"
            );
            if k >= BUMP {
                // the calibration before the knock would put it elsewhere
                let s = &truth.stereo;
                let p_before = s.rot_rl.transpose() * (p_left - s.baseline);
                let before = s.right.project(&p_before).unwrap().pixel;
                assert!((before - expected).norm() > 1.0, "{k} {px:?}");
            }
            compared += 1;
        }
    }
    assert!(compared > 100, "{compared}");
}

/// A straight edge's crossing along a pixel row (`vertical` edge) or column, by the area
/// of the glass side over 2·hw + 1 pixels: exact for an area-sampled straight edge.
fn crossing(
    img: &[f32],
    at: i64,
    pred: f64,
    (vertical, glass_plus): (bool, bool),
    c: &GlassCorner,
    hw: i64,
) -> f64 {
    let (lo, hi) = (pred.round() as i64 - hw, pred.round() as i64 + hw);
    let mut area = 0.0;
    for k in lo..=hi {
        let (u, v) = if vertical { (k, at) } else { (at, k) };
        let g = img[(v * 640 + u) as usize] as f64;
        area += ((g - c.frame_value) / (c.glass_value - c.frame_value)).clamp(0.0, 1.0);
    }
    if glass_plus {
        hi as f64 + 0.5 - area
    } else {
        lo as f64 - 0.5 + area
    }
}

/// Least-squares line x = a + b·y through points (y, x).
fn fit(p: &[(f64, f64)]) -> (f64, f64) {
    let n = p.len() as f64;
    let (sy, sx) = p.iter().fold((0.0, 0.0), |a, q| (a.0 + q.0, a.1 + q.1));
    let (my, mx) = (sy / n, sx / n);
    let (syy, syx) = p.iter().fold((0.0, 0.0), |a, q| {
        (a.0 + (q.0 - my).powi(2), a.1 + (q.0 - my) * (q.1 - mx))
    });
    let b = syx / syy;
    (mx - b * my, b)
}

/// The glass corner in the image: the intersection of its two edges, each located on
/// five rows (or columns) 3–7 px from the corner.
fn locate(
    img: &[f32],
    r: &Renderer,
    (k, side): (u32, Side),
    c: &GlassCorner,
    hw: i64,
) -> Option<[f64; 2]> {
    let p = Vector2::from(c.pixel);
    let dir = |d: Vector3<f64>| {
        r.project(k, side, &(c.point + d * 0.2))
            .map(|q| (Vector2::from(q) - p).normalize())
    };
    let (ea, eu) = (dir(c.along)?, dir(c.up)?);
    // the up edge must be steep, the along edge flat enough for rows / columns
    if eu.x.abs() > 0.3 * eu.y.abs() || ea.y.abs() > 0.8 * ea.x.abs() {
        return None;
    }
    let mut up_pts = Vec::new();
    let mut along_pts = Vec::new();
    for s in 3..=7 {
        let v = (p.y + s as f64 * eu.y.signum()).round();
        let u_pred = p.x + (v - p.y) * eu.x / eu.y;
        up_pts.push((
            v,
            crossing(img, v as i64, u_pred, (true, ea.x > 0.0), c, hw),
        ));
        let u = (p.x + s as f64 * ea.x.signum()).round();
        let v_pred = p.y + (u - p.x) * ea.y / ea.x;
        along_pts.push((
            u,
            crossing(img, u as i64, v_pred, (false, eu.y > 0.0), c, hw),
        ));
    }
    let (a, b) = fit(&up_pts); // u = a + b v
    let (g, d) = fit(&along_pts); // v = g + d u
    let u = (a + b * g) / (1.0 - b * d);
    Some([u, g + d * u])
}

#[test]
fn rendered_glass_corners_sit_where_the_true_camera_puts_them() {
    let (_, r) = world();
    let mut errors = Vec::new();
    // epochs on straights, where fronts are flat for metres (curved ones are 0.5 m chords)
    for k in [9u32, 24, 38] {
        for side in [Side::Left, Side::Right] {
            let img = r.render_clean(k, side).unwrap();
            for c in r.glass_corners(k, side, 16.0, 0.3) {
                let p = Vector2::from(c.pixel);
                let frame_px = r
                    .project(k, side, &(c.point - c.along * c.frame_m))
                    .zip(r.project(k, side, &(c.point - c.up * c.frame_m)))
                    .map(|(a, b)| {
                        (Vector2::from(a) - p)
                            .norm()
                            .min((Vector2::from(b) - p).norm())
                    });
                let inside = p.x > 12.0 && p.x < 627.0 && p.y > 12.0 && p.y < 467.0;
                let contrast = (c.glass_value - c.frame_value).abs() > 60.0;
                // the crossing windows must end inside the frame
                let Some(hw) = frame_px.map(|f| ((f - 1.0).floor() as i64).min(3)) else {
                    continue;
                };
                if !(inside && contrast && hw >= 2) {
                    continue;
                }
                if let Some(q) = locate(&img, r, (k, side), &c, hw) {
                    errors.push((q[0] - p.x).hypot(q[1] - p.y));
                }
            }
        }
    }
    assert!(errors.len() >= 10, "only {} corners measured", errors.len());
    errors.sort_by(f64::total_cmp);
    let median = errors[errors.len() / 2];
    let max = errors[errors.len() - 1];
    assert!(
        median < 0.05 && max < 0.2,
        "median {median} max {max} over {}",
        errors.len()
    );
}

#[test]
fn images_are_deterministic_for_a_seed() {
    let (truth, r) = world();
    let a = r.render(5, Side::Right).unwrap();
    let again = Renderer::new(truth, RenderOptions::default());
    assert_eq!(a.data, again.render(5, Side::Right).unwrap().data);
    assert_eq!((a.width, a.height), (640, 480));
    let other = Renderer::new(
        truth,
        RenderOptions {
            seed: 4,
            ..RenderOptions::default()
        },
    );
    assert_ne!(a.data, other.render(5, Side::Right).unwrap().data);
    // the noise has the configured spread around the clean image
    let clean = r.render_clean(5, Side::Right).unwrap();
    let d: Vec<f64> = a
        .data
        .iter()
        .zip(&clean)
        .filter(|(_, c)| **c > 20.0 && **c < 235.0)
        .map(|(n, c)| *n as f64 - *c as f64)
        .collect();
    let rms = (d.iter().map(|x| x * x).sum::<f64>() / d.len() as f64).sqrt();
    let sigma = r.options().noise_sigma;
    let expected = (sigma * sigma + 1.0 / 12.0).sqrt();
    assert!(
        (rms - expected).abs() < 0.05 * expected,
        "{rms} vs {expected}"
    );
}

#[test]
fn out_of_range_queries_are_none() {
    let (_, r) = world();
    assert!(r.render(EPOCHS as u32, Side::Left).is_none());
    assert!(
        r.surface_point(EPOCHS as u32, Side::Left, [1.0, 1.0])
            .is_none()
    );
    assert!(r.surface_point(0, Side::Left, [f64::NAN, 1.0]).is_none());
    assert!(
        r.project(0, Side::Left, &Vector3::new(f64::NAN, 0.0, 0.0))
            .is_none()
    );
    let (rot, c) = r.pose(0, Side::Left).unwrap();
    // behind the camera
    assert!(
        r.project(0, Side::Left, &(c - rot.column(2) * 10.0))
            .is_none()
    );
}

#[test]
fn simulate_images_writes_readable_pgms() {
    let dir = std::env::temp_dir().join(format!("srecal-render-{}", std::process::id()));
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_srecal"))
        .args([
            "simulate", "--images", "--epochs", "3", "--points", "20", "--out",
        ])
        .arg(&dir)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    for side in ["left", "right"] {
        for k in 0..3 {
            let path = dir.join(side).join(format!("{k:06}.pgm"));
            let head = std::fs::read(&path).unwrap();
            assert!(
                head.starts_with(b"P5\n640 480\n255\n"),
                "{}",
                path.display()
            );
            let img = srecal::capture::pgm::read(&path).unwrap();
            let (w, h, data) = (img.width, img.height, img.data);
            assert_eq!((w, h, data.len()), (640, 480, 640 * 480));
            let mean = data.iter().map(|&x| x as f64).sum::<f64>() / data.len() as f64;
            assert!(mean > 40.0 && mean < 220.0, "{side} {k}: mean {mean}");
        }
        assert!(!dir.join(side).join("000003.pgm").exists());
    }
    for f in [
        "epochs.csv",
        "tracks.csv",
        "truth.json",
        "dataset.toml",
        "gpsins.csv",
    ] {
        assert!(dir.join(f).exists(), "{f}");
    }
    std::fs::remove_dir_all(&dir).ok();

    let bad = std::process::Command::new(env!("CARGO_BIN_EXE_srecal"))
        .args(["simulate", "--images", "--image-noise=-1", "--out"])
        .arg(&dir)
        .output()
        .unwrap();
    assert!(!bad.status.success());
    let err = String::from_utf8_lossy(&bad.stderr);
    assert!(
        err.contains("--image-noise") && !err.contains("panicked"),
        "{err}"
    );
}
