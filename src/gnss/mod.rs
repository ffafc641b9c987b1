//! Streaming decoder for GPS/INS serial streams: NMEA 0183 (any talker), Trimble/Applanix
//! `$PASHR` attitude and NovAtel ASCII logs, to one [`Record`] type with the field names
//! of gpsins.csv (conventions.md).
//!
//! Pure and panic-free: bytes go in through [`Decoder::push`] in chunks of any size (as a
//! serial port delivers them), records come out through a callback, nothing is allocated
//! per line and every malformed input ends up in a [`Summary`] counter. [`decode`] wraps
//! it for a `Read` → JSON Lines `Write` pipe.
//!
//! What `t` means depends on the source, and `time_ref` says which one applies:
//! - NMEA and `$PASHR` (`UTC_SOD` / `UTC_UNIX`): the UTC time field as seconds of day.
//!   Once a date is known (from ZDA, or from an RMC with status A) every later NMEA time
//!   is put on it as seconds since 1970-01-01 UTC (no leap seconds, like Unix time), with
//!   midnight roll-overs followed; before the first date, `t` stays seconds of day.
//!   HDT and VTG carry no time, so their `t` is absent.
//! - NovAtel (`GPS_SOW`): GPS seconds of week, with the GPS week in `week` (the solution
//!   time of the body when the log has one, else the header time).

mod framer;
mod nmea;
mod novatel;
mod pashr;

pub use framer::MAX_LINE;
pub use novatel::crc32 as novatel_crc32;

use serde::{Serialize, Serializer};
use std::fmt;
use std::io::{self, Read, Write};

/// Which clock and epoch `Record::t` is on (see the module documentation).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub enum TimeRef {
    /// Seconds of the UTC day; the date is not known yet.
    #[serde(rename = "UTC_SOD")]
    UtcSod,
    /// Seconds since 1970-01-01T00:00:00 UTC, leap seconds not counted.
    #[serde(rename = "UTC_UNIX")]
    UtcUnix,
    /// GPS seconds of week; `Record::week` holds the week.
    #[serde(rename = "GPS_SOW")]
    GpsSow,
}

/// A short status word (NovAtel `INS_SOLUTION_GOOD`, RMC `A`/`V`) kept inline so a record
/// stays `Copy` and allocation-free. Longer words are cut at 31 bytes.
#[derive(Clone, Copy, Default, PartialEq, Eq)]
pub struct Tag {
    len: u8,
    buf: [u8; 31],
}

impl Tag {
    /// `None` for an empty word; the framer only passes printable ASCII.
    pub fn new(s: &str) -> Option<Tag> {
        let s = s.trim();
        let n = s.len().min(31);
        if n == 0 || !s.is_ascii() {
            return None;
        }
        let mut tag = Tag {
            len: n as u8,
            buf: [0; 31],
        };
        tag.buf[..n].copy_from_slice(&s.as_bytes()[..n]);
        Some(tag)
    }

    pub fn as_str(&self) -> &str {
        std::str::from_utf8(&self.buf[..self.len as usize]).unwrap_or("")
    }
}

impl fmt::Debug for Tag {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        fmt::Debug::fmt(self.as_str(), f)
    }
}

impl Serialize for Tag {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(self.as_str())
    }
}

/// The families of messages a receiver sends (`[gnss] protocol`: the ones used).
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Protocol {
    Nmea,
    Pashr,
    Novatel,
}

impl Protocol {
    pub const ALL: [Protocol; 3] = [Protocol::Nmea, Protocol::Pashr, Protocol::Novatel];

    /// The family of a [`Record::source`].
    pub fn of(source: &str) -> Protocol {
        if source == "PASHR" {
            Protocol::Pashr
        } else if ["INS", "BESTPOS", "MARK"]
            .iter()
            .any(|p| source.starts_with(p))
        {
            Protocol::Novatel
        } else {
            Protocol::Nmea
        }
    }
}

impl std::fmt::Display for Protocol {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Protocol::Nmea => "nmea",
            Protocol::Pashr => "pashr",
            Protocol::Novatel => "novatel",
        })
    }
}

