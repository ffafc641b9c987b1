use srecal::pose::Pose;
use srecal::reprojection::Geometry;
use srecal::sim::{SimOptions, simulate_with_truth};
fn main() {
    let (ds, truth) = simulate_with_truth(&SimOptions::paper(1));
    for par in [0.0f64, 0.5, 1.0, 2.0, 3.0] {
        let geo = Geometry {
            min_parallax: par.to_radians(),
            ..Geometry::default()
        };
        let mut all = vec![];
        let mut fails = 0;
        for e in ds.epochs.iter().skip(1) {
            let k = e.index as usize;
            let p0 = Pose {
                rot: truth.cameras[k - 1].rot,
                pos: truth.cameras[k - 1].pos,
            };
            let p1 = Pose {
                rot: truth.cameras[k].rot,
                pos: truth.cameras[k].pos,
            };
            for r in ds.rows_of(e.index) {
                match srecal::sre::sre_rows(&truth.stereo, &p0, &p1, &r.cur, &r.prev, 0.5, &geo) {
                    Ok(s) => all.push(s.chi2),
                    Err(_) => fails += 1,
                }
            }
        }
        all.sort_by(|a, b| a.partial_cmp(b).unwrap());
        let n = all.len() as f64;
        let mean = all.iter().sum::<f64>() / n;
        let tail = |q: f64| all.iter().filter(|&&x| x > q).count() as f64 / n;
        print!("parallax {par}: ");
        println!(
            "n {} fails {fails} mean chi2 {mean:.3} median {:.3} frac>9.21 {:.4} (0.01) frac>13.8 {:.4} (0.001)",
            all.len(),
            all[all.len() / 2],
            tail(9.21),
            tail(13.82)
        );
    }
}
