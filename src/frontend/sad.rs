//! Sum of absolute differences of an 11×11 template against candidate positions, and the
//! cost map a search fills and reads its best match and its runner-up from.
//!
//! The kernel scores 16 horizontally adjacent candidates at once: for each template
//! pixel it broadcasts the value and takes |t − I| over 16 consecutive image bytes, which
//! LLVM turns into 256-bit u16 vector arithmetic under x86-64-v3 (.cargo/config.toml).
//! 121 · 255 < 2¹⁶, so u16 accumulators cannot overflow.

use super::image::{HALF, MARGIN, PATCH, Padded, Patch};

pub const LANES: usize = 16;

/// SAD of `tpl` against the patches centred on (x0 + d, y), d = 0..16. Every read stays
/// inside `img`'s border as long as x0 ≥ −PAD + HALF and x0 + 15 < width + PAD − HALF.
#[inline]
pub fn sad16(tpl: &Patch, img: &Padded, x0: i32, y: i32, out: &mut [u16; LANES]) {
    let mut acc = [0u16; LANES];
    for r in 0..PATCH {
        let o = img.index(x0 - HALF, y - HALF + r as i32);
        let row: &[u8; PATCH + LANES] = img.data[o..o + PATCH + LANES].try_into().unwrap();
        let t: &[u8; PATCH] = tpl[r * PATCH..(r + 1) * PATCH].try_into().unwrap();
        for (j, &tj) in t.iter().enumerate() {
            let w: &[u8; LANES] = row[j..j + LANES].try_into().unwrap();
            for d in 0..LANES {
                acc[d] += (w[d] as i16 - tj as i16).unsigned_abs();
            }
        }
    }
    *out = acc;
}

/// Largest search area (candidate columns × rows) a cost map holds.
pub const MAX_COLS: usize = 17 * LANES;
pub const MAX_ROWS: usize = 48;
const UNSET: u16 = u16::MAX;

/// The best candidate of a search and the lowest cost outside its 3×3 neighbourhood.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Best {
    pub x: i32,
    pub y: i32,
    pub cost: u16,
    pub runner_up: u16,
}

/// SAD costs over a rectangle of candidate centres; cells never scored stay unset.
#[derive(Clone, Debug)]
pub struct CostMap {
    x0: i32,
    y0: i32,
    cols: usize,
    rows: usize,
    cost: Vec<u16>,
}

impl Default for CostMap {
    fn default() -> Self {
        CostMap {
            x0: 0,
            y0: 0,
            cols: 0,
            rows: 0,
            cost: vec![UNSET; MAX_COLS * MAX_ROWS],
        }
    }
}

impl CostMap {
    /// Starts a search over centres x0.., y0.. (clipped to the capacity).
    pub fn reset(&mut self, x0: i32, y0: i32, cols: usize, rows: usize) {
        self.x0 = x0;
        self.y0 = y0;
        self.cols = cols.min(MAX_COLS);
        self.rows = rows.min(MAX_ROWS);
        self.cost[..self.cols * self.rows].fill(UNSET);
    }

    pub fn x_range(&self) -> (i32, i32) {
        (self.x0, self.x0 + self.cols as i32)
    }

    /// Scores the candidates (x, y), x in [xa, xb), that lie in the map and whose patch
    /// lies inside the image.
    pub fn score_span(&mut self, tpl: &Patch, img: &Padded, xa: i32, xb: i32, y: i32) {
        let iy = y - self.y0;
        if iy < 0 || iy >= self.rows as i32 || y < MARGIN || y >= img.height as i32 - MARGIN {
            return;
        }
        let xa = xa.max(self.x0).max(MARGIN);
        let xb = xb
            .min(self.x0 + self.cols as i32)
            .min(img.width as i32 - MARGIN);
        let mut block = [0u16; LANES];
        let mut x = xa;
        while x < xb {
            sad16(tpl, img, x, y, &mut block);
            let n = ((xb - x) as usize).min(LANES);
            let o = iy as usize * self.cols + (x - self.x0) as usize;
            self.cost[o..o + n].copy_from_slice(&block[..n]);
            x += LANES as i32;
        }
    }

    pub fn get(&self, x: i32, y: i32) -> Option<u16> {
        let (ix, iy) = (x - self.x0, y - self.y0);
        if ix < 0 || iy < 0 || ix >= self.cols as i32 || iy >= self.rows as i32 {
            return None;
        }
        Some(self.cost[iy as usize * self.cols + ix as usize]).filter(|&c| c != UNSET)
    }

    pub fn best(&self) -> Option<Best> {
        let n = self.cols * self.rows;
        let (i, &cost) = self.cost[..n].iter().enumerate().min_by_key(|&(_, c)| *c)?;
        if cost == UNSET {
            return None;
        }
        let (bx, by) = ((i % self.cols) as i32, (i / self.cols) as i32);
        let mut runner_up = UNSET;
        for (y, row) in self.cost[..n].chunks_exact(self.cols).enumerate() {
            let near_row = (y as i32 - by).abs() <= 1;
            for (x, &c) in row.iter().enumerate() {
                if c < runner_up && !(near_row && (x as i32 - bx).abs() <= 1) {
                    runner_up = c;
                }
            }
        }
        Some(Best {
            x: bx + self.x0,
            y: by + self.y0,
            cost,
            runner_up,
        })
    }
}
