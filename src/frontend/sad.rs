//! Sum of absolute differences of an 11×11 template against candidate positions, and the
//! cost map a search fills and reads its best match and its runner-up from.
//!
//! The kernel scores 16 horizontally adjacent candidates at once, from a template
//! prepared once ([`Wide`]): see [`sad16`]. 132 · 255 < 2¹⁶, so u16 accumulators cannot
//! overflow.

use super::image::{HALF, MARGIN, PATCH, PATCH_LEN, Padded};

pub const LANES: usize = 16;

/// A template prepared for the SAD kernel: every pixel broadcast to [`LANES`] u16 lanes
/// (the portable kernel's operand) and, for the AVX2 kernel, each row's 11 bytes and a
/// zero, repeated in both 128-bit lanes.
#[derive(Clone, Debug)]
#[repr(C, align(32))]
pub struct Wide {
    rows: [[u8; 32]; PATCH],
    lanes: [[u16; LANES]; PATCH_LEN],
}

impl Default for Wide {
    fn default() -> Self {
        Wide {
            rows: [[0; 32]; PATCH],
            lanes: [[0; LANES]; PATCH_LEN],
        }
    }
}

const AVX2: bool = cfg!(all(target_arch = "x86_64", target_feature = "avx2"));

impl Wide {
    /// The template of the 11×11 patch of `img` centred on (x, y), which must be
    /// [`Padded::patch_inside`]: read straight from the image rows.
    pub fn load(&mut self, img: &Padded, x: i32, y: i32) {
        for r in 0..PATCH {
            let o = img.index(x - HALF, y - HALF + r as i32);
            if AVX2 {
                // one 16-byte load, the 5 bytes past the row cleared (the third 4-byte
                // block's zero), stored to both lanes (the border keeps the load inside)
                let b: [u8; 16] = img.data[o..o + 16].try_into().unwrap();
                let v = (u128::from_le_bytes(b) & ((1u128 << (8 * PATCH)) - 1)).to_le_bytes();
                self.rows[r][..16].copy_from_slice(&v);
                self.rows[r][16..].copy_from_slice(&v);
                continue;
            }
            let t: &[u8; PATCH] = img.data[o..o + PATCH].try_into().unwrap();
            for (c, &v) in t.iter().enumerate() {
                self.lanes[r * PATCH + c] = [v as u16; LANES];
            }
        }
    }
}

/// SAD of `tpl` against the patches centred on (x0 + d, y), d = 0..16. Every read stays
/// inside `img`'s border as long as x0 ≥ −PAD + HALF and x0 + 15 < width + PAD − HALF.
///
/// Under AVX2 (x86-64-v3, .cargo/config.toml) by `vmpsadbw`, which gives eight SADs of a
/// 4-byte block against eight consecutive offsets per 128-bit lane: a template row is
/// three blocks (its 11 bytes and a zero), i.e. three instructions per row for all 16
/// candidates, and the zero's |0 − I| = I is subtracted as a column sum. Otherwise the
/// portable kernel below (five 256-bit instructions per template pixel when LLVM
/// vectorises it). Both give the same integers (unit test).
#[inline]
pub fn sad16(tpl: &Wide, img: &Padded, x0: i32, y: i32, out: &mut [u16; LANES]) {
    #[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
    {
        sad16_avx2(tpl, img, x0, y, out)
    }
    #[cfg(not(all(target_arch = "x86_64", target_feature = "avx2")))]
    {
        sad16_portable(tpl, img, x0, y, out)
    }
}

