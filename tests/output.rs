//! Live outputs over real sockets and files, the consumer rule, and the consumer
//! example run as a process.

mod common;
use common::TempDir;
use srecal::config;
use srecal::document::{Document, HealthState};
use srecal::output::{CalibrationConsumer, Outputs, Verdict};
use std::io::{BufRead, BufReader, Read};
use std::net::UdpSocket;
use std::os::unix::net::{UnixListener, UnixStream};
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

/// A document as srecal writes it (the simulator's truth), at `epoch` in `state`.
fn doc(epoch: u64, state: HealthState, flags: &[&str]) -> Document {
    let ds = srecal::sim::simulate(&srecal::sim::SimOptions {
        epochs: 3,
        points_per_epoch: 5,
        ..srecal::sim::SimOptions::paper(1)
    });
    let mut d = ds.truth.expect("simulations have a truth");
    d.epoch = epoch;
    d.t = 1000.0 + epoch as f64 / 7.5;
    d.health.state = state;
    d.health.flags = flags.iter().map(|s| s.to_string()).collect();
    d
}

fn quiet() -> config::Outputs {
    config::Outputs {
        stdout: false,
        rate_hz: 100.0,
        ..config::Outputs::default()
    }
}

#[test]
fn udp_on_loopback_receives_documents_that_parse_back() {
    let rx = UdpSocket::bind("127.0.0.1:0").unwrap();
    rx.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
    let mut out = Outputs::open(&config::Outputs {
        udp: Some(rx.local_addr().unwrap().to_string()),
        ..quiet()
    })
    .unwrap();
    let t0 = Instant::now();
    let sent: Vec<Document> = (0..5)
        .map(|k| doc(k, HealthState::Converging, &[]))
        .collect();
    for (k, d) in sent.iter().enumerate() {
        assert!(out.publish_at(d, t0 + Duration::from_secs(k as u64)));
    }
    let mut buf = [0u8; 65536];
    for d in &sent {
        let n = rx.recv(&mut buf).unwrap();
        let line = std::str::from_utf8(&buf[..n]).unwrap();
        assert!(line.ends_with('\n'), "one line per datagram");
        assert_eq!(&Document::from_json(line.trim_end()).unwrap(), d);
    }
    assert_eq!(out.stats().sent, 5);
    assert!(out.stats().errors.is_empty());
}

#[test]
fn an_unreachable_udp_port_is_counted_and_publishing_goes_on() {
    let port = UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port(); // closed again: nobody listens there
    let mut out = Outputs::open(&config::Outputs {
        udp: Some(format!("127.0.0.1:{port}")),
        ..quiet()
    })
    .unwrap();
    let t0 = Instant::now();
    for k in 0..20 {
        let d = doc(k, HealthState::Converging, &[]);
        assert!(out.publish_at(&d, t0 + Duration::from_secs(k)));
        std::thread::sleep(Duration::from_millis(2));
    }
    let e = &out.stats().errors;
    assert_eq!(e.len(), 1, "{e:?}");
    assert_eq!(e[0].sink, "udp");
    assert_eq!(e[0].kind, std::io::ErrorKind::ConnectionRefused);
    assert!(e[0].count >= 1);
    assert_eq!(out.stats().sent, 20);
}

#[test]
fn a_remote_udp_destination_needs_allow_remote() {
    for dest in ["192.0.2.7:5600", "[2001:db8::1]:5600"] {
        let e = Outputs::open(&config::Outputs {
            udp: Some(dest.into()),
            ..quiet()
        })
        .err()
        .expect("refused");
        assert_eq!(e.key, "outputs.udp");
        assert!(e.to_string().contains("outputs.allow_remote = true"), "{e}");
    }
    for dest in ["127.0.0.1:5600", "127.3.4.5:5600", "localhost:5600"] {
        assert!(
            Outputs::open(&config::Outputs {
                udp: Some(dest.into()),
                ..quiet()
            })
            .is_ok(),
            "{dest}"
        );
    }
}

fn read_line_within(r: &mut BufReader<UnixStream>) -> String {
    let mut line = String::new();
    r.read_line(&mut line).unwrap();
    line
}

#[test]
fn a_unix_socket_consumer_receives_the_lines() {
    let dir = TempDir::new("output", "unix");
    let path = dir.join("calib.sock");
    let mut out = Outputs::open(&config::Outputs {
        unix: Some(path.clone()),
        ..quiet()
    })
    .unwrap();
    let s = UnixStream::connect(&path).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
    let mut r = BufReader::new(s);
    let t0 = Instant::now();
    for k in 0..3 {
        let d = doc(k, HealthState::Calibrated, &[]);
        out.publish_at(&d, t0 + Duration::from_secs(k));
        assert_eq!(
            Document::from_json(read_line_within(&mut r).trim_end()).unwrap(),
            d
        );
    }
    assert_eq!(out.stats().consumers, 1);
    drop(out);
    assert!(!path.exists(), "the socket file is removed at the end");
}

