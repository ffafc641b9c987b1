use srecal::estimator::{Estimator, Mode};
use srecal::offline::{PriorSigmas, config, nominal_calibration};
use srecal::sim::{SimOptions, simulate};
fn main() {
    let mode = if std::env::args().nth(1).as_deref() == Some("paper") {
        Mode::Paper
    } else {
        Mode::Full
    };
    let ds = simulate(&SimOptions::paper(1));
    let mut est = Estimator::new(
        nominal_calibration(&ds),
        config(&ds, mode, &PriorSigmas::default()),
    );
    let t0 = std::time::Instant::now();
    for e in &ds.epochs {
        est.process(e.index, ds.rows_of(e.index));
    }
    eprintln!("{:?}", t0.elapsed());
}
