//! Recorded frames: a dataset folder's `left/NNNNNN.pgm` or `right/NNNNNN.pgm`, in
//! epoch order, stamped with the epoch times of `epochs.csv` (conventions.md layout).
//!
//! The sequence number is the epoch number, so a left and a right source pair up as an
//! external trigger's would. An epoch without its image is skipped (a dropped frame: a
//! sequence gap), as a camera driver would drop it. Epoch times are seconds on the
//! GPS/INS clock; they become `t_mono_ns` unchanged (× 10⁹), the recording's clock.

use super::pgm;
use super::synthetic::Pacing;
use super::{CaptureError, FrameBuf, FrameMeta, FrameSource};
use crate::dataset::{Dataset, Epoch};
use std::fmt::Write;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Side {
    Left,
    Right,
}

impl Side {
    /// The image folder's name in a dataset.
    pub fn folder(self) -> &'static str {
        match self {
            Side::Left => "left",
            Side::Right => "right",
        }
    }
}

/// Frames of one camera of a dataset folder; implements [`FrameSource`].
pub struct DatasetSource {
    name: String,
    folder: PathBuf,
    /// The epochs that have an image, in order.
    epochs: Vec<Epoch>,
    next: usize,
    width: u32,
    height: u32,
    pacing: Pacing,
    /// Wall-clock instant of the first epoch (real-time pacing).
    started: Option<Instant>,
    // reused per frame: no allocation once grown
    path: PathBuf,
    file_name: String,
    file: Vec<u8>,
}

impl DatasetSource {
    /// Opens `dir`'s `side` images (unpaced); fails if the dataset cannot be read, has no
    /// image of that side, or an epoch time is negative.
    pub fn open(dir: &Path, side: Side) -> Result<DatasetSource, CaptureError> {
        let other = |m: String| CaptureError::Other(format!("{}: {m}", dir.display()));
        let ds = Dataset::read(dir).map_err(|e| other(e.to_string()))?;
        let folder = dir.join(side.folder());
        let epochs: Vec<Epoch> = ds
            .epochs
            .iter()
            .copied()
            .filter(|e| folder.join(file_name(e.index)).is_file())
            .collect();
        if epochs.is_empty() {
            return Err(other(format!(
                "no {}/NNNNNN.pgm image for any epoch of epochs.csv",
                side.folder()
            )));
        }
        if let Some(e) = epochs.iter().find(|e| e.t < 0.0) {
            return Err(other(format!(
                "epoch {} has time {} s: frame times must be ≥ 0",
                e.index, e.t
            )));
        }
        Ok(DatasetSource {
            name: format!("{} ({})", folder.display(), side.folder()),
            folder,
            epochs,
            next: 0,
            width: ds.info.width,
            height: ds.info.height,
            pacing: Pacing::Unpaced,
            started: None,
            path: PathBuf::new(),
            file_name: String::new(),
            file: Vec::new(),
        })
    }

    /// Real time: frames come at the recorded epoch intervals (from the first call).
    pub fn with_pacing(mut self, pacing: Pacing) -> DatasetSource {
        self.pacing = pacing;
        self
    }

    /// Number of frames it will deliver in all.
    pub fn len(&self) -> usize {
        self.epochs.len()
    }

    pub fn is_empty(&self) -> bool {
        self.epochs.is_empty()
    }

    /// Sleeps until epoch `e` is due; false if that is after `deadline`, Err if it is too
    /// far after the first epoch to be waited for at all.
    fn pace(&mut self, e: Epoch, deadline: Instant) -> Result<bool, CaptureError> {
        if self.pacing == Pacing::Unpaced {
            return Ok(true);
        }
        let t0 = self.epochs[0].t;
        let started = *self.started.get_or_insert_with(Instant::now);
        let Some(due) = super::due_at(started, e.t - t0) else {
            return Err(CaptureError::Other(format!(
                "{}: epoch {} at {} s is too far after the first epoch ({t0} s) to be replayed in real time",
                self.name, e.index, e.t
            )));
        };
        let now = Instant::now();
        if due > deadline {
            std::thread::sleep(deadline.saturating_duration_since(now));
            return Ok(false);
        }
        std::thread::sleep(due.saturating_duration_since(now));
        Ok(true)
    }
}

impl FrameSource for DatasetSource {
    fn next_frame(
        &mut self,
        buf: &mut FrameBuf,
        timeout: Duration,
    ) -> Result<FrameMeta, CaptureError> {
        let Some(&e) = self.epochs.get(self.next) else {
            return Err(CaptureError::End);
        };
        match self.pace(e, Instant::now() + timeout) {
            Ok(true) => {}
            Ok(false) => return Err(CaptureError::Timeout),
            Err(err) => {
                self.next += 1; // skipped, like an unreadable image
                return Err(err);
            }
        }
        self.next += 1;
        self.file_name.clear();
        let _ = write!(self.file_name, "{:06}.pgm", e.index); // a String takes any write
        self.path.clone_from(&self.folder);
        self.path.push(&self.file_name);
        pgm::read_into(&self.path, &mut self.file, buf)
            .map_err(|err| CaptureError::Other(err.to_string()))?;
        if (buf.width, buf.height) != (self.width, self.height) {
            return Err(CaptureError::Other(format!(
                "{}: {}×{} image in a {}×{} dataset (dataset.toml [camera])",
                self.path.display(),
                buf.width,
                buf.height,
                self.width,
                self.height
            )));
        }
        Ok(FrameMeta {
            sequence: e.index,
            t_mono_ns: (e.t * 1e9).round() as u64,
            width: buf.width,
            height: buf.height,
        })
    }

    fn name(&self) -> &str {
        &self.name
    }
}

/// `NNNNNN.pgm`: the epoch zero-padded to 6 digits.
pub fn file_name(epoch: u32) -> String {
    format!("{epoch:06}.pgm")
}

/// Writes `buf` as `dir/<side>/NNNNNN.pgm` (the folder is created).
pub fn write_image(dir: &Path, side: Side, epoch: u32, buf: &FrameBuf) -> Result<(), CaptureError> {
    let folder = dir.join(side.folder());
    std::fs::create_dir_all(&folder)
        .map_err(|e| CaptureError::Other(format!("cannot create {}: {e}", folder.display())))?;
    pgm::write(&folder.join(file_name(epoch)), buf).map_err(|e| CaptureError::Other(e.to_string()))
}
