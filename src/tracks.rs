//! Chaining 4-view rows into landmark tracks without allocation. Consecutive rows of one
//! landmark share the pixels of their common epoch, so a track is a chain of rows whose
//! previous pixels equal the last pixels of the track (and whose ids agree, if given).
//! A track is handed to the estimator once, when it ends or reaches the window length,
//! so that no pixel is ever used twice; the estimator may hold it for one more epoch's
//! passes, to linearise it again ([`Tracks::hold`]).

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
    /// Rows sharing their previous or current pixels with another row (ambiguous).
    pub duplicate: usize,
    /// Rows with non-finite pixels, or of an epoch not after the last one.
    pub invalid: usize,
}

/// Fixed-capacity buffers, boxed so that the estimator stays small on the stack.
type Buf<T> = Box<heapless::Vec<T, MAX_ROWS>>;

pub struct Tracks {
    alive: Buf<Track>,
    next: Buf<Track>,
    finished: Buf<Track>,
    held: Buf<Track>,
    retired: Buf<Key>,
    retired_next: Buf<Key>,
    continued: Buf<bool>,
    selected: Buf<(u32, u32)>,
    /// Scratch: (key, position in `selected`) of previous or current pixels, sorted.
    keys: Buf<(Key, u32)>,
    /// Per position in `selected`: a pixel of the row is claimed by another row too.
    ambiguous: Buf<bool>,
    last_epoch: Option<u32>,
}

impl Default for Tracks {
    fn default() -> Self {
        Tracks {
            alive: Box::default(),
            next: Box::default(),
            finished: Box::default(),
            held: Box::default(),
            retired: Box::default(),
            retired_next: Box::default(),
            continued: Box::default(),
            selected: Box::default(),
            keys: Box::default(),
            ambiguous: Box::default(),
            last_epoch: None,
        }
    }
}

impl Tracks {
    /// Tracks complete as of the last [`Tracks::advance`], to be processed now.
    pub fn finished(&self) -> &[Track] {
        &self.finished
    }

    /// The tracks of this epoch's passes: the [`finished`](Self::finished) ones, then
    /// those held from the last epoch.
    pub fn in_pass(&self) -> usize {
        self.finished.len() + self.held.len()
    }

    /// Track `i` of [`in_pass`](Self::in_pass).
    pub fn get(&self, i: usize) -> &Track {
        match i.checked_sub(self.finished.len()) {
            None => &self.finished[i],
            Some(j) => &self.held[j],
        }
    }

    /// The finished tracks that `keep` selects (by index) are held for the next
    /// epoch's passes; the ones held until now are let go.
    pub fn hold(&mut self, mut keep: impl FnMut(usize) -> bool) {
        self.held.clear();
        for (i, t) in self.finished.iter().enumerate() {
            if keep(i) {
                self.held.push(*t).ok();
            }
        }
    }

    /// Forget every observation but the newest of each live track, and the tracks
    /// waiting to be processed or held: after a change of the calibration, a track that
    /// spans it would mix two cameras in one landmark.
    pub fn restart(&mut self) {
        self.finished.clear();
        self.held.clear();
        for t in self.alive.iter_mut() {
            let last = t.len - 1;
            t.obs[0] = t.obs[last];
            t.first_epoch += last as u32;
            t.len = 1;
        }
    }

