//! GPS/INS messages → full solutions on one time line, and their interpolation to
//! exposure times.
//!
//! The time line is GPS time in seconds since 1980-01-06 (week · 604800 + seconds of
//! week). NMEA/`$PASHR` times are UTC: once dated they are moved onto it with
//! [`LEAP_SECONDS`]; undated (seconds of day) they are placed on the day of the last
//! dated or GPS time seen, and are unusable before one.
//!
//! A solution needs position and attitude: NovAtel `INSPVA*` carry both; NMEA position
//! (GGA) is joined with the `$PASHR` attitude of the same instant.

use crate::dataset::GpsIns;
use crate::gnss::{Record, TimeRef};
use heapless::Deque;

/// GPS − UTC, s (constant since 2017-01-01; IERS announces changes months ahead).
pub const LEAP_SECONDS: f64 = 18.0;
/// 1980-01-06T00:00:00 UTC as Unix time.
const GPS_EPOCH_UNIX: f64 = 315_964_800.0;
const WEEK_S: f64 = 604_800.0;
const DAY_S: f64 = 86_400.0;

/// Puts record times on the GPS time line.
#[derive(Clone, Copy, Debug, Default)]
pub struct Timeline {
    /// The last dated time seen, as Unix time.
    last_unix: Option<f64>,
}

impl Timeline {
    /// GPS seconds of the record's `t`, `None` when it has none or cannot be placed.
    pub fn gps_time(&mut self, r: &Record) -> Option<f64> {
        let t = r.t.filter(|t| t.is_finite())?;
        let unix = match r.time_ref? {
            TimeRef::GpsSow => f64::from(r.week?) * WEEK_S + t + GPS_EPOCH_UNIX - LEAP_SECONDS,
            TimeRef::UtcUnix => t,
            TimeRef::UtcSod => {
                let last = self.last_unix?;
                let mut u = (last / DAY_S).floor() * DAY_S + t;
                // seconds of day just after midnight belong to the next day, and just
                // before it (a late one after a dated record of the new day) to the last
                if last - u > DAY_S / 2.0 {
                    u += DAY_S;
                } else if u - last > DAY_S / 2.0 {
                    u -= DAY_S;
                }
                u
            }
        };
        self.last_unix = Some(unix);
        Some(unix - GPS_EPOCH_UNIX + LEAP_SECONDS)
    }
}

/// Joins position and attitude records of one instant into solutions.
#[derive(Clone, Copy, Debug, Default)]
pub struct Assembler {
    /// Latest NMEA position (t, lat, lon, h) and attitude (t, roll, pitch, heading).
    pos: Option<(f64, f64, f64, f64)>,
    att: Option<(f64, f64, f64, f64)>,
}

/// Records of one instant are those within this (s).
const SAME_INSTANT_S: f64 = 0.002;

impl Assembler {
    /// The solution this record completes, if any; `gps` is its time on the time line.
    pub fn push(&mut self, r: &Record, gps: f64) -> Option<GpsIns> {
        let position = match (r.lat_deg, r.lon_deg, r.h_m.or(r.h_msl_m)) {
            (Some(lat), Some(lon), Some(h)) => Some((gps, lat, lon, h)),
            _ => None,
        };
        let attitude = match (r.roll_deg, r.pitch_deg, r.heading_deg) {
            (Some(ro), Some(p), Some(hd)) => Some((gps, ro, p, hd)),
            _ => None,
        };
        if r.mark.is_some() {
            return None; // MARKnPVA: the solution at an event, not part of the stream
        }
        if position.is_some() {
            self.pos = position;
        }
        if attitude.is_some() {
            self.att = attitude;
        }
        let (p, a) = (self.pos?, self.att?);
        if (p.0 - a.0).abs() > SAME_INSTANT_S || (position.is_none() && attitude.is_none()) {
            return None;
        }
        // one solution per instant: the next record of it must bring both again
        self.pos = None;
        self.att = None;
        Some(GpsIns {
            t: p.0.max(a.0),
            lat_deg: p.1,
            lon_deg: p.2,
            h_m: p.3,
            roll_deg: a.1,
            pitch_deg: a.2,
            heading_deg: a.3,
            sd: sd_of(r),
        })
    }
}