#[test]
fn a_consumer_that_stops_reading_is_dropped_without_blocking_the_others() {
    let dir = TempDir::new("output", "stall");
    let path = dir.join("calib.sock");
    let mut out = Outputs::open(&config::Outputs {
        unix: Some(path.clone()),
        ..quiet()
    })
    .unwrap();
    let stalled = UnixStream::connect(&path).unwrap(); // never reads
    drop(UnixStream::connect(&path).unwrap()); // connects and goes away
    let reader = UnixStream::connect(&path).unwrap();
    reader
        .set_read_timeout(Some(Duration::from_secs(20)))
        .unwrap();
    // ≈ 1.5 MB in all: far more than a socket buffer and the backlog
    const N: u64 = 1000;
    const BATCH: u64 = 10;
    let (ack_tx, ack_rx) = mpsc::channel();
    let (done_tx, done_rx) = mpsc::channel();
    let read = std::thread::spawn(move || {
        let mut r = BufReader::new(reader);
        let mut n = 0u64;
        let mut line = String::new();
        while n < N {
            line.clear();
            if r.read_line(&mut line).unwrap() == 0 {
                break;
            }
            assert_eq!(Document::from_json(line.trim_end()).unwrap().epoch, n);
            n += 1;
            if n % BATCH == 0 {
                let _ = ack_tx.send(n);
            }
        }
        n
    });
    let publish = std::thread::spawn(move || {
        let t0 = Instant::now();
        let d0 = doc(0, HealthState::Calibrated, &[]);
        for k in 0..N {
            let mut d = d0.clone();
            d.epoch = k;
            out.publish_at(&d, t0 + Duration::from_secs(k));
            // the reading consumer keeps up (as one does at the real rate of a few
            // Hz); the stalled one falls behind by everything
            if (k + 1) % BATCH == 0 {
                while ack_rx.recv_timeout(Duration::from_secs(20)).unwrap() < k + 1 {}
            }
        }
        done_tx.send(out.stats().clone()).unwrap();
        out // keeps the socket open until the reader is done
    });
    // a publish that blocked would never get here: fail instead of hanging
    let stats = done_rx
        .recv_timeout(Duration::from_secs(60))
        .expect("publish blocked on a stalled consumer");
    assert_eq!(
        read.join().unwrap(),
        N,
        "the reading consumer got every line"
    );
    drop(publish.join().unwrap());
    drop(stalled);
    assert_eq!(stats.consumers_accepted, 3);
    assert_eq!(stats.consumers_dropped, 2, "the stalled and the gone one");
    assert_eq!(stats.consumers, 1);
}

#[test]
fn a_stale_socket_file_is_replaced_and_a_live_one_or_a_plain_file_refused() {
    let dir = TempDir::new("output", "stale");
    let path = dir.join("calib.sock");
    drop(UnixListener::bind(&path).unwrap()); // leaves the socket file, nobody listens
    assert!(path.exists());
    let out = Outputs::open(&config::Outputs {
        unix: Some(path.clone()),
        ..quiet()
    })
    .expect("a stale socket is replaced");
    let e = Outputs::open(&config::Outputs {
        unix: Some(path.clone()),
        ..quiet()
    })
    .err()
    .expect("a live socket is refused");
    assert!(e.to_string().contains("in use"), "{e}");
    drop(out);
    let plain = dir.join("not-a-socket");
    std::fs::write(&plain, "keep me").unwrap();
    let e = Outputs::open(&config::Outputs {
        unix: Some(plain.clone()),
        ..quiet()
    })
    .err()
    .expect("a plain file is refused");
    assert_eq!(e.key, "outputs.unix");
    assert!(e.to_string().contains("not a socket"), "{e}");
    assert_eq!(std::fs::read_to_string(&plain).unwrap(), "keep me");
}

fn file_docs(path: &std::path::Path) -> Vec<Document> {
    std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .map(|l| Document::from_json(l).unwrap())
        .collect()
}

