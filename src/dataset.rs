//! The dataset folder (srecal dataset v1, conventions.md): reading and writing.

use crate::calib::Nominal;
use crate::document::Document;
use serde::Serialize;
use std::path::{Path, PathBuf};

/// One 4-view correspondence: raw observed pixels (ul, vl, ur, vr) at `epoch` and at
/// `epoch − 1`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Row {
    pub epoch: u32,
    pub cur: [f64; 4],
    pub prev: [f64; 4],
    pub track: Option<u64>,
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Epoch {
    pub index: u32,
    pub t: f64,
}

/// `[system]` of dataset.toml: nominal values, when known, with their sigmas.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct SystemNominal {
    pub lever_arm_nominal_m: Option<[f64; 3]>,
    pub rotvec_camera_to_body_nominal_deg: Option<[f64; 3]>,
    pub lever_arm_sigma_m: Option<[f64; 3]>,
    pub rotvec_camera_to_body_sigma_deg: Option<[f64; 3]>,
}

/// dataset.toml.
#[derive(Clone, Debug, PartialEq)]
pub struct DatasetInfo {
    pub width: u32,
    pub height: u32,
    pub left: Nominal,
    pub right: Nominal,
    pub pixel_sigma: f64,
    pub baseline_nominal_m: [f64; 3],
    pub system: Option<SystemNominal>,
    pub description: String,
}

/// One row of gpsins.csv.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GpsIns {
    pub t: f64,
    pub lat_deg: f64,
    pub lon_deg: f64,
    pub h_m: f64,
    pub roll_deg: f64,
    pub pitch_deg: f64,
    pub heading_deg: f64,
    /// sd_n_m, sd_e_m, sd_d_m, sd_roll_deg, sd_pitch_deg, sd_heading_deg
    pub sd: Option<[f64; 6]>,
}

/// Rows that were read but not used, by reason.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct Skipped {
    pub nonfinite: usize,
    pub unknown_epoch: usize,
}

impl Skipped {
    pub fn total(&self) -> usize {
        self.nonfinite + self.unknown_epoch
    }

    /// For a person: how many, and why.
    pub fn describe(&self) -> String {
        format!(
            "{} with a pixel that is not a finite number, {} for an epoch (or its previous \
             one) not in epochs.csv",
            self.nonfinite, self.unknown_epoch
        )
    }
}

#[derive(Clone, Debug, PartialEq)]
pub struct Dataset {
    pub info: DatasetInfo,
    pub epochs: Vec<Epoch>,
    /// Sorted by epoch (stable: file order within an epoch).
    pub rows: Vec<Row>,
    pub gpsins: Vec<GpsIns>,
    pub truth: Option<Document>,
    pub skipped: Skipped,
}

/// Times (epochs.csv, gpsins.csv) are seconds on one clock ≥ 0, GPS or Unix time, and
/// below this: 1e10 s and more is nanoseconds written as seconds (and no longer fits
/// the nanosecond clocks of replay).
pub const MAX_TIME_S: f64 = 1e10;

/// The largest image side every reader accepts (the configuration's limit): frame
/// buffers are sized from it.
pub const MAX_IMAGE_SIDE: u32 = 16384;

const INFO: &str = "dataset.toml";
const EPOCHS: &str = "epochs.csv";
const TRACKS: &str = "tracks.csv";
const GPSINS: &str = "gpsins.csv";
const TRUTH: &str = "truth.json";

// Full headers; the reader also accepts the first `*_MIN` columns alone.
const EPOCHS_HEADER: &[&str] = &["epoch", "t"];
const TRACKS_HEADER: &[&str] = &[
    "epoch", "ul", "vl", "ur", "vr", "ul_prev", "vl_prev", "ur_prev", "vr_prev", "track",
];
const TRACKS_MIN: usize = 9;
const GPSINS_HEADER: &[&str] = &[
    "t",
    "lat_deg",
    "lon_deg",
    "h_m",
    "roll_deg",
    "pitch_deg",
    "heading_deg",
    "sd_n_m",
    "sd_e_m",
    "sd_d_m",
    "sd_roll_deg",
    "sd_pitch_deg",
    "sd_heading_deg",
];
const GPSINS_MIN: usize = 7;

