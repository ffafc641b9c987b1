//! The output stage: documents to the configured sinks; frame-to-output latency kept
//! in a buffer allocated at start; the sinks flushed at the end.

use super::watchdog::Stage;
use super::{Published, Shared};
use crate::capture::synthetic::monotonic_ns;
use crate::document::Document;
use crossbeam_channel::Receiver;
use std::sync::Arc;
use std::thread::JoinHandle;

/// Where documents go.
pub trait Sink: Send {
    fn publish(&mut self, doc: &Document);
    fn flush(&mut self) {}
}

impl Sink for crate::output::Outputs {
    fn publish(&mut self, doc: &Document) {
        crate::output::Outputs::publish(self, doc);
    }
    fn flush(&mut self) {
        crate::output::Outputs::flush(self);
        eprintln!("srecal: outputs: {}", self.stats());
    }
}

/// Every document into a channel (tests, tools); a full channel drops it.
pub struct ChannelSink(pub crossbeam_channel::Sender<Document>);

impl Sink for ChannelSink {
    fn publish(&mut self, doc: &Document) {
        let _ = self.0.try_send(doc.clone());
    }
}

/// Every document as a JSON line on stdout (`srecal replay`); a closed stdout ends
/// nothing.
#[derive(Default)]
pub struct StdoutSink {
    line: Vec<u8>,
}

impl Sink for StdoutSink {
    fn publish(&mut self, doc: &Document) {
        use std::io::Write;
        self.line.clear();
        if serde_json::to_writer(&mut self.line, doc).is_ok() {
            self.line.push(b'\n');
            let _ = std::io::stdout().lock().write_all(&self.line);
        }
    }
    fn flush(&mut self) {
        use std::io::Write;
        let _ = std::io::stdout().flush();
    }
}

/// Documents go nowhere (recording).
pub struct NullSink;

impl Sink for NullSink {
    fn publish(&mut self, _: &Document) {}
}

/// Latency samples kept (30 Hz: 36 min); later ones are not recorded.
const LATENCY_SAMPLES: usize = 1 << 16;

pub(super) fn spawn(
    mut sink: Box<dyn Sink>,
    rx: Receiver<Published>,
    shared: &Arc<Shared>,
) -> JoinHandle<(Vec<u32>, Option<Document>)> {
    let shared = shared.clone();
    super::spawn_stage("outputs", shared.clone(), move || {
        let mut latency = Vec::with_capacity(LATENCY_SAMPLES);
        let mut last = None;
        while let Ok(p) = rx.recv() {
            let _busy = shared.beats.busy(Stage::Output);
            sink.publish(&p.doc);
            if p.received_ns != 0 && latency.len() < LATENCY_SAMPLES {
                let us = monotonic_ns().saturating_sub(p.received_ns) / 1000;
                latency.push(us.min(u32::MAX as u64) as u32);
            }
            last = Some(p.doc);
        }
        sink.flush();
        (latency, last)
    })
}
