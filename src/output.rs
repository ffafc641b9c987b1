//! Live output of calibration documents (`srecal.calibration/1`, one JSON line each)
//! to the sinks of `[outputs]`, and the consumer side of that stream.
//!
//! # Use
//! ```no_run
//! # let cfg = srecal::config::Outputs::default();
//! # let doc: srecal::document::Document = unimplemented!();
//! let mut out = srecal::output::Outputs::open(&cfg)?; // refuses a bad configuration
//! out.publish(&doc); // per epoch: never blocks, never fails
//! out.flush(); // at shutdown
//! eprintln!("{}", out.stats());
//! # Ok::<(), srecal::output::OutputError>(())
//! ```
//!
//! # Sinks
//! - `stdout`: one line per document.
//! - `file`: opened for append (created if absent, its directory must exist), one
//!   complete line per `write` (no user-space buffering, no fsync per line).
//! - `udp`: one datagram per document (a line with its newline) from an ephemeral
//!   port; loopback only unless `allow_remote`.
//! - `unix`: srecal binds a SOCK_STREAM listener at the path (replacing a stale socket
//!   file, refusing a live one or a non-socket) and streams every published line to
//!   each connected consumer, which connects at any time and reads lines. Consumers are
//!   accepted and written without blocking; each has a bounded backlog
//!   ([`UNIX_BACKLOG`] bytes) and a consumer that lets it fill (stopped reading) or
//!   that went away is dropped: it may reconnect and gets the stream from then on.
//!   The socket file is removed when [`Outputs`] is dropped.
//!
//! # Rate
//! At most `rate_hz` documents per second go out; a document whose health (state or
//! flags) differs from the last one sent always goes out at once, so a consumer
//! learns of `DRIFT_SUSPECTED` immediately. Skipped documents are only counted.
//!
//! # Errors
//! A failing sink (unreachable UDP port, full disk, closed stdout) is counted per sink
//! and kind, logged once per kind on stderr, and never stops the caller.

use crate::document::{Document, DocumentError, HealthDoc, HealthState, SCHEMA};
use std::io::{ErrorKind, Write};
use std::net::{SocketAddr, ToSocketAddrs, UdpSocket};
use std::os::unix::fs::FileTypeExt;
use std::os::unix::net::{UnixListener, UnixStream};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// Bytes queued for one Unix-socket consumer before it counts as too slow (≈ 50
/// documents).
pub const UNIX_BACKLOG: usize = 64 * 1024;

/// Why `[outputs]` could not be opened: names the key.
#[derive(Debug)]
pub struct OutputError {
    pub key: &'static str,
    pub message: String,
}

impl std::fmt::Display for OutputError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}: {}", self.key, self.message)
    }
}

impl std::error::Error for OutputError {}

fn err(key: &'static str, message: impl Into<String>) -> OutputError {
    OutputError {
        key,
        message: message.into(),
    }
}

/// Failures of one kind at one sink.
#[derive(Clone, Debug, PartialEq)]
pub struct ErrorCount {
    pub sink: &'static str,
    pub kind: ErrorKind,
    pub count: u64,
}

#[derive(Clone, Debug, Default, PartialEq)]
pub struct OutputStats {
    /// Documents offered to `publish`.
    pub offered: u64,
    /// Documents sent (to every sink).
    pub sent: u64,
    /// Documents held back by the rate limit.
    pub rate_limited: u64,
    /// Unix-socket consumers accepted, currently connected, dropped (slow or gone).
    pub consumers_accepted: u64,
    pub consumers: usize,
    pub consumers_dropped: u64,
    pub errors: Vec<ErrorCount>,
}

impl std::fmt::Display for OutputStats {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "outputs: {} documents offered, {} sent, {} held back by the rate limit",
            self.offered, self.sent, self.rate_limited
        )?;
        if self.consumers_accepted > 0 {
            write!(
                f,
                "; unix consumers {} accepted, {} connected, {} dropped",
                self.consumers_accepted, self.consumers, self.consumers_dropped
            )?;
        }
        for e in &self.errors {
            write!(f, "; {} {:?} errors: {}", e.sink, e.kind, e.count)?;
        }
        Ok(())
    }
}

struct Consumer {
    stream: UnixStream,
    backlog: Vec<u8>,
}