#[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
#[inline]
fn sad16_avx2(tpl: &Wide, img: &Padded, x0: i32, y: i32, out: &mut [u16; LANES]) {
    use std::arch::x86_64::*;
    let o = img.index(x0 - HALF, y - HALF);
    let stride = img.stride;
    // each row reads 32 bytes from its first pixel
    assert!(o + (PATCH - 1) * stride + 32 <= img.data.len());
    // SAFETY: the assert bounds every load below; AVX2 is enabled at compile time
    unsafe {
        let base = img.data.as_ptr().add(o);
        let mut acc = _mm256_setzero_si256();
        let mut col = _mm256_setzero_si256();
        for r in 0..PATCH {
            let p = base.add(r * stride);
            let lo = _mm_loadu_si128(p as *const __m128i);
            let mid = _mm_loadu_si128(p.add(8) as *const __m128i);
            let hi = _mm_loadu_si128(p.add(16) as *const __m128i);
            // candidates 0..8 in the low lane, 8..16 in the high one
            let a = _mm256_set_m128i(mid, lo);
            let a8 = _mm256_set_m128i(hi, mid);
            let t = _mm256_loadu_si256(tpl.rows[r].as_ptr() as *const __m256i);
            // imm per lane: bit 2 = offset 4 into a, bits 1:0 = block of t
            acc = _mm256_add_epi16(acc, _mm256_mpsadbw_epu8::<0b000_000>(a, t));
            acc = _mm256_add_epi16(acc, _mm256_mpsadbw_epu8::<0b101_101>(a, t));
            acc = _mm256_add_epi16(acc, _mm256_mpsadbw_epu8::<0b010_010>(a8, t));
            let c = _mm_loadu_si128(p.add(PATCH) as *const __m128i);
            col = _mm256_add_epi16(col, _mm256_cvtepu8_epi16(c));
        }
        let r = _mm256_sub_epi16(acc, col);
        _mm256_storeu_si256(out.as_mut_ptr() as *mut __m256i, r);
    }
}

/// [`sad16`] for the three rows y, y + 1, y + 2 at once: under AVX2 each of the 13 image
/// rows they span is loaded once and scored against the (up to three) template rows it
/// meets, where three [`sad16`] calls load 33.
#[inline]
pub fn sad16x3(tpl: &Wide, img: &Padded, x0: i32, y: i32, out: &mut [[u16; LANES]; 3]) {
    #[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
    {
        sad16x3_avx2(tpl, img, x0, y, out)
    }
    #[cfg(not(all(target_arch = "x86_64", target_feature = "avx2")))]
    {
        for (k, o) in out.iter_mut().enumerate() {
            sad16_portable(tpl, img, x0, y + k as i32, o);
        }
    }
}

#[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
#[inline]
fn sad16x3_avx2(tpl: &Wide, img: &Padded, x0: i32, y: i32, out: &mut [[u16; LANES]; 3]) {
    use std::arch::x86_64::*;
    const SPAN: usize = PATCH + 2;
    let o = img.index(x0 - HALF, y - HALF);
    let stride = img.stride;
    assert!(o + (SPAN - 1) * stride + 32 <= img.data.len());
    // SAFETY: the assert bounds every load below; AVX2 is enabled at compile time
    unsafe {
        let base = img.data.as_ptr().add(o);
        // image row j: the 16 + 8 candidates' bytes and the column of the zero byte
        let load = |j: usize| {
            let p = base.add(j * stride);
            let lo = _mm_loadu_si128(p as *const __m128i);
            let mid = _mm_loadu_si128(p.add(8) as *const __m128i);
            let hi = _mm_loadu_si128(p.add(16) as *const __m128i);
            let c = _mm256_cvtepu8_epi16(_mm_loadu_si128(p.add(PATCH) as *const __m128i));
            (_mm256_set_m128i(mid, lo), _mm256_set_m128i(hi, mid), c)
        };
        // image row j against template row t, into one candidate row's sums
        let score = |acc: &mut __m256i, col: &mut __m256i, (a, a8, c), t: usize| {
            let t = _mm256_loadu_si256(tpl.rows[t].as_ptr() as *const __m256i);
            let s = _mm256_add_epi16(*acc, _mm256_mpsadbw_epu8::<0b000_000>(a, t));
            let s = _mm256_add_epi16(s, _mm256_mpsadbw_epu8::<0b101_101>(a, t));
            *acc = _mm256_add_epi16(s, _mm256_mpsadbw_epu8::<0b010_010>(a8, t));
            *col = _mm256_add_epi16(*col, c);
        };
        let z = _mm256_setzero_si256();
        let (mut a0, mut a1, mut a2, mut c0, mut c1, mut c2) = (z, z, z, z, z, z);
        // image row j is template row j − k of candidate row k: rows 0 and 1 start
        // the first two candidate rows, 2..PATCH feed all three, the last two finish
        // the later ones (written out so that the sums stay in registers)
        let r = load(0);
        score(&mut a0, &mut c0, r, 0);
        let r = load(1);
        score(&mut a0, &mut c0, r, 1);
        score(&mut a1, &mut c1, r, 0);
        for j in 2..PATCH {
            let r = load(j);
            score(&mut a0, &mut c0, r, j);
            score(&mut a1, &mut c1, r, j - 1);
            score(&mut a2, &mut c2, r, j - 2);
        }
        let r = load(PATCH);
        score(&mut a1, &mut c1, r, PATCH - 1);
        score(&mut a2, &mut c2, r, PATCH - 2);
        let r = load(PATCH + 1);
        score(&mut a2, &mut c2, r, PATCH - 1);
        for (k, (acc, col)) in [(a0, c0), (a1, c1), (a2, c2)].into_iter().enumerate() {
            let r = _mm256_sub_epi16(acc, col);
            _mm256_storeu_si256(out[k].as_mut_ptr() as *mut __m256i, r);
        }
    }
}

