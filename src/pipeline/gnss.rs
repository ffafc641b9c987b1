//! GPS/INS input: the serial reader, and a forwarder that stamps each record with its
//! host arrival time (the clock model's sample) and turns the reader's status events
//! into `GNSS_TIMEOUT`.

use super::{Flag, GnssInput, Shared};
use crate::capture::synthetic::monotonic_ns;
use crate::dataset::GpsIns;
use crate::gnss::Record;
use crate::sensors::{GnssEvent, ReaderSummary};
use crossbeam_channel::{Receiver, TrySendError};
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::thread::JoinHandle;

/// A record and the host time it arrived, ns.
pub(super) struct Stamped {
    pub host_ns: u64,
    pub record: Record,
}

/// What the synchroniser gets.
pub(super) struct Feed {
    pub rx: Receiver<Stamped>,
    pub recorded: Option<Vec<GpsIns>>,
}

pub(super) fn spawn(
    input: super::GnssInput,
    shared: &Arc<Shared>,
    threads: &mut Vec<JoinHandle<()>>,
) -> (Feed, Option<JoinHandle<ReaderSummary>>) {
    let (tx, rx) = crossbeam_channel::bounded::<Stamped>(256);
    match input {
        GnssInput::None => (Feed { rx, recorded: None }, None),
        GnssInput::Recorded(nav) => (
            Feed {
                rx,
                recorded: Some(nav),
            },
            None,
        ),
        GnssInput::Serial(cfg) => {
            let (reader_tx, reader_rx) = std::sync::mpsc::sync_channel(256);
            // a stage like the others: were its decoders to panic, the run stops (and is
            // restarted) rather than go on without GPS/INS and without a flag saying so
            let stop = shared.stop.clone();
            let reader = super::spawn_stage("gnss-serial", shared.clone(), move || {
                crate::sensors::read(&cfg, reader_tx, &stop)
            });
            let shared = shared.clone();
            threads.push(super::spawn_stage(
                "gnss-stamp",
                shared.clone(),
                move || {
                    // ends when the reader does (stop flag): it drops its sender
                    while let Ok(ev) = reader_rx.recv() {
                        forward(ev, &tx, &shared);
                    }
                },
            ));
            (Feed { rx, recorded: None }, Some(reader))
        }
    }
}

fn forward(ev: GnssEvent, tx: &crossbeam_channel::Sender<Stamped>, shared: &Shared) {
    let c = &shared.counters;
    match ev {
        GnssEvent::Record(record) => {
            let host_ns = monotonic_ns();
            c.gnss_records.fetch_add(1, Ordering::Relaxed);
            // records flow: whatever silence or outage there was is over
            shared.flags.set(Flag::GnssSilent, false);
            if let Err(TrySendError::Full(_)) = tx.try_send(Stamped { host_ns, record }) {
                c.gnss_dropped.fetch_add(1, Ordering::Relaxed);
            }
        }
        GnssEvent::Timeout => {
            c.gnss_timeouts.fetch_add(1, Ordering::Relaxed);
            shared.flags.set(Flag::GnssSilent, true);
            eprintln!("srecal: GPS/INS silent (GNSS_TIMEOUT): step 2 paused");
        }
        GnssEvent::Recovered => {
            eprintln!("srecal: GPS/INS records again");
        }
        GnssEvent::Disconnected(why) => {
            shared.flags.set(Flag::GnssSilent, true);
            eprintln!("srecal: GPS/INS: {why}");
        }
        GnssEvent::Connected => {}
    }
}