/// A dataset file that could not be read or used: the file, and where known the 1-based
/// line and column (with the column's header name).
#[derive(Debug, Clone, PartialEq)]
pub struct DatasetError {
    pub file: String,
    pub line: Option<usize>,
    pub column: Option<(usize, String)>,
    pub message: String,
}

impl DatasetError {
    fn new(file: &str, message: impl Into<String>) -> Self {
        DatasetError {
            file: file.to_string(),
            line: None,
            column: None,
            message: message.into(),
        }
    }

    fn at(file: &str, line: usize, message: impl Into<String>) -> Self {
        DatasetError {
            line: Some(line),
            ..Self::new(file, message)
        }
    }
}

impl std::fmt::Display for DatasetError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}", self.file)?;
        if let Some(line) = self.line {
            write!(f, " line {line}")?;
        }
        if let Some((col, name)) = &self.column {
            write!(f, ", column {col} ({name})")?;
        }
        write!(f, ": {}", self.message)
    }
}

impl std::error::Error for DatasetError {}

impl Dataset {
    pub fn read(dir: &Path) -> Result<Dataset, DatasetError> {
        let info = read_info(&read_required(dir, INFO)?)?;
        let epochs = read_epochs(&read_required(dir, EPOCHS)?)?;
        let (rows, skipped) = read_tracks(&read_required(dir, TRACKS)?, &epochs)?;
        if rows.is_empty() && skipped.total() > 0 {
            return Err(DatasetError::new(
                TRACKS,
                format!(
                    "none of its {} rows is usable: {}",
                    skipped.total(),
                    skipped.describe()
                ),
            ));
        }
        let gpsins = match read_optional(dir, GPSINS)? {
            Some(text) => read_gpsins(&text)?,
            None => Vec::new(),
        };
        let truth = match read_optional(dir, TRUTH)? {
            Some(text) => Some(
                Document::from_json(&text).map_err(|e| DatasetError::new(TRUTH, e.to_string()))?,
            ),
            None => None,
        };
        Ok(Dataset {
            info,
            epochs,
            rows,
            gpsins,
            truth,
            skipped,
        })
    }

    /// A note for the log when rows of tracks.csv were left out.
    pub fn skipped_note(&self) -> Option<String> {
        (self.skipped.total() > 0).then(|| {
            format!(
                "{TRACKS}: {} of {} rows left out: {}",
                self.skipped.total(),
                self.skipped.total() + self.rows.len(),
                self.skipped.describe()
            )
        })
    }

    /// Writes every file of the dataset; optional files the dataset lacks are removed, so
    /// that reading the folder back gives this dataset and not a stale part of another.
    pub fn write(&self, dir: &Path) -> std::io::Result<()> {
        std::fs::create_dir_all(dir)?;
        write_atomic(dir, INFO, &info_toml(&self.info)?)?;

        let mut s = csv_line(EPOCHS_HEADER.iter());
        for e in &self.epochs {
            s += &epoch_line(e);
        }
        write_atomic(dir, EPOCHS, &s)?;

        let with_track = !self.rows.is_empty() && self.rows.iter().all(|r| r.track.is_some());
        let ncols = if with_track {
            TRACKS_HEADER.len()
        } else {
            TRACKS_MIN
        };
        let mut s = csv_line(TRACKS_HEADER[..ncols].iter());
        for r in &self.rows {
            let mut fields: Vec<String> = vec![r.epoch.to_string()];
            fields.extend(r.cur.iter().chain(&r.prev).map(f64::to_string));
            fields.extend(r.track.filter(|_| with_track).map(|t| t.to_string()));
            s += &csv_line(fields.iter());
        }
        write_atomic(dir, TRACKS, &s)?;

        if self.gpsins.is_empty() {
            remove_if_present(&dir.join(GPSINS))?;
        } else {
            let with_sd = self.gpsins.iter().all(|g| g.sd.is_some());
            let mut s = gpsins_header(with_sd);
            for g in &self.gpsins {
                s += &gpsins_line(g, with_sd);
            }
            write_atomic(dir, GPSINS, &s)?;
        }

        match &self.truth {
            Some(doc) => write_atomic(dir, TRUTH, &(doc.to_json_pretty() + "\n")),
            None => remove_if_present(&dir.join(TRUTH)),
        }
    }

