use srecal::estimator::Estimator;
use srecal::estimator::Mode;
use srecal::offline::{PriorSigmas, config};
use srecal::sim::{SimOptions, simulate_with_truth};
fn main() {
    let (ds, truth) = simulate_with_truth(&SimOptions::paper(1));
    let cfg = config(&ds, Mode::Full, &PriorSigmas::default());
    let mut est = Estimator::new(truth.stereo.clone(), cfg);
    for e in &ds.epochs {
        let rep = est.process(e.index, ds.rows_of(e.index));
        let tp = &truth.cameras[e.index as usize];
        let dr = srecal::so3::log(&(tp.rot.transpose() * rep.pose.rot))
            .norm()
            .to_degrees();
        let dp = (tp.pos - rep.pose.pos).norm();
        let st = est.state();
        let worst = st
            .slots
            .iter()
            .map(|s| {
                let t = &truth.cameras[s.epoch as usize];
                (
                    srecal::so3::log(&(t.rot.transpose() * s.pose.rot))
                        .norm()
                        .to_degrees(),
                    (t.pos - s.pose.pos).norm(),
                )
            })
            .fold((0.0f64, 0.0f64), |a, b| (a.0.max(b.0), a.1.max(b.1)));
        let n = st.slots.len();
        let (rel_r, rel_x) = if n >= 2 {
            let (a, b) = (&st.slots[n - 2], &st.slots[n - 1]);
            let (ta, tb) = (
                &truth.cameras[a.epoch as usize],
                &truth.cameras[b.epoch as usize],
            );
            let er = a.pose.rot.transpose() * b.pose.rot;
            let tr = ta.rot.transpose() * tb.rot;
            let ex = a.pose.rot.transpose() * (b.pose.pos - a.pose.pos);
            let tx = ta.rot.transpose() * (tb.pos - ta.pos);
            (
                srecal::so3::log(&(tr.transpose() * er)).norm().to_degrees(),
                (ex - tx).norm(),
            )
        } else {
            (0.0, 0.0)
        };
        let mut pts = vec![nalgebra::Vector3::zeros(); 4096];
        if n >= 2 {
            let (a, b) = (&st.slots[n - 2], &st.slots[n - 1]);
            let (ta, tb) = (
                &truth.cameras[a.epoch as usize],
                &truth.cameras[b.epoch as usize],
            );
            for (name, cal) in [
                ("est", est.calibration().clone()),
                ("true", truth.stereo.clone()),
            ] {
                if let Some(p) = srecal::motion::solve_pose(
                    &cal,
                    &a.pose,
                    &b.pose,
                    ds.rows_of(b.epoch),
                    0.5,
                    &mut pts,
                ) {
                    let er = a.pose.rot.transpose() * p.rot;
                    let tr = ta.rot.transpose() * tb.rot;
                    print!(
                        "ms-{name} {:.4} ",
                        srecal::so3::log(&(tr.transpose() * er)).norm().to_degrees()
                    );
                } else {
                    print!("ms-{name} fail ");
                }
            }
        }
        let orth = st
            .slots
            .iter()
            .map(|s| (s.pose.rot.transpose() * s.pose.rot - nalgebra::Matrix3::identity()).norm())
            .fold(0.0f64, f64::max);
        let orl = (est.calibration().rot_rl.transpose() * est.calibration().rot_rl
            - nalgebra::Matrix3::identity())
        .norm();
        print!("orth {orth:.1e} {orl:.1e} ");
        print!(
            "rel {:.4} {:.4} chi2/dof {:.2} ",
            rel_r,
            rel_x,
            rep.stats.chi2 / rep.stats.dof.max(1) as f64
        );
        println!(
            "{:3} acc {:4} rej {:?} passes {} solved {} newest dR {:.4} dX {:.4} window worst {:.4} {:.4} df {:.3}",
            e.index,
            rep.stats.accepted,
            rep.stats.rejected,
            rep.stats.passes,
            rep.stats.pose_solved,
            dr,
            dp,
            worst.0,
            worst.1,
            est.calibration().left.p[0] - truth.stereo.left.p[0]
        );
    }
}
