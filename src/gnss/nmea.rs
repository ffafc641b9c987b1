//! NMEA 0183 sentences through the nmea crate's sentence-level parser (`nmea::parse_str`).
//! Its stateful `Nmea::parse` is never used: it panics on some valid GSV sequences.

use super::{Record, Reject, Tag, TimeRef, pashr};
use nmea::sentences::FixType;
use nmea::sentences::rmc::RmcStatusOfFix;
use nmea::{Error, ParseResult};

const DAY: f64 = 86_400.0;
const KNOT: f64 = 1852.0 / 3600.0;

/// NMEA times are time of day only: this carries the date from ZDA and valid RMC
/// sentences to the time-only ones (GGA, GLL, GNS, GST, PASHR).
#[derive(Default)]
pub(crate) struct Clock {
    /// Days since 1970-01-01 of the latest time, and that time as seconds of day.
    day: Option<(i64, f64)>,
    /// A date more than a day off the clock's, and how many dated sentences in a row
    /// have said it: one wrong date (a receiver's power-on date, a corrupt sentence
    /// with a good checksum) must not re-date everything after it.
    other: Option<(i64, u8)>,
}

/// Dated sentences in a row that move the date by more than a day.
const REDATE_AFTER: u8 = 3;

impl Clock {
    /// `t` of a sentence with time of day `sod` and, when it carries one, date `day`.
    pub fn time(&mut self, sod: Option<f64>, day: Option<i64>) -> (Option<f64>, Option<TimeRef>) {
        let Some(sod) = sod else { return (None, None) };
        let (t, time_ref) = match day.filter(|&d| self.date_agrees(d)) {
            Some(day) => {
                self.day = Some((day, sod));
                (day as f64 * DAY + sod, TimeRef::UtcUnix)
            }
            None => self.stamp(sod),
        };
        (Some(t), Some(time_ref))
    }

    /// Whether date `day` may set the clock: within a day of it, or said by
    /// REDATE_AFTER dated sentences in a row.
    fn date_agrees(&mut self, day: i64) -> bool {
        let Some((today, _)) = self.day else {
            return true;
        };
        if (day - today).abs() <= 1 {
            self.other = None;
            return true;
        }
        let seen = match self.other {
            Some((d, n)) if d == day => n + 1,
            _ => 1,
        };
        self.other = Some((day, seen));
        seen >= REDATE_AFTER
    }

    /// A time-only sentence. A jump back by more than half a day is a midnight
    /// roll-over (also after a long outage across midnight); a jump forward by as much
    /// is a late sentence from the day before.
    fn stamp(&mut self, sod: f64) -> (f64, TimeRef) {
        let Some((today, last)) = self.day else {
            return (sod, TimeRef::UtcSod);
        };
        let day = match sod - last {
            d if d < -DAY / 2.0 => today + 1,
            d if d > DAY / 2.0 => today - 1,
            _ => today,
        };
        if day >= today {
            self.day = Some((day, sod));
        }
        (day as f64 * DAY + sod, TimeRef::UtcUnix)
    }
}

/// Days since 1970-01-01 of a proleptic Gregorian date (H. Hinnant's days_from_civil).
/// `None` for a date that does not exist (31 February, 29 February 2025).
fn days_from_civil(y: i64, m: u8, d: u8) -> Option<i64> {
    let leap = y % 4 == 0 && (y % 100 != 0 || y % 400 == 0);
    let days_in_month = match m {
        2 if leap => 29,
        2 => 28,
        4 | 6 | 9 | 11 => 30,
        1..=12 => 31,
        _ => return None,
    };
    if !(1..=days_in_month).contains(&d) {
        return None;
    }
    let y = if m <= 2 { y - 1 } else { y };
    let era = y.div_euclid(400);
    let yoe = y - era * 400;
    let mp = (i64::from(m) + 9) % 12;
    let doy = (153 * mp + 2) / 5 + i64::from(d) - 1;
    let doe = yoe * 365 + yoe / 4 - yoe / 100 + doy;
    Some(era * 146_097 + doe - 719_468)
}

// chrono is not a dependency of this crate, so its types cannot be named; these take the
// crate's `NaiveTime` / `NaiveDate` through inference, measured from their defaults
// (midnight, 1970-01-01).
macro_rules! sod {
    ($time:expr) => {
        $time
            .and_then(|t| {
                t.signed_duration_since(Default::default())
                    .num_nanoseconds()
            })
            .map(|ns| ns as f64 / 1e9)
    };
}
macro_rules! days {
    ($date:expr) => {
        $date.map(|d| d.signed_duration_since(Default::default()).num_days())
    };
}

/// The crate reads heights and speeds as f32; going through their shortest decimal
/// form gives back the value as printed (1344.995, not 1344.9949951171875).
fn widen(x: Option<f32>) -> Option<f64> {
    use std::fmt::Write;
    struct Buf([u8; 64], usize);
    impl Write for Buf {
        fn write_str(&mut self, s: &str) -> std::fmt::Result {
            let end = self.1 + s.len();
            self.0
                .get_mut(self.1..end)
                .ok_or(std::fmt::Error)?
                .copy_from_slice(s.as_bytes());
            self.1 = end;
            Ok(())
        }
    }
    let x = x.filter(|x| x.is_finite())?;
    let mut buf = Buf([0; 64], 0);
    write!(buf, "{x}").ok()?;
    std::str::from_utf8(&buf.0[..buf.1]).ok()?.parse().ok()
}

