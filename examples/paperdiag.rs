use srecal::estimator::{Estimator, Mode};
use srecal::offline::{PriorSigmas, config};
use srecal::sim::{SimOptions, simulate_with_truth};
fn main() {
    let (ds, truth) = simulate_with_truth(&SimOptions::paper(1));
    let cfg = config(&ds, Mode::Paper, &PriorSigmas::default());
    let mut est = Estimator::new(truth.stereo.clone(), cfg);
    for e in ds.epochs.iter().take(25) {
        let rep = est.process(e.index, ds.rows_of(e.index));
        let c = est.calibration();
        let st = est.state();
        let n = st.slots.len();
        let s = &st.slots[n - 1];
        let t = &truth.cameras[s.epoch as usize];
        let dr = srecal::so3::log(&(t.rot.transpose() * s.pose.rot))
            .norm()
            .to_degrees();
        let dx = (t.pos - s.pose.pos).norm();
        let rr = srecal::so3::rotvec_deg(&(truth.stereo.rot_rl.transpose() * c.rot_rl));
        println!(
            "{:3} acc {:4} rej {:?} passes {} div {} chi2/dof {:.2} df {:+.2} dcx {:+.2} k1 {:+.3} rot {:+.3} {:+.3} {:+.3} b {:+.4} {:+.4} pose dR {:.3} dX {:.3}",
            e.index,
            rep.stats.accepted,
            rep.stats.rejected,
            rep.stats.passes,
            rep.stats.diverged,
            rep.stats.chi2 / rep.stats.dof.max(1) as f64,
            c.left.p[0] - truth.stereo.left.p[0],
            c.left.p[1] - truth.stereo.left.p[1],
            c.left.p[3] - truth.stereo.left.p[3],
            rr[0],
            rr[1],
            rr[2],
            c.baseline.y - truth.stereo.baseline.y,
            c.baseline.z - truth.stereo.baseline.z,
            dr,
            dx
        );
    }
}
