//! Chaining 4-view rows into landmark tracks without allocation. Consecutive rows of one
//! landmark share the pixels of their common epoch, so a track is a chain of rows whose
//! previous pixels equal the last pixels of the track (and whose ids agree, if given).
//! A track is handed to the estimator once, when it ends or reaches the window length,
//! so that no pixel is ever used twice.

use crate::dataset::Row;
use crate::layout::WINDOW;

/// Most correspondences one epoch may carry; excess rows are sub-sampled over the image.
pub const MAX_ROWS: usize = 2048;

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Track {
    id: Option<u64>,
    pub first_epoch: u32,
    len: usize,
    obs: [[f64; 4]; WINDOW],
}

impl Track {
    /// Pixels (ul, vl, ur, vr) per epoch, from `first_epoch` on.
    pub fn obs(&self) -> &[[f64; 4]] {
        &self.obs[..self.len]
    }

    fn key(&self) -> Key {
        key(self.id, &self.obs[self.len - 1])
    }
}

type Key = (u64, [u64; 4]);

fn key(id: Option<u64>, px: &[f64; 4]) -> Key {
    (id.map_or(u64::MAX, |i| i), px.map(f64::to_bits))
}

#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct TrackCounts {
    /// Rows beyond MAX_ROWS, left out.
    pub subsampled: usize,
    /// Rows dropped because their track was just processed at full window length.
    pub split: usize,
    /// Rows whose previous pixels continue a track another row already continued.
    pub duplicate: usize,
}

/// Fixed-capacity buffers, boxed so that the estimator stays small on the stack.
type Buf<T> = Box<heapless::Vec<T, MAX_ROWS>>;

pub struct Tracks {
    alive: Buf<Track>,
    next: Buf<Track>,
    finished: Buf<Track>,
    retired: Buf<Key>,
    retired_next: Buf<Key>,
    continued: Buf<bool>,
    selected: Buf<(u32, u32)>,
    last_epoch: Option<u32>,
}

impl Default for Tracks {
    fn default() -> Self {
        Tracks {
            alive: Box::default(),
            next: Box::default(),
            finished: Box::default(),
            retired: Box::default(),
            retired_next: Box::default(),
            continued: Box::default(),
            selected: Box::default(),
            last_epoch: None,
        }
    }
}

impl Tracks {
    /// Tracks complete as of the last [`Tracks::advance`], to be processed now.
    pub fn finished(&self) -> &[Track] {
        &self.finished
    }

    /// Take the rows of `epoch`. Afterwards `finished()` holds the tracks that ended at
    /// epoch − 1 and those that reached WINDOW epochs now.
    pub fn advance(&mut self, epoch: u32, rows: &[Row]) -> TrackCounts {
        let mut counts = TrackCounts::default();
        if self.last_epoch.is_some_and(|e| e + 1 != epoch) {
            self.alive.clear(); // a gap: nothing can continue across it
            self.retired.clear();
        }
        self.last_epoch = Some(epoch);
        counts.subsampled = select(rows, &mut self.selected);
        self.alive.sort_unstable_by_key(Track::key);
        self.retired.sort_unstable();
        self.continued.clear();
        self.continued.resize(self.alive.len(), false).ok();
        self.next.clear();
        self.finished.clear();
        self.retired_next.clear();
        for &(_, i) in self.selected.iter() {
            let row = &rows[i as usize];
            let k = key(row.track, &row.prev);
            let track = match self.alive.binary_search_by_key(&k, Track::key) {
                Ok(t) if !self.continued[t] => {
                    self.continued[t] = true;
                    let mut tr = self.alive[t];
                    tr.obs[tr.len] = row.cur;
                    tr.len += 1;
                    tr
                }
                Ok(_) => {
                    counts.duplicate += 1;
                    continue;
                }
                Err(_) if self.retired.binary_search(&k).is_ok() => {
                    counts.split += 1;
                    continue;
                }
                Err(_) => {
                    let mut obs = [[0.0; 4]; WINDOW];
                    obs[0] = row.prev;
                    obs[1] = row.cur;
                    Track {
                        id: row.track,
                        first_epoch: epoch - 1,
                        len: 2,
                        obs,
                    }
                }
            };
            if track.len == WINDOW {
                self.retired_next.push(track.key()).ok();
                self.finished.push(track).ok();
            } else {
                self.next.push(track).ok();
            }
        }
        for (t, done) in self.alive.iter().zip(self.continued.iter()) {
            if !done {
                self.finished.push(*t).ok();
            }
        }
        // newest first: consecutive tracks then share their first state column, and a
        // batch of them triangularises from there rather than from the oldest pose
        self.finished
            .sort_unstable_by_key(|t| core::cmp::Reverse(t.first_epoch));
        core::mem::swap(&mut self.alive, &mut self.next);
        core::mem::swap(&mut self.retired, &mut self.retired_next);
        counts
    }
}

