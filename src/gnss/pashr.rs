//! Trimble/Applanix `$PASHR` attitude, parsed by hand (the nmea crate lacks it):
//!
//! `$PASHR,hhmmss.sss,heading,T,roll,pitch,heave,roll_acc,pitch_acc,heading_acc,aiding,imu*hh`
//!
//! Applanix (POS MV) gives the angles in its vessel frame (x fore, y starboard, z down):
//! true heading, roll positive starboard down, pitch positive bow up. With the
//! Tait-Bryan setting these are the project's Rz·Ry·Rx angles and pass through; the
//! alternative TSS setting defines roll and pitch differently (they differ at large
//! angles), which the sentence does not say. Accuracies (degrees) become `sd_*_deg`, the
//! aiding flag (0 none, 1 GNSS, 2 GNSS + GAMS) `fix`, the IMU flag (0 out, 1 fine)
//! `status`; heave, accuracies and flags may be empty. Ashtech receivers use the same
//! address for other messages (`$PASHR,ARR,…`, `$PASHR,BTS,…`): a first field that is a
//! word marks those, and they count as unknown.

use super::nmea::{Clock, parse_hms};
use super::{Fields, Record, Reject};

/// `body` is the checksummed text between `$` and `*`, starting `PASHR,`.
pub(crate) fn decode(body: &str, clock: &mut Clock) -> Result<Record, Reject> {
    let mut f = Fields::new(body);
    f.skip(1);
    let time = f.text();
    if time.starts_with(|c: char| c.is_ascii_alphabetic()) {
        return Err(Reject::Unknown);
    }
    let sod = parse_hms(time).ok_or(Reject::Invalid)?;
    let mut r = Record::new("PASHR");
    (r.t, r.time_ref) = clock.time(Some(sod), None);
    r.heading_deg = Some(f.req()?);
    if !matches!(f.text(), "T" | "") {
        return Err(Reject::Invalid); // only a true heading is meaningful here
    }
    r.roll_deg = Some(f.req()?);
    r.pitch_deg = Some(f.req()?);
    r.heave_m = f.num()?;
    r.sd_roll_deg = f.num()?;
    r.sd_pitch_deg = f.num()?;
    r.sd_heading_deg = f.num()?;
    r.fix = match f.text() {
        "" => None,
        q => Some(q.parse().map_err(|_| Reject::Invalid)?),
    };
    r.status = f.tag();
    Ok(r)
}