    /// The rows of `epoch` (requires `rows` sorted by epoch, as `read` leaves them).
    pub fn rows_of(&self, epoch: u32) -> &[Row] {
        let lo = self.rows.partition_point(|r| r.epoch < epoch);
        let hi = self.rows.partition_point(|r| r.epoch <= epoch);
        &self.rows[lo..hi]
    }
}

// ---------------------------------------------------------------- files

fn read_required(dir: &Path, name: &str) -> Result<String, DatasetError> {
    read_optional(dir, name)?.ok_or_else(|| {
        DatasetError::new(
            name,
            format!("missing required file {}", dir.join(name).display()),
        )
    })
}

/// `Ok(None)` when the file does not exist.
fn read_optional(dir: &Path, name: &str) -> Result<Option<String>, DatasetError> {
    let path = dir.join(name);
    match std::fs::read_to_string(&path) {
        Ok(text) => Ok(Some(text)),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
        Err(e) => Err(DatasetError::new(
            name,
            format!("cannot read {}: {e}", path.display()),
        )),
    }
}

fn epoch_line(e: &Epoch) -> String {
    format!("{},{}\n", e.index, e.t)
}

fn gpsins_header(with_sd: bool) -> String {
    let ncols = if with_sd {
        GPSINS_HEADER.len()
    } else {
        GPSINS_MIN
    };
    csv_line(GPSINS_HEADER[..ncols].iter())
}

fn gpsins_line(g: &GpsIns, with_sd: bool) -> String {
    let mut v = vec![
        g.t,
        g.lat_deg,
        g.lon_deg,
        g.h_m,
        g.roll_deg,
        g.pitch_deg,
        g.heading_deg,
    ];
    v.extend(g.sd.filter(|_| with_sd).into_iter().flatten());
    csv_line(v.iter())
}

/// A dataset folder written while it is recorded, so that a recording cut short by a
/// crash or a power loss leaves a folder that reads back: dataset.toml and tracks.csv
/// (its header) at once, then epochs.csv and gpsins.csv a line at a time, each line one
/// `write` (a killed process never leaves half of one; after a power loss the last line
/// may be torn, which the reader reports by file and line). [`Dataset::write`] at a clean
/// end replaces every file atomically.
pub struct Journal;

/// One CSV file of a [`Journal`], appended line by line; created with its first line
/// (an empty file would not read back).
pub struct JournalFile {
    path: PathBuf,
    file: Option<std::fs::File>,
    /// gpsins.csv: the sd columns, decided by the first record (None before it).
    with_sd: Option<bool>,
}

impl Journal {
    /// Starts the folder `dir` (which must exist): dataset.toml, tracks.csv, and the
    /// epochs.csv and gpsins.csv journals (gpsins.csv gets its header with the first
    /// record).
    pub fn create(dir: &Path, info: &DatasetInfo) -> std::io::Result<(JournalFile, JournalFile)> {
        write_atomic(dir, INFO, &info_toml(info)?)?;
        write_atomic(dir, TRACKS, &csv_line(TRACKS_HEADER[..TRACKS_MIN].iter()))?;
        remove_if_present(&dir.join(GPSINS))?;
        remove_if_present(&dir.join(TRUTH))?;
        let mut epochs = JournalFile::new(dir.join(EPOCHS));
        epochs.append(&csv_line(EPOCHS_HEADER.iter()))?;
        epochs.with_sd = Some(false);
        Ok((epochs, JournalFile::new(dir.join(GPSINS))))
    }
}

impl JournalFile {
    fn new(path: PathBuf) -> JournalFile {
        JournalFile {
            path,
            file: None,
            with_sd: None,
        }
    }

    fn append(&mut self, line: &str) -> std::io::Result<()> {
        use std::io::Write;
        let file = match &mut self.file {
            Some(f) => f,
            None => self.file.insert(std::fs::File::create(&self.path)?),
        };
        file.write_all(line.as_bytes())
    }

    /// Appends an epoch (epochs.csv).
    pub fn epoch(&mut self, e: &Epoch) -> std::io::Result<()> {
        self.append(&epoch_line(e))
    }