fn sd_of(r: &Record) -> Option<[f64; 6]> {
    Some([
        r.sd_n_m?,
        r.sd_e_m?,
        r.sd_d_m?,
        r.sd_roll_deg?,
        r.sd_pitch_deg?,
        r.sd_heading_deg?,
    ])
}

/// Solutions kept for interpolation (100 Hz: 2.5 s).
pub const NAV_WINDOW: usize = 256;

/// Why there is no solution at an exposure.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum NavGap {
    /// The exposure is later than the newest solution: it may still come.
    NotYet,
    /// Before the oldest solution kept.
    TooOld,
    /// The solutions around it are `gap_s` apart, more than allowed (GNSS_TIMEOUT).
    Gap { gap_s: f64 },
}

/// The latest solutions, interpolated linearly (angles the short way round).
#[derive(Clone, Debug)]
pub struct NavWindow {
    nav: Deque<GpsIns, NAV_WINDOW>,
    max_gap_s: f64,
    /// Solutions not later than the previous one (ignored).
    pub out_of_order: u64,
    in_a_row: u32,
}

/// Solutions in a row not later than the newest kept that make the window follow them:
/// the solution's time went back, or the newest kept were dated ahead of it (one
/// mis-dated record refused every good one after it, for as long as it was ahead).
const FOLLOW_AFTER: u32 = 5;

impl NavWindow {
    pub fn new(max_gap_s: f64) -> NavWindow {
        NavWindow {
            nav: Deque::new(),
            max_gap_s,
            out_of_order: 0,
            in_a_row: 0,
        }
    }

    pub fn push(&mut self, g: GpsIns) {
        let behind = |w: &Self| w.nav.back().is_some_and(|b| !(g.t > b.t));
        if behind(self) {
            self.out_of_order += 1;
            self.in_a_row += 1;
            if self.in_a_row < FOLLOW_AFTER {
                return;
            }
            while behind(self) {
                self.nav.pop_back();
            }
        }
        self.in_a_row = 0;
        if self.nav.is_full() {
            self.nav.pop_front();
        }
        let _ = self.nav.push_back(g);
    }

    /// Time of the newest solution.
    pub fn newest(&self) -> Option<f64> {
        self.nav.back().map(|g| g.t)
    }

    /// The solution at `t` (GPS s).
    pub fn at(&self, t: f64) -> Result<GpsIns, NavGap> {
        let (Some(first), Some(last)) = (self.nav.front(), self.nav.back()) else {
            return Err(NavGap::NotYet);
        };
        if t > last.t {
            return Err(if t - last.t > self.max_gap_s {
                NavGap::Gap { gap_s: t - last.t }
            } else {
                NavGap::NotYet
            });
        }
        if t < first.t {
            return Err(NavGap::TooOld);
        }
        let mut prev = first;
        for g in self.nav.iter() {
            if g.t >= t {
                let gap = g.t - prev.t;
                if gap > self.max_gap_s {
                    return Err(NavGap::Gap { gap_s: gap });
                }
                return Ok(lerp(prev, g, t));
            }
            prev = g;
        }
        Err(NavGap::NotYet)
    }
}

fn lerp(a: &GpsIns, b: &GpsIns, t: f64) -> GpsIns {
    let h = b.t - a.t;
    let u = if h > 0.0 {
        ((t - a.t) / h).clamp(0.0, 1.0)
    } else {
        1.0
    };
    let mix = |x: f64, y: f64| x + u * (y - x);
    let angle = |x: f64, y: f64| {
        let d = (y - x + 180.0).rem_euclid(360.0) - 180.0;
        x + u * d
    };
    GpsIns {
        t,
        lat_deg: mix(a.lat_deg, b.lat_deg),
        lon_deg: angle(a.lon_deg, b.lon_deg),
        h_m: mix(a.h_m, b.h_m),
        roll_deg: angle(a.roll_deg, b.roll_deg),
        pitch_deg: mix(a.pitch_deg, b.pitch_deg),
        heading_deg: angle(a.heading_deg, b.heading_deg).rem_euclid(360.0),
        sd: match (a.sd, b.sd) {
            (Some(x), Some(y)) => Some(std::array::from_fn(|i| x[i].max(y[i]))),
            _ => None,
        },
    }
}
