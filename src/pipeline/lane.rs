//! A bounded channel between two stages with the producer's policy for a full queue:
//! drop the oldest item (live: capture never waits for a lagging stage) or wait (replay
//! from files: nothing may be lost). Dropped items go back to their pool.

use crossbeam_channel::{Receiver, SendTimeoutError, Sender, TrySendError};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::Duration;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Backpressure {
    DropOldest,
    Block,
}

/// The producer's end: holds a receiver too, to take the oldest item out.
pub struct Lane<T> {
    tx: Sender<T>,
    steal: Receiver<T>,
    mode: Backpressure,
}

pub fn lane<T>(depth: usize, mode: Backpressure) -> (Lane<T>, Receiver<T>) {
    let (tx, rx) = crossbeam_channel::bounded(depth);
    (
        Lane {
            tx,
            steal: rx.clone(),
            mode,
        },
        rx,
    )
}

impl<T> Lane<T> {
    /// Sends `x`; a full queue loses its oldest item to `recycle` (counted in
    /// `dropped`) or, blocking, waits while `stop` is not set. False when stopped.
    pub fn send(
        &self,
        mut x: T,
        dropped: &AtomicU64,
        stop: &AtomicBool,
        mut recycle: impl FnMut(T),
    ) -> bool {
        loop {
            match self.mode {
                Backpressure::DropOldest => match self.tx.try_send(x) {
                    Ok(()) => return true,
                    Err(TrySendError::Full(back)) => {
                        if let Ok(old) = self.steal.try_recv() {
                            dropped.fetch_add(1, Ordering::Relaxed);
                            recycle(old);
                        }
                        x = back;
                    }
                    Err(TrySendError::Disconnected(_)) => return false,
                },
                Backpressure::Block => match self.tx.send_timeout(x, Duration::from_millis(50)) {
                    Ok(()) => return true,
                    Err(SendTimeoutError::Timeout(back)) => {
                        if stop.load(Ordering::Relaxed) {
                            recycle(back);
                            return false;
                        }
                        x = back;
                    }
                    Err(SendTimeoutError::Disconnected(_)) => return false,
                },
            }
        }
    }

    /// Takes the oldest queued item back (a producer short of buffers).
    pub fn take_oldest(&self) -> Option<T> {
        self.steal.try_recv().ok()
    }
}

/// A pool of reusable buffers: a bounded channel filled once.
pub struct Pool<T> {
    tx: Sender<T>,
    rx: Receiver<T>,
}

impl<T> Clone for Pool<T> {
    fn clone(&self) -> Self {
        Pool {
            tx: self.tx.clone(),
            rx: self.rx.clone(),
        }
    }
}

impl<T> Pool<T> {
    pub fn new(items: impl ExactSizeIterator<Item = T>) -> Pool<T> {
        let (tx, rx) = crossbeam_channel::bounded(items.len().max(1));
        for x in items {
            let _ = tx.send(x);
        }
        Pool { tx, rx }
    }

    pub fn get(&self) -> Option<T> {
        self.rx.try_recv().ok()
    }

    pub fn get_timeout(&self, d: Duration) -> Option<T> {
        self.rx.recv_timeout(d).ok()
    }

    /// Returns a buffer; never blocks (the pool has room for all of its own).
    pub fn put(&self, x: T) {
        let _ = self.tx.try_send(x);
    }
}
