//! EuRoC MAV / ASL layout reader (`mav0/{cam0,cam1}/{data.csv,sensor.yaml,data/*.png}`,
//! `mav0/imu0/data.csv`).
//!
//! Time basis: frame and IMU times are the ASL nanosecond timestamps converted to
//! seconds (`ns · 1e−9`, Unix epoch, ~0.2 µs f64 resolution at 1.4e9 s). Frames pair a
//! cam0 row with the cam1 row nearest in time within 1 ms; a frame's `t` is cam0's.
//! `index` is the cam0 row (from 0).

use std::path::{Path, PathBuf};

use nalgebra::{Matrix4, Vector3};

use super::{Frame, ReplayError, parse_floats, read_text, require_dir};

/// Pairing tolerance between cam0 and cam1 timestamps.
pub const PAIR_TOLERANCE_NS: u64 = 1_000_000;

/// One camera's Kalibr `sensor.yaml`.
#[derive(Clone, Debug, PartialEq)]
pub struct EurocCamera {
    /// [fu, fv, cu, cv] (px)
    pub intrinsics: [f64; 4],
    /// e.g. "radial-tangential"
    pub distortion_model: String,
    /// [k1, k2, p1, p2]
    pub distortion: [f64; 4],
    /// [width, height] (px)
    pub resolution: [u32; 2],
    /// e.g. "pinhole"
    pub camera_model: String,
    pub rate_hz: Option<f64>,
    /// T_BS: sensor (camera) frame → body (IMU) frame, x_B = T_BS · x_S
    pub t_bs: Matrix4<f64>,
}

/// IMU summary from imu0/data.csv.
#[derive(Clone, Debug, PartialEq)]
pub struct ImuSummary {
    pub rows: usize,
    pub t_first: f64,
    pub t_last: f64,
}

#[derive(Clone, Debug, PartialEq)]
pub struct EurocSet {
    pub mav0: PathBuf,
    pub frames: Vec<Frame>,
    pub cam0: EurocCamera,
    pub cam1: EurocCamera,
    pub imu: ImuSummary,
    /// cam0 / cam1 rows without a partner within 1 ms
    pub unpaired_cam0: usize,
    pub unpaired_cam1: usize,
    /// pairs dropped because an image file is missing
    pub missing_images: usize,
}

impl EurocSet {
    /// T_cam0_cam1 = T_BS0⁻¹ · T_BS1: cam1 (right) frame → cam0 (left) frame; its
    /// translation is the right camera centre in the left camera frame (≈ +0.11 m x).
    pub fn right_to_left(&self) -> Matrix4<f64> {
        let inv0 = self
            .cam0
            .t_bs
            .try_inverse()
            .unwrap_or_else(Matrix4::identity);
        inv0 * self.cam1.t_bs
    }

    pub fn baseline_m(&self) -> Vector3<f64> {
        self.right_to_left().fixed_view::<3, 1>(0, 3).into_owned()
    }
}

fn strip_comment(line: &str) -> &str {
    line.split('#').next().unwrap_or("")
}

/// Value text of `key:` (searching from line `from`), following a `[ ... ]` list over
/// lines. Returns (1-based line of the key, value text, index after the value).
fn yaml_value(lines: &[&str], key: &str, from: usize) -> Option<(usize, String, usize)> {
    for i in from..lines.len() {
        let l = strip_comment(lines[i]).trim();
        let Some(rest) = l
            .strip_prefix(key)
            .and_then(|r| r.trim_start().strip_prefix(':'))
        else {
            continue;
        };
        let mut val = rest.trim().to_string();
        let mut j = i + 1;
        if val.starts_with('[') {
            while !val.contains(']') && j < lines.len() {
                val.push(' ');
                val.push_str(strip_comment(lines[j]).trim());
                j += 1;
            }
        }
        return Some((i + 1, val, j));
    }
    None
}

fn yaml_list(
    path: &Path,
    lines: &[&str],
    key: &str,
    n: usize,
    from: usize,
) -> Result<Vec<f64>, ReplayError> {
    let (ln, val, _) = yaml_value(lines, key, from)
        .ok_or_else(|| ReplayError::new(path, None, format!("a key '{key}: [...]'")))?;
    let inner = val
        .strip_prefix('[')
        .and_then(|v| v.strip_suffix(']'))
        .ok_or_else(|| {
            ReplayError::new(
                path,
                Some(ln),
                format!("'{key}: [ ... ]' (a closed bracketed list)"),
            )
        })?;
    let v = parse_floats(inner, path, ln, key)?;
    if v.len() != n {
        return Err(ReplayError::new(
            path,
            Some(ln),
            format!("{n} numbers in '{key}', got {}", v.len()),
        ));
    }
    Ok(v)
}