    /// Appends a GPS/INS record (gpsins.csv).
    pub fn gpsins(&mut self, g: &GpsIns) -> std::io::Result<()> {
        let with_sd = match self.with_sd {
            Some(w) => w,
            None => {
                let w = g.sd.is_some();
                self.append(&gpsins_header(w))?;
                *self.with_sd.insert(w)
            }
        };
        if with_sd && g.sd.is_none() {
            // not in the journal; the clean end's rewrite keeps it (without sd columns)
            return Ok(());
        }
        self.append(&gpsins_line(g, with_sd))
    }

    /// Forces what was appended to the disk.
    pub fn sync(&self) -> std::io::Result<()> {
        self.file.as_ref().map_or(Ok(()), |f| f.sync_data())
    }
}

fn write_atomic(dir: &Path, name: &str, contents: &str) -> std::io::Result<()> {
    let tmp = dir.join(format!("{name}.tmp"));
    std::fs::write(&tmp, contents)?;
    std::fs::rename(&tmp, dir.join(name))
}

fn remove_if_present(path: &Path) -> std::io::Result<()> {
    match std::fs::remove_file(path) {
        Err(e) if e.kind() != std::io::ErrorKind::NotFound => Err(e),
        _ => Ok(()),
    }
}

fn csv_line<T: std::fmt::Display>(fields: impl Iterator<Item = T>) -> String {
    let mut s = fields.map(|f| f.to_string()).collect::<Vec<_>>().join(",");
    s.push('\n');
    s
}

// ---------------------------------------------------------------- CSV

/// One data line of a CSV file, with enough context to say where a bad field is.
struct Record<'a> {
    file: &'static str,
    line: usize,
    names: &'static [&'static str],
    fields: Vec<&'a str>,
}

impl Record<'_> {
    fn err(&self, i: usize, message: String) -> DatasetError {
        DatasetError {
            column: Some((i + 1, self.names[i].to_string())),
            ..DatasetError::at(self.file, self.line, message)
        }
    }

    /// Any f64, including NaN and infinities (the caller decides what they mean).
    fn number(&self, i: usize) -> Result<f64, DatasetError> {
        let s = self.fields[i];
        s.parse()
            .map_err(|_| self.err(i, format!("expected a number, found {s:?}")))
    }

    fn finite(&self, i: usize) -> Result<f64, DatasetError> {
        let x = self.number(i)?;
        if x.is_finite() {
            Ok(x)
        } else {
            Err(self.err(
                i,
                format!("expected a finite number, found {:?}", self.fields[i]),
            ))
        }
    }

    /// A finite number in `[lo, hi]`, `what` saying what it is.
    fn within(&self, i: usize, lo: f64, hi: f64, what: &str) -> Result<f64, DatasetError> {
        let x = self.finite(i)?;
        if (lo..=hi).contains(&x) {
            Ok(x)
        } else {
            Err(self.err(i, format!("expected {what} in [{lo}, {hi}], found {x}")))
        }
    }

    fn integer<T: std::str::FromStr>(&self, i: usize) -> Result<T, DatasetError> {
        let s = self.fields[i];
        s.parse()
            .map_err(|_| self.err(i, format!("expected a non-negative integer, found {s:?}")))
    }
}

/// Splits a CSV text into data records after checking its header: `header[..min]` or all
/// of `header`. Lines are trimmed; empty lines are skipped; every record has as many
/// fields as the header, and the last line ends with a line end.
fn records<'a>(
    file: &'static str,
    text: &'a str,
    header: &'static [&'static str],
    min: usize,
) -> Result<Vec<Record<'a>>, DatasetError> {
    let text = text.strip_prefix('\u{feff}').unwrap_or(text);
    let mut lines = text
        .split('\n')
        .enumerate()
        .map(|(i, l)| (i + 1, l.trim()))
        .filter(|(_, l)| !l.is_empty());
    let expected = if min < header.len() {
        format!(
            "{:?} (optionally followed by {:?})",
            header[..min].join(","),
            format!(",{}", header[min..].join(","))
        )
    } else {
        format!("{:?}", header.join(","))
    };
    let Some((hline, htext)) = lines.next() else {
        return Err(DatasetError::new(
            file,
            format!("empty file, expected the header {expected}"),
        ));
    };
    let found: Vec<&str> = htext.split(',').map(str::trim).collect();
    if !(found.len() == min || found.len() == header.len()) || found[..] != header[..found.len()] {
        return Err(DatasetError::at(
            file,
            hline,
            format!("expected the header {expected}, found {htext:?}"),
        ));
    }
    let names = &header[..found.len()];
    let records = lines
        .map(|(line, l)| {
            let fields: Vec<&str> = l.split(',').map(str::trim).collect();
            let r = Record {
                file,
                line,
                names,
                fields,
            };
            if r.fields.len() < names.len() {
                let i = r.fields.len();
                Err(r.err(
                    i,
                    format!(
                        "missing: the line has {i} of {} fields (truncated?)",
                        names.len()
                    ),
                ))
            } else if r.fields.len() > names.len() {
                Err(DatasetError::at(
                    file,
                    line,
                    format!("expected {} fields, found {}", names.len(), r.fields.len()),
                ))
            } else {
                Ok(r)
            }
        })
        .collect::<Result<Vec<_>, _>>()?;
    // A file cut inside its last field reads as a different, valid number: the last
    // line too must end with a line end (as `Dataset::write` writes it).
    let content = text.trim_end();
    if !text[content.len()..].contains('\n') {
        return Err(DatasetError::at(
            file,
            content.split('\n').count(),
            "the last line has no line end: the file was cut short (a crash, a copy in \
             progress?): delete that partial line, or end it with a newline if it is whole",
        ));
    }
    Ok(records)
}

