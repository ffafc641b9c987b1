use srecal::batch::collect_tracks;
use srecal::pose::Pose;
use srecal::reprojection::{Geometry, triangulate};
use srecal::sim::{SimOptions, simulate_with_truth};
fn main() {
    let (ds, truth) = simulate_with_truth(&SimOptions {
        outlier_fraction: 0.2,
        ..SimOptions::paper(5)
    });
    let poses: Vec<Pose> = truth
        .cameras
        .iter()
        .map(|p| Pose {
            rot: p.rot,
            pos: p.pos,
        })
        .collect();
    let tracks = collect_tracks(&ds);
    let geo = Geometry::default();
    let mut hist = std::collections::BTreeMap::new();
    let (mut acc, mut accsum, mut accdof, mut rej) = (0, 0.0, 0usize, 0);
    for t in &tracks {
        let m = t.obs().len();
        let e0 = t.first_epoch as usize;
        if let Ok((_, c)) = triangulate(&truth.stereo, &poses[e0..e0 + m], t.obs(), 0.5, &geo) {
            let dof = 4 * m - 3;
            if c <= srecal::chi2::quantile(dof, 0.999) {
                acc += 1;
                accsum += c;
                accdof += dof;
                let b = ((c / dof as f64) * 2.0).floor() as i64;
                *hist.entry((m, b)).or_insert(0) += 1;
            } else {
                rej += 1;
            }
        }
    }
    println!(
        "tracks {} accepted {acc} rejected {rej} accepted chi2/dof {:.3}",
        tracks.len(),
        accsum / accdof as f64
    );
    for ((m, b), n) in hist.iter().filter(|(k, _)| k.1 >= 4) {
        println!("len {m} chi2/dof bin {:.1}: {n}", *b as f64 / 2.0);
    }
}
