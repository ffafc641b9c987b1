//! The watchdog: each stage marks when it starts and ends an item; one busy with an item
//! longer than `stall_after` is stalled (`STAGE_STALLED`, logged once per stall).

use super::{Flag, Settings, Shared};
use crate::capture::synthetic::monotonic_ns;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::thread::{self, JoinHandle};
use std::time::Duration;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Stage {
    Sync,
    Features,
    Estimator,
    Output,
}

const STAGES: [Stage; 4] = [
    Stage::Sync,
    Stage::Features,
    Stage::Estimator,
    Stage::Output,
];

impl Stage {
    fn name(self) -> &'static str {
        match self {
            Stage::Sync => "synchroniser",
            Stage::Features => "features",
            Stage::Estimator => "estimator",
            Stage::Output => "outputs",
        }
    }
}

/// When each stage took its current item (host ns), 0 while idle.
#[derive(Debug, Default)]
pub struct Beats {
    busy_since: [AtomicU64; 4],
}

/// Marks a stage idle again when dropped.
pub struct Busy<'a>(&'a AtomicU64);

impl Drop for Busy<'_> {
    fn drop(&mut self) {
        self.0.store(0, Ordering::Relaxed);
    }
}

impl Beats {
    pub fn busy(&self, s: Stage) -> Busy<'_> {
        let a = &self.busy_since[s as usize];
        a.store(monotonic_ns(), Ordering::Relaxed);
        Busy(a)
    }
}

pub(super) fn spawn(settings: &Settings, shared: &Arc<Shared>) -> JoinHandle<()> {
    let shared = shared.clone();
    let limit = settings.stall_after.as_nanos() as u64;
    super::spawn_stage("watchdog", shared.clone(), move || {
        let mut stalled = [false; 4];
        while !shared.stop.load(Ordering::Relaxed) {
            thread::sleep(Duration::from_millis(50));
            let now = monotonic_ns();
            for s in STAGES {
                let since = shared.beats.busy_since[s as usize].load(Ordering::Relaxed);
                let stuck = since != 0 && now.saturating_sub(since) > limit;
                if stuck && !stalled[s as usize] {
                    shared.counters.stalls.fetch_add(1, Ordering::Relaxed);
                    eprintln!(
                        "srecal: the {} stage has been stuck on one item for {:.1} s (STAGE_STALLED)",
                        s.name(),
                        (now - since) as f64 * 1e-9
                    );
                }
                stalled[s as usize] = stuck;
            }
            shared.flags.set(Flag::Stalled, stalled.iter().any(|s| *s));
        }
    })
}
