//! The feature stage: each epoch's 4-view rows. Until the image front end is wired in,
//! the rows come from beside the frames ([`DatasetRows`]: a dataset's `tracks.csv` or
//! the point simulator, by epoch number); the frames go back to their pools here.

use super::lane::{Lane, Pool};
use super::watchdog::Stage;
use super::{Epoch, Features, Flag, Shared};
use crate::capture::FrameBuf;
use crate::dataset::Row;
use crossbeam_channel::Receiver;
use std::sync::Arc;
use std::thread::JoinHandle;

/// Where an epoch's rows come from.
pub trait FeatureInput: Send {
    /// Appends the rows of `epoch` to `out` (empty, with room for `tracks::MAX_ROWS`).
    fn rows(&mut self, epoch: &Epoch, out: &mut Vec<Row>);
}

/// No features: step 1 only predicts (`LOW_FEATURES`).
pub struct NoFeatures;

impl FeatureInput for NoFeatures {
    fn rows(&mut self, _: &Epoch, _: &mut Vec<Row>) {}
}

/// Rows recorded beside the frames, looked up by epoch number.
pub struct DatasetRows {
    rows: Vec<Row>,
}

impl DatasetRows {
    pub fn new(mut rows: Vec<Row>) -> DatasetRows {
        rows.sort_by_key(|r| r.epoch);
        DatasetRows { rows }
    }
}

impl FeatureInput for DatasetRows {
    fn rows(&mut self, epoch: &Epoch, out: &mut Vec<Row>) {
        let a = self.rows.partition_point(|r| r.epoch < epoch.index);
        let b = self.rows.partition_point(|r| r.epoch <= epoch.index);
        let room = out.capacity() - out.len();
        out.extend_from_slice(&self.rows[a..b.min(a + room)]);
    }
}

pub(super) fn spawn(
    mut input: Box<dyn FeatureInput>,
    rx: Receiver<Epoch>,
    out: Lane<Features>,
    frames: [Pool<FrameBuf>; 2],
    rows: Pool<Vec<Row>>,
    shared: &Arc<Shared>,
) -> JoinHandle<()> {
    let shared = shared.clone();
    super::spawn_stage("features", shared.clone(), move || {
        let c = &shared.counters;
        while let Ok(epoch) = rx.recv() {
            let _busy = shared.beats.busy(Stage::Features);
            // the estimator's queue holds the other row buffers: take its oldest
            let stolen = || {
                out.take_oldest().map(|f| {
                    c.features_dropped
                        .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                    shared.flags.raise(Flag::FramesDropped);
                    f.rows
                })
            };
            let mut buf = match rows.get().or_else(stolen) {
                Some(b) => b,
                None => Vec::with_capacity(crate::tracks::MAX_ROWS),
            };
            buf.clear();
            input.rows(&epoch, &mut buf);
            let f = Features {
                index: epoch.index,
                t: epoch.t,
                nav: epoch.nav,
                rows: buf,
                received_ns: epoch.left.received_ns,
            };
            frames[0].put(epoch.left.buf);
            frames[1].put(epoch.right.buf);
            out.send(f, &c.features_dropped, &shared.stop, |old| {
                shared.flags.raise(Flag::FramesDropped);
                rows.put(old.rows)
            });
        }
    })
}
