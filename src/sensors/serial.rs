//! GPS/INS over a serial port: a reader thread that feeds the bytes to the streaming
//! [`gnss::Decoder`](crate::gnss::Decoder) and passes the records on through a bounded
//! channel.
//!
//! - Bad checksums, junk bytes, binary noise and over-long lines are counted by the
//!   decoder and skipped; it resyncs on the next start character.
//! - The reader never blocks on the consumer: a record that does not fit in the channel
//!   is dropped and counted. Status events (`Timeout`, `Recovered`, `Connected`,
//!   `Disconnected`) are kept in a small queue and delivered before any later record.
//! - When the port vanishes (USB adapters do) or cannot be opened, it says why and what
//!   to do in [`GnssEvent::Disconnected`], then retries every `reconnect_every`.
//! - No record for `silence_timeout` (connected or not) gives one [`GnssEvent::Timeout`]
//!   (GNSS_TIMEOUT); the next record gives [`GnssEvent::Recovered`].

use crate::gnss::{Decoder, Protocol, Record, Summary};
use std::collections::VecDeque;
use std::io::{self, Read};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{SyncSender, TrySendError};
use std::thread;
use std::time::{Duration, Instant};

pub use serialport::{DataBits, FlowControl, Parity, StopBits};

/// Port settings, from the daemon's config.
#[derive(Clone, Debug, PartialEq)]
pub struct SerialConfig {
    /// Device path; a stable udev symlink (`/dev/serial/by-id/…`) survives re-plugging.
    pub path: PathBuf,
    pub baud: u32,
    pub data_bits: DataBits,
    pub parity: Parity,
    pub stop_bits: StopBits,
    pub flow_control: FlowControl,
    /// Longest wait of one read; also how often `stop` and the silence are checked.
    pub read_timeout: Duration,
    /// Wait between attempts to (re)open the port.
    pub reconnect_every: Duration,
    /// No record for this long is a GNSS timeout.
    pub silence_timeout: Duration,
    /// The message families used; records of the others are left out (counted).
    pub protocols: Vec<Protocol>,
}

impl Default for SerialConfig {
    /// 115200 8N1, no flow control, 100 ms reads, reconnect every 500 ms, 1 s silence.
    fn default() -> SerialConfig {
        SerialConfig {
            path: PathBuf::from("/dev/ttyUSB0"),
            baud: 115_200,
            data_bits: DataBits::Eight,
            parity: Parity::None,
            stop_bits: StopBits::One,
            flow_control: FlowControl::None,
            read_timeout: Duration::from_millis(100),
            reconnect_every: Duration::from_millis(500),
            silence_timeout: Duration::from_secs(1),
            protocols: Protocol::ALL.to_vec(),
        }
    }
}

/// What the reader thread sends.
// Records are nearly every event: boxing them would allocate per record.
#[allow(clippy::large_enum_variant)]
#[derive(Clone, Debug, PartialEq)]
pub enum GnssEvent {
    Record(Record),
    /// No record for `silence_timeout` (GNSS_TIMEOUT). Sent once per silence.
    Timeout,
    /// Records flow again after a `Timeout`.
    Recovered,
    /// The port could not be opened or stopped working: the reason and what to do.
    /// Sent once per outage (again only if the reason changes).
    Disconnected(String),
    /// The port is open (first time or after a `Disconnected`).
    Connected,
}

/// What the reader thread returns when stopped.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ReaderSummary {
    /// The decoder's counters over all connections.
    pub decoder: Summary,
    /// Events not delivered because the channel was full.
    pub dropped: u64,
    /// Successful opens after the first one.
    pub reconnects: u64,
    /// Successful opens in all.
    pub connects: u64,
    /// Outages (failed first open or lost connection).
    pub disconnects: u64,
    /// `Timeout` events.
    pub timeouts: u64,
    /// Records of a message family not in `protocols`.
    pub not_configured: u64,
}

/// Most status events kept while the consumer lags; older ones are dropped (counted).
const MAX_PENDING: usize = 32;

struct Sink {
    out: SyncSender<GnssEvent>,
    pending: VecDeque<GnssEvent>,
    dropped: u64,
    closed: bool,
}

impl Sink {
    /// Delivers queued status events; `true` when none is left.
    fn flush(&mut self) -> bool {
        while let Some(ev) = self.pending.pop_front() {
            match self.out.try_send(ev) {
                Ok(()) => {}
                Err(TrySendError::Full(ev)) => {
                    self.pending.push_front(ev);
                    return false;
                }
                Err(TrySendError::Disconnected(_)) => {
                    self.closed = true;
                    self.pending.clear();
                    return false;
                }
            }
        }
        !self.closed
    }

    fn status(&mut self, ev: GnssEvent) {
        if self.closed {
            return;
        }
        self.pending.push_back(ev);
        if self.pending.len() > MAX_PENDING {
            self.pending.pop_front();
            self.dropped += 1;
        }
        self.flush();
    }

    fn record(&mut self, r: &Record) {
        if self.closed {
            return;
        }
        if !self.flush() {
            self.dropped += u64::from(!self.closed);
            return;
        }
        match self.out.try_send(GnssEvent::Record(*r)) {
            Ok(()) => {}
            Err(TrySendError::Full(_)) => self.dropped += 1,
            Err(TrySendError::Disconnected(_)) => self.closed = true,
        }
    }
}

/// Silence watch: one `Timeout` per silence, `Recovered` on the next record.
struct Watch {
    last: Instant,
    silent: bool,
    limit: Duration,
    timeouts: u64,
}