/// `$body*hh` → body, after checking the XOR checksum of the bytes between `$` and `*`.
fn verify(line: &[u8]) -> Result<&str, Reject> {
    let star = line
        .iter()
        .rposition(|&b| b == b'*')
        .ok_or(Reject::Malformed)?;
    let hex = std::str::from_utf8(&line[star + 1..]).map_err(|_| Reject::Malformed)?;
    // from_str_radix alone would take a sign: `*+9` is no checksum
    if hex.len() != 2 || !hex.bytes().all(|b| b.is_ascii_hexdigit()) {
        return Err(Reject::Malformed);
    }
    let sent = u8::from_str_radix(hex, 16).map_err(|_| Reject::Malformed)?;
    let body = &line[1..star];
    if body.iter().fold(0, |x, b| x ^ b) != sent {
        return Err(Reject::BadChecksum);
    }
    std::str::from_utf8(body).map_err(|_| Reject::Malformed)
}

pub(crate) fn decode(line: &[u8], clock: &mut Clock) -> Result<Record, Reject> {
    let body = verify(line)?;
    if line[0] == b'!' {
        return Err(Reject::Unknown); // encapsulated (AIS) sentences carry no own fix
    }
    let address = body.split(',').next().unwrap_or("");
    if address == "PASHR" {
        return pashr::decode(body, clock);
    }
    // Any two-character talker; only the types we turn into records go to the crate.
    let kind = match address.get(2..) {
        Some(kind @ ("GGA" | "RMC" | "GLL" | "GNS" | "HDT" | "ZDA" | "GST" | "VTG"))
            if address.len() == 5 && !address.starts_with('P') =>
        {
            kind
        }
        _ => return Err(Reject::Unknown),
    };
    let mut patched = [0u8; 128];
    let sentence = match compatible(kind, body, &mut patched) {
        Some(s) => s,
        None => std::str::from_utf8(line).map_err(|_| Reject::Malformed)?,
    };
    match nmea::parse_str(sentence) {
        Ok(parsed) => record(parsed, clock),
        Err(Error::Unknown(_) | Error::Unsupported(_) | Error::DisabledSentence) => {
            Err(Reject::Unknown)
        }
        Err(Error::ChecksumMismatch { .. }) => Err(Reject::BadChecksum),
        // The crate rejects some no-fix forms (GNS `,,,,,NNNN`) on other fields.
        Err(_) if position_field(kind, body) == Some("") => Err(Reject::NoFix),
        Err(_) => Err(Reject::Invalid),
    }
}

fn position_field<'a>(kind: &str, body: &'a str) -> Option<&'a str> {
    let index = match kind {
        "GGA" | "GNS" => 2,
        "RMC" => 3,
        "GLL" => 1,
        _ => return None,
    };
    body.split(',').nth(index)
}

/// The crate wants forms that some receivers do not send: GLL without the trailing mode
/// field (NMEA 2.x) and ZDA zone hours signed `+`. Rather than lose those, they are
/// rewritten for it (same values, checksum recomputed) in `buf`.
fn compatible<'a>(kind: &str, body: &str, buf: &'a mut [u8; 128]) -> Option<&'a str> {
    let (head, tail) = match kind {
        "GLL" if body.matches(',').count() == 6 => (body, ","),
        "ZDA" => {
            let zone = body.match_indices(',').nth(4)?.0 + 1;
            (&body[..zone], body[zone..].strip_prefix('+')?)
        }
        _ => return None,
    };
    let n = head.len() + tail.len();
    if n + 4 > buf.len() {
        return None;
    }
    buf[0] = b'$';
    buf[1..=head.len()].copy_from_slice(head.as_bytes());
    buf[1 + head.len()..=n].copy_from_slice(tail.as_bytes());
    let sum = buf[1..=n].iter().fold(0, |x, b| x ^ b);
    let hex = b"0123456789ABCDEF";
    buf[n + 1..n + 4].copy_from_slice(&[
        b'*',
        hex[usize::from(sum >> 4)],
        hex[usize::from(sum & 15)],
    ]);
    std::str::from_utf8(&buf[..n + 4]).ok()
}