fn read_epochs(text: &str) -> Result<Vec<Epoch>, DatasetError> {
    let mut epochs: Vec<Epoch> = Vec::new();
    for r in records(EPOCHS, text, EPOCHS_HEADER, EPOCHS_HEADER.len())? {
        let index: u32 = r.integer(0)?;
        if let Some(last) = epochs.last().filter(|e| e.index >= index) {
            return Err(r.err(
                0,
                format!(
                    "epoch {index} after epoch {}: epochs must be strictly increasing",
                    last.index
                ),
            ));
        }
        let t = r.within(1, 0.0, MAX_TIME_S, "a time in seconds")?;
        if let Some(last) = epochs.last().filter(|e| e.t >= t) {
            return Err(r.err(
                1,
                format!(
                    "t {t} after t {} of epoch {}: exposure times must increase",
                    last.t, last.index
                ),
            ));
        }
        epochs.push(Epoch { index, t });
    }
    if epochs.is_empty() {
        return Err(DatasetError::new(
            EPOCHS,
            "no epochs: the file has its header only",
        ));
    }
    Ok(epochs)
}

fn read_tracks(text: &str, epochs: &[Epoch]) -> Result<(Vec<Row>, Skipped), DatasetError> {
    let known = |e: u32| epochs.binary_search_by_key(&e, |x| x.index).is_ok();
    let mut rows = Vec::new();
    let mut skipped = Skipped::default();
    for r in records(TRACKS, text, TRACKS_HEADER, TRACKS_MIN)? {
        let epoch: u32 = r.integer(0)?;
        let mut px = [0.0; 8];
        for (i, p) in px.iter_mut().enumerate() {
            *p = r.number(i + 1)?;
        }
        // An empty id lets a file with the column still carry rows without a track.
        let track = match r.fields.get(TRACKS_MIN) {
            Some(s) if !s.is_empty() => Some(r.integer::<u64>(TRACKS_MIN)?),
            _ => None,
        };
        if px.iter().any(|p| !p.is_finite()) {
            skipped.nonfinite += 1;
        } else if epoch == 0 || !known(epoch) || !known(epoch - 1) {
            skipped.unknown_epoch += 1;
        } else {
            let (cur, prev) = (px[..4].try_into().unwrap(), px[4..].try_into().unwrap());
            rows.push(Row {
                epoch,
                cur,
                prev,
                track,
            });
        }
    }
    rows.sort_by_key(|r| r.epoch); // stable
    Ok((rows, skipped))
}

