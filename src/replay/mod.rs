//! Replay readers: turn public dataset layouts (KITTI raw, EuRoC/ASL) into the frame
//! lists, GPS/INS records and camera metadata that srecal's replay needs. No pixels are
//! decoded; image paths are only checked for existence.

pub mod euroc;
pub mod kitti;

use std::fmt;
use std::path::{Path, PathBuf};

/// One stereo frame: an index (KITTI: the file number; EuRoC: the row of cam0/data.csv,
/// from 0), its time in seconds and the two image paths (both exist when listed).
#[derive(Clone, Debug, PartialEq)]
pub struct Frame {
    pub index: u32,
    /// seconds (the time basis is documented by each reader)
    pub t: f64,
    pub left: PathBuf,
    pub right: PathBuf,
}

/// A reader error: the file, the 1-based line when there is one, and what was expected.
#[derive(Clone, Debug, PartialEq)]
pub struct ReplayError {
    pub file: PathBuf,
    pub line: Option<usize>,
    pub expected: String,
}

impl ReplayError {
    pub fn new(file: &Path, line: Option<usize>, expected: impl Into<String>) -> Self {
        ReplayError {
            file: file.to_path_buf(),
            line,
            expected: expected.into(),
        }
    }
}

impl fmt::Display for ReplayError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.line {
            Some(l) => write!(
                f,
                "{}:{}: expected {}",
                self.file.display(),
                l,
                self.expected
            ),
            None => write!(f, "{}: expected {}", self.file.display(), self.expected),
        }
    }
}

impl std::error::Error for ReplayError {}

/// Read a whole text file; a missing or unreadable file is a `ReplayError`. A UTF-8
/// byte-order mark (files saved by Windows editors) is dropped: it would make the first
/// line's first field unparseable.
pub(crate) fn read_text(path: &Path) -> Result<String, ReplayError> {
    let mut text = std::fs::read_to_string(path)
        .map_err(|e| ReplayError::new(path, None, format!("a readable text file ({e})")))?;
    if text.starts_with('\u{feff}') {
        text.drain(..'\u{feff}'.len_utf8());
    }
    Ok(text)
}

/// Require a directory.
pub(crate) fn require_dir(path: &Path) -> Result<(), ReplayError> {
    if path.is_dir() {
        Ok(())
    } else {
        Err(ReplayError::new(path, None, "an existing directory"))
    }
}

/// Parse whitespace- or comma-separated finite numbers.
pub(crate) fn parse_floats(
    s: &str,
    file: &Path,
    line: usize,
    what: &str,
) -> Result<Vec<f64>, ReplayError> {
    s.split(|c: char| c.is_whitespace() || c == ',')
        .filter(|t| !t.is_empty())
        .map(|t| {
            t.parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| {
                    ReplayError::new(
                        file,
                        Some(line),
                        format!("{what}: a finite number, got {t:?}"),
                    )
                })
        })
        .collect()
}