#[test]
fn the_rate_limit_holds_documents_back_but_never_a_health_change() {
    let dir = TempDir::new("output", "rate");
    let path = dir.join("calib.jsonl");
    let mut out = Outputs::open(&config::Outputs {
        file: Some(path.clone()),
        rate_hz: 1.0,
        ..quiet()
    })
    .unwrap();
    let t0 = Instant::now();
    let ms = |m: u64| t0 + Duration::from_millis(m);
    use HealthState::*;
    let plan: [(u64, HealthState, &[&str], bool); 8] = [
        (0, Calibrated, &[], true),                     // first
        (100, Calibrated, &[], false),                  // too soon
        (200, DriftSuspected, &["DRIFT_STEREO"], true), // health change: at once
        (300, DriftSuspected, &["DRIFT_STEREO"], false),
        (400, DriftSuspected, &["DRIFT_STEREO", "LOW_FEATURES"], true), // flags change
        (
            900,
            DriftSuspected,
            &["DRIFT_STEREO", "LOW_FEATURES"],
            false,
        ),
        (
            1400,
            DriftSuspected,
            &["DRIFT_STEREO", "LOW_FEATURES"],
            true,
        ), // 1 s after the last
        (1500, Recalibrating, &[], true),
    ];
    for (k, (t, state, flags, sent)) in plan.iter().enumerate() {
        let d = doc(k as u64, *state, flags);
        assert_eq!(out.publish_at(&d, ms(*t)), *sent, "document {k} at {t} ms");
    }
    let got: Vec<u64> = file_docs(&path).iter().map(|d| d.epoch).collect();
    assert_eq!(got, vec![0, 2, 4, 6, 7]);
    assert_eq!(out.stats().rate_limited, 3);
}

#[test]
fn file_output_appends_whole_json_lines() {
    let dir = TempDir::new("output", "file");
    let path = dir.join("calib.jsonl");
    let first = doc(0, HealthState::Converging, &[]);
    std::fs::write(&path, first.to_json() + "\n").unwrap();
    for run in 0..2u64 {
        let mut out = Outputs::open(&config::Outputs {
            file: Some(path.clone()),
            ..quiet()
        })
        .unwrap();
        let t0 = Instant::now();
        for k in 0..3 {
            let d = doc(1 + 3 * run + k, HealthState::Calibrated, &[]);
            out.publish_at(&d, t0 + Duration::from_secs(k));
        }
        out.flush();
    }
    let docs = file_docs(&path);
    assert_eq!(
        docs.iter().map(|d| d.epoch).collect::<Vec<_>>(),
        (0..7).collect::<Vec<_>>()
    );
    assert_eq!(docs[0], first);
    let e = Outputs::open(&config::Outputs {
        file: Some(dir.join("no/such/dir/calib.jsonl")),
        ..quiet()
    })
    .err()
    .expect("a missing directory is an error");
    assert_eq!(e.key, "outputs.file");
    assert!(e.to_string().contains("does not exist"), "{e}");
}

#[test]
fn the_consumer_applies_only_calibrated_documents() {
    use HealthState::*;
    let mut c = CalibrationConsumer::new();
    assert!(matches!(
        c.offer(doc(1, Converging, &["LOW_EXCITATION"])),
        Verdict::Ignored {
            state: Converging,
            ..
        }
    ));
    assert!(c.current().is_none());
    assert!(matches!(
        c.offer(doc(2, Calibrated, &[])),
        Verdict::Applied { epoch: 2 }
    ));
    let v = c.offer(doc(3, DriftSuspected, &["DRIFT_STEREO"]));
    assert!(v.to_string().contains("DriftSuspected"), "{v}");
    assert_eq!(c.current().unwrap().epoch, 2, "the last good one stays");
    let mut foreign = doc(4, Calibrated, &[]).to_json();
    foreign = foreign.replace("srecal.calibration/1", "srecal.calibration/2");
    assert!(matches!(c.offer_line(&foreign), Verdict::Rejected(_)));
    assert!(matches!(c.offer_line("{\"t\": 1"), Verdict::Rejected(_)));
    assert_eq!(c.current().unwrap().epoch, 2);
    assert!(matches!(
        c.offer_line(&(doc(5, Calibrated, &[]).to_json() + "\n")),
        Verdict::Applied { epoch: 5 }
    ));
    // an older one arriving late (UDP reordering, a replayed file) is not applied
    let v = c.offer(doc(4, Calibrated, &[]));
    assert!(matches!(v, Verdict::Stale { epoch: 4, .. }), "{v}");
    assert_eq!(c.current().unwrap().epoch, 5);
    // nor one with a NaN, handed over without the JSON reader's check
    let mut nan = doc(6, Calibrated, &[]);
    nan.left.f = f64::NAN;
    assert!(matches!(c.offer(nan), Verdict::Rejected(_)));
    assert_eq!(c.current().unwrap().epoch, 5);
}

