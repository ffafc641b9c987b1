//! Grabs frames from a real V4L2 camera and prints what the driver says about each:
//! the hand check of README "Checking on a real camera".
//!
//!     cargo run --release --example grab -- DEVICE WIDTH HEIGHT GREY|YUYV|MJPEG FPS [--save DIR]

use srecal::capture::synthetic::monotonic_ns;
use srecal::capture::v4l2::{Reconnecting, V4l2Source};
use srecal::capture::{CaptureError, FrameBuf, FrameSource, pgm};
use srecal::config::{CameraDevice, PixelFormat, Trigger};
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

fn main() -> ExitCode {
    match run(std::env::args().skip(1).collect()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("grab: {e}");
            ExitCode::FAILURE
        }
    }
}

fn run(args: Vec<String>) -> Result<(), String> {
    let usage = "usage: grab DEVICE WIDTH HEIGHT GREY|YUYV|MJPEG FPS [--save DIR]";
    let [device, w, h, f, fps, rest @ ..] = args.as_slice() else {
        return Err(usage.into());
    };
    let save = match rest {
        [] => None,
        [flag, dir] if flag == "--save" => Some(PathBuf::from(dir)),
        _ => return Err(usage.into()),
    };
    let number = |s: &str| s.parse::<u32>().map_err(|_| format!("{s:?}: {usage}"));
    let cam = CameraDevice {
        device: device.clone(),
        width: number(w)?,
        height: number(h)?,
        pixel_format: match f.as_str() {
            "GREY" => PixelFormat::Grey,
            "YUYV" => PixelFormat::Yuyv,
            "MJPEG" => PixelFormat::Mjpeg,
            _ => return Err(usage.into()),
        },
        fps: fps.parse().map_err(|_| format!("{fps:?}: {usage}"))?,
        trigger: Trigger::Free,
    };
    // the first open reports a bad set-up at once instead of retrying it forever
    let first = V4l2Source::open(&cam).map_err(|e| e.to_string())?;
    println!("negotiated {:?}", first.negotiated());
    let mut first = Some(first);
    let mut src = Reconnecting::new(device.clone(), Duration::from_millis(500), || {
        first.take().map_or_else(|| V4l2Source::open(&cam), Ok)
    });
    if let Some(dir) = &save {
        std::fs::create_dir_all(dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    }
    let mut buf = FrameBuf::default();
    let mut reconnects = 0;
    for n in 0u64.. {
        match src.next_frame(&mut buf, Duration::from_secs(1)) {
            Ok(m) => {
                if n == 0 || src.reconnects() != reconnects {
                    reconnects = src.reconnects();
                    println!("clock {:?}", src.source().and_then(V4l2Source::clock));
                }
                let age_ms = (monotonic_ns() as i128 - m.t_mono_ns as i128) as f64 / 1e6;
                let mean = buf.data.iter().map(|&p| p as u64).sum::<u64>() / buf.data.len() as u64;
                println!(
                    "seq {:8} t_mono_ns {:20} age {age_ms:8.3} ms mean grey {mean:3}",
                    m.sequence, m.t_mono_ns
                );
                if let Some(dir) = save.as_ref().filter(|_| n % 10 == 0) {
                    let p = dir.join(format!("{:06}.pgm", m.sequence));
                    pgm::write(&p, &buf).map_err(|e| e.to_string())?;
                }
            }
            Err(CaptureError::Timeout) => println!("no frame within 1 s"),
            Err(CaptureError::Disconnected(why)) => println!("disconnected: {why}"),
            Err(e) => return Err(e.to_string()),
        }
    }
    Ok(())
}