struct UnixServer {
    path: PathBuf,
    listener: UnixListener,
    consumers: Vec<Consumer>,
}

enum Sink {
    Stdout(StdoutWriter),
    /// The file, and whether its last line was cut short (a full disk).
    File(std::fs::File, bool),
    Udp(UdpSocket),
    Unix(UnixServer),
}

impl Sink {
    fn name(&self) -> &'static str {
        match self {
            Sink::Stdout(_) => "stdout",
            Sink::File(..) => "file",
            Sink::Udp(_) => "udp",
            Sink::Unix(_) => "unix",
        }
    }
}

/// The configured sinks with their rate limit. See the module documentation.
pub struct Outputs {
    sinks: Vec<Sink>,
    min_interval: Duration,
    last_sent: Option<Instant>,
    last_health: Option<HealthDoc>,
    line: Vec<u8>,
    stats: OutputStats,
}

impl Outputs {
    /// What [`open`](Self::open) would refuse on this machine, without opening,
    /// creating or binding anything (`srecal check-config`).
    pub fn check(cfg: &crate::config::Outputs) -> Result<(), OutputError> {
        check_rate(cfg.rate_hz)?;
        if let Some(p) = &cfg.file {
            check_dir("outputs.file", p)?;
        }
        if let Some(u) = &cfg.udp {
            udp_addresses(u, cfg.allow_remote)?;
        }
        if let Some(p) = &cfg.unix {
            UnixServer::check(p)?;
        }
        Ok(())
    }

    pub fn open(cfg: &crate::config::Outputs) -> Result<Outputs, OutputError> {
        check_rate(cfg.rate_hz)?;
        let mut sinks = Vec::new();
        if cfg.stdout {
            sinks.push(Sink::Stdout(StdoutWriter::start()));
        }
        if let Some(p) = &cfg.file {
            sinks.push(Sink::File(open_file(p)?, false));
        }
        if let Some(u) = &cfg.udp {
            sinks.push(Sink::Udp(open_udp(u, cfg.allow_remote)?));
        }
        if let Some(p) = &cfg.unix {
            sinks.push(Sink::Unix(UnixServer::bind(p)?));
        }
        Ok(Outputs {
            sinks,
            min_interval: Duration::from_secs_f64(1.0 / cfg.rate_hz),
            last_sent: None,
            last_health: None,
            line: Vec::with_capacity(4096),
            stats: OutputStats::default(),
        })
    }

    /// Send `doc` to every sink unless the rate limit holds it back. Returns whether it
    /// was sent.
    pub fn publish(&mut self, doc: &Document) -> bool {
        self.publish_at(doc, Instant::now())
    }

    /// [`publish`](Self::publish) with the clock given (for replays and tests).
    pub fn publish_at(&mut self, doc: &Document, now: Instant) -> bool {
        self.stats.offered += 1;
        if !self.admit(&doc.health, now) {
            self.stats.rate_limited += 1;
            return false;
        }
        self.line.clear();
        serde_json::to_writer(&mut self.line, doc).expect("a Document always serialises");
        self.line.push(b'\n');
        for i in 0..self.sinks.len() {
            let r = write_sink(&mut self.sinks[i], &self.line, &mut self.stats);
            if let Err(e) = r {
                let name = self.sinks[i].name();
                self.count(name, &e);
            }
        }
        self.stats.sent += 1;
        true
    }

    fn admit(&mut self, health: &HealthDoc, now: Instant) -> bool {
        let changed = self.last_health.as_ref() != Some(health);
        let due = self
            .last_sent
            .is_none_or(|t| now.saturating_duration_since(t) >= self.min_interval);
        if !(changed || due) {
            return false;
        }
        self.last_sent = Some(now);
        if changed {
            match &mut self.last_health {
                Some(h) => h.clone_from(health),
                None => self.last_health = Some(health.clone()),
            }
        }
        true
    }

    /// Push out what is buffered (stdout, Unix backlogs, one non-blocking try) and
    /// fsync the file: at shutdown.
    pub fn flush(&mut self) {
        for i in 0..self.sinks.len() {
            let r = match &mut self.sinks[i] {
                Sink::Stdout(w) => {
                    w.finish();
                    Ok(())
                }
                Sink::File(f, _) => f.sync_data(),
                Sink::Udp(_) => Ok(()),
                Sink::Unix(s) => {
                    s.write_all_consumers(&[], &mut self.stats);
                    Ok(())
                }
            };
            if let Err(e) = r {
                let name = self.sinks[i].name();
                self.count(name, &e);
            }
        }
    }

