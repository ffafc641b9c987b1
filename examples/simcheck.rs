use srecal::sim::{SimOptions, simulate_with_truth};
fn main() {
    let (ds, truth) = simulate_with_truth(&SimOptions::paper(1));
    for k in 1..ds.epochs.len() {
        let a = &truth.cameras[k - 1];
        let b = &truth.cameras[k];
        let dr = srecal::so3::log(&(a.rot.transpose() * b.rot)).map(f64::to_degrees);
        let dx = a.rot.transpose() * (b.pos - a.pos);
        let rows = ds.rows_of(k as u32);
        let (mut mu, mut mv) = (0.0, 0.0);
        for r in rows {
            mu += r.cur[0];
            mv += r.cur[1];
        }
        println!(
            "{k:3} rows {:4} drot {:7.3} {:7.3} {:7.3} dx(cam) {:6.3} {:6.3} {:6.3} mean uv {:.0} {:.0}",
            rows.len(),
            dr.x,
            dr.y,
            dr.z,
            dx.x,
            dx.y,
            dx.z,
            mu / rows.len() as f64,
            mv / rows.len() as f64
        );
    }
}
