//! The front end on the rendered paper replica (src/render.rs: the simulated street
//! through the TRUE cameras), measured against the renderer's truth, then fed to the
//! estimator:
//!
//!     cargo run --release --example frontend_sim -- [epochs=20]
//!
//! A row is an outlier when any of its four pixels lies more than 2 px from where the
//! surface point seen at its previous left pixel projects (through the true pose and
//! model, occlusion included) into that view, or when the point is not visible there.
//! Measured with the true calibration and motion (the front end's own error), with and
//! without the motion gate, and end to end: the estimator's running calibration guiding
//! the front end from the nominal start, with the map error at the end.

use srecal::calib::StereoCalibration;
use srecal::dataset::Row;
use srecal::estimator::{Estimator, Mode};
use srecal::frontend::{Config, FrontEnd, Geometry, RelativeMotion};
use srecal::metrics::map_error;
use srecal::offline::{PriorSigmas, config, nominal_calibration};
use srecal::render::{RenderOptions, Renderer, Side};
use srecal::sim::{SimOptions, simulate_with_truth};

use srecal::imaging::{is_outlier as outlier, is_outlier_within as outlier_within};

/// Why a row is an outlier: 0 no surface point, 1 + view (hidden / outside), 4 + view
/// (> 2 px), views 0 = right k−1, 1 = left k, 2 = right k.
fn reason(r: &Renderer, row: &Row) -> Option<usize> {
    let k = row.epoch;
    let Some(x) = r.surface_point(k - 1, Side::Left, [row.prev[0], row.prev[1]]) else {
        return Some(0);
    };
    let views = [
        (k - 1, Side::Right, [row.prev[2], row.prev[3]]),
        (k, Side::Left, [row.cur[0], row.cur[1]]),
        (k, Side::Right, [row.cur[2], row.cur[3]]),
    ];
    for (i, (e, s, px)) in views.iter().enumerate() {
        match r.project(*e, *s, &x) {
            Some(p) if ((p[0] - px[0]).powi(2) + (p[1] - px[1]).powi(2)).sqrt() > 2.0 => {
                return Some(4 + i);
            }
            None => return Some(1 + i),
            _ => {}
        }
    }
    None
}

/// DIAG2: for an outlier row, each view's unoccluded projection of the true point, the
/// measured pixel's offset from it, and the depth of the point against the depth of the
/// surface actually seen at the measured pixel (m).
fn explain(r: &Renderer, row: &Row) {
    use srecal::camera::CameraModel;
    let k = row.epoch;
    let Some(x) = r.surface_point(k - 1, Side::Left, [row.prev[0], row.prev[1]]) else {
        eprintln!("  no surface at left k-1");
        return;
    };
    let views = [
        ("R k-1", k - 1, Side::Right, [row.prev[2], row.prev[3]]),
        ("L k", k, Side::Left, [row.cur[0], row.cur[1]]),
        ("R k", k, Side::Right, [row.cur[2], row.cur[3]]),
    ];
    let mut line = format!("ep {k} L k-1 ({:.1},{:.1})", row.prev[0], row.prev[1]);
    for (name, e, s, px) in views {
        let (rot, c) = r.pose(e, s).unwrap();
        let xc = rot.transpose() * (x - c);
        let p = r.model(e, s).unwrap().project(&xc).map(|p| p.pixel);
        let seen = r
            .surface_point(e, s, px)
            .map(|y| (rot.transpose() * (y - c)).z);
        let vis = r.project(e, s, &x).is_some();
        match p {
            Some(p) => {
                line += &format!(
                    " | {name} d=({:+.2},{:+.2}) z {:.2} seen z {:.2} vis {vis}",
                    px[0] - p.x,
                    px[1] - p.y,
                    xc.z,
                    seen.unwrap_or(f64::NAN)
                )
            }
            None => {
                line += &format!(
                    " | {name} no projection xc ({:.2},{:.2},{:.2}) seen z {:.2}",
                    xc.x,
                    xc.y,
                    xc.z,
                    seen.unwrap_or(f64::NAN)
                )
            }
        }
    }
    // the 4 measured pixels' own consistency: the point closest to their 4 true rays
    let all = [
        (k - 1, Side::Left, [row.prev[0], row.prev[1]]),
        (k - 1, Side::Right, [row.prev[2], row.prev[3]]),
        (k, Side::Left, [row.cur[0], row.cur[1]]),
        (k, Side::Right, [row.cur[2], row.cur[3]]),
    ];
    let (mut a, mut b) = (
        nalgebra::Matrix3::<f64>::zeros(),
        nalgebra::Vector3::<f64>::zeros(),
    );
    for (e, s, px) in all {
        let (rot, c) = r.pose(e, s).unwrap();
        let d = (rot
            * r.model(e, s)
                .unwrap()
                .unproject(&nalgebra::Vector2::new(px[0], px[1]))
                .ray)
            .normalize();
        let p = nalgebra::Matrix3::identity() - d * d.transpose();
        a += p;
        b += p * c;
    }
    if let Some(y) = a.lu().solve(&b) {
        line += " | 4-view residuals";
        for (e, s, px) in all {
            let (rot, c) = r.pose(e, s).unwrap();
            match r.model(e, s).unwrap().project(&(rot.transpose() * (y - c))) {
                Some(p) => {
                    line += &format!(
                        " {:.2}",
                        ((p.pixel.x - px[0]).powi(2) + (p.pixel.y - px[1]).powi(2)).sqrt()
                    )
                }
                None => line += " -",
            }
        }
        line += &format!(" (|y - x| {:.2} m)", (y - x).norm());
    }
    eprintln!("{line}");
}

