//! Image simulation figures: render time of a 640×480 stereo pair on one core, and how
//! much of each image the scene fills (sky fraction, image corners on a surface), and
//! the corner localisation error that each image noise level gives.
//!
//! cargo run --release --example render_bench [-- EPOCHS]

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use rand_distr::StandardNormal;
use srecal::render::{RenderOptions, Renderer, Side};
use srecal::sim::{SimOptions, simulate_with_truth};
use std::time::Instant;

/// CPU time of this thread (s), from /proc (10 ms ticks): the machine is shared, so wall
/// time alone would measure the neighbours.
fn thread_cpu_s() -> f64 {
    let stat = std::fs::read_to_string("/proc/thread-self/stat").unwrap_or_default();
    let after = stat.rsplit_once(')').map_or("", |s| s.1);
    let f: Vec<&str> = after.split_whitespace().collect();
    // fields 14 and 15 (utime, stime) are the 12th and 13th after the name
    let tick = |i: usize| f.get(i).and_then(|x| x.parse::<f64>().ok());
    tick(11)
        .zip(tick(12))
        .map_or(f64::NAN, |(u, s)| (u + s) / 100.0)
}

/// Strongest Shi–Tomasi corners (min eigenvalue of the 11×11 structure tensor), one per
/// 11×11 neighbourhood, at least 12 px inside the image.
fn corners(img: &[f32], w: usize, h: usize, max: usize) -> Vec<(usize, usize)> {
    let at = |x: usize, y: usize| img[y * w + x] as f64;
    let mut score = vec![0.0; w * h];
    for y in 12..h - 12 {
        for x in 12..w - 12 {
            let (mut a, mut b, mut c) = (0.0, 0.0, 0.0);
            for v in y - 5..=y + 5 {
                for u in x - 5..=x + 5 {
                    let gx = 0.5 * (at(u + 1, v) - at(u - 1, v));
                    let gy = 0.5 * (at(u, v + 1) - at(u, v - 1));
                    (a, b, c) = (a + gx * gx, b + gx * gy, c + gy * gy);
                }
            }
            score[y * w + x] = 0.5 * (a + c) - (0.25 * (a - c).powi(2) + b * b).sqrt();
        }
    }
    let mut picked: Vec<(f64, usize, usize)> = Vec::new();
    for y in 12..h - 12 {
        for x in 12..w - 12 {
            let s = score[y * w + x];
            let is_max = (y - 5..=y + 5)
                .all(|v| (x - 5..=x + 5).all(|u| score[v * w + u] <= s || (u, v) == (x, y)));
            if s > 0.0 && is_max {
                picked.push((s, x, y));
            }
        }
    }
    picked.sort_by(|p, q| q.0.total_cmp(&p.0));
    picked.iter().take(max).map(|p| (p.1, p.2)).collect()
}

fn bilinear(img: &[f32], w: usize, x: f64, y: f64) -> f64 {
    let (x0, y0) = (x.floor(), y.floor());
    let (fx, fy) = (x - x0, y - y0);
    let i = y0 as usize * w + x0 as usize;
    let p = |k: usize| img[k] as f64;
    (1.0 - fy) * ((1.0 - fx) * p(i) + fx * p(i + 1))
        + fy * ((1.0 - fx) * p(i + w) + fx * p(i + w + 1))
}

/// Translation-only Lucas–Kanade of A's 11×11 patch at (x, y) into B, from zero shift.
fn track(a: &[f32], b: &[f32], w: usize, (x, y): (usize, usize)) -> Option<[f64; 2]> {
    let mut d = [0.0, 0.0];
    for _ in 0..20 {
        let (mut h, mut g) = ([0.0; 3], [0.0; 2]);
        for v in y - 5..=y + 5 {
            for u in x - 5..=x + 5 {
                let (bx, by) = (u as f64 + d[0], v as f64 + d[1]);
                let gx = 0.5 * (bilinear(b, w, bx + 1.0, by) - bilinear(b, w, bx - 1.0, by));
                let gy = 0.5 * (bilinear(b, w, bx, by + 1.0) - bilinear(b, w, bx, by - 1.0));
                let e = bilinear(b, w, bx, by) - a[v * w + u] as f64;
                h = [h[0] + gx * gx, h[1] + gx * gy, h[2] + gy * gy];
                g = [g[0] + gx * e, g[1] + gy * e];
            }
        }
        let det = h[0] * h[2] - h[1] * h[1];
        if det.abs() < 1e-9 {
            return None;
        }
        let step = [
            -(h[2] * g[0] - h[1] * g[1]) / det,
            -(h[0] * g[1] - h[1] * g[0]) / det,
        ];
        d = [d[0] + step[0], d[1] + step[1]];
        if d[0].abs() > 3.0 || d[1].abs() > 3.0 {
            return None;
        }
        if step[0].hypot(step[1]) < 1e-4 {
            break;
        }
    }
    Some(d)
}

