//! Step-1 acceptance from images: the paper replica rendered (640×480, the renderer's
//! default noise), calibrated through the image front end from the nominal start in full
//! mode, over seeds. Printed as a Markdown table: map errors (ray and ideal-point, per
//! camera) of the final estimate against the truth, the rows' outlier rate against the
//! renderer's truth, the share of the 17 parameters with |error|/σ ≤ 3 and the worst
//! |error|/σ. The step-1 issue's bounds, doubled, are what these are held to.
//!
//!     cargo run --release --example image_acceptance -- [seeds=5] [epochs=92]

use srecal::document::{CameraDoc, Document};
use srecal::estimator::Mode;
use srecal::imaging::demo;

/// (error, σ) of the 17 step-1 parameters, paper units.
fn errors(est: &Document, truth: &Document) -> Vec<(f64, f64)> {
    let cam = |e: &CameraDoc, t: &CameraDoc| {
        let s = &e.sigma;
        vec![
            (e.f - t.f, s.f),
            (e.cx - t.cx, s.cx),
            (e.cy - t.cy, s.cy),
            (e.k1 - t.k1, s.k1),
            (e.k2 - t.k2, s.k2),
            (e.k3 - t.k3, s.k3),
        ]
    };
    let mut v = cam(&est.left, &truth.left);
    v.extend(cam(&est.right, &truth.right));
    let (es, ts) = (&est.stereo, &truth.stereo);
    for i in 1..3 {
        v.push((es.baseline_m[i] - ts.baseline_m[i], es.sigma.baseline_m[i]));
    }
    let (a, b) = (
        srecal::so3::from_rotvec_deg(es.rotation_right_to_left.rotvec_deg),
        srecal::so3::from_rotvec_deg(ts.rotation_right_to_left.rotvec_deg),
    );
    let d = srecal::so3::log(&(b.transpose() * a));
    for i in 0..3 {
        v.push((d[i].to_degrees(), es.sigma.rotvec_deg[i]));
    }
    v
}

fn main() {
    let args: Vec<u64> = std::env::args()
        .skip(1)
        .filter_map(|a| a.parse().ok())
        .collect();
    let seeds = args.first().copied().unwrap_or(5);
    let epochs = args.get(1).copied().unwrap_or(92) as usize;
    println!(
        "| seed | epochs | rows/epoch | outliers % (strict / ±0.5 px) | map L / R px | ideal map L / R px | focal error L / R σ | \\|err\\|/σ ≤ 3 | worst \\|err\\|/σ | s |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|");
    let (mut within, mut total) = (0, 0);
    for seed in 1..=seeds {
        let d = match demo(seed, epochs, Mode::Full, false, false) {
            Ok(d) => d,
            Err(e) => {
                eprintln!("seed {seed}: {e}");
                continue;
            }
        };
        let rows: usize = d.run.stats.iter().map(|s| s.rows).sum();
        let [bad, wrong] = d.outlier_counts();
        let m = d.map_errors().unwrap_or([f64::NAN; 4]);
        let (Some(last), Some(truth)) = (d.run.docs.last(), d.dataset.truth.as_ref()) else {
            continue;
        };
        let signed: Vec<f64> = errors(last, truth).iter().map(|(e, s)| e / s).collect();
        let z: Vec<f64> = signed.iter().map(|x| x.abs()).collect();
        let ok = z.iter().filter(|&&x| x <= 3.0).count();
        within += ok;
        total += z.len();
        println!(
            "| {seed} | {epochs} | {:.0} | {:.2} / {:.2} | {:.3} / {:.3} | {:.3} / {:.3} | {:+.2} / {:+.2} | {ok}/{} | {:.2} | {:.0} |",
            rows as f64 / (epochs - 1) as f64,
            100.0 * bad as f64 / rows.max(1) as f64,
            100.0 * wrong as f64 / rows.max(1) as f64,
            m[0],
            m[1],
            m[2],
            m[3],
            signed[0],
            signed[6],
            z.len(),
            z.iter().fold(0.0f64, |a, &b| a.max(b)),
            d.seconds
        );
    }
    println!(
        "\n|err|/σ ≤ 3 in {within} of {total} seed-parameter pairs ({:.1} %)",
        100.0 * within as f64 / total.max(1) as f64
    );
}