    pub fn stats(&self) -> &OutputStats {
        &self.stats
    }

    /// The local address of the UDP sink (tests and logs).
    pub fn udp_local_addr(&self) -> Option<SocketAddr> {
        self.sinks.iter().find_map(|s| match s {
            Sink::Udp(u) => u.local_addr().ok(),
            _ => None,
        })
    }

    fn count(&mut self, sink: &'static str, e: &std::io::Error) {
        let kind = e.kind();
        match self
            .stats
            .errors
            .iter_mut()
            .find(|c| c.sink == sink && c.kind == kind)
        {
            Some(c) => c.count += 1,
            None => {
                eprintln!("srecal: output {sink}: {e} (counted; this kind is not logged again)");
                self.stats.errors.push(ErrorCount {
                    sink,
                    kind,
                    count: 1,
                });
            }
        }
    }
}

/// Standard output written by a thread of its own through a short queue: a consumer that
/// stops reading the pipe (or a stuck journald) costs the documents it misses, counted
/// as `WouldBlock` errors, and never the other outputs or the shutdown.
struct StdoutWriter {
    tx: Option<crossbeam_channel::Sender<Vec<u8>>>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl StdoutWriter {
    const QUEUE: usize = 64;
    /// How long the shutdown waits for the queue to drain.
    const DRAIN: Duration = Duration::from_secs(2);

    fn start() -> StdoutWriter {
        let (tx, rx) = crossbeam_channel::bounded::<Vec<u8>>(Self::QUEUE);
        let thread = std::thread::Builder::new()
            .name("stdout".into())
            .spawn(move || {
                let mut out = std::io::stdout();
                for line in rx {
                    if out.write_all(&line).and_then(|_| out.flush()).is_err() {
                        return; // a closed pipe: nothing more can go there
                    }
                }
            })
            .ok();
        StdoutWriter {
            tx: thread.is_some().then_some(tx),
            thread,
        }
    }

    /// At shutdown: what is queued goes out, unless the reader is stuck for
    /// [`DRAIN`](Self::DRAIN); later documents are refused.
    fn finish(&mut self) {
        self.tx = None;
        let t0 = Instant::now();
        while self.thread.as_ref().is_some_and(|t| !t.is_finished()) && t0.elapsed() < Self::DRAIN {
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    fn send(&self, line: &[u8]) -> std::io::Result<()> {
        let Some(tx) = &self.tx else {
            return Err(std::io::Error::new(
                std::io::ErrorKind::BrokenPipe,
                "closed",
            ));
        };
        tx.try_send(line.to_vec()).map_err(|e| match e {
            crossbeam_channel::TrySendError::Full(_) => std::io::Error::new(
                std::io::ErrorKind::WouldBlock,
                "not being read: documents dropped",
            ),
            crossbeam_channel::TrySendError::Disconnected(_) => {
                std::io::Error::new(std::io::ErrorKind::BrokenPipe, "closed")
            }
        })
    }
}

fn write_sink(sink: &mut Sink, line: &[u8], stats: &mut OutputStats) -> std::io::Result<()> {
    match sink {
        Sink::Stdout(w) => w.send(line),
        Sink::File(f, torn) => {
            // after a line cut short, end it: the next document is a line of its own
            if *torn {
                f.write_all(b"\n")?;
                *torn = false;
            }
            let r = f.write_all(line);
            *torn = r.is_err();
            r
        }
        Sink::Udp(u) => u.send(line).map(|_| ()),
        Sink::Unix(s) => {
            s.accept(stats);
            s.write_all_consumers(line, stats);
            Ok(())
        }
    }
}

/// The directory a file or socket of `key` goes in must exist.
fn check_dir(key: &'static str, p: &Path) -> Result<(), OutputError> {
    match p.parent().filter(|d| !d.as_os_str().is_empty()) {
        Some(dir) if !dir.is_dir() => Err(err(
            key,
            format!(
                "the directory {} does not exist (srecal does not create it)",
                dir.display()
            ),
        )),
        _ => Ok(()),
    }
}

fn check_rate(rate_hz: f64) -> Result<(), OutputError> {
    if rate_hz.is_finite() && rate_hz > 0.0 {
        Ok(())
    } else {
        Err(err(
            "outputs.rate_hz",
            format!("must be a finite rate > 0 (Hz), found {rate_hz}"),
        ))
    }
}

fn open_file(p: &Path) -> Result<std::fs::File, OutputError> {
    const KEY: &str = "outputs.file";
    check_dir(KEY, p)?;
    std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(p)
        .map_err(|e| {
            err(
                KEY,
                format!("cannot open {} for appending: {e}", p.display()),
            )
        })
}

fn open_udp(dest: &str, allow_remote: bool) -> Result<UdpSocket, OutputError> {
    const KEY: &str = "outputs.udp";
    // the first address this host can send to (e.g. ::1 fails where IPv6 is off)
    let mut last = None;
    for addr in udp_addresses(dest, allow_remote)? {
        match connect_udp(addr) {
            Ok(s) => return Ok(s),
            Err(e) => last = Some(format!("cannot open a socket to {addr}: {e}")),
        }
    }
    Err(err(KEY, last.unwrap_or_default()))
}

/// `dest` resolved, every address loopback unless `allow_remote`.
fn udp_addresses(dest: &str, allow_remote: bool) -> Result<Vec<SocketAddr>, OutputError> {
    const KEY: &str = "outputs.udp";
    let addrs: Vec<SocketAddr> = dest
        .to_socket_addrs()
        .map_err(|e| err(KEY, format!("cannot resolve {dest:?}: {e}")))?
        .collect();
    if addrs.is_empty() {
        return Err(err(KEY, format!("{dest:?} resolves to no address")));
    }
    if let Some(a) = addrs.iter().find(|a| !a.ip().is_loopback()) {
        if !allow_remote {
            return Err(err(
                KEY,
                format!(
                    "{dest} ({a}) is not a loopback address; set outputs.allow_remote = true to send off the vehicle PC"
                ),
            ));
        }
    }
    Ok(addrs)
}

fn connect_udp(addr: SocketAddr) -> std::io::Result<UdpSocket> {
    let local: SocketAddr = if addr.is_ipv4() {
        "0.0.0.0:0".parse().expect("literal")
    } else {
        "[::]:0".parse().expect("literal")
    };
    let sock = UdpSocket::bind(local)?;
    // connected: an ICMP "port unreachable" comes back as an error of a later send
    sock.connect(addr)?;
    sock.set_nonblocking(true)?;
    Ok(sock)
}

impl UnixServer {
    const KEY: &str = "outputs.unix";

    /// What [`bind`](Self::bind) refuses before it touches anything.
    fn check(path: &Path) -> Result<(), OutputError> {
        check_dir(Self::KEY, path)?;
        match std::fs::symlink_metadata(path) {
            Ok(meta) if !meta.file_type().is_socket() => Err(err(
                Self::KEY,
                format!(
                    "{} exists and is not a socket; refusing to replace it",
                    path.display()
                ),
            )),
            _ => Ok(()),
        }
    }

    fn bind(path: &Path) -> Result<UnixServer, OutputError> {
        const KEY: &str = UnixServer::KEY;
        Self::check(path)?;
        if std::fs::symlink_metadata(path).is_ok() {
            if UnixStream::connect(path).is_ok() {
                return Err(err(
                    KEY,
                    format!(
                        "{} is in use by a running process (another srecal?)",
                        path.display()
                    ),
                ));
            }
            // nobody listens: a stale socket of an earlier run
            std::fs::remove_file(path).map_err(|e| {
                err(
                    KEY,
                    format!("cannot remove the stale socket {}: {e}", path.display()),
                )
            })?;
        }
        let listener = UnixListener::bind(path)
            .map_err(|e| err(KEY, format!("cannot listen at {}: {e}", path.display())))?;
        listener
            .set_nonblocking(true)
            .map_err(|e| err(KEY, format!("{}: {e}", path.display())))?;
        Ok(UnixServer {
            path: path.to_path_buf(),
            listener,
            consumers: Vec::new(),
        })
    }

    fn accept(&mut self, stats: &mut OutputStats) {
        while let Ok((stream, _)) = self.listener.accept() {
            if stream.set_nonblocking(true).is_ok() {
                self.consumers.push(Consumer {
                    stream,
                    backlog: Vec::with_capacity(8192),
                });
                stats.consumers_accepted += 1;
            }
        }
        stats.consumers = self.consumers.len();
    }

    /// Queue `line` for every consumer and write what each takes without blocking.
    fn write_all_consumers(&mut self, line: &[u8], stats: &mut OutputStats) {
        let before = self.consumers.len();
        self.consumers.retain_mut(|c| {
            if c.backlog.len() + line.len() > UNIX_BACKLOG {
                return false;
            }
            c.backlog.extend_from_slice(line);
            loop {
                if c.backlog.is_empty() {
                    return true;
                }
                match c.stream.write(&c.backlog) {
                    Ok(0) => return false,
                    Ok(n) => {
                        c.backlog.drain(..n);
                    }
                    Err(e) if e.kind() == ErrorKind::WouldBlock => return true,
                    Err(e) if e.kind() == ErrorKind::Interrupted => {}
                    Err(_) => return false,
                }
            }
        });
        stats.consumers_dropped += (before - self.consumers.len()) as u64;
        stats.consumers = self.consumers.len();
    }
}

impl Drop for UnixServer {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.path);
    }
}

// ---------------------------------------------------------------------------------
// The consumer side

/// What a consumer did with one line.
#[derive(Debug)]
pub enum Verdict {
    /// State CALIBRATED: this calibration is now the one in use.
    Applied { epoch: u64 },
    /// A valid document in another state: the last good calibration stays in use.
    Ignored {
        epoch: u64,
        state: HealthState,
        flags: Vec<String>,
    },
    /// Not a calibration document (other schema, not JSON, non-finite numbers).
    Rejected(DocumentError),
    /// CALIBRATED, but older than the calibration in use (UDP reordering, a replayed
    /// file): the newer one stays.
    Stale { epoch: u64, t: f64, in_use_t: f64 },
}

impl std::fmt::Display for Verdict {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Verdict::Applied { epoch } => write!(f, "applied the calibration of epoch {epoch}"),
            Verdict::Ignored {
                epoch,
                state,
                flags,
            } => write!(
                f,
                "ignored epoch {epoch}: health {state:?} {flags:?}, not CALIBRATED; keeping the last good calibration"
            ),
            Verdict::Rejected(e) => write!(f, "rejected a line: {e}"),
            Verdict::Stale { epoch, t, in_use_t } => write!(
                f,
                "ignored epoch {epoch}: its time {t} s is before that of the calibration in use ({in_use_t} s)"
            ),
        }
    }
}

