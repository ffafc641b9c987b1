//! Per-frame cost of the capture stage at 640×480: drawing a synthetic frame, and
//! turning GREY, YUYV and MJPEG camera frames into grey (what `V4l2Source` does after
//! each dequeue), and reading a PGM of a dataset. Medians of repeated runs.
//!
//!     cargo bench --bench capture

use srecal::capture::synthetic::{Synthetic, SyntheticConfig};
use srecal::capture::v4l2::Converter;
use srecal::capture::{FrameBuf, FrameSource, pgm};
use srecal::config::PixelFormat;
use std::time::{Duration, Instant};

const W: u32 = 640;
const H: u32 = 480;
const RUNS: usize = 200;

fn median_us(mut f: impl FnMut()) -> f64 {
    for _ in 0..10 {
        f();
    }
    let mut t: Vec<f64> = (0..RUNS)
        .map(|_| {
            let t0 = Instant::now();
            f();
            t0.elapsed().as_secs_f64() * 1e6
        })
        .collect();
    t.sort_by(f64::total_cmp);
    t[RUNS / 2]
}

fn jpeg(img: &FrameBuf, color: bool) -> Vec<u8> {
    let mut out = Vec::new();
    let enc = jpeg_encoder::Encoder::new(&mut out, 90);
    if color {
        let rgb: Vec<u8> = img.data.iter().flat_map(|&p| [p, p, p]).collect();
        enc.encode(&rgb, W as u16, H as u16, jpeg_encoder::ColorType::Rgb)
    } else {
        enc.encode(&img.data, W as u16, H as u16, jpeg_encoder::ColorType::Luma)
    }
    .expect("encoding a JPEG in memory");
    out
}

fn main() {
    let cfg = SyntheticConfig {
        width: W,
        height: H,
        ..SyntheticConfig::default()
    };
    let mut s = Synthetic::new(cfg).expect("a valid configuration");
    let mut buf = FrameBuf::default();
    let timeout = Duration::from_secs(1);
    let synthetic = median_us(|| {
        s.next_frame(&mut buf, timeout).expect("a synthetic frame");
    });
    let img = buf.clone();

    let mut c = Converter::default();
    let grey = img.data.clone();
    let yuyv: Vec<u8> = img.data.iter().flat_map(|&y| [y, 128]).collect();
    let (jg, jc) = (jpeg(&img, false), jpeg(&img, true));
    let mut run = |f: PixelFormat, stride: u32, bytes: &[u8]| {
        median_us(|| {
            c.convert(f, W, H, stride, bytes, &mut buf)
                .expect("a frame")
        })
    };
    let rows = [
        ("synthetic frame (draw)", synthetic),
        ("GREY → grey", run(PixelFormat::Grey, W, &grey)),
        ("YUYV → grey", run(PixelFormat::Yuyv, 2 * W, &yuyv)),
        ("MJPEG grey q90 → grey", run(PixelFormat::Mjpeg, 0, &jg)),
        (
            "MJPEG colour 4:2:0 q90 → grey",
            run(PixelFormat::Mjpeg, 0, &jc),
        ),
    ];

    let path = std::env::temp_dir().join(format!("srecal-bench-{}.pgm", std::process::id()));
    pgm::write(&path, &img).expect("writing the PGM");
    let mut file = Vec::new();
    let read = median_us(|| pgm::read_into(&path, &mut file, &mut buf).expect("a PGM"));
    let _ = std::fs::remove_file(&path);

    println!("capture stage, {W}×{H}, median of {RUNS} runs");
    println!("| step | µs/frame |");
    println!("|---|---:|");
    for (name, us) in rows.iter().chain(&[("PGM read (dataset source)", read)]) {
        println!("| {name} | {us:.0} |");
    }
}
