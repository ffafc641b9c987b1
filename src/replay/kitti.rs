//! KITTI raw ("*_sync") reader.
//!
//! Layout: `<date>/<drive>_sync/{image_00,image_01}/{data/NNNNNNNNNN.png,timestamps.txt}`,
//! `<drive>/oxts/{data/NNNNNNNNNN.txt,dataformat.txt,timestamps.txt}` and
//! `<date>/calib_cam_to_cam.txt` (the parent of the drive folder).
//!
//! Time basis: every time (frames and GPS/INS) is in **seconds since midnight of the
//! date written in the timestamp files**, on the clock those files were written in
//! (KITTI gives no time zone); the date is kept in [`KittiDrive::date`]. A run that
//! crosses midnight is rejected rather than silently wrapped.
//!
//! Frame times come from `image_00/timestamps.txt`. A trimmed copy of a drive may list
//! fewer image timestamps than OXTS records; a frame whose image line is missing is then
//! timed by the OXTS timestamp of the same index (in a `_sync` drive the OXTS record is
//! the one synchronised to that frame, a few ms apart) and its index is listed in
//! [`KittiDrive::oxts_timed`].
//!
//! Attitude: OXTS gives roll, pitch, yaw (rad) of the vehicle frame o (x forward, y left,
//! z up) in a local ENU frame, with R_o^enu = Rz(yaw)·Ry(pitch)·Rx(roll) (the KITTI
//! devkit's convention; yaw 0 = east, counter-clockwise positive; pitch positive = front
//! down; roll positive = left side up). This project's body b is x forward, y right,
//! z down and l is NED: C_b^l = C_enu^ned · R_o^enu · C_b^o with C_b^o = diag(1,−1,−1)
//! and C_enu^ned = [[0,1,0],[1,0,0],[0,0,−1]]. Written as Rz(ψ)·Ry(θ)·Rx(φ) this is
//! exactly   φ = roll,  θ = −pitch,  ψ = 90° − yaw (mod 360)
//! (pitch changes sign because y flips from left to right: front down is nose-down, a
//! negative NED pitch; roll keeps its sign since "left side up" is "right side down",
//! a positive NED roll). `tests/replay.rs` checks this identity numerically.

use std::path::{Path, PathBuf};

use super::{Frame, ReplayError, parse_floats, read_text, require_dir};
use crate::dataset::GpsIns;

/// Rectified stereo calibration from `calib_cam_to_cam.txt` (cameras 00 and 01).
#[derive(Clone, Debug, PartialEq)]
pub struct KittiCalib {
    /// P_rect_00[0,0], P_rect_00[1,1] (px)
    pub fx: f64,
    pub fy: f64,
    /// principal point P_rect_00[0,2], P_rect_00[1,2] (px)
    pub cx: f64,
    pub cy: f64,
    /// −P_rect_01[0,3] / P_rect_01[0,0] (m): right camera centre at +baseline along x
    pub baseline_m: f64,
    /// S_rect_00 (px)
    pub width: u32,
    pub height: u32,
    /// the raw 3×4 row-major matrices
    pub p_rect_00: [f64; 12],
    pub p_rect_01: [f64; 12],
}

/// A read KITTI raw drive.
#[derive(Clone, Debug, PartialEq)]
pub struct KittiDrive {
    pub drive_dir: PathBuf,
    /// YYYY-MM-DD of the timestamps (the origin of all times is its midnight)
    pub date: String,
    /// Frames whose left and right images both exist, by index.
    pub frames: Vec<Frame>,
    /// Number of frame indices known from the timestamp files (max over the image and
    /// OXTS timestamp files).
    pub timestamps: usize,
    /// Indices with a timestamp but without both images (`timestamps − frames.len()`).
    pub missing_images: usize,
    /// Frames timed from oxts/timestamps.txt because image_00/timestamps.txt lacks them.
    pub oxts_timed: Vec<u32>,
    /// One record per OXTS file, in index order, converted to this project's conventions
    /// (`sd` is None: OXTS gives no per-axis sigmas).
    pub gpsins: Vec<GpsIns>,
    /// Field names from oxts/dataformat.txt, in file order.
    pub oxts_fields: Vec<String>,
    /// Raw OXTS values, one row per record, in `oxts_fields` order.
    pub oxts_raw: Vec<Vec<f64>>,
    pub calib: KittiCalib,
}

impl KittiDrive {
    /// Column of a named OXTS field (first occurrence), e.g. "vf".
    pub fn field(&self, name: &str) -> Option<usize> {
        self.oxts_fields.iter().position(|f| f == name)
    }
}

