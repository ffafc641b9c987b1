use srecal::pose::Pose;
use srecal::sim::{SimOptions, simulate_with_truth};
fn main() {
    let (ds, truth) = simulate_with_truth(&SimOptions::paper(1));
    let mut pts = vec![nalgebra::Vector3::zeros(); 4096];
    for k in [5usize, 20, 24, 39, 45] {
        let a = &truth.cameras[k - 1];
        let b = &truth.cameras[k];
        for (pa, pg) in [(0.0f64, 0.0f64), (0.0, 1.0), (2.0, 0.0), (2.0, 1.0)] {
            let prev = Pose {
                rot: a.rot * srecal::so3::exp(&nalgebra::Vector3::new(0.0, pa.to_radians(), 0.0)),
                pos: a.pos,
            };
            let rel = a.rot.transpose() * b.rot;
            let guess = Pose {
                rot: prev.rot
                    * rel
                    * srecal::so3::exp(&nalgebra::Vector3::new(pg.to_radians(), 0.0, 0.0)),
                pos: prev.pos + prev.rot * (a.rot.transpose() * (b.pos - a.pos)),
            };
            let p = srecal::motion::solve_pose(
                &truth.stereo,
                &prev,
                &guess,
                ds.rows_of(k as u32),
                0.5,
                &mut pts,
            )
            .unwrap();
            let er = srecal::so3::log(&(rel.transpose() * (prev.rot.transpose() * p.rot)))
                .norm()
                .to_degrees();
            print!("{k} prevpert {pa} guesspert {pg}: rel rot err {er:.4} | ");
        }
        println!();
    }
}
