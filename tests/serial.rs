//! GPS/INS serial reader on real pseudo-terminals: the test writes through the master,
//! the reader opens the slave's path (or a symlink to it) like a USB serial adapter.
//! Every wait is bounded: no test can hang.

use serialport::{SerialPort, TTYPort};
use srecal::gnss::{MAX_LINE, novatel_crc32};
use srecal::sensors::{GnssEvent, ReaderSummary, SerialConfig, read};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, sync_channel};
use std::thread::{self, JoinHandle};
use std::time::{Duration, Instant};

/// The reader on a thread of its own, as the pipeline runs it.
fn spawn_reader(
    cfg: SerialConfig,
    out: SyncSender<GnssEvent>,
    stop: Arc<AtomicBool>,
) -> JoinHandle<ReaderSummary> {
    thread::spawn(move || read(&cfg, out, &stop))
}

fn nmea(body: &str) -> String {
    let sum = body.bytes().fold(0u8, |x, b| x ^ b);
    format!("${body}*{sum:02X}\r\n")
}

fn novatel(body: &str) -> String {
    format!("#{body}*{:08x}\r\n", novatel_crc32(body.as_bytes()))
}

const GGA: &str = "GPGGA,092750.000,5321.6802,N,00630.3372,W,1,8,1.03,61.7,M,55.2,M,,";
const PASHR: &str = "PASHR,142509.000,179.885,T,-0.624,0.245,,0.029,0.029,0.502,2,3";
const INSPVAA: &str = "INSPVAA,COM1,0,31.0,FINESTEERING,1264,144088.000,00040000,5615,1541;\
    1264,144088.0,51.1,-114.0,401.1,0.1,0.2,0.3,1.1,-3.4,7.3,INS_SOLUTION_GOOD";

fn good_burst() -> Vec<u8> {
    format!("{}{}{}", nmea(GGA), nmea(PASHR), novatel(INSPVAA)).into_bytes()
}

/// A pty pair; the slave stays open here so that the pty lives as long as the writer.
fn pty() -> (TTYPort, TTYPort, PathBuf) {
    let (master, slave) = TTYPort::pair().expect("cannot create a pseudo-terminal pair");
    let path = PathBuf::from(slave.name().expect("the pty slave has no name"));
    (master, slave, path)
}

/// Writes `burst(i)` through the master at 10 Hz until `quit`; skips while `pause`.
/// Master and slave are closed when the thread ends.
struct Writer {
    quit: Arc<AtomicBool>,
    pause: Arc<AtomicBool>,
    handle: Option<JoinHandle<()>>,
}

impl Writer {
    fn start(
        mut master: TTYPort,
        slave: TTYPort,
        burst: impl Fn(usize) -> Vec<u8> + Send + 'static,
    ) -> Writer {
        let quit = Arc::new(AtomicBool::new(false));
        let pause = Arc::new(AtomicBool::new(false));
        let (q, p) = (quit.clone(), pause.clone());
        let handle = thread::spawn(move || {
            let _slave = slave;
            let _ = master.set_timeout(Duration::from_millis(50));
            let mut i = 0;
            while !q.load(Ordering::Relaxed) {
                if !p.load(Ordering::Relaxed) {
                    // A full buffer (nobody reading) times out instead of blocking.
                    let _ = master.write_all(&burst(i));
                    let _ = master.flush();
                    i += 1;
                }
                thread::sleep(Duration::from_millis(100));
            }
        });
        Writer {
            quit,
            pause,
            handle: Some(handle),
        }
    }

    /// Stops writing and closes the pty.
    fn close(&mut self) {
        self.quit.store(true, Ordering::Relaxed);
        if let Some(h) = self.handle.take() {
            h.join().unwrap();
        }
    }
}

impl Drop for Writer {
    fn drop(&mut self) {
        self.close();
    }
}

fn config(path: &Path) -> SerialConfig {
    SerialConfig {
        path: path.to_path_buf(),
        reconnect_every: Duration::from_millis(100),
        silence_timeout: Duration::from_millis(500),
        ..SerialConfig::default()
    }
}

/// Events until `within` has passed.
fn collect(rx: &Receiver<GnssEvent>, within: Duration) -> Vec<GnssEvent> {
    let end = Instant::now() + within;
    let mut evs = Vec::new();
    while let Some(left) = end.checked_duration_since(Instant::now()) {
        match rx.recv_timeout(left) {
            Ok(ev) => evs.push(ev),
            Err(_) => break,
        }
    }
    evs
}