/// OXTS roll, pitch, yaw (rad) → this project's (roll°, pitch°, heading°) of C_b^l.
pub fn oxts_attitude(roll: f64, pitch: f64, yaw: f64) -> (f64, f64, f64) {
    let heading = (90.0 - yaw.to_degrees()).rem_euclid(360.0);
    // rem_euclid can return 360.0 for tiny negative inputs
    let heading = if heading >= 360.0 { 0.0 } else { heading };
    (roll.to_degrees(), -pitch.to_degrees(), heading)
}

/// Parse a KITTI timestamp `YYYY-MM-DD HH:MM:SS.fffffffff` → (date, seconds of day).
pub fn parse_timestamp(s: &str) -> Option<(String, f64)> {
    let (date, time) = s.trim().split_once(' ')?;
    let d: Vec<&str> = date.split('-').collect();
    if d.len() != 3
        || d.iter()
            .any(|p| p.is_empty() || !p.bytes().all(|b| b.is_ascii_digit()))
    {
        return None;
    }
    let hms: Vec<&str> = time.trim().split(':').collect();
    if hms.len() != 3 {
        return None;
    }
    let h: u32 = hms[0].parse().ok()?;
    let m: u32 = hms[1].parse().ok()?;
    let (sec, frac) = match hms[2].split_once('.') {
        Some((s, f)) => (s, f),
        None => (hms[2], ""),
    };
    let sec: u32 = sec.parse().ok()?;
    if h > 23 || m > 59 || sec > 60 || !frac.bytes().all(|b| b.is_ascii_digit()) || frac.len() > 12
    {
        return None;
    }
    let frac_s = if frac.is_empty() {
        0.0
    } else {
        frac.parse::<u64>().ok()? as f64 / 10f64.powi(frac.len() as i32)
    };
    Some((date.to_string(), (h * 3600 + m * 60 + sec) as f64 + frac_s))
}

/// Read a timestamps.txt; trailing empty lines are allowed, inner ones are errors.
/// `increasing`: each time after the previous (frames: replay paces and pairs by them;
/// OXTS records out of order are left to the GPS/INS track, which skips and counts them).
fn read_timestamps(
    path: &Path,
    date: &mut Option<String>,
    increasing: bool,
) -> Result<Vec<f64>, ReplayError> {
    let text = read_text(path)?;
    let lines: Vec<&str> = text.trim_end().lines().collect();
    let mut out = Vec::with_capacity(lines.len());
    for (i, line) in lines.iter().enumerate() {
        let (d, t) = parse_timestamp(line).ok_or_else(|| {
            ReplayError::new(
                path,
                Some(i + 1),
                format!("a timestamp 'YYYY-MM-DD HH:MM:SS.fffffffff', got {line:?}"),
            )
        })?;
        match date {
            None => *date = Some(d),
            Some(d0) if *d0 != d => {
                return Err(ReplayError::new(
                    path,
                    Some(i + 1),
                    format!(
                        "the date {d0} throughout (runs across midnight are not supported), got {d}"
                    ),
                ));
            }
            _ => {}
        }
        if let Some(&last) = out.last().filter(|&&last| increasing && t <= last) {
            return Err(ReplayError::new(
                path,
                Some(i + 1),
                format!("a time after the previous line's ({last} s of day), got {t} s"),
            ));
        }
        out.push(t);
    }
    Ok(out)
}

fn read_calib(path: &Path) -> Result<KittiCalib, ReplayError> {
    let text = read_text(path)?;
    let find = |key: &str, n: usize| -> Result<Vec<f64>, ReplayError> {
        for (i, line) in text.lines().enumerate() {
            if let Some((k, v)) = line.split_once(':') {
                if k.trim() == key {
                    let v = parse_floats(v, path, i + 1, key)?;
                    if v.len() != n {
                        return Err(ReplayError::new(
                            path,
                            Some(i + 1),
                            format!("{n} numbers after '{key}:', got {}", v.len()),
                        ));
                    }
                    return Ok(v);
                }
            }
        }
        Err(ReplayError::new(
            path,
            None,
            format!("a line '{key}: ...' with {n} numbers"),
        ))
    };
    let p0: [f64; 12] = find("P_rect_00", 12)?.try_into().unwrap_or([0.0; 12]);
    let p1: [f64; 12] = find("P_rect_01", 12)?.try_into().unwrap_or([0.0; 12]);
    let s = find("S_rect_00", 2)?;
    if p0[0] <= 0.0 || p1[0] <= 0.0 || s[0] <= 0.0 || s[1] <= 0.0 {
        return Err(ReplayError::new(
            path,
            None,
            "positive P_rect_00[0,0], P_rect_01[0,0] and S_rect_00",
        ));
    }
    Ok(KittiCalib {
        fx: p0[0],
        fy: p0[5],
        cx: p0[2],
        cy: p0[6],
        baseline_m: -p1[3] / p1[0],
        width: s[0].round() as u32,
        height: s[1].round() as u32,
        p_rect_00: p0,
        p_rect_01: p1,
    })
}