/// One decoded GPS/INS message. Fields the message does not carry (or carries empty or
/// NaN) are `None` and omitted from the JSON, never written as zero. Angles in degrees
/// (heading clockwise from true north in [0, 360)), lengths in metres, speeds in m/s.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct Record {
    /// The message: `GGA`, `RMC`, `GLL`, `GNS`, `HDT`, `ZDA`, `GST`, `VTG` (any talker),
    /// `PASHR`, or the NovAtel log name as sent: `INSPVAA`, `INSPVASA`, `INSPVAXA`,
    /// `BESTPOSA`, `MARK1TIMEA`…`MARK4TIMEA`, `MARK1PVAA`…`MARK4PVAA`.
    pub source: &'static str,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub t: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub time_ref: Option<TimeRef>,
    /// GPS week of `t` (NovAtel only).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub week: Option<u16>,
    /// Event-mark input (1…4) whose trigger `t` is: the exposure time of a camera wired to it.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub mark: Option<u8>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub lat_deg: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub lon_deg: Option<f64>,
    /// Ellipsoidal (WGS-84) height.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub h_m: Option<f64>,
    /// Height above mean sea level (the geoid), as the receiver sent it.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub h_msl_m: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub roll_deg: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub pitch_deg: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub heading_deg: Option<f64>,
    /// `$PASHR` heave, with the sign the INS sends.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub heave_m: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub vel_n_mps: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub vel_e_mps: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub vel_u_mps: Option<f64>,
    /// Course over ground (RMC, VTG), true.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub course_deg: Option<f64>,
    /// Speed over ground (RMC, VTG).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub speed_mps: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub sd_n_m: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub sd_e_m: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub sd_d_m: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub sd_roll_deg: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub sd_pitch_deg: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub sd_heading_deg: Option<f64>,
    /// GGA fix quality (0 invalid, 1 GPS, 2 DGPS, 4 RTK fixed, 5 RTK float, 6 dead
    /// reckoning, …); `$PASHR` heading aiding flag (0 none, 1 GNSS, 2 GNSS + GAMS).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub fix: Option<u8>,
    /// The receiver's own validity word: RMC/GLL `A`/`D`/`V`, NovAtel solution or INS
    /// status, MARKnTIME clock status, `$PASHR` last flag (Applanix: IMU `0` out, `1`
    /// fine). Records are passed on whatever it says: filtering is the consumer's choice.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub status: Option<Tag>,
    /// NovAtel position type (`SINGLE`, `INS_RTKFIXED`, …).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub pos_type: Option<Tag>,
}

impl Record {
    fn new(source: &'static str) -> Record {
        Record {
            source,
            ..Record::default()
        }
    }

    /// Range checks, so that a corrupt-but-checksummed field cannot pass as a fix: angles,
    /// heights within ±100 km and speeds within 10 km/s (beyond is no vehicle), sigmas
    /// not negative, times within a day, a week or 1980–2100. Heading and course are
    /// wrapped into [0, 360) rather than rejected: 360.0 is a common print.
    fn checked(mut self) -> Result<Record, Reject> {
        let within = |x: Option<f64>, lo: f64, hi: f64| x.is_none_or(|v| (lo..=hi).contains(&v));
        let all = |xs: &[Option<f64>], lo: f64, hi: f64| xs.iter().all(|&x| within(x, lo, hi));
        let sds = [
            self.sd_n_m,
            self.sd_e_m,
            self.sd_d_m,
            self.sd_roll_deg,
            self.sd_pitch_deg,
            self.sd_heading_deg,
        ];
        let ok = within(self.lat_deg, -90.0, 90.0)
            && within(self.lon_deg, -180.0, 180.0)
            && within(self.roll_deg, -180.0, 180.0)
            && within(self.pitch_deg, -90.0, 90.0)
            && all(&[self.heading_deg, self.course_deg], -360.0, 720.0)
            && all(&[self.h_m, self.h_msl_m, self.heave_m], -1e5, 1e5)
            && all(&[self.vel_n_mps, self.vel_e_mps, self.vel_u_mps], -1e4, 1e4)
            && within(self.speed_mps, 0.0, 1e4)
            && all(&sds, 0.0, f64::MAX)
            && match self.time_ref {
                Some(TimeRef::UtcSod) => within(self.t, 0.0, 86_401.0),
                Some(TimeRef::UtcUnix) => within(self.t, 315_964_800.0, 4_102_444_800.0), // 1980–2100
                Some(TimeRef::GpsSow) => within(self.t, 0.0, 604_800.0),
                None => true,
            };
        if !ok {
            return Err(Reject::Invalid);
        }
        self.heading_deg = self.heading_deg.map(|h| h.rem_euclid(360.0));
        self.course_deg = self.course_deg.map(|h| h.rem_euclid(360.0));
        Ok(self)
    }
}