fn record(parsed: ParseResult, clock: &mut Clock) -> Result<Record, Reject> {
    let mut r;
    match parsed {
        ParseResult::GGA(g) => {
            r = Record::new("GGA");
            (r.t, r.time_ref) = clock.time(sod!(g.fix_time), None);
            (r.lat_deg, r.lon_deg) = position(g.latitude, g.longitude)?;
            (r.h_m, r.h_msl_m) = heights(g.altitude, g.geoid_separation);
            r.fix = g.fix_type.map(fix_quality);
        }
        ParseResult::GNS(g) => {
            r = Record::new("GNS");
            (r.t, r.time_ref) = clock.time(sod!(g.fix_time), None);
            (r.lat_deg, r.lon_deg) = position(g.lat, g.lon)?;
            (r.h_m, r.h_msl_m) = heights(g.alt, g.geoid_separation);
        }
        ParseResult::GLL(g) => {
            r = Record::new("GLL");
            (r.t, r.time_ref) = clock.time(sod!(g.fix_time), None);
            (r.lat_deg, r.lon_deg) = position(g.latitude, g.longitude)?;
            r.status = Tag::new(if g.valid { "A" } else { "V" });
        }
        ParseResult::RMC(m) => {
            r = Record::new("RMC");
            // A void RMC may carry the receiver's power-on date: only a valid one dates.
            let valid = m.status_of_fix != RmcStatusOfFix::Invalid;
            (r.t, r.time_ref) = clock.time(sod!(m.fix_time), days!(m.fix_date).filter(|_| valid));
            (r.lat_deg, r.lon_deg) = position(m.lat, m.lon)?;
            r.course_deg = widen(m.true_course);
            r.speed_mps = widen(m.speed_over_ground).map(|v| v * KNOT);
            r.status = Tag::new(match m.status_of_fix {
                RmcStatusOfFix::Autonomous => "A",
                RmcStatusOfFix::Differential => "D",
                RmcStatusOfFix::Invalid => "V",
            });
        }
        ParseResult::ZDA(z) => {
            r = Record::new("ZDA");
            let day = match (z.year, z.month, z.day) {
                // A wrong date would date every later sentence: only plausible years.
                (Some(y @ 1980..=2099), Some(m), Some(d)) => {
                    Some(days_from_civil(i64::from(y), m, d).ok_or(Reject::Invalid)?)
                }
                (Some(_), Some(_), Some(_)) => return Err(Reject::Invalid),
                _ => None,
            };
            (r.t, r.time_ref) = clock.time(Some(sod!(z.utc_time).ok_or(Reject::NoFix)?), day);
        }
        ParseResult::GST(g) => {
            r = Record::new("GST");
            (r.t, r.time_ref) = clock.time(sod!(g.time), None);
            (r.sd_n_m, r.sd_e_m, r.sd_d_m) = (widen(g.lat_sd), widen(g.long_sd), widen(g.alt_sd));
            if r.sd_n_m.is_none() && r.sd_e_m.is_none() && r.sd_d_m.is_none() {
                return Err(Reject::NoFix);
            }
        }
        ParseResult::HDT(h) => {
            r = Record::new("HDT");
            r.heading_deg = Some(widen(h.heading).ok_or(Reject::NoFix)?);
        }
        ParseResult::VTG(v) => {
            r = Record::new("VTG");
            r.course_deg = widen(v.true_course);
            r.speed_mps = widen(v.speed_over_ground).map(|v| v * KNOT);
            if r.course_deg.is_none() && r.speed_mps.is_none() {
                return Err(Reject::NoFix);
            }
        }
        _ => return Err(Reject::Unknown),
    }
    Ok(r)
}

/// An empty position is "no fix"; a NaN one is corrupt.
fn position(lat: Option<f64>, lon: Option<f64>) -> Result<(Option<f64>, Option<f64>), Reject> {
    match (lat, lon) {
        (Some(lat), Some(lon)) if lat.is_finite() && lon.is_finite() => Ok((Some(lat), Some(lon))),
        (None, None) => Err(Reject::NoFix),
        _ => Err(Reject::Invalid),
    }
}

/// GGA/GNS altitude is above mean sea level and the geoid separation (undulation) is the
/// geoid above the ellipsoid, so h = altitude + separation. Without a separation field
/// the ellipsoidal height is unknown: `h_m` is then omitted (never guessed as the MSL
/// value) and only `h_msl_m` is given.
fn heights(altitude: Option<f32>, separation: Option<f32>) -> (Option<f64>, Option<f64>) {
    let msl = widen(altitude);
    (msl.zip(widen(separation)).map(|(a, n)| a + n), msl)
}

fn fix_quality(fix: FixType) -> u8 {
    match fix {
        FixType::Invalid => 0,
        FixType::Gps => 1,
        FixType::DGps => 2,
        FixType::Pps => 3,
        FixType::Rtk => 4,
        FixType::FloatRtk => 5,
        FixType::Estimated => 6,
        FixType::Manual => 7,
        FixType::Simulation => 8,
    }
}

/// `hhmmss[.sss]` → seconds of day, for the hand-written parsers (60 s allows a leap second).
pub(crate) fn parse_hms(s: &str) -> Option<f64> {
    let b = s.as_bytes();
    if b.len() < 6 || !b[..6].iter().all(u8::is_ascii_digit) {
        return None;
    }
    let two = |i: usize| f64::from((b[i] - b'0') * 10 + (b[i + 1] - b'0'));
    let sec: f64 = s[4..].parse().ok()?;
    let (h, m) = (two(0), two(2));
    (h < 24.0 && m < 60.0 && (0.0..61.0).contains(&sec)).then_some(h * 3600.0 + m * 60.0 + sec)
}