impl Watch {
    fn check(&mut self, sink: &mut Sink) {
        if !self.silent && self.last.elapsed() > self.limit {
            self.silent = true;
            self.timeouts += 1;
            sink.status(GnssEvent::Timeout);
        }
    }

    fn record(&mut self, sink: &mut Sink) {
        self.last = Instant::now();
        if self.silent {
            self.silent = false;
            sink.status(GnssEvent::Recovered);
        }
    }
}

/// The reader, on the caller's thread (the pipeline runs it as a stage of its own): it
/// runs until `stop` is set (checked at least every `read_timeout` / 50 ms) or the
/// receiver is dropped, and returns the counters.
pub fn read(cfg: &SerialConfig, out: SyncSender<GnssEvent>, stop: &AtomicBool) -> ReaderSummary {
    let mut sink = Sink {
        out,
        pending: VecDeque::new(),
        dropped: 0,
        closed: false,
    };
    let mut watch = Watch {
        last: Instant::now(),
        silent: false,
        limit: cfg.silence_timeout,
        timeouts: 0,
    };
    let mut decoder = Decoder::new();
    let mut sum = ReaderSummary::default();
    // The reason of the current outage, `None` while connected (or before the first try).
    let mut outage: Option<String> = None;
    let mut buf = [0u8; 4096];
    let done = |sink: &Sink| stop.load(Ordering::Relaxed) || sink.closed;

    while !done(&sink) {
        let opened = serialport::new(cfg.path.to_string_lossy(), cfg.baud)
            .data_bits(cfg.data_bits)
            .parity(cfg.parity)
            .stop_bits(cfg.stop_bits)
            .flow_control(cfg.flow_control)
            .timeout(cfg.read_timeout)
            .open();
        let mut port = match opened {
            Ok(port) => port,
            Err(e) => {
                let why = open_advice(cfg, &e);
                if outage.as_deref() != Some(&why) {
                    if outage.is_none() {
                        sum.disconnects += 1;
                    }
                    sink.status(GnssEvent::Disconnected(why.clone()));
                    outage = Some(why);
                }
                wait(cfg.reconnect_every, stop, &mut sink, &mut watch);
                continue;
            }
        };
        sum.connects += 1;
        sum.reconnects = sum.connects - 1;
        outage = None;
        sink.status(GnssEvent::Connected);

        let lost = loop {
            if done(&sink) {
                break None;
            }
            sink.flush();
            watch.check(&mut sink);
            match port.read(&mut buf) {
                Ok(0) => break Some("end of stream (the device hung up)".to_string()),
                Ok(n) => decoder.push(&buf[..n], |r| {
                    if !cfg.protocols.contains(&Protocol::of(r.source)) {
                        sum.not_configured += 1;
                        return;
                    }
                    watch.record(&mut sink);
                    sink.record(r);
                }),
                Err(e) if is_idle(&e) => {}
                Err(e) => break Some(e.to_string()),
            }
        };
        drop(port);
        if let Some(e) = lost {
            let why = format!(
                "{}: read failed: {e}; the device was unplugged or hung up: check the cable \
                 and USB adapter; reconnecting every {:?}",
                cfg.path.display(),
                cfg.reconnect_every
            );
            sum.disconnects += 1;
            sink.status(GnssEvent::Disconnected(why.clone()));
            outage = Some(why);
            wait(cfg.reconnect_every, stop, &mut sink, &mut watch);
        }
    }
    sum.decoder = decoder.summary();
    sum.dropped = sink.dropped;
    sum.timeouts = watch.timeouts;
    sum
}

fn is_idle(e: &io::Error) -> bool {
    matches!(
        e.kind(),
        io::ErrorKind::TimedOut | io::ErrorKind::WouldBlock | io::ErrorKind::Interrupted
    )
}

/// Sleeps `total` in short steps, still watching `stop`, the silence and the queue.
fn wait(total: Duration, stop: &AtomicBool, sink: &mut Sink, watch: &mut Watch) {
    let end = Instant::now() + total;
    loop {
        sink.flush();
        watch.check(sink);
        let now = Instant::now();
        if now >= end || stop.load(Ordering::Relaxed) || sink.closed {
            return;
        }
        thread::sleep((end - now).min(Duration::from_millis(50)));
    }
}

/// The open error, and what to do about it.
fn open_advice(cfg: &SerialConfig, e: &serialport::Error) -> String {
    use serialport::ErrorKind as K;
    let path = cfg.path.display();
    let what = match e.kind() {
        K::Io(io::ErrorKind::NotFound) => format!(
            "check the device path / udev symlink in the config (is the receiver plugged \
             in? see ls -l /dev/serial/by-id/); retrying every {:?}",
            cfg.reconnect_every
        ),
        K::Io(io::ErrorKind::PermissionDenied) => "add the user to the dialout group \
             (sudo usermod -aG dialout $USER, then log in again) or fix the udev rule's \
             GROUP/MODE"
            .to_string(),
        K::NoDevice => "the port is busy: another process holds it (find it with fuser or \
             lsof; stop gpsd or ModemManager)"
            .to_string(),
        K::InvalidInput => format!(
            "the device refused the settings: check baud ({}) and framing ({:?}, {:?}, \
             {:?}) in the config",
            cfg.baud, cfg.data_bits, cfg.parity, cfg.stop_bits
        ),
        _ => "check that the config's path is a serial device and that its settings \
             are supported"
            .to_string(),
    };
    format!("{path}: cannot open: {e}; {what}")
}
