//! NovAtel OEM ASCII logs. Long header
//! `#NAME,port,sequence,idle,time_status,week,seconds,rx_status,reserved,sw;data*crc32`,
//! short header `%NAMES,week,seconds;data*crc32`.
//!
//! Attitude (INSPVA, INSPVAX, MARKnPVA): NovAtel's azimuth, pitch and roll are, in its
//! vehicle frame (x right, y forward, z up), rotations about z (clockwise), x and y in
//! that order: the same yaw-pitch-roll sequence and signs as the project's
//! Rz(ψ)·Ry(θ)·Rx(φ) in NED, so they pass through unchanged.

use super::{Fields, Record, Reject, TimeRef};

const MARK_TIME: [&str; 4] = ["MARK1TIMEA", "MARK2TIMEA", "MARK3TIMEA", "MARK4TIMEA"];
const MARK_PVA: [&str; 4] = ["MARK1PVAA", "MARK2PVAA", "MARK3PVAA", "MARK4PVAA"];

const TABLE: [u32; 256] = {
    let mut table = [0u32; 256];
    let mut i = 0;
    while i < 256 {
        let mut crc = i as u32;
        let mut bit = 0;
        while bit < 8 {
            crc = if crc & 1 == 1 {
                (crc >> 1) ^ 0xEDB8_8320
            } else {
                crc >> 1
            };
            bit += 1;
        }
        table[i] = crc;
        i += 1;
    }
    table
};

/// NovAtel's `CalculateBlockCRC32`: CRC-32 with the reflected polynomial 0xEDB88320,
/// initial value 0 and no final inversion (zlib's crc32 differs in both), taken over the
/// bytes between the `#` (or `%`) and the `*`, exclusive.
pub fn crc32(bytes: &[u8]) -> u32 {
    bytes.iter().fold(0, |crc, &b| {
        (crc >> 8) ^ TABLE[((crc ^ u32::from(b)) & 0xff) as usize]
    })
}

pub(crate) fn decode(line: &[u8]) -> Result<Record, Reject> {
    let star = line
        .iter()
        .rposition(|&b| b == b'*')
        .ok_or(Reject::Malformed)?;
    let hex = std::str::from_utf8(&line[star + 1..]).map_err(|_| Reject::Malformed)?;
    // from_str_radix alone would take a sign: `*+9` is no checksum
    if hex.len() != 8 || !hex.bytes().all(|b| b.is_ascii_hexdigit()) {
        return Err(Reject::Malformed);
    }
    let sent = u32::from_str_radix(hex, 16).map_err(|_| Reject::Malformed)?;
    if crc32(&line[1..star]) != sent {
        return Err(Reject::BadChecksum);
    }
    let text = std::str::from_utf8(&line[1..star]).map_err(|_| Reject::Malformed)?;
    let (header, data) = text.split_once(';').ok_or(Reject::Malformed)?;
    let mut h = Fields::new(header);
    let name = h.text();
    if line[0] == b'#' {
        h.skip(4); // port, sequence, idle time, time status
    }
    let mut d = Fields::new(data);
    match name {
        "INSPVAA" => pva(Record::new("INSPVAA"), &mut d),
        "INSPVASA" => pva(Record::new("INSPVASA"), &mut d),
        "INSPVAXA" => inspvax(gps_time(Record::new("INSPVAXA"), &mut h)?, &mut d),
        "BESTPOSA" => bestpos(gps_time(Record::new("BESTPOSA"), &mut h)?, &mut d),
        _ => {
            if let Some(n) = MARK_TIME.iter().position(|&m| m == name) {
                mark_time(
                    Record {
                        mark: Some(n as u8 + 1),
                        ..Record::new(MARK_TIME[n])
                    },
                    &mut d,
                )
            } else if let Some(n) = MARK_PVA.iter().position(|&m| m == name) {
                pva(
                    Record {
                        mark: Some(n as u8 + 1),
                        ..Record::new(MARK_PVA[n])
                    },
                    &mut d,
                )
            } else {
                Err(Reject::Unknown)
            }
        }
    }
}

