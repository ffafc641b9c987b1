//! Frame-to-output latency through the whole pipeline at 30 Hz: real-time synthetic
//! cameras (640×480), rows from the point simulator beside the frames, the estimator,
//! documents into a channel. Latency is from the moment the capture thread has a frame
//! to the moment the output stage has published its document.
//!
//! `cargo bench --bench pipeline` (optionally `-- SECONDS`, default 6 per row).

use srecal::capture::synthetic::{self, Pacing, PairOptions, SyntheticConfig};
use srecal::config::Config;
use srecal::pipeline::{ChannelSink, DatasetRows, GnssInput, Inputs, Pipeline, Settings, Summary};
use srecal::sim::{SimOptions, simulate};
use std::time::Duration;

fn run(points: usize, seconds: f64) -> Summary {
    let fps = 30.0;
    let epochs = (seconds * fps) as usize + 30;
    let ds = simulate(&SimOptions {
        points_per_epoch: points.max(1),
        epochs,
        ..SimOptions::paper(1)
    });
    let rows = if points == 0 { Vec::new() } else { ds.rows };
    let (left, right) = synthetic::pair(
        SyntheticConfig {
            fps,
            pacing: Pacing::RealTime,
            start_ns: None,
            ..SyntheticConfig::default()
        },
        PairOptions {
            offset_ns: 200_000,
            jitter_ns: 100_000,
            disparity_px: 8,
        },
    )
    .expect("synthetic cameras");
    let (tx, rx) = crossbeam_channel::bounded(100_000);
    let p = Pipeline::start(
        Inputs {
            left: Box::new(left),
            right: Box::new(right),
            gnss: GnssInput::None,
            features: Box::new(DatasetRows::new(rows)),
            calibrator: srecal::daemon::calibrator(&Config::default(), None),
            sink: Box::new(ChannelSink(tx)),
            persistence: None,
            nav_tap: None,
        },
        Settings {
            expect_gnss: false,
            camera_timeout: srecal::pipeline::camera_timeout(fps),
            status_every: Duration::from_secs(3600),
            ..Settings::default()
        },
    );
    std::thread::sleep(Duration::from_secs_f64(seconds));
    p.stop();
    let s = p.join();
    drop(rx);
    s
}

fn main() {
    let seconds: f64 = std::env::args()
        .skip(1)
        .find_map(|a| a.parse().ok())
        .unwrap_or(6.0);
    println!(
        "pipeline at 30 Hz, 640×480 synthetic stereo, {seconds} s per row (median of one run's epochs)"
    );
    println!(
        "| rows/epoch | epochs | documents | dropped (capture/epoch/features) | latency p50 (ms) | p99 (ms) |"
    );
    println!("|---:|---:|---:|---|---:|---:|");
    for points in [0, 185, 850] {
        let s = run(points, seconds);
        println!(
            "| {points} | {} | {} | {}+{}/{}/{} | {:.2} | {:.2} |",
            s.epochs,
            s.documents,
            s.capture_dropped[0],
            s.capture_dropped[1],
            s.epochs_dropped,
            s.features_dropped,
            s.latency_ms(0.5).unwrap_or(f64::NAN),
            s.latency_ms(0.99).unwrap_or(f64::NAN)
        );
    }
}