/// The first event matching `want` within `within`; the others seen before it are
/// appended to `skipped`.
fn wait_for(
    rx: &Receiver<GnssEvent>,
    within: Duration,
    skipped: &mut Vec<GnssEvent>,
    want: impl Fn(&GnssEvent) -> bool,
) -> Option<GnssEvent> {
    let end = Instant::now() + within;
    while let Some(left) = end.checked_duration_since(Instant::now()) {
        match rx.recv_timeout(left) {
            Ok(ev) if want(&ev) => return Some(ev),
            Ok(ev) => skipped.push(ev),
            Err(_) => return None,
        }
    }
    None
}

fn is_record(ev: &GnssEvent) -> bool {
    matches!(ev, GnssEvent::Record(_))
}

/// Stops the reader and joins it, failing (not hanging) if it does not stop within 2 s.
fn stop_reader(stop: &AtomicBool, h: JoinHandle<ReaderSummary>) -> ReaderSummary {
    stop.store(true, Ordering::Relaxed);
    let end = Instant::now() + Duration::from_secs(2);
    while !h.is_finished() {
        assert!(Instant::now() < end, "the reader did not stop within 2 s");
        thread::sleep(Duration::from_millis(10));
    }
    h.join().unwrap()
}

fn records(evs: &[GnssEvent], source: &str) -> usize {
    evs.iter()
        .filter(|e| matches!(e, GnssEvent::Record(r) if r.source == source))
        .count()
}

#[test]
fn records_flow_from_a_pty() {
    let (master, slave, path) = pty();
    let (tx, rx) = sync_channel(256);
    let stop = Arc::new(AtomicBool::new(false));
    let reader = spawn_reader(config(&path), tx, stop.clone());
    let mut writer = Writer::start(master, slave, |_| good_burst());
    let evs = collect(&rx, Duration::from_millis(1100));
    writer.close();
    let sum = stop_reader(&stop, reader);

    assert_eq!(evs.first(), Some(&GnssEvent::Connected), "{evs:?}");
    for source in ["GGA", "PASHR", "INSPVAA"] {
        let n = records(&evs, source);
        assert!(
            (7..=12).contains(&n),
            "{source}: {n} records in ~1 s at 10 Hz"
        );
    }
    let gga = evs
        .iter()
        .find_map(|e| match e {
            GnssEvent::Record(r) if r.source == "GGA" => Some(*r),
            _ => None,
        })
        .unwrap();
    assert!((gga.lat_deg.unwrap() - 53.36134).abs() < 1e-5);
    assert!((gga.lon_deg.unwrap() + 6.50562).abs() < 1e-5);
    assert!(
        !evs.iter()
            .any(|e| matches!(e, GnssEvent::Timeout | GnssEvent::Disconnected(_))),
        "{evs:?}"
    );
    let delivered = evs.iter().filter(|e| is_record(e)).count() as u64;
    assert!(sum.decoder.records >= delivered);
    assert_eq!((sum.dropped, sum.connects, sum.reconnects), (0, 1, 0));
    assert_eq!((sum.decoder.bad_checksums, sum.decoder.malformed), (0, 0));
    eprintln!("{sum:?}");
}

/// `[gnss] protocol = ["novatel"]`: a SPAN receiver that also sends NMEA gives its
/// NovAtel solution only (GGA + PASHR were assembled into solutions beside it before).
#[test]
fn only_the_configured_message_families_come_through() {
    let (master, slave, path) = pty();
    let (tx, rx) = sync_channel(256);
    let stop = Arc::new(AtomicBool::new(false));
    let cfg = SerialConfig {
        protocols: vec![srecal::gnss::Protocol::Novatel],
        ..config(&path)
    };
    let reader = spawn_reader(cfg, tx, stop.clone());
    let mut writer = Writer::start(master, slave, |_| good_burst());
    let evs = collect(&rx, Duration::from_millis(800));
    writer.close();
    let sum = stop_reader(&stop, reader);
    assert!(records(&evs, "INSPVAA") >= 5, "{evs:?}");
    assert_eq!(records(&evs, "GGA") + records(&evs, "PASHR"), 0);
    assert!(sum.not_configured >= 10, "{sum:?}");
}