/// The next two fields, GPS week and seconds of week; both required.
fn gps_time(mut r: Record, f: &mut Fields) -> Result<Record, Reject> {
    r.week = Some(f.text().parse().map_err(|_| Reject::Invalid)?);
    r.t = Some(f.req()?);
    r.time_ref = Some(TimeRef::GpsSow);
    Ok(r)
}

/// INSPVA, INSPVAS and MARKnPVA bodies: `week,seconds,lat,lon,height,vn,ve,vu,roll,
/// pitch,azimuth,status`; height is ellipsoidal, the time is the solution's own.
fn pva(r: Record, d: &mut Fields) -> Result<Record, Reject> {
    let mut r = gps_time(r, d)?;
    (r.lat_deg, r.lon_deg, r.h_m) = (Some(d.req()?), Some(d.req()?), Some(d.req()?));
    (r.vel_n_mps, r.vel_e_mps, r.vel_u_mps) = (d.num()?, d.num()?, d.num()?);
    (r.roll_deg, r.pitch_deg, r.heading_deg) = (Some(d.req()?), Some(d.req()?), Some(d.req()?));
    r.status = d.tag();
    Ok(r)
}

/// INSPVAX body: `ins_status,pos_type,lat,lon,height,undulation,vn,ve,vu,roll,pitch,
/// azimuth,σlat,σlon,σheight,σvn,σve,σvu,σroll,σpitch,σazimuth,…`; height above MSL.
fn inspvax(mut r: Record, d: &mut Fields) -> Result<Record, Reject> {
    (r.status, r.pos_type) = (d.tag(), d.tag());
    (r.lat_deg, r.lon_deg, r.h_msl_m) = (Some(d.req()?), Some(d.req()?), Some(d.req()?));
    r.h_m = d.num()?.and_then(|n| r.h_msl_m.map(|h| h + n));
    (r.vel_n_mps, r.vel_e_mps, r.vel_u_mps) = (d.num()?, d.num()?, d.num()?);
    (r.roll_deg, r.pitch_deg, r.heading_deg) = (Some(d.req()?), Some(d.req()?), Some(d.req()?));
    (r.sd_n_m, r.sd_e_m, r.sd_d_m) = (d.num()?, d.num()?, d.num()?);
    d.skip(3); // velocity sigmas
    (r.sd_roll_deg, r.sd_pitch_deg, r.sd_heading_deg) = (d.num()?, d.num()?, d.num()?);
    Ok(r)
}

/// BESTPOS body: `sol_status,pos_type,lat,lon,height,undulation,datum,σlat,σlon,σheight,…`;
/// height above MSL, h = height + undulation as for GGA.
fn bestpos(mut r: Record, d: &mut Fields) -> Result<Record, Reject> {
    (r.status, r.pos_type) = (d.tag(), d.tag());
    (r.lat_deg, r.lon_deg, r.h_msl_m) = (Some(d.req()?), Some(d.req()?), Some(d.req()?));
    r.h_m = d.num()?.and_then(|n| r.h_msl_m.map(|h| h + n));
    d.skip(1); // datum
    (r.sd_n_m, r.sd_e_m, r.sd_d_m) = (d.num()?, d.num()?, d.num()?);
    Ok(r)
}

/// MARKnTIME body: `week,seconds,clock_offset,σoffset,utc_offset,status`. `t` is the
/// receiver-clock time of the mark as sent; the clock offset (nanoseconds once the
/// receiver is FINESTEERING) is not applied.
fn mark_time(r: Record, d: &mut Fields) -> Result<Record, Reject> {
    let mut r = gps_time(r, d)?;
    d.skip(3);
    r.status = d.tag();
    Ok(r)
}