fn main() {
    let epochs: usize = std::env::args()
        .nth(1)
        .and_then(|a| a.parse().ok())
        .unwrap_or(20);
    let (ds, truth) = simulate_with_truth(&SimOptions {
        epochs,
        ..SimOptions::paper(1)
    });
    let t0 = std::time::Instant::now();
    let r = Renderer::new(&truth, RenderOptions::default());
    let frames: Vec<_> = (0..epochs as u32)
        .map(|k| {
            (
                r.render(k, Side::Left).unwrap(),
                r.render(k, Side::Right).unwrap(),
            )
        })
        .collect();
    eprintln!(
        "rendered {epochs} epochs in {:.1} s",
        t0.elapsed().as_secs_f64()
    );
    let poses = truth.camera_poses();
    let (w, h) = r.size();

    println!(
        "| run | rows / epoch | outliers | outlier rate | outliers, ±0.5 px edge attribution |"
    );
    println!("|---|---:|---:|---:|---:|");
    let runs = [
        (
            "true calibration, defaults (gate 2 px, SAD ≤ 20, uniqueness 0.8 (temporal 0.9), discontinuity check 5 px stereo / 3 px temporal (left and right), 60 corners per cell, 6 px apart)",
            Config::default(),
        ),
        (
            "true calibration, previous defaults (no discontinuity check, 30 corners per cell, 8 px apart)",
            Config {
                edge_offset_px: 0,
                temporal_edge_offset_px: 0,
                harris: srecal::frontend::harris::HarrisConfig::default(),
                min_distance_px: 8.0,
                ..Config::default()
            },
        ),
        (
            "true calibration, no discontinuity check",
            Config {
                edge_offset_px: 0,
                temporal_edge_offset_px: 0,
                ..Config::default()
            },
        ),
        (
            "true calibration, stereo discontinuity check only",
            Config {
                temporal_edge_offset_px: 0,
                ..Config::default()
            },
        ),
        (
            "true calibration, no gate",
            Config {
                gate_px: f64::INFINITY,
                ..Config::default()
            },
        ),
    ];
    let sweep: Vec<(String, Config)> = std::env::var("SWEEP")
        .ok()
        .map(|v| {
            v.split(',')
                .map(|t| {
                    let p: Vec<f64> = t.split('/').map(|x| x.parse().unwrap()).collect();
                    (
                        format!("sweep {t}"),
                        Config {
                            temporal_edge_offset_px: p[3] as i32,
                            edge_continued: p[4] != 0.0,
                            disparity_gate_px: p[5],
                            harris: srecal::frontend::harris::HarrisConfig {
                                threshold: p[6] as f32,
                                per_cell: p[7] as usize,
                                ..Default::default()
                            },
                            min_distance_px: p[8],
                            edge_max_mean_sad: p[9],
                            edge_offset_px: p[0] as i32,
                            edge_tol_px: p[1] as i32,
                            gate_px: p[2],
                            ..Config::default()
                        },
                    )
                })
                .collect()
        })
        .unwrap_or_default();
    let runs: Vec<(String, Config)> = if sweep.is_empty() {
        runs.into_iter().map(|(n, c)| (n.to_string(), c)).collect()
    } else {
        sweep
    };
    for (name, cfg) in runs {
        let mut fe = FrontEnd::new(w, h, cfg);
        let (mut rows, mut bad, mut bad_edge) = (0, 0, 0);
        let mut why = [0usize; 7];
        for (k, (l, rt)) in frames.iter().enumerate() {
            let m = (k > 0).then(|| RelativeMotion::from_poses(&poses[k - 1], &poses[k]));
            let geo = Geometry {
                calib: truth.stereo_at(k as u32),
                epipolar_sigma_px: 0.3,
                motion: m.as_ref(),
            };
            fe.process(k as u32, l, rt, &geo).unwrap();
            rows += fe.rows().len();
            bad += fe.rows().iter().filter(|row| outlier(&r, row)).count();
            bad_edge += fe
                .rows()
                .iter()
                .filter(|row| outlier_within(&r, row, 0.5))
                .count();
            for row in fe.rows() {
                if let Some(i) = reason(&r, row) {
                    why[i] += 1;
                    if std::env::var("DIAG2").is_ok() {
                        explain(&r, row);
                    }
                    if std::env::var("DIAG").is_ok() && (i == 2 || i == 1) {
                        let x = r
                            .surface_point(row.epoch - 1, Side::Left, [row.prev[0], row.prev[1]])
                            .unwrap();
                        let e = row.epoch;
                        let d = |s, ep| {
                            r.surface_point(
                                ep,
                                s,
                                if s == Side::Left {
                                    [row.cur[0], row.cur[1]]
                                } else {
                                    [row.prev[2], row.prev[3]]
                                },
                            )
                            .map(|y| (y - x).norm())
                        };
                        eprintln!(
                            "why {i} ep {e} prev {:?} cur {:?} dist-to-seen-point {:?} {:?}",
                            row.prev,
                            row.cur,
                            d(Side::Left, e),
                            d(Side::Right, e - 1)
                        );
                    }
                }
            }
        }
        eprintln!("{name}: by reason {why:?}");
        println!(
            "| {name} | {:.0} | {bad} | {:.2} % | {:.2} % |",
            rows as f64 / (epochs - 1) as f64,
            100.0 * bad as f64 / rows.max(1) as f64,
            100.0 * bad_edge as f64 / rows.max(1) as f64
        );
    }

    // end to end: front end → estimator, the estimate guiding the matching
    let mut est = Estimator::new(
        nominal_calibration(&ds),
        config(&ds, Mode::Paper, &PriorSigmas::default()),
    );
    let mut fe = FrontEnd::new(w, h, Config::default());
    let (mut rows, mut bad, mut bad_edge) = (0, 0, 0);
    for (k, (l, rt)) in frames.iter().enumerate() {
        let m = (k > 0).then(|| RelativeMotion::from_poses(&poses[k - 1], &poses[k]));
        let cal: StereoCalibration = est.calibration().clone();
        // vertical epipolar uncertainty: wide while the estimate is young
        let sigma = if k < 5 { 3.0 } else { 1.0 };
        let geo = Geometry {
            calib: &cal,
            epipolar_sigma_px: sigma,
            motion: m.as_ref(),
        };
        fe.process(k as u32, l, rt, &geo).unwrap();
        rows += fe.rows().len();
        bad += fe.rows().iter().filter(|row| outlier(&r, row)).count();
        bad_edge += fe
            .rows()
            .iter()
            .filter(|row| outlier_within(&r, row, 0.5))
            .count();
        est.process(k as u32, fe.rows());
    }
    println!(
        "| end to end (estimator's calibration) | {:.0} | {bad} | {:.2} % | {:.2} % |",
        rows as f64 / (epochs - 1) as f64,
        100.0 * bad as f64 / rows.max(1) as f64,
        100.0 * bad_edge as f64 / rows.max(1) as f64
    );
    let (tl, tr) = (&truth.stereo.left, &truth.stereo.right);
    let c = est.calibration();
    println!();
    println!("| after {epochs} epochs | left map error px | right map error px |");
    println!("|---|---:|---:|");
    println!(
        "| estimator fed by the front end | {:.2} | {:.2} |",
        map_error(&c.left, tl, w, h),
        map_error(&c.right, tr, w, h)
    );
    let n = nominal_calibration(&ds);
    println!(
        "| nominal start | {:.2} | {:.2} |",
        map_error(&n.left, tl, w, h),
        map_error(&n.right, tr, w, h)
    );
}