/// The clean image plus Gaussian noise, rounded and clamped like the renderer's.
fn noisy(clean: &[f32], sigma: f64, rng: &mut StdRng) -> Vec<f32> {
    clean
        .iter()
        .map(|&v| {
            (v as f64 + sigma * rng.sample::<f64, _>(StandardNormal))
                .round()
                .clamp(0.0, 255.0) as f32
        })
        .collect()
}

/// Corner localisation against image noise: the 850 strongest corners (the paper's
/// points per epoch) of an image are
/// tracked (11×11 Lucas–Kanade, the front end's patch size) from one noisy copy of the
/// image to another; the shift's RMS per coordinate over √2 is one image's localisation
/// error. Noise-free, the shift is 0, so the figure is the noise's share alone.
fn noise_table(r: &Renderer, epochs: &[u32]) {
    let (w, h) = (r.size().0 as usize, r.size().1 as usize);
    let cleans: Vec<Vec<f32>> = epochs
        .iter()
        .map(|&k| r.render_clean(k, Side::Left).unwrap())
        .collect();
    let found: Vec<Vec<(usize, usize)>> = cleans.iter().map(|c| corners(c, w, h, 850)).collect();
    println!(
        "\n| image noise σ (grey levels) | corner localisation RMS per coordinate (px) | median abs (px) | lost (%) |"
    );
    println!("|---|---|---|---|");
    let mut rng = StdRng::seed_from_u64(7);
    for sigma in [1.0, 2.0, 4.0, 8.0, 12.0, 16.0, 24.0, 32.0, 48.0] {
        let (mut e2, mut all, mut lost, mut n) = (0.0, Vec::new(), 0, 0);
        for (clean, pts) in cleans.iter().zip(&found) {
            let (a, b) = (noisy(clean, sigma, &mut rng), noisy(clean, sigma, &mut rng));
            for &p in pts {
                n += 1;
                match track(&a, &b, w, p) {
                    Some(d) => {
                        e2 += (d[0] * d[0] + d[1] * d[1]) / 2.0;
                        all.extend(d.map(|x| x.abs() / 2f64.sqrt()));
                    }
                    None => lost += 1,
                }
            }
        }
        let rms = (e2 / all.len().max(1) as f64).sqrt() / 2f64.sqrt();
        println!(
            "| {sigma} | {rms:.3} | {:.3} | {:.1} |",
            median(all),
            100.0 * lost as f64 / n as f64
        );
    }
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() {
    let epochs: usize = std::env::args()
        .nth(1)
        .and_then(|a| a.parse().ok())
        .unwrap_or(92);
    let o = SimOptions {
        epochs,
        points_per_epoch: 50,
        ..SimOptions::paper(1)
    };
    let (_, truth) = simulate_with_truth(&o);
    let r = Renderer::new(&truth, RenderOptions::default());
    let (w, h) = r.size();
    let corners = [
        [0.0, 0.0],
        [w as f64 - 1.0, 0.0],
        [0.0, h as f64 - 1.0],
        [w as f64 - 1.0, h as f64 - 1.0],
    ];
    let (mut times, mut sky, mut corner_hits) = (Vec::new(), Vec::new(), 0usize);
    let mut cpu = 0.0;
    let step = (epochs / 12).max(1);
    let picked: Vec<u32> = (0..epochs as u32).step_by(step).collect();
    for &k in &picked {
        let (t, c) = (Instant::now(), thread_cpu_s());
        let pair = [Side::Left, Side::Right].map(|s| r.render(k, s).unwrap());
        times.push(t.elapsed().as_secs_f64());
        cpu += thread_cpu_s() - c;
        for (s, img) in [Side::Left, Side::Right].iter().zip(&pair) {
            let mut n_sky = 0;
            for v in (0..h).step_by(4) {
                for u in (0..w).step_by(4) {
                    n_sky += r.surface_point(k, *s, [u as f64, v as f64]).is_none() as usize;
                }
            }
            sky.push(n_sky as f64 / ((w / 4) * (h / 4)) as f64);
            corner_hits += corners
                .iter()
                .filter(|c| r.surface_point(k, *s, **c).is_some())
                .count();
            assert_eq!(img.data.len(), (w * h) as usize);
        }
    }
    println!("| quantity | median | max |");
    println!("|---|---|---|");
    println!(
        "| stereo pair render time, 1 core, {}x{} rays/px (s) | {:.3} | {:.3} |",
        r.options().supersample,
        r.options().supersample,
        median(times.clone()),
        times.iter().cloned().fold(0.0, f64::max)
    );
    println!(
        "| stereo pair CPU time, mean (s) | {:.3} | |",
        cpu / picked.len() as f64
    );
    println!(
        "| sky fraction per image | {:.3} | {:.3} |",
        median(sky.clone()),
        sky.iter().cloned().fold(0.0, f64::max)
    );
    println!(
        "image corners on a surface: {corner_hits} of {} ({} epochs x 2 cameras x 4)",
        picked.len() * 8,
        picked.len()
    );
    noise_table(&r, &picked[..4.min(picked.len())]);
}