    /// Take the rows of `epoch`. Afterwards `finished()` holds the tracks that ended at
    /// epoch − 1 and those that reached WINDOW epochs now.
    pub fn advance(&mut self, epoch: u32, rows: &[Row]) -> TrackCounts {
        let mut counts = TrackCounts::default();
        self.finished.clear();
        let gap = match self.last_epoch {
            Some(last) if epoch <= last => {
                counts.invalid = rows.len(); // out of order: nothing here can be placed
                return counts;
            }
            Some(last) => last + 1 != epoch,
            None => true,
        };
        if gap {
            // nothing continues across a gap: what was alive is complete
            self.finished
                .extend(self.alive.iter().filter(|t| t.len >= 2).copied());
            self.alive.clear();
            self.retired.clear();
        }
        self.last_epoch = Some(epoch);
        counts.subsampled = select(rows, &mut self.selected);
        self.mark_ambiguous(rows);
        self.alive.sort_unstable_by_key(Track::key);
        self.retired.sort_unstable();
        self.continued.clear();
        self.continued.resize(self.alive.len(), false).ok();
        self.next.clear();
        self.retired_next.clear();
        for (&(_, i), &ambiguous) in self.selected.iter().zip(self.ambiguous.iter()) {
            let row = &rows[i as usize];
            if !row.cur.iter().chain(&row.prev).all(|x| x.is_finite()) {
                counts.invalid += 1;
                continue;
            }
            // a pixel claimed by two rows is an ambiguous match: use neither
            if ambiguous {
                counts.duplicate += 1;
                continue;
            }
            let kp = key(row.track, &row.prev);
            let track = match self.alive.binary_search_by_key(&kp, Track::key) {
                Ok(t) => {
                    self.continued[t] = true;
                    let mut tr = self.alive[t];
                    tr.obs[tr.len] = row.cur;
                    tr.len += 1;
                    tr
                }
                Err(_) if self.retired.binary_search(&kp).is_ok() => {
                    counts.split += 1;
                    continue;
                }
                // after a gap epoch − 1 has no pose: the row seeds a track at this epoch
                Err(_) if gap => Track {
                    id: row.track,
                    first_epoch: epoch,
                    len: 1,
                    obs: seed(&row.cur),
                },
                Err(_) => {
                    let mut obs = seed(&row.prev);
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
            if !done && t.len >= 2 {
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

    /// Which selected rows share their previous or their current pixels with another.
    fn mark_ambiguous(&mut self, rows: &[Row]) {
        self.ambiguous.clear();
        self.ambiguous.resize(self.selected.len(), false).ok();
        let pixels: [fn(&Row) -> &[f64; 4]; 2] = [|r| &r.prev, |r| &r.cur];
        for px in pixels {
            self.keys.clear();
            for (j, &(_, i)) in self.selected.iter().enumerate() {
                let r = &rows[i as usize];
                self.keys.push((key(r.track, px(r)), j as u32)).ok();
            }
            self.keys.sort_unstable();
            for w in self.keys.windows(2) {
                if w[0].0 == w[1].0 {
                    self.ambiguous[w[0].1 as usize] = true;
                    self.ambiguous[w[1].1 as usize] = true;
                }
            }
        }
    }
}

fn seed(px: &[f64; 4]) -> [[f64; 4]; WINDOW] {
    let mut obs = [[0.0; 4]; WINDOW];
    obs[0] = *px;
    obs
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
        t.advance(0, &[]);
        t.advance(1, &[row(1, 1.0, 2.0, None), row(1, 10.0, 11.0, None)]);
        assert!(t.finished().is_empty());
        t.advance(2, &[row(2, 2.0, 3.0, None)]);
        assert_eq!(t.finished().len(), 1);
        assert_eq!(t.finished()[0].obs(), &[[10.0; 4], [11.0; 4]]);
        t.advance(3, &[]);
        assert_eq!(t.finished()[0].obs().len(), 3);
        assert_eq!(t.finished()[0].first_epoch, 0);
    }

    /// A held track is in the next epoch's pass behind the new ones, for one epoch; a
    /// restart lets it go.
    #[test]
    fn a_held_track_is_in_the_next_pass_once() {
        let mut t = Tracks::default();
        t.advance(0, &[]);
        t.advance(1, &[row(1, 1.0, 2.0, None), row(1, 10.0, 11.0, None)]);
        t.advance(2, &[row(2, 2.0, 3.0, None), row(2, 20.0, 21.0, None)]);
        assert_eq!((t.finished().len(), t.in_pass()), (1, 1));
        t.hold(|i| i == 0);
        t.advance(3, &[]);
        assert_eq!((t.finished().len(), t.in_pass()), (2, 3));
        assert_eq!(t.get(2).obs(), &[[10.0; 4], [11.0; 4]]);
        t.hold(|_| false);
        t.advance(4, &[]);
        assert_eq!(t.in_pass(), 0);
        t.advance(5, &[row(5, 1.0, 2.0, None)]);
        t.advance(6, &[]);
        t.hold(|_| true);
        assert_eq!(t.in_pass(), 2);
        t.restart();
        assert_eq!(t.in_pass(), 0);
    }

    /// After a restart a live track keeps only its newest pixels, and goes on from them.
    #[test]
    fn restart_keeps_only_the_newest_observation() {
        let mut t = Tracks::default();
        t.advance(0, &[]);
        t.advance(1, &[row(1, 1.0, 2.0, None), row(1, 10.0, 11.0, None)]);
        t.advance(2, &[row(2, 2.0, 3.0, None), row(2, 11.0, 12.0, None)]);
        t.restart();
        assert!(t.finished().is_empty());
        t.advance(3, &[row(3, 3.0, 4.0, None)]);
        assert_eq!(t.finished().len(), 0, "a one-view remnant is no track");
        t.advance(4, &[]);
        assert_eq!(t.finished().len(), 1);
        assert_eq!(t.finished()[0].first_epoch, 2);
        assert_eq!(t.finished()[0].obs(), &[[3.0; 4], [4.0; 4]]);
    }

    #[test]
    fn long_tracks_split_at_the_window_without_reusing_pixels() {
        let mut t = Tracks::default();
        t.advance(0, &[]);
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
        t.advance(0, &[]);
        t.advance(1, &[row(1, 1.0, 2.0, Some(1))]);
        t.advance(2, &[row(2, 2.0, 3.0, Some(2))]);
        assert_eq!(
            t.finished().len(),
            1,
            "different id: a new track, the old one ends"
        );
    }

    #[test]
    fn ambiguous_pixels_are_used_by_no_row() {
        let mut t = Tracks::default();
        t.advance(0, &[]);
        let c = t.advance(
            1,
            &[
                row(1, 1.0, 2.0, None),
                row(1, 1.0, 3.0, None),
                row(1, 5.0, 2.0, None),
                row(1, 7.0, 8.0, None),
            ],
        );
        assert_eq!(c.duplicate, 3);
        let c = t.advance(2, &[row(2, 8.0, 9.0, None), row(2, f64::NAN, 1.0, None)]);
        assert_eq!(c.invalid, 1);
        t.advance(3, &[]);
        assert_eq!(t.finished().len(), 1);
        assert_eq!(t.finished()[0].obs(), &[[7.0; 4], [8.0; 4], [9.0; 4]]);
    }

    #[test]
    fn a_gap_hands_over_what_was_alive_and_seeds_new_tracks() {
        let mut t = Tracks::default();
        t.advance(0, &[]);
        t.advance(1, &[row(1, 1.0, 2.0, None)]);
        t.advance(3, &[row(3, 50.0, 60.0, None)]);
        assert_eq!(
            t.finished().len(),
            1,
            "the track of epochs 0–1 ends at the gap"
        );
        t.advance(4, &[row(4, 60.0, 70.0, None)]);
        t.advance(5, &[]);
        assert_eq!(
            t.finished()[0].first_epoch,
            3,
            "epoch 2 has no pose: the new track starts at 3"
        );
        assert_eq!(t.finished()[0].obs(), &[[60.0; 4], [70.0; 4]]);
        assert_eq!(
            t.advance(5, &[row(5, 1.0, 2.0, None)]).invalid,
            1,
            "an epoch again is refused"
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