#[test]
fn garbage_and_nan_are_counted_and_records_still_come() {
    let (master, slave, path) = pty();
    let (tx, rx) = sync_channel(256);
    let stop = Arc::new(AtomicBool::new(false));
    let reader = spawn_reader(config(&path), tx, stop.clone());
    let burst = |i: usize| {
        let mut b = Vec::new();
        // Binary noise (a small LCG: every byte value, `$` and line ends included).
        let mut x = 0x2545_f491_u32.wrapping_mul(i as u32 + 1);
        for _ in 0..200 {
            x = x.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
            b.push((x >> 24) as u8);
        }
        b.extend_from_slice(b"\r\n");
        // A good GGA, then a bad checksum, an over-long line, NaN in a required field
        // and a truncated line.
        b.extend_from_slice(nmea(GGA).as_bytes());
        let bad = nmea(GGA);
        b.extend_from_slice(format!("{}FF\r\n", &bad[..bad.len() - 4]).as_bytes());
        b.extend_from_slice(format!("$GPGGA,{}\r\n", "1".repeat(MAX_LINE + 100)).as_bytes());
        b.extend_from_slice(nmea("PASHR,142509.000,179.885,T,nan,0.245,,,,,,").as_bytes());
        b.extend_from_slice(b"$GPGGA,0927");
        // Good lines, one with NaN in an optional field (the height: absent).
        b.extend_from_slice(
            nmea("GPGGA,092750.000,5321.6802,N,00630.3372,W,1,8,1.03,nan,M,55.2,M,,").as_bytes(),
        );
        b.extend_from_slice(nmea(PASHR).as_bytes());
        b
    };
    let mut writer = Writer::start(master, slave, burst);
    let evs = collect(&rx, Duration::from_millis(1100));
    writer.close();
    let sum = stop_reader(&stop, reader);

    let d = sum.decoder;
    eprintln!("{sum:?}");
    assert!(records(&evs, "PASHR") >= 7, "{evs:?}");
    // The good GGA and the NaN-height one give records, all with the fix; the NaN
    // height is absent, never 0 or NaN.
    assert!(records(&evs, "GGA") >= 7);
    assert!(evs.iter().all(|e| match e {
        GnssEvent::Record(r) => r.lat_deg.is_some_and(f64::is_finite) || r.source == "PASHR",
        _ => true,
    }));
    assert!(
        evs.iter()
            .any(|e| matches!(e, GnssEvent::Record(r) if r.source == "GGA" && r.h_m.is_none()))
    );
    assert!(d.bad_checksums >= 7, "{d}");
    assert!(d.overlong_lines >= 7, "{d}");
    assert!(d.invalid_fields >= 7, "{d}");
    assert!(d.malformed >= 7, "{d}");
    assert!(d.junk_bytes >= 7 * 100, "{d}");
    assert!(!evs.iter().any(|e| matches!(e, GnssEvent::Disconnected(_))));
}

#[test]
fn silence_gives_timeout_then_recovered() {
    let (master, slave, path) = pty();
    let (tx, rx) = sync_channel(256);
    let stop = Arc::new(AtomicBool::new(false));
    let reader = spawn_reader(config(&path), tx, stop.clone());
    let writer = Writer::start(master, slave, |_| good_burst());
    let mut seen = Vec::new();
    assert!(wait_for(&rx, Duration::from_secs(1), &mut seen, is_record).is_some());
    let _ = collect(&rx, Duration::from_millis(300));

    writer.pause.store(true, Ordering::Relaxed);
    let paused = Instant::now();
    let ev = wait_for(&rx, Duration::from_secs(1), &mut seen, |e| {
        *e == GnssEvent::Timeout
    });
    let after = paused.elapsed();
    assert_eq!(ev, Some(GnssEvent::Timeout), "{seen:?}");
    // silence_timeout is 500 ms after the last record (up to 100 ms before the pause).
    assert!(
        after >= Duration::from_millis(350),
        "Timeout after only {after:?}"
    );
    // Once per silence.
    let quiet = collect(&rx, Duration::from_millis(400));
    assert!(quiet.is_empty(), "{quiet:?}");

    writer.pause.store(false, Ordering::Relaxed);
    let mut seen = Vec::new();
    let ev = wait_for(&rx, Duration::from_secs(1), &mut seen, |e| !is_record(e));
    assert_eq!(ev, Some(GnssEvent::Recovered), "{seen:?}");
    assert!(
        seen.is_empty(),
        "Recovered comes before the first new record: {seen:?}"
    );
    assert!(wait_for(&rx, Duration::from_millis(500), &mut seen, is_record).is_some());
    drop(writer);
    let sum = stop_reader(&stop, reader);
    assert_eq!(sum.timeouts, 1);
}

/// A temp dir with a symlink `gnss` that the test re-points, like a udev by-id link.
fn link_to(dir: &Path, target: &Path) -> PathBuf {
    let link = dir.join("gnss");
    let tmp = dir.join("gnss.new");
    let _ = std::fs::remove_file(&tmp);
    std::os::unix::fs::symlink(target, &tmp).unwrap();
    std::fs::rename(&tmp, &link).unwrap(); // atomic re-point
    link
}