/// Tiny purpose-built parser for a Kalibr/ASL camera `sensor.yaml`.
pub fn read_sensor_yaml(path: &Path) -> Result<EurocCamera, ReplayError> {
    let text = read_text(path)?;
    let lines: Vec<&str> = text.lines().collect();
    let intr = yaml_list(path, &lines, "intrinsics", 4, 0)?;
    let dist = yaml_list(path, &lines, "distortion_coefficients", 4, 0)?;
    let res = yaml_list(path, &lines, "resolution", 2, 0)?;
    if res.iter().any(|&r| r < 1.0 || r.fract() != 0.0) {
        return Err(ReplayError::new(
            path,
            None,
            "a positive integer 'resolution: [w, h]'",
        ));
    }
    let (tl, _, after) = yaml_value(&lines, "T_BS", 0)
        .ok_or_else(|| ReplayError::new(path, None, "a 'T_BS:' block"))?;
    for (k, want) in [("rows", 4.0), ("cols", 4.0)] {
        if let Some((ln, v, _)) = yaml_value(&lines, k, after) {
            if v.parse::<f64>().ok() != Some(want) {
                return Err(ReplayError::new(
                    path,
                    Some(ln),
                    format!("T_BS {k}: 4, got {v:?}"),
                ));
            }
        }
    }
    let data = yaml_list(path, &lines, "data", 16, tl)?;
    let t_bs = Matrix4::from_row_slice(&data);
    let last = t_bs.row(3);
    if (last[0].abs() + last[1].abs() + last[2].abs() + (last[3] - 1.0).abs()) > 1e-9 {
        return Err(ReplayError::new(
            path,
            Some(tl),
            "T_BS with last row [0, 0, 0, 1]",
        ));
    }
    let text_of = |k: &str| {
        yaml_value(&lines, k, 0)
            .map(|(_, v, _)| v.trim().to_string())
            .unwrap_or_default()
    };
    Ok(EurocCamera {
        intrinsics: [intr[0], intr[1], intr[2], intr[3]],
        distortion_model: text_of("distortion_model"),
        distortion: [dist[0], dist[1], dist[2], dist[3]],
        resolution: [res[0] as u32, res[1] as u32],
        camera_model: text_of("camera_model"),
        rate_hz: yaml_value(&lines, "rate_hz", 0).and_then(|(_, v, _)| v.trim().parse().ok()),
        t_bs,
    })
}

/// Rows of an ASL data.csv: (1-based line, ns, other fields). Lines starting with '#'
/// and empty lines are skipped.
fn csv_rows(path: &Path, min_fields: usize) -> Result<Vec<(usize, u64, Vec<String>)>, ReplayError> {
    let text = read_text(path)?;
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let l = line.trim();
        if l.is_empty() || l.starts_with('#') {
            continue;
        }
        let f: Vec<String> = l.split(',').map(|s| s.trim().to_string()).collect();
        if f.len() < min_fields {
            return Err(ReplayError::new(
                path,
                Some(i + 1),
                format!("{min_fields} comma-separated fields, got {}", f.len()),
            ));
        }
        let ns: u64 = f[0].parse().map_err(|_| {
            ReplayError::new(
                path,
                Some(i + 1),
                format!("an integer nanosecond timestamp, got {:?}", f[0]),
            )
        })?;
        if let Some(&(_, prev, _)) = out.last() {
            if ns <= prev {
                return Err(ReplayError::new(
                    path,
                    Some(i + 1),
                    "strictly increasing timestamps",
                ));
            }
        }
        out.push((i + 1, ns, f[1..].to_vec()));
    }
    if out.is_empty() {
        return Err(ReplayError::new(path, None, "at least one data row"));
    }
    Ok(out)
}

/// Read an EuRoC `mav0` folder.
pub fn read(mav0: &Path) -> Result<EurocSet, ReplayError> {
    require_dir(mav0)?;
    let (c0, c1, imu) = (mav0.join("cam0"), mav0.join("cam1"), mav0.join("imu0"));
    for d in [&c0, &c1, &imu] {
        require_dir(d)?;
    }
    let cam0 = read_sensor_yaml(&c0.join("sensor.yaml"))?;
    let cam1 = read_sensor_yaml(&c1.join("sensor.yaml"))?;
    let r0 = csv_rows(&c0.join("data.csv"), 2)?;
    let r1 = csv_rows(&c1.join("data.csv"), 2)?;

    let imu_path = imu.join("data.csv");
    let ri = csv_rows(&imu_path, 7)?;
    for (ln, _, f) in &ri {
        parse_floats(&f.join(","), &imu_path, *ln, "IMU value")?;
    }
    let imu = ImuSummary {
        rows: ri.len(),
        t_first: ri[0].1 as f64 * 1e-9,
        t_last: ri[ri.len() - 1].1 as f64 * 1e-9,
    };

    let (mut frames, mut missing, mut used1) = (Vec::new(), 0, 0);
    let mut j = 0;
    for (k, (_, ns0, f0)) in r0.iter().enumerate() {
        while j < r1.len() && r1[j].1 + PAIR_TOLERANCE_NS < *ns0 {
            j += 1;
        }
        // nearest of r1[j], r1[j+1] within tolerance
        let best = (j..(j + 2).min(r1.len()))
            .filter(|&m| r1[m].1.abs_diff(*ns0) <= PAIR_TOLERANCE_NS)
            .min_by_key(|&m| r1[m].1.abs_diff(*ns0));
        let Some(m) = best else { continue };
        used1 += 1;
        j = m + 1;
        let (l, r) = (
            c0.join("data").join(&f0[0]),
            c1.join("data").join(&r1[m].2[0]),
        );
        if l.is_file() && r.is_file() {
            frames.push(Frame {
                index: k as u32,
                t: *ns0 as f64 * 1e-9,
                left: l,
                right: r,
            });
        } else {
            missing += 1;
        }
    }
    let paired = frames.len() + missing;
    Ok(EurocSet {
        mav0: mav0.to_path_buf(),
        frames,
        cam0,
        cam1,
        imu,
        unpaired_cam0: r0.len() - paired,
        unpaired_cam1: r1.len() - used1,
        missing_images: missing,
    })
}