/// Why a framed line produced no record.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Reject {
    /// No checksum field where one must be (cut off, or not a sentence at all).
    Malformed,
    BadChecksum,
    /// A valid sentence or log of a type that yields no record.
    Unknown,
    /// A valid sentence with nothing in it: no position (no fix), no heading, time,
    /// sigmas or course.
    NoFix,
    /// A supported type with a field that does not parse, is out of range, or is
    /// missing/NaN where the record needs it.
    Invalid,
}

/// Counters of one stream. Every framed line lands in exactly one of `records`,
/// `bad_checksums`, `unknown_sentences`, `no_fix`, `invalid_fields` or `malformed`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Summary {
    /// Bytes pushed.
    pub bytes: u64,
    /// Lines framed (started by `$`, `!`, `#` or `%`) and handed to a parser.
    pub lines: u64,
    pub records: u64,
    pub bad_checksums: u64,
    /// Valid sentences of a type that yields no record (GSV, GSA, TXT, proprietary, AIS,
    /// NovAtel TIMEA, …). Not an error.
    pub unknown_sentences: u64,
    /// Valid sentences with an empty payload: no position (the receiver has no fix), or
    /// no heading, time, sigmas or course.
    pub no_fix: u64,
    /// Supported sentences rejected for a bad, out-of-range or missing field (including
    /// NMEA sentences over the nmea crate's 102-character limit).
    pub invalid_fields: u64,
    /// Lines without a well-formed checksum field: truncated, cut short by the next
    /// start character or by binary noise, or not a sentence at all.
    pub malformed: u64,
    /// Bytes outside any line: noise between sentences, binary protocols, `#` comments.
    pub junk_bytes: u64,
    /// Lines longer than [`MAX_LINE`], skipped up to the next line end.
    pub overlong_lines: u64,
    by_source: [(&'static str, u64); 16],
}

impl Summary {
    /// Records per source, in order of first appearance.
    pub fn by_source(&self) -> impl Iterator<Item = (&'static str, u64)> + '_ {
        self.by_source
            .iter()
            .copied()
            .take_while(|(s, _)| !s.is_empty())
    }

    fn count(&mut self, source: &'static str) {
        self.records += 1;
        // 16 slots exceed the number of sources; a 17th would only go uncounted here.
        if let Some(slot) = self
            .by_source
            .iter_mut()
            .find(|(s, _)| s.is_empty() || *s == source)
        {
            *slot = (source, slot.1 + 1);
        }
    }

    fn reject(&mut self, why: Reject) {
        *match why {
            Reject::Malformed => &mut self.malformed,
            Reject::BadChecksum => &mut self.bad_checksums,
            Reject::Unknown => &mut self.unknown_sentences,
            Reject::NoFix => &mut self.no_fix,
            Reject::Invalid => &mut self.invalid_fields,
        } += 1;
    }
}

impl fmt::Display for Summary {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "decoded {} records", self.records)?;
        for (i, (source, n)) in self.by_source().enumerate() {
            write!(f, "{}{source} {n}", if i == 0 { " (" } else { ", " })?;
        }
        if self.by_source().next().is_some() {
            write!(f, ")")?;
        }
        write!(
            f,
            " from {} lines in {} bytes; {} bad checksums, {} unknown or unused sentences, \
             {} without a fix, {} with invalid fields, {} malformed lines, {} junk bytes, \
             {} over-long lines.",
            self.lines,
            self.bytes,
            self.bad_checksums,
            self.unknown_sentences,
            self.no_fix,
            self.invalid_fields,
            self.malformed,
            self.junk_bytes,
            self.overlong_lines
        )
    }
}

/// Incremental decoder: feed it bytes as they arrive, get records through a callback.
#[derive(Default)]
pub struct Decoder {
    framer: framer::Framer,
    clock: nmea::Clock,
    summary: Summary,
}

impl Decoder {
    pub fn new() -> Decoder {
        Decoder::default()
    }