/// Calls `f(y, costs)` with the [`sad16`] costs of every row y in ya..=yb (three at a
/// time where it can).
#[inline]
pub fn sad16_rows(
    tpl: &Wide,
    img: &Padded,
    x0: i32,
    ya: i32,
    yb: i32,
    mut f: impl FnMut(i32, &[u16; LANES]),
) {
    let mut y = ya;
    let mut three = [[0u16; LANES]; 3];
    while y + 2 <= yb {
        sad16x3(tpl, img, x0, y, &mut three);
        for (k, c) in three.iter().enumerate() {
            f(y + k as i32, c);
        }
        y += 3;
    }
    while y <= yb {
        sad16(tpl, img, x0, y, &mut three[0]);
        f(y, &three[0]);
        y += 1;
    }
}

#[cfg(not(all(target_arch = "x86_64", target_feature = "avx2")))]
#[inline]
fn sad16_portable(tpl: &Wide, img: &Padded, x0: i32, y: i32, out: &mut [u16; LANES]) {
    let mut acc = [0u16; LANES];
    let o = img.index(x0 - HALF, y - HALF);
    let stride = img.stride;
    let data = &img.data[o..o + (PATCH - 1) * stride + PATCH + LANES];
    for r in 0..PATCH {
        let row: &[u8; PATCH + LANES] = data[r * stride..r * stride + PATCH + LANES]
            .try_into()
            .unwrap();
        let t: &[[u16; LANES]; PATCH] = tpl.lanes[r * PATCH..(r + 1) * PATCH].try_into().unwrap();
        for (j, tj) in t.iter().enumerate() {
            let w: &[u8; LANES] = row[j..j + LANES].try_into().unwrap();
            for d in 0..LANES {
                acc[d] += (w[d] as u16).abs_diff(tj[d]);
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

/// SAD costs over a rectangle of candidate centres; cells never scored stay unset. Rows
/// are `cols + LANES` apart, so a block of 16 costs is stored whole (the lanes past the
/// last column land in the row's spare cells), and each row's minimum is kept as its
/// blocks are stored.
#[derive(Clone, Debug)]
pub struct CostMap {
    x0: i32,
    y0: i32,
    cols: usize,
    rows: usize,
    cost: Vec<u16>,
    row_min: [u16; MAX_ROWS],
}

impl Default for CostMap {
    fn default() -> Self {
        CostMap {
            x0: 0,
            y0: 0,
            cols: 0,
            rows: 0,
            cost: vec![UNSET; (MAX_COLS + LANES) * MAX_ROWS],
            row_min: [UNSET; MAX_ROWS],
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
        let n = self.rows * self.stride();
        self.cost[..n].fill(UNSET);
        self.row_min[..self.rows].fill(UNSET);
    }

    #[inline]
    fn stride(&self) -> usize {
        self.cols + LANES
    }

    pub fn x_range(&self) -> (i32, i32) {
        (self.x0, self.x0 + self.cols as i32)
    }

    /// Scores the candidates (x, y), x in [xa, xb), y in ya..=yb, that lie in the map and
    /// whose patch lies inside the image.
    pub fn score_rows(&mut self, tpl: &Wide, img: &Padded, xa: i32, xb: i32, ya: i32, yb: i32) {
        let ya = ya.max(self.y0).max(MARGIN);
        let yb = yb
            .min(self.y0 + self.rows as i32 - 1)
            .min(img.height as i32 - MARGIN - 1);
        let xa = xa.max(self.x0).max(MARGIN);
        let xb = xb
            .min(self.x0 + self.cols as i32)
            .min(img.width as i32 - MARGIN);
        let stride = self.stride();
        let mut x = xa;
        while x < xb {
            let n = ((xb - x) as usize).min(LANES);
            let (cost, row_min) = (&mut self.cost, &mut self.row_min);
            let ix = (x - self.x0) as usize;
            let y0 = self.y0;
            // lanes past n are candidates outside the map or the image: unset (a later
            // block of the same row, which starts at n, overwrites what it scores)
            let unset: [u16; LANES] = std::array::from_fn(|i| if i < n { 0 } else { UNSET });
            sad16_rows(tpl, img, x, ya, yb, |y, block| {
                let iy = (y - y0) as usize;
                let o = iy * stride + ix;
                let dst: &mut [u16; LANES] = (&mut cost[o..o + LANES]).try_into().unwrap();
                let mut m = UNSET;
                for i in 0..LANES {
                    dst[i] = block[i] | unset[i];
                    m = m.min(dst[i]);
                }
                row_min[iy] = row_min[iy].min(m);
            });
            x += LANES as i32;
        }
    }

    pub fn get(&self, x: i32, y: i32) -> Option<u16> {
        let (ix, iy) = (x - self.x0, y - self.y0);
        if ix < 0 || iy < 0 || ix >= self.cols as i32 || iy >= self.rows as i32 {
            return None;
        }
        Some(self.cost[iy as usize * self.stride() + ix as usize]).filter(|&c| c != UNSET)
    }

    /// The lowest cost and, as the runner-up, the lowest outside its 3×3 neighbourhood:
    /// from the row minima kept while scoring, the best row's position and the rows next
    /// to it scanned around the best column only.
    pub fn best(&self) -> Option<Best> {
        let (cols, stride) = (self.cols, self.stride());
        if cols == 0 || self.rows == 0 {
            return None;
        }
        let row_min = &self.row_min[..self.rows];
        let (by, &cost) = row_min.iter().enumerate().min_by_key(|&(_, c)| *c)?;
        if cost == UNSET {
            return None;
        }
        let row = |y: usize| &self.cost[y * stride..y * stride + cols];
        let bx = row(by).iter().position(|&c| c == cost).unwrap_or(0);
        let mut runner_up = UNSET;
        for (y, &m) in row_min.iter().enumerate() {
            if (y as i32 - by as i32).abs() > 1 {
                runner_up = runner_up.min(m);
            } else if m < runner_up {
                let (a, b) = (bx.saturating_sub(1), (bx + 2).min(cols));
                let left = row(y)[..a].iter().copied().fold(UNSET, u16::min);
                let right = row(y)[b..].iter().copied().fold(UNSET, u16::min);
                runner_up = runner_up.min(left).min(right);
            }
        }
        Some(Best {
            x: bx as i32 + self.x0,
            y: by as i32 + self.y0,
            cost,
            runner_up,
        })
    }

    /// Sets one cell as a search would (tests of [`Self::best`]).
    #[cfg(test)]
    fn set(&mut self, ix: usize, iy: usize, c: u16) {
        let stride = self.stride();
        self.cost[iy * stride + ix] = c;
        self.row_min[iy] = self.row_min[iy].min(c);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::capture::FrameBuf;

    fn noise(w: u32, h: u32, seed: u64) -> FrameBuf {
        let mut f = FrameBuf::new(w, h);
        let mut s = seed;
        for p in f.data.iter_mut() {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            *p = (s >> 56) as u8;
        }
        f
    }

    #[test]
    fn sad16_equals_the_direct_sum() {
        let (w, h) = (80, 60);
        let mut img = Padded::new(w, h);
        img.load(&noise(w as u32, h as u32, 3));
        let mut tpl_img = Padded::new(w, h);
        tpl_img.load(&noise(w as u32, h as u32, 9));
        let mut wide = Wide::default();
        wide.load(&tpl_img, 30, 25);
        let p = |c: i32, r: i32| tpl_img.at(30 - HALF + c, 25 - HALF + r) as i32;
        let mut out = [0u16; LANES];
        for (x0, y) in [(6, 6), (20, 30), (60, 50), (-2, 10)] {
            sad16(&wide, &img, x0, y, &mut out);
            for d in 0..LANES as i32 {
                let mut s = 0u32;
                for r in 0..PATCH as i32 {
                    for c in 0..PATCH as i32 {
                        let a = img.at(x0 + d - HALF + c, y - HALF + r) as i32;
                        s += (a - p(c, r)).unsigned_abs();
                    }
                }
                assert_eq!(out[d as usize] as u32, s, "x0 {x0} y {y} d {d}");
            }
        }
    }

    #[test]
    fn sad16x3_equals_three_sad16() {
        let (w, h) = (80, 60);
        let mut img = Padded::new(w, h);
        img.load(&noise(w as u32, h as u32, 5));
        let mut wide = Wide::default();
        wide.load(&img, 40, 30);
        let (mut three, mut one) = ([[0u16; LANES]; 3], [0u16; LANES]);
        for (x0, y) in [(6, 6), (20, 30), (60, 48), (-2, 10), (33, 0)] {
            sad16x3(&wide, &img, x0, y, &mut three);
            for (k, t) in three.iter().enumerate() {
                sad16(&wide, &img, x0, y + k as i32, &mut one);
                assert_eq!(*t, one, "x0 {x0} y {y} row {k}");
            }
        }
    }

    #[test]
    fn best_and_runner_up_match_a_full_scan() {
        let mut map = CostMap::default();
        let mut s = 7u64;
        for trial in 0..200 {
            let (cols, rows) = (1 + trial % 37, 1 + trial % 11);
            map.reset(-3, 5, cols, rows);
            let mut grid = vec![UNSET; cols * rows];
            for (k, c) in grid.iter_mut().enumerate() {
                s = s
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                // a few unset cells and many ties
                *c = if (s >> 60) == 0 {
                    UNSET
                } else {
                    ((s >> 40) % 50) as u16
                };
                map.set(k % cols, k / cols, *c);
            }
            let (i, &cost) = grid.iter().enumerate().min_by_key(|&(_, c)| *c).unwrap();
            let b = map.best();
            if cost == UNSET {
                assert!(b.is_none());
                continue;
            }
            let b = b.unwrap();
            let (bx, by) = ((i % cols) as i32, (i / cols) as i32);
            let mut ru = UNSET;
            for (k, &c) in grid.iter().enumerate() {
                let (x, y) = ((k % cols) as i32, (k / cols) as i32);
                if !((x - bx).abs() <= 1 && (y - by).abs() <= 1) {
                    ru = ru.min(c);
                }
            }
            assert_eq!((b.x, b.y, b.cost, b.runner_up), (bx - 3, by + 5, cost, ru));
        }
    }
}