fn read_gpsins(text: &str) -> Result<Vec<GpsIns>, DatasetError> {
    records(GPSINS, text, GPSINS_HEADER, GPSINS_MIN)?
        .iter()
        .map(|r| {
            // what a GPS/INS solution can say (an sd of 0, which the decoders pass on, is
            // left to the track, which skips that record)
            let range = |i: usize| match i {
                0 => (0.0, MAX_TIME_S, "a time in seconds"),
                1 => (-90.0, 90.0, "a latitude"),
                2 => (-180.0, 360.0, "a longitude"),
                3 => (-1e4, 1e5, "a height (m)"),
                4 | 6 => (-360.0, 360.0, "an angle (deg)"),
                5 => (-90.0, 90.0, "a pitch (deg)"),
                _ => (0.0, 1e6, "a standard deviation"),
            };
            let v = (0..r.fields.len())
                .map(|i| {
                    let (lo, hi, what) = range(i);
                    r.within(i, lo, hi, what)
                })
                .collect::<Result<Vec<f64>, _>>()?;
            Ok(GpsIns {
                t: v[0],
                lat_deg: v[1],
                lon_deg: v[2],
                h_m: v[3],
                roll_deg: v[4],
                pitch_deg: v[5],
                heading_deg: v[6],
                sd: v[GPSINS_MIN..].try_into().ok(),
            })
        })
        .collect()
}

// ---------------------------------------------------------------- dataset.toml

/// One table of dataset.toml, named for error messages (`""` for the top level).
struct Table<'a> {
    name: &'static str,
    t: &'a toml::Table,
}

impl<'a> Table<'a> {
    fn err(&self, key: &str, message: String) -> DatasetError {
        let key = if self.name.is_empty() {
            key.to_string()
        } else {
            format!("[{}] {key}", self.name)
        };
        DatasetError::new(INFO, format!("{key}: {message}"))
    }

    /// Err on a key that is not one of `keys` (a misspelt key would silently drop the
    /// value it was meant to set).
    fn only(&self, keys: &[&str]) -> Result<&Self, DatasetError> {
        match self.t.keys().find(|k| !keys.contains(&k.as_str())) {
            Some(k) => Err(self.err(
                k,
                format!("unknown key; expected one of {}", keys.join(", ")),
            )),
            None => Ok(self),
        }
    }

