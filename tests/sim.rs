use srecal::sim::*;
use std::collections::HashMap;

fn track_lengths(d: &srecal::dataset::Dataset) -> f64 {
    let mut m: HashMap<u64, usize> = HashMap::new();
    for r in &d.rows { *m.entry(r.track.unwrap()).or_default() += 1; }
    m.values().map(|&n| (n + 1) as f64).sum::<f64>() / m.len() as f64
}

#[test]
fn report() {
    for seed in 1..=3 {
        for pts in [185, 850] {
            let mut o = SimOptions::paper(seed);
            o.points_per_epoch = pts;
            let t = std::time::Instant::now();
            let (d, tr) = simulate_with_truth(&o);
            let el = t.elapsed();
            let rpe = d.rows.len() as f64 / (d.epochs.len() - 1) as f64;
            println!("seed {seed} pts {pts}: rows/epoch {rpe:.1} track {:.3} landmarks {} time {:?}", track_lengths(&d), tr.landmarks.len(), el);
        }
    }
}

#[test]
fn traj_report() {
    let (_, tr) = simulate_with_truth(&SimOptions { points_per_epoch: 10, ..SimOptions::paper(1) });
    let tj = tr.trajectory;
    let (mut vmin, mut vmax, mut vsum, mut rmax, mut n) = (1e9f64, 0f64, 0.0, 0f64, 0);
    let (mut hmin, mut hmax, mut rl, mut pt, mut dmax) = (1e9f64, -1e9f64, 0f64, 0f64, 0f64);
    let mut t = 999.0;
    while t < 1013.2 {
        let v = tj.speed(t); vmin = vmin.min(v); vmax = vmax.max(v); vsum += v; n += 1;
        let (r, p, h) = tj.euler(t);
        let (_, _, h2) = tj.euler(t + 1e-4);
        rmax = rmax.max(((h2 - h) / 1e-4).abs().to_degrees());
        hmin = hmin.min(h.to_degrees()); hmax = hmax.max(h.to_degrees());
        rl = rl.max(r.abs().to_degrees()); pt = pt.max(p.abs().to_degrees());
        dmax = dmax.max(tj.body(t).1.z.abs());
        t += 0.01;
    }
    println!("speed {vmin:.2}..{vmax:.2} mean {:.2}; heading {hmin:.1}..{hmax:.1}; rate max {rmax:.2} deg/s; roll {rl:.2} pitch {pt:.2}; |down| {dmax:.2}; end {:?}", vsum / n as f64, tj.body(1013.13).1);
}
