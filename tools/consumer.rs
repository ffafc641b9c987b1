//! How an image-aided INS filter takes srecal's corrections: receive the JSON lines,
//! parse each as a `srecal.calibration/1` document, apply it only in state CALIBRATED,
//! keep the last good calibration otherwise and say why.
//!
//!     cargo run --release --example consumer -- --udp 127.0.0.1:5600
//!     cargo run --release --example consumer -- --unix /run/srecal/calib.sock
//!
//! `--udp ADDR` binds ADDR (srecal's `outputs.udp` sends there; port 0 picks one) and
//! takes one document per datagram. `--unix PATH` connects to the listener srecal
//! keeps at `outputs.unix` and reads lines. `--count N` stops after N documents (for
//! tests). The first line on stdout says where it listens or what it connected to;
//! then one line per document received (the library's `Verdict`), then the calibration
//! in use. A real filter would replace `println!` by its own update of the camera
//! model and extrinsics.

use srecal::output::{CalibrationConsumer, Verdict};
use std::io::BufRead;

enum Source {
    Udp(std::net::UdpSocket),
    Unix(std::io::BufReader<std::os::unix::net::UnixStream>),
}

fn main() -> std::process::ExitCode {
    match run() {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("consumer: {e}");
            std::process::ExitCode::FAILURE
        }
    }
}

fn run() -> Result<(), String> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let value = |flag: &str| {
        args.iter()
            .position(|a| a == flag)
            .and_then(|i| args.get(i + 1))
            .cloned()
    };
    let count: Option<u64> = match value("--count") {
        Some(n) => Some(
            n.parse()
                .map_err(|_| format!("--count {n:?}: not a number"))?,
        ),
        None => None,
    };
    let mut source = match (value("--udp"), value("--unix")) {
        (Some(addr), None) => {
            let s = std::net::UdpSocket::bind(&addr).map_err(|e| format!("bind {addr}: {e}"))?;
            println!(
                "listening on udp {}",
                s.local_addr().map_err(|e| e.to_string())?
            );
            Source::Udp(s)
        }
        (None, Some(path)) => {
            let s = std::os::unix::net::UnixStream::connect(&path)
                .map_err(|e| format!("connect {path}: {e}"))?;
            println!("connected to unix {path}");
            Source::Unix(std::io::BufReader::new(s))
        }
        _ => return Err("usage: consumer (--udp ADDR | --unix PATH) [--count N]".into()),
    };
    let mut consumer = CalibrationConsumer::new();
    let mut buf = vec![0u8; 65536];
    let mut line = String::new();
    let mut received = 0;
    while count.is_none_or(|n| received < n) {
        let text = match &mut source {
            Source::Udp(s) => {
                let n = s.recv(&mut buf).map_err(|e| format!("recv: {e}"))?;
                String::from_utf8_lossy(&buf[..n]).into_owned()
            }
            Source::Unix(r) => {
                line.clear();
                if r.read_line(&mut line).map_err(|e| format!("read: {e}"))? == 0 {
                    println!("srecal closed the stream");
                    break;
                }
                line.clone()
            }
        };
        received += 1;
        let verdict = consumer.offer_line(&text);
        if let Verdict::Applied { .. } = verdict {
            // here the filter would load the new intrinsics, baseline and rotations
        }
        println!("{verdict}");
    }
    match consumer.current() {
        Some(d) => println!(
            "in use: epoch {} (f left {:.3}, right {:.3})",
            d.epoch, d.left.f, d.right.f
        ),
        None => println!("in use: none (no CALIBRATED document received)"),
    }
    Ok(())
}