    fn sub(&self, name: &'static str, required: bool) -> Result<Option<Table<'a>>, DatasetError> {
        match self.t.get(name) {
            Some(toml::Value::Table(t)) => Ok(Some(Table { name, t })),
            Some(v) => Err(DatasetError::new(
                INFO,
                format!("{name}: expected a table [{name}], found {v}"),
            )),
            None if required => Err(DatasetError::new(INFO, format!("missing table [{name}]"))),
            None => Ok(None),
        }
    }

    /// A finite number (TOML integer or float) satisfying `ok`, described by `range`.
    fn number(
        &self,
        key: &str,
        ok: fn(f64) -> bool,
        range: &str,
    ) -> Result<Option<f64>, DatasetError> {
        let Some(v) = self.t.get(key) else {
            return Ok(None);
        };
        match as_f64(v) {
            Some(x) if x.is_finite() && ok(x) => Ok(Some(x)),
            _ => Err(self.err(key, format!("expected a finite number{range}, found {v}"))),
        }
    }

    fn required(&self, key: &str, ok: fn(f64) -> bool, range: &str) -> Result<f64, DatasetError> {
        self.number(key, ok, range)?
            .ok_or_else(|| self.err(key, format!("missing, expected a finite number{range}")))
    }

    fn vec3(
        &self,
        key: &str,
        ok: fn(f64) -> bool,
        range: &str,
    ) -> Result<Option<[f64; 3]>, DatasetError> {
        let Some(v) = self.t.get(key) else {
            return Ok(None);
        };
        let xs: Option<Vec<f64>> = v.as_array().and_then(|a| a.iter().map(as_f64).collect());
        match xs.and_then(|xs| <[f64; 3]>::try_from(xs).ok()) {
            Some(x) if x.iter().all(|&c| c.is_finite() && ok(c)) => Ok(Some(x)),
            _ => Err(self.err(
                key,
                format!("expected an array of 3 finite numbers{range}, found {v}"),
            )),
        }
    }

    fn size(&self, key: &str) -> Result<u32, DatasetError> {
        let range = format!("an integer in [16, {MAX_IMAGE_SIDE}]");
        match self.t.get(key) {
            Some(toml::Value::Integer(i)) if (16..=MAX_IMAGE_SIDE as i64).contains(i) => {
                Ok(*i as u32)
            }
            Some(v) => Err(self.err(key, format!("expected {range}, found {v}"))),
            None => Err(self.err(key, format!("missing, expected {range}"))),
        }
    }

    fn nominal(&self, base: Option<Nominal>) -> Result<Nominal, DatasetError> {
        let get = |key, default: Option<f64>, ok: fn(f64) -> bool, range| match default {
            Some(d) => Ok(self.number(key, ok, range)?.unwrap_or(d)),
            None => self.required(key, ok, range),
        };
        Ok(Nominal {
            f0: get("f0", base.map(|b| b.f0), positive, " > 0")?,
            cx0: get("cx0", base.map(|b| b.cx0), any, "")?,
            cy0: get("cy0", base.map(|b| b.cy0), any, "")?,
        })
    }
}

fn as_f64(v: &toml::Value) -> Option<f64> {
    match v {
        toml::Value::Integer(i) => Some(*i as f64),
        toml::Value::Float(x) => Some(*x),
        _ => None,
    }
}

fn positive(x: f64) -> bool {
    x > 0.0
}

fn any(_: f64) -> bool {
    true
}

fn read_info(text: &str) -> Result<DatasetInfo, DatasetError> {
    let root: toml::Table = text.parse().map_err(|e: toml::de::Error| {
        let line = e
            .span()
            .map(|s| text[..s.start.min(text.len())].matches('\n').count() + 1);
        DatasetError {
            line,
            ..DatasetError::new(INFO, e.message().to_string())
        }
    })?;
    let root = Table { name: "", t: &root };
    // other tables and top-level keys are left to other tools; srecal's own tables
    // must hold only srecal's keys
    let camera = root.sub("camera", true)?.expect("required");
    camera.only(&["width", "height", "f0", "cx0", "cy0", "pixel_sigma"])?;
    let stereo = root.sub("stereo", true)?.expect("required");
    stereo.only(&["baseline_nominal_m"])?;
    let base = camera.nominal(None)?;
    let per_camera = |name| match root.sub(name, false)? {
        Some(t) => t.only(&["f0", "cx0", "cy0"])?.nominal(Some(base)),
        None => Ok(base),
    };
    let key = "baseline_nominal_m";
    let baseline_nominal_m = match stereo.t.get(key) {
        Some(v) if v.as_array().is_none() => [
            stereo.required(key, any, " or an array of 3 finite numbers")?,
            0.0,
            0.0,
        ],
        Some(_) => stereo.vec3(key, any, "")?.expect("present"),
        None => {
            return Err(stereo.err(
                key,
                "missing, expected a number b (meaning [b, 0, 0]) or an array of 3".into(),
            ));
        }
    };
    let system = match root.sub("system", false)? {
        Some(t) => Some(SystemNominal {
            lever_arm_nominal_m: t
                .only(&[
                    "lever_arm_nominal_m",
                    "rotvec_camera_to_body_nominal_deg",
                    "lever_arm_sigma_m",
                    "rotvec_camera_to_body_sigma_deg",
                ])?
                .vec3("lever_arm_nominal_m", any, "")?,
            rotvec_camera_to_body_nominal_deg: t.vec3(
                "rotvec_camera_to_body_nominal_deg",
                any,
                "",
            )?,
            // a prior 1σ of 0 would be infinite information: a surveyed value still
            // has its survey's 1σ
            lever_arm_sigma_m: t.vec3("lever_arm_sigma_m", positive, " > 0")?,
            rotvec_camera_to_body_sigma_deg: t.vec3(
                "rotvec_camera_to_body_sigma_deg",
                positive,
                " > 0",
            )?,
        }),
        None => None,
    };
    let description = match root.t.get("description") {
        Some(toml::Value::String(s)) => s.clone(),
        Some(v) => return Err(root.err("description", format!("expected a string, found {v}"))),
        None => String::new(),
    };
    let info = DatasetInfo {
        width: camera.size("width")?,
        height: camera.size("height")?,
        left: per_camera("left")?,
        right: per_camera("right")?,
        pixel_sigma: camera.required("pixel_sigma", positive, " > 0")?,
        baseline_nominal_m,
        system,
        description,
    };
    check_geometry(
        (info.width, info.height),
        [&info.left, &info.right],
        info.baseline_nominal_m[0],
    )
    .map_err(|e| DatasetError::new(INFO, e))?;
    Ok(info)
}

/// What every reader (dataset.toml, KITTI, EuRoC) requires of a stereo pair, as the
/// configuration does: an image size within [16, MAX_IMAGE_SIDE], a focal length in
/// (0, 1e5] px, the principal point inside the image, and the right camera to the right
/// (baseline x in (0, 5] m). Err says which value and what it is.
pub fn check_geometry(
    (width, height): (u32, u32),
    nominal: [&Nominal; 2],
    baseline_x: f64,
) -> Result<(), String> {
    let side = 16..=MAX_IMAGE_SIDE;
    if !side.contains(&width) || !side.contains(&height) {
        return Err(format!(
            "image size {width}×{height}: each side must be within [16, {MAX_IMAGE_SIDE}] px"
        ));
    }
    for (name, n) in ["left", "right"].into_iter().zip(nominal) {
        if !(n.f0 > 0.0 && n.f0 <= 1e5) {
            return Err(format!("{name} f0 {}: expected (0, 1e5] px", n.f0));
        }
        let (w, h) = (width as f64 - 1.0, height as f64 - 1.0);
        if !((0.0..=w).contains(&n.cx0) && (0.0..=h).contains(&n.cy0)) {
            return Err(format!(
                "{name} principal point ({}, {}) is outside the {width}×{height} image \
                 ([0, {w}] × [0, {h}])",
                n.cx0, n.cy0
            ));
        }
    }
    let b = baseline_x;
    if !(b > 0.0 && b <= 5.0) {
        return Err(format!(
            "baseline x {b} m: expected (0, 5] (the right camera's centre in the left \
             camera's frame: x is to the right)"
        ));
    }
    Ok(())
}

/// dataset.toml in a fixed, readable key order (a `toml::Table` would sort the keys).
fn info_toml(info: &DatasetInfo) -> std::io::Result<String> {
    #[derive(Serialize)]
    struct Out<'a> {
        description: &'a str,
        camera: CameraOut,
        left: NominalOut,
        right: NominalOut,
        stereo: StereoOut,
        #[serde(skip_serializing_if = "Option::is_none")]
        system: Option<SystemOut>,
    }
    #[derive(Serialize)]
    struct CameraOut {
        width: u32,
        height: u32,
        f0: f64,
        cx0: f64,
        cy0: f64,
        pixel_sigma: f64,
    }
    #[derive(Serialize)]
    struct NominalOut {
        f0: f64,
        cx0: f64,
        cy0: f64,
    }
    #[derive(Serialize)]
    struct StereoOut {
        baseline_nominal_m: [f64; 3],
    }
    #[derive(Serialize)]
    struct SystemOut {
        #[serde(skip_serializing_if = "Option::is_none")]
        lever_arm_nominal_m: Option<[f64; 3]>,
        #[serde(skip_serializing_if = "Option::is_none")]
        rotvec_camera_to_body_nominal_deg: Option<[f64; 3]>,
        #[serde(skip_serializing_if = "Option::is_none")]
        lever_arm_sigma_m: Option<[f64; 3]>,
        #[serde(skip_serializing_if = "Option::is_none")]
        rotvec_camera_to_body_sigma_deg: Option<[f64; 3]>,
    }
    let nominal = |n: &Nominal| NominalOut {
        f0: n.f0,
        cx0: n.cx0,
        cy0: n.cy0,
    };
    let out = Out {
        description: &info.description,
        // [camera] carries the left camera's nominals; [left]/[right] are always written.
        camera: CameraOut {
            width: info.width,
            height: info.height,
            f0: info.left.f0,
            cx0: info.left.cx0,
            cy0: info.left.cy0,
            pixel_sigma: info.pixel_sigma,
        },
        left: nominal(&info.left),
        right: nominal(&info.right),
        stereo: StereoOut {
            baseline_nominal_m: info.baseline_nominal_m,
        },
        system: info.system.map(|s| SystemOut {
            lever_arm_nominal_m: s.lever_arm_nominal_m,
            rotvec_camera_to_body_nominal_deg: s.rotvec_camera_to_body_nominal_deg,
            lever_arm_sigma_m: s.lever_arm_sigma_m,
            rotvec_camera_to_body_sigma_deg: s.rotvec_camera_to_body_sigma_deg,
        }),
    };
    toml::to_string(&out).map_err(|e| std::io::Error::new(std::io::ErrorKind::InvalidData, e))
}