#[test]
fn vanished_port_reconnects_through_a_symlink() {
    let dir = std::env::temp_dir().join(format!("srecal-serial-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let (master, slave, path1) = pty();
    let link = link_to(&dir, &path1);
    let (tx, rx) = sync_channel(256);
    let stop = Arc::new(AtomicBool::new(false));
    let cfg = SerialConfig {
        silence_timeout: Duration::from_secs(3),
        ..config(&link)
    };
    let reader = spawn_reader(cfg, tx, stop.clone());
    let mut writer = Writer::start(master, slave, |_| good_burst());
    let mut seen = Vec::new();
    assert!(wait_for(&rx, Duration::from_secs(1), &mut seen, is_record).is_some());
    assert_eq!(seen.first(), Some(&GnssEvent::Connected));

    // The next pty is made now, so that it cannot reuse the name of the first one.
    let (master, slave, path2) = pty();
    assert_ne!(path1, path2);
    // Unplug: the pty goes away.
    writer.close();
    let mut seen = Vec::new();
    let ev = wait_for(&rx, Duration::from_secs(1), &mut seen, |e| {
        matches!(e, GnssEvent::Disconnected(_))
    });
    let Some(GnssEvent::Disconnected(why)) = ev else {
        panic!("no Disconnected: {seen:?}")
    };
    eprintln!("{why}");
    assert!(why.contains(&link.display().to_string()), "{why}");
    assert!(why.contains("reconnecting"), "{why}");
    // Still down: the link points to a dead pty. The reason changes once (the read
    // error, then the failed open), with no flood of repeats.
    let down = collect(&rx, Duration::from_millis(400));
    eprintln!("{down:?}");
    assert!(down.len() <= 1, "{down:?}");
    if let Some(GnssEvent::Disconnected(why)) = down.first() {
        assert!(
            why.contains("cannot open") && why.contains("udev symlink"),
            "{why}"
        );
    }

    // Plug in again, under another pty name: the by-id link follows.
    link_to(&dir, &path2);
    let _writer = Writer::start(master, slave, |_| good_burst());
    let mut seen = Vec::new();
    let ev = wait_for(&rx, Duration::from_secs(1), &mut seen, |e| {
        *e == GnssEvent::Connected
    });
    assert_eq!(ev, Some(GnssEvent::Connected), "{seen:?}");
    assert!(wait_for(&rx, Duration::from_secs(1), &mut seen, is_record).is_some());
    drop(_writer);
    let sum = stop_reader(&stop, reader);
    eprintln!("{sum:?} ({} then {})", path1.display(), path2.display());
    assert!(sum.reconnects >= 1 && sum.disconnects >= 1, "{sum:?}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn missing_device_says_what_to_do_and_stop_works() {
    let path = PathBuf::from("/dev/srecal-no-such-gnss");
    let (tx, rx) = sync_channel(16);
    let stop = Arc::new(AtomicBool::new(false));
    let reader = spawn_reader(config(&path), tx, stop.clone());
    let mut seen = Vec::new();
    let ev = wait_for(&rx, Duration::from_secs(1), &mut seen, |_| true);
    let Some(GnssEvent::Disconnected(why)) = ev else {
        panic!("{ev:?}")
    };
    assert!(
        why.contains("udev symlink") && why.contains("srecal-no-such-gnss"),
        "{why}"
    );
    // Retries do not repeat the same Disconnected; the silence still gives a Timeout.
    let evs = collect(&rx, Duration::from_millis(700));
    assert_eq!(evs, [GnssEvent::Timeout]);
    let sum = stop_reader(&stop, reader);
    assert_eq!((sum.connects, sum.disconnects, sum.timeouts), (0, 1, 1));
}

#[test]
fn a_lagging_consumer_loses_records_not_the_reader() {
    let (master, slave, path) = pty();
    let (tx, rx) = sync_channel(2);
    let stop = Arc::new(AtomicBool::new(false));
    let reader = spawn_reader(config(&path), tx, stop.clone());
    let mut writer = Writer::start(master, slave, |_| good_burst());
    thread::sleep(Duration::from_millis(700)); // nobody reads
    writer.close();
    let sum = stop_reader(&stop, reader); // it stops: it never blocked on the channel
    let evs: Vec<_> = rx.try_iter().collect();
    eprintln!("{sum:?} {evs:?}");
    assert_eq!(evs.first(), Some(&GnssEvent::Connected));
    assert!(evs.len() <= 2);
    assert!(sum.dropped >= 10, "{sum:?}");
    assert!(sum.decoder.records >= 15, "{sum:?}");
}