    /// Decodes a chunk of any size; lines may span chunks.
    pub fn push(&mut self, bytes: &[u8], mut on_record: impl FnMut(&Record)) {
        self.summary.bytes += bytes.len() as u64;
        let mut rest = bytes;
        while let Some(line) = self.framer.next_line(&mut rest) {
            handle(line, &mut self.clock, &mut self.summary, &mut on_record);
        }
    }

    /// Ends the stream: a last line without a line end is decoded too.
    pub fn finish(&mut self, mut on_record: impl FnMut(&Record)) {
        if let Some(line) = self.framer.finish() {
            handle(line, &mut self.clock, &mut self.summary, &mut on_record);
        }
    }

    pub fn summary(&self) -> Summary {
        let mut s = self.summary;
        s.junk_bytes += self.framer.junk_bytes;
        s.overlong_lines = self.framer.overlong_lines;
        s
    }
}

fn handle(
    line: &[u8],
    clock: &mut nmea::Clock,
    sum: &mut Summary,
    on_record: &mut impl FnMut(&Record),
) {
    let line = line.trim_ascii_end();
    let Some(&start) = line.first() else { return }; // the framer never hands out empty lines
    // `#` and `%` open NovAtel logs only when a log name follows; `# comment` is text.
    if matches!(start, b'#' | b'%') && !line.get(1).is_some_and(u8::is_ascii_uppercase) {
        sum.junk_bytes += line.len() as u64;
        return;
    }
    sum.lines += 1;
    let parsed = match start {
        b'#' | b'%' => novatel::decode(line),
        _ => nmea::decode(line, clock),
    };
    match parsed.and_then(Record::checked) {
        Ok(rec) => {
            sum.count(rec.source);
            on_record(&rec);
        }
        Err(why) => sum.reject(why),
    }
}

/// Decodes a whole stream to JSON Lines (one [`Record`] per line) and returns its counters.
pub fn decode(mut reader: impl Read, out: impl Write) -> io::Result<Summary> {
    let mut out = io::BufWriter::new(out);
    let mut decoder = Decoder::new();
    // The callback cannot return an error: keep the first one and stop writing.
    let mut failed: Option<io::Error> = None;
    let mut buf = [0u8; 8192];
    loop {
        let n = match reader.read(&mut buf) {
            Ok(0) => break,
            Ok(n) => n,
            Err(e) if e.kind() == io::ErrorKind::Interrupted => continue,
            Err(e) => return Err(e),
        };
        decoder.push(&buf[..n], |rec| {
            if failed.is_none() {
                failed = write_line(&mut out, rec).err();
            }
        });
        if let Some(e) = failed.take() {
            return Err(e);
        }
    }
    decoder.finish(|rec| {
        if failed.is_none() {
            failed = write_line(&mut out, rec).err();
        }
    });
    match failed {
        Some(e) => Err(e),
        None => out.flush().map(|()| decoder.summary()),
    }
}

fn write_line(out: &mut impl Write, rec: &Record) -> io::Result<()> {
    serde_json::to_writer(&mut *out, rec)?;
    out.write_all(b"\n")
}

/// Comma-separated fields of a sentence body, read in order. Missing trailing fields read
/// as empty, so short sentences fail on the fields they lack, not on indexing.
struct Fields<'a>(std::str::Split<'a, char>);

impl<'a> Fields<'a> {
    fn new(body: &'a str) -> Fields<'a> {
        Fields(body.split(','))
    }

    fn text(&mut self) -> &'a str {
        self.0.next().unwrap_or("").trim()
    }

    fn skip(&mut self, n: usize) {
        for _ in 0..n {
            self.0.next();
        }
    }

    /// Empty or NaN/inf → `None` (absent); anything else that is not a number → invalid.
    fn num(&mut self) -> Result<Option<f64>, Reject> {
        match self.text() {
            "" => Ok(None),
            s => s
                .parse::<f64>()
                .map(|v| v.is_finite().then_some(v))
                .map_err(|_| Reject::Invalid),
        }
    }

    /// A field the record cannot do without.
    fn req(&mut self) -> Result<f64, Reject> {
        self.num()?.ok_or(Reject::Invalid)
    }

    fn tag(&mut self) -> Option<Tag> {
        Tag::new(self.text())
    }
}
