//! The estimator stage: each epoch through the calibrator (step 1, drift monitors, step
//! 2 on the epoch's GPS/INS solution unless GNSS_TIMEOUT) with the sensor flags of the moment; the state saved when due
//! and at the end. Without epochs (a stalled camera) it still publishes the current
//! calibration with the flags every `status_every`.

use super::flags::names;
use super::lane::{Lane, Pool};
use super::watchdog::Stage;
use super::{Features, Flag, Published, Settings, Shared};
use crate::calibrator::Calibrator;
use crate::dataset::Row;
use crate::document::{Document, HealthDoc, HealthState};
use crate::report::document;
use crossbeam_channel::{Receiver, RecvTimeoutError};
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::thread::JoinHandle;

/// The state file of a run ([`crate::persist::Session`]).
pub type Persistence = crate::persist::Session;

pub(super) fn spawn(
    mut cal: Calibrator,
    mut persist: Option<Persistence>,
    rx: Receiver<Features>,
    out: Lane<Published>,
    rows: Pool<Vec<Row>>,
    settings: &Settings,
    shared: &Arc<Shared>,
) -> JoinHandle<()> {
    let shared = shared.clone();
    let every = settings.status_every;
    super::spawn_stage("estimator", shared.clone(), move || {
        let mut last: Option<Document> = None;
        loop {
            match rx.recv_timeout(every) {
                Ok(f) => {
                    let _busy = shared.beats.busy(Stage::Estimator);
                    let doc = epoch(&mut cal, &f, &shared);
                    rows.put(f.rows);
                    let received_ns = f.received_ns;
                    if let Some(p) = persist.as_mut() {
                        let _ = p.after_epoch(&doc, cal.estimator(), cal.system_estimator());
                    }
                    signalled(persist.as_ref(), &shared);
                    shared.counters.documents.fetch_add(1, Ordering::Relaxed);
                    publish(&out, &shared, doc.clone(), received_ns);
                    last = Some(doc);
                }
                Err(RecvTimeoutError::Timeout) => {
                    let doc = status(&cal, last.as_ref(), shared.flags.take());
                    shared
                        .counters
                        .status_documents
                        .fetch_add(1, Ordering::Relaxed);
                    // a status document is not a frame's output: no latency sample
                    publish(&out, &shared, doc, 0);
                    signalled(persist.as_ref(), &shared);
                }
                Err(RecvTimeoutError::Disconnected) => break,
            }
        }
        if let (Some(p), Some(doc)) = (persist.as_mut(), last.as_ref()) {
            if p.save_now(doc, cal.estimator(), cal.system_estimator()) {
                eprintln!("srecal: state saved to {}", p.path().display());
            }
        }
        if let Some((p, (saves, errors))) = persist.as_ref().map(|p| (p, p.saves())) {
            if errors > 0 {
                eprintln!(
                    "srecal: {errors} of {} state saves to {} failed this run",
                    saves + errors,
                    p.path().display()
                );
            }
        }
    })
}

/// The session's SIGINT/SIGTERM stops the pipeline too: one that arrives before the
/// daemon's own handler is installed (during start-up) must not be lost.
fn signalled(persist: Option<&Persistence>, shared: &Shared) {
    if persist.is_some_and(|p| p.stopping()) {
        shared.stop.store(true, Ordering::SeqCst);
    }
}

fn epoch(cal: &mut Calibrator, f: &Features, shared: &Shared) -> Document {
    let mut flags = heapless::Vec::new();
    names(shared.flags.take(), &mut flags);
    cal.epoch_with_nav(f.index, f.t, &f.rows, &flags, f.nav).0
}

/// The last document again with the flags of now, or the prior's before any epoch.
fn status(cal: &Calibrator, last: Option<&Document>, bits: u32) -> Document {
    let mut flags = heapless::Vec::new();
    names(bits, &mut flags);
    let mut doc = match last {
        Some(d) => d.clone(),
        None => {
            let est = cal.estimator();
            let health = HealthDoc {
                state: HealthState::Initialising,
                flags: Vec::new(),
            };
            document(est.calibration(), &est.calib_covariance(), 0.0, 0, health)
        }
    };
    // sensor flags are recomputed; the estimator's own stay
    let sensor: [&str; 5] = [
        "CAMERA_TIMEOUT",
        "GNSS_TIMEOUT",
        "TIME_SYNC",
        "FRAMES_DROPPED",
        "STAGE_STALLED",
    ];
    doc.health.flags.retain(|f| !sensor.contains(&f.as_str()));
    doc.health.flags.extend(flags.iter().map(|f| f.to_string()));
    if !flags.is_empty() && doc.health.state == HealthState::Calibrated {
        doc.health.state = HealthState::Degraded;
    }
    doc
}

fn publish(out: &Lane<Published>, shared: &Shared, doc: Document, received_ns: u64) {
    let p = Published { doc, received_ns };
    out.send(p, &shared.counters.documents_dropped, &shared.stop, |_| {
        shared.flags.raise(Flag::FramesDropped)
    });
}