/// The consumer example's binary, built once for this test's profile (a no-op when
/// `cargo test` has built the examples already).
fn consumer_example() -> PathBuf {
    static EXE: std::sync::OnceLock<PathBuf> = std::sync::OnceLock::new();
    EXE.get_or_init(build_consumer_example).clone()
}

fn build_consumer_example() -> PathBuf {
    let profile_dir = std::env::current_exe()
        .unwrap()
        .parent()
        .unwrap()
        .parent()
        .unwrap()
        .to_path_buf();
    let exe = profile_dir.join("examples").join("consumer");
    let mut cmd = Command::new(env!("CARGO"));
    cmd.args(["build", "--quiet", "--example", "consumer"])
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .env("CARGO_TARGET_DIR", profile_dir.parent().unwrap());
    if !cfg!(debug_assertions) {
        cmd.arg("--release");
    }
    let status = cmd.status().expect("run cargo");
    assert!(status.success(), "building the consumer example failed");
    assert!(exe.exists(), "{}", exe.display());
    exe
}

fn spawn_consumer(args: &[&str]) -> (std::process::Child, BufReader<std::process::ChildStdout>) {
    let mut child = Command::new(consumer_example())
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .unwrap();
    let stdout = BufReader::new(child.stdout.take().unwrap());
    (child, stdout)
}

fn rest(mut r: BufReader<std::process::ChildStdout>, mut child: std::process::Child) -> String {
    let mut s = String::new();
    r.read_to_string(&mut s).unwrap();
    assert!(child.wait().unwrap().success());
    s
}

fn sequence() -> Vec<Document> {
    use HealthState::*;
    vec![
        doc(10, Converging, &["LOW_EXCITATION"]),
        doc(11, Calibrated, &[]),
        doc(12, DriftSuspected, &["DRIFT_STEREO"]),
        doc(13, Calibrated, &[]),
    ]
}

fn check_consumer_output(s: &str) {
    let lines: Vec<&str> = s.lines().collect();
    assert_eq!(lines.len(), 6, "{s}");
    assert!(lines[0].starts_with("ignored epoch 10"), "{s}");
    assert_eq!(lines[1], "applied the calibration of epoch 11");
    assert!(
        lines[2].starts_with("ignored epoch 12: health DriftSuspected"),
        "{s}"
    );
    assert!(lines[3].starts_with("rejected a line: schema"), "{s}");
    assert_eq!(lines[4], "applied the calibration of epoch 13");
    assert!(lines[5].starts_with("in use: epoch 13"), "{s}");
}

#[test]
fn the_consumer_example_over_udp() {
    let (child, mut r) = spawn_consumer(&["--udp", "127.0.0.1:0", "--count", "5"]);
    let mut first = String::new();
    r.read_line(&mut first).unwrap();
    let addr = first
        .trim()
        .strip_prefix("listening on udp ")
        .unwrap()
        .to_string();
    let mut out = Outputs::open(&config::Outputs {
        udp: Some(addr.clone()),
        ..quiet()
    })
    .unwrap();
    let t0 = Instant::now();
    let docs = sequence();
    for (k, d) in docs.iter().enumerate().take(3) {
        out.publish_at(d, t0 + Duration::from_secs(k as u64));
    }
    let raw = UdpSocket::bind("127.0.0.1:0").unwrap();
    let foreign = docs[1]
        .to_json()
        .replace("srecal.calibration/1", "other.schema/1");
    raw.send_to(foreign.as_bytes(), &addr).unwrap();
    out.publish_at(&docs[3], t0 + Duration::from_secs(9));
    check_consumer_output(&rest(r, child));
}

#[test]
fn the_consumer_example_over_the_unix_socket() {
    let dir = TempDir::new("output", "example");
    let path = dir.join("calib.sock");
    let mut out = Outputs::open(&config::Outputs {
        unix: Some(path.clone()),
        ..quiet()
    })
    .unwrap();
    let (child, mut r) = spawn_consumer(&["--unix", path.to_str().unwrap(), "--count", "5"]);
    let mut first = String::new();
    r.read_line(&mut first).unwrap();
    assert!(first.starts_with("connected to unix"), "{first}");
    let t0 = Instant::now();
    let docs = sequence();
    for (k, d) in docs.iter().enumerate().take(3) {
        out.publish_at(d, t0 + Duration::from_secs(k as u64));
    }
    // a foreign document on the stream, as if from a misconfigured sender
    let mut foreign = doc(0, HealthState::Calibrated, &[]);
    foreign.schema = "other.schema/1".into();
    out.publish_at(&foreign, t0 + Duration::from_secs(5));
    out.publish_at(&docs[3], t0 + Duration::from_secs(9));
    check_consumer_output(&rest(r, child));
}