/// The rule of conventions.md for a consumer (e.g. an image-aided INS filter): apply a
/// calibration only in state CALIBRATED, keep the last good one otherwise.
#[derive(Default)]
pub struct CalibrationConsumer {
    current: Option<Document>,
}

impl CalibrationConsumer {
    /// Starts with no calibration (the consumer's own nominal stays in use).
    pub fn new() -> Self {
        Self::default()
    }

    /// The calibration in use: the last CALIBRATED document received.
    pub fn current(&self) -> Option<&Document> {
        self.current.as_ref()
    }

    pub fn offer_line(&mut self, line: &str) -> Verdict {
        match Document::from_json(line.trim_end()) {
            Ok(doc) => self.offer(doc),
            Err(e) => Verdict::Rejected(e),
        }
    }

    pub fn offer(&mut self, doc: Document) -> Verdict {
        if doc.schema != SCHEMA {
            return Verdict::Rejected(DocumentError::Schema {
                found: Some(doc.schema),
            });
        }
        if let Err(e) = doc.check_finite() {
            return Verdict::Rejected(e);
        }
        if doc.health.state != HealthState::Calibrated {
            return Verdict::Ignored {
                epoch: doc.epoch,
                state: doc.health.state,
                flags: doc.health.flags,
            };
        }
        // by time, not epoch: epochs restart with a run, the GPS clock does not
        if let Some(c) = self.current.as_ref().filter(|c| doc.t < c.t) {
            return Verdict::Stale {
                epoch: doc.epoch,
                t: doc.t,
                in_use_t: c.t,
            };
        }
        let epoch = doc.epoch;
        self.current = Some(doc);
        Verdict::Applied { epoch }
    }
}