fn read_dataformat(path: &Path) -> Result<Vec<String>, ReplayError> {
    let text = read_text(path)?;
    let mut names = Vec::new();
    for (i, line) in text.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let (k, _) = line
            .split_once(':')
            .ok_or_else(|| ReplayError::new(path, Some(i + 1), "'name: description'"))?;
        names.push(k.trim().to_string());
    }
    for need in ["lat", "lon", "alt", "roll", "pitch", "yaw"] {
        if !names.iter().any(|n| n == need) {
            return Err(ReplayError::new(
                path,
                None,
                format!("a field named '{need}'"),
            ));
        }
    }
    Ok(names)
}

/// Read a KITTI raw `_sync` drive folder (its parent must hold calib_cam_to_cam.txt).
pub fn read(drive_dir: &Path) -> Result<KittiDrive, ReplayError> {
    require_dir(drive_dir)?;
    let img0 = drive_dir.join("image_00");
    let img1 = drive_dir.join("image_01");
    let oxts = drive_dir.join("oxts");
    for d in [
        &img0,
        &img1,
        &oxts,
        &img0.join("data"),
        &img1.join("data"),
        &oxts.join("data"),
    ] {
        require_dir(d)?;
    }
    let calib_path = drive_dir
        .parent()
        .map(|p| p.join("calib_cam_to_cam.txt"))
        .unwrap_or_else(|| PathBuf::from("calib_cam_to_cam.txt"));
    let calib = read_calib(&calib_path)?;

    let mut date = None;
    let ts0 = read_timestamps(&img0.join("timestamps.txt"), &mut date, true)?;
    let ts1 = read_timestamps(&img1.join("timestamps.txt"), &mut date, true)?;
    let tso = read_timestamps(&oxts.join("timestamps.txt"), &mut date, false)?;
    let date = date.unwrap_or_default();
    let n = ts0.len().max(ts1.len()).max(tso.len());

    let mut frames = Vec::new();
    let mut oxts_timed = Vec::new();
    for i in 0..n {
        let name = format!("{i:010}.png");
        let (l, r) = (img0.join("data").join(&name), img1.join("data").join(&name));
        if !(l.is_file() && r.is_file()) {
            continue;
        }
        let t = match (ts0.get(i), tso.get(i)) {
            (Some(&t), _) => t,
            (None, Some(&t)) => {
                oxts_timed.push(i as u32);
                t
            }
            (None, None) => {
                return Err(ReplayError::new(
                    &img0.join("timestamps.txt"),
                    None,
                    format!("a timestamp for frame {i} (here or in oxts/timestamps.txt)"),
                ));
            }
        };
        frames.push(Frame {
            index: i as u32,
            t,
            left: l,
            right: r,
        });
    }

    let fmt_path = oxts.join("dataformat.txt");
    let fields = read_dataformat(&fmt_path)?;
    let col = |n: &str| fields.iter().position(|f| f == n).unwrap_or(0);
    let (c_lat, c_lon, c_alt, c_roll, c_pitch, c_yaw) = (
        col("lat"),
        col("lon"),
        col("alt"),
        col("roll"),
        col("pitch"),
        col("yaw"),
    );
    let mut gpsins = Vec::with_capacity(tso.len());
    let mut raw = Vec::with_capacity(tso.len());
    for (i, &t) in tso.iter().enumerate() {
        let p = oxts.join("data").join(format!("{i:010}.txt"));
        let text = read_text(&p)?;
        let lines: Vec<&str> = text.lines().filter(|l| !l.trim().is_empty()).collect();
        if lines.len() != 1 {
            return Err(ReplayError::new(
                &p,
                None,
                format!("exactly one line of values, got {}", lines.len()),
            ));
        }
        let v = parse_floats(lines[0], &p, 1, "OXTS value")?;
        if v.len() != fields.len() {
            return Err(ReplayError::new(
                &p,
                Some(1),
                format!(
                    "{} values as in {}, got {}",
                    fields.len(),
                    fmt_path.display(),
                    v.len()
                ),
            ));
        }
        let (roll_deg, pitch_deg, heading_deg) = oxts_attitude(v[c_roll], v[c_pitch], v[c_yaw]);
        gpsins.push(GpsIns {
            t,
            lat_deg: v[c_lat],
            lon_deg: v[c_lon],
            h_m: v[c_alt],
            roll_deg,
            pitch_deg,
            heading_deg,
            sd: None,
        });
        raw.push(v);
    }

    Ok(KittiDrive {
        drive_dir: drive_dir.to_path_buf(),
        date,
        missing_images: n - frames.len(),
        frames,
        timestamps: n,
        oxts_timed,
        gpsins,
        oxts_fields: fields,
        oxts_raw: raw,
        calib,
    })
}