/// Indices of at most MAX_ROWS rows, spread evenly over the image: rows are ranked
/// within cells of an 8×8 grid of the left image and the lowest ranks are kept, so sparse
/// regions keep all their rows. Returns how many were left out.
pub fn select(rows: &[Row], out: &mut heapless::Vec<(u32, u32), MAX_ROWS>) -> usize {
    out.clear();
    if rows.len() <= MAX_ROWS {
        out.extend((0..rows.len()).map(|i| (0, i as u32)));
        return 0;
    }
    let mut per_cell = [0u32; 64];
    let (umax, vmax) = rows.iter().fold((1.0f64, 1.0f64), |(u, v), r| {
        (u.max(r.cur[0]), v.max(r.cur[1]))
    });
    // a fixed-size rank histogram keeps this allocation-free: rank r of cell c
    let mut kept = 0;
    for pass in 0.. {
        per_cell.fill(0);
        for (i, r) in rows.iter().enumerate() {
            let cu = ((r.cur[0] / umax * 7.999).clamp(0.0, 7.0)) as usize;
            let cv = ((r.cur[1] / vmax * 7.999).clamp(0.0, 7.0)) as usize;
            let c = cv * 8 + cu;
            if per_cell[c] == pass && kept < MAX_ROWS {
                out.push((pass, i as u32)).ok();
                kept += 1;
            }
            per_cell[c] += 1;
        }
        if kept >= MAX_ROWS {
            break;
        }
    }
    out.sort_unstable_by_key(|&(_, i)| i);
    rows.len() - out.len()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(epoch: u32, prev: f64, cur: f64, id: Option<u64>) -> Row {
        Row {
            epoch,
            cur: [cur; 4],
            prev: [prev; 4],
            track: id,
        }
    }

    #[test]
    fn chains_by_shared_pixels_and_hands_each_track_over_once() {
        let mut t = Tracks::default();
        t.advance(1, &[row(1, 1.0, 2.0, None), row(1, 10.0, 11.0, None)]);
        assert!(t.finished().is_empty());
        t.advance(2, &[row(2, 2.0, 3.0, None)]);
        assert_eq!(t.finished().len(), 1);
        assert_eq!(t.finished()[0].obs(), &[[10.0; 4], [11.0; 4]]);
        t.advance(3, &[]);
        assert_eq!(t.finished()[0].obs().len(), 3);
        assert_eq!(t.finished()[0].first_epoch, 0);
    }

    #[test]
    fn long_tracks_split_at_the_window_without_reusing_pixels() {
        let mut t = Tracks::default();
        let mut n = 0;
        let mut split = 0;
        for e in 1..=(2 * WINDOW as u32 + 2) {
            let c = t.advance(e, &[row(e, e as f64 - 1.0, e as f64, Some(7))]);
            split += c.split;
            for tr in t.finished() {
                n += tr.obs().len();
            }
        }
        assert_eq!(split, 2);
        // every epoch's pixels used at most once
        assert!(n <= 2 * WINDOW as usize + 3);
    }

    #[test]
    fn ids_must_agree_too() {
        let mut t = Tracks::default();
        t.advance(1, &[row(1, 1.0, 2.0, Some(1))]);
        t.advance(2, &[row(2, 2.0, 3.0, Some(2))]);
        assert_eq!(
            t.finished().len(),
            1,
            "different id: a new track, the old one ends"
        );
    }

    #[test]
    fn subsampling_keeps_sparse_regions() {
        let mut rows = Vec::new();
        for i in 0..3000 {
            rows.push(row(1, 0.0, (i % 50) as f64, None)); // a dense corner
        }
        rows.push(Row {
            epoch: 1,
            cur: [600.0, 400.0, 0.0, 0.0],
            prev: [0.0; 4],
            track: None,
        });
        let mut out = heapless::Vec::new();
        assert_eq!(select(&rows, &mut out), rows.len() - MAX_ROWS);
        assert!(out.iter().any(|&(_, i)| i as usize == rows.len() - 1));
    }
}
