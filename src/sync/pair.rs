//! Left/right pairing by exposure time on the host clock (both cameras are stamped by
//! one kernel clock): a frame pairs with the other side's frame nearest in time within
//! the tolerance. Frames that can no longer find a partner (the other side is already
//! past them) are handed back as unpaired. Fixed memory: a few frames per side.

use heapless::Deque;

/// Unpaired frames kept per side.
pub const DEPTH: usize = 4;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Side {
    Left,
    Right,
}

impl Side {
    pub fn index(self) -> usize {
        self as usize
    }
    pub fn name(self) -> &'static str {
        match self {
            Side::Left => "left",
            Side::Right => "right",
        }
    }
}

#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct PairCounters {
    pub pairs: u64,
    /// Frames that found no partner within the tolerance.
    pub unpaired: [u64; 2],
}

/// Pairs items `T` stamped with host times (ns).
pub struct Pairer<T> {
    waiting: [Deque<(u64, T), DEPTH>; 2],
    tolerance_ns: u64,
    counters: PairCounters,
}

impl<T> Pairer<T> {
    pub fn new(tolerance_ns: u64) -> Pairer<T> {
        Pairer {
            waiting: [Deque::new(), Deque::new()],
            tolerance_ns,
            counters: PairCounters::default(),
        }
    }

    pub fn counters(&self) -> PairCounters {
        self.counters
    }

    /// Offers one frame; returns `(left, right)` when it completes a pair. Frames given
    /// up on go to `unpaired`.
    pub fn push(
        &mut self,
        side: Side,
        t_ns: u64,
        item: T,
        mut unpaired: impl FnMut(Side, T),
    ) -> Option<(T, T)> {
        let other = 1 - side.index();
        let near = |t: u64| t.abs_diff(t_ns) <= self.tolerance_ns;
        let best = self.waiting[other]
            .iter()
            .enumerate()
            .filter(|(_, (t, _))| near(*t))
            .min_by_key(|(_, (t, _))| t.abs_diff(t_ns))
            .map(|(i, _)| i);
        // Everything on the other side older than the partner (or than this frame, by
        // more than the tolerance) can no longer pair: frames come in time order.
        let other_side = if side == Side::Left {
            Side::Right
        } else {
            Side::Left
        };
        let cut = best.unwrap_or_else(|| {
            self.waiting[other]
                .iter()
                .take_while(|(t, _)| *t + self.tolerance_ns < t_ns)
                .count()
        });
        for _ in 0..cut {
            if let Some((_, x)) = self.waiting[other].pop_front() {
                self.counters.unpaired[other] += 1;
                unpaired(other_side, x);
            }
        }
        if best.is_some() {
            let (_, partner) = self.waiting[other].pop_front()?;
            self.counters.pairs += 1;
            return Some(match side {
                Side::Left => (item, partner),
                Side::Right => (partner, item),
            });
        }
        // older than everything waiting on the other side: its partner is gone (queued,
        // it filled both queues of a blocking replay whose one side started late, and
        // the replay waited for ever)
        if self.waiting[other]
            .front()
            .is_some_and(|(t, _)| t_ns + self.tolerance_ns < *t)
        {
            self.counters.unpaired[side.index()] += 1;
            unpaired(side, item);
            return None;
        }
        if self.waiting[side.index()].is_full() {
            if let Some((_, x)) = self.waiting[side.index()].pop_front() {
                self.counters.unpaired[side.index()] += 1;
                unpaired(side, x);
            }
        }
        // cannot fail: a slot was freed above
        let _ = self.waiting[side.index()].push_back((t_ns, item));
        None
    }

    /// Frames of `side` waiting for a partner.
    pub fn waiting(&self, side: Side) -> usize {
        self.waiting[side.index()].len()
    }

    /// Hands back every waiting frame (shutdown).
    pub fn drain(&mut self, mut f: impl FnMut(Side, T)) {
        for side in [Side::Left, Side::Right] {
            while let Some((_, x)) = self.waiting[side.index()].pop_front() {
                f(side, x);
            }
        }
    }
}
