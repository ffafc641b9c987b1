//! Harris & Stephens (1988) corners with 3×3 non-maximum suppression, bucketed over a
//! fixed grid so that every part of the image keeps its strongest corners (the image
//! edges and corners are where lens distortion is observable), each refined to sub-pixel
//! by Förstner's operator (the point that all gradients in a 7×7 window point away
//! from, exact for an ideal X- or L-junction).
//!
//! Written here rather than taken from a crate: imageproc has FAST but no Harris, and its
//! filters return freshly allocated images, while this detector must run in buffers
//! allocated once.

use crate::capture::FrameBuf;

/// Bucketing grid (cells across × down), whatever the image size.
pub const GRID_COLS: usize = 8;
pub const GRID_ROWS: usize = 6;
pub const CELLS: usize = GRID_COLS * GRID_ROWS;
/// Most corners a cell keeps.
pub const CELL_CAP: usize = 40;

/// Nearest a corner comes to the image edge: its 11×11 patch and the gradients around
/// it must lie inside the image.
const BORDER: usize = 6;
const FORSTNER_R: i32 = 3;

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HarrisConfig {
    /// k of R = det M − k (tr M)².
    pub k: f32,
    /// Smallest response kept, in (grey levels per pixel)⁴ of the smoothed structure
    /// tensor: ~100 is a corner of two 3-grey-level-per-pixel edges, far above the noise
    /// of an 8-bit camera.
    pub threshold: f32,
    /// Corners kept per grid cell (≤ [`CELL_CAP`]).
    pub per_cell: usize,
}

impl Default for HarrisConfig {
    fn default() -> Self {
        HarrisConfig {
            k: 0.04,
            threshold: 100.0,
            per_cell: 30,
        }
    }
}

/// A corner: sub-pixel position, the integer pixel of its response maximum, response.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Corner {
    pub x: f64,
    pub y: f64,
    pub ix: i32,
    pub iy: i32,
    pub score: f32,
}

/// Cell of pixel (x, y) in a `width`×`height` image.
pub fn cell_of(x: f64, y: f64, width: usize, height: usize) -> usize {
    let cx = ((x.max(0.0) * GRID_COLS as f64 / width as f64) as usize).min(GRID_COLS - 1);
    let cy = ((y.max(0.0) * GRID_ROWS as f64 / height as f64) as usize).min(GRID_ROWS - 1);
    cy * GRID_COLS + cx
}

pub struct Harris {
    width: usize,
    height: usize,
    /// 64 gx², 64 gy², 64 gx·gy of one row (integers), then of the last five rows
    /// smoothed along x.
    row: Vec<i32>,
    ring: Vec<f32>,
    /// The responses of the last three rows and their maxima over x ± 1: the 3×3
    /// maxima of the middle row, taken as its responses are ready, so that no pass
    /// over a whole-image buffer leaves the cache.
    resp: Vec<f32>,
    hmax: Vec<f32>,
    /// Grid column of each x and grid row of each y ([`cell_of`] at integer pixels).
    cell_x: Vec<u8>,
    cell_y: Vec<u8>,
    /// CELLS × CELL_CAP corners, each cell's sorted by decreasing score.
    cells: Vec<Corner>,
    counts: [usize; CELLS],
}

impl Harris {
    pub fn new(width: usize, height: usize) -> Harris {
        let empty = Corner {
            x: 0.0,
            y: 0.0,
            ix: 0,
            iy: 0,
            score: 0.0,
        };
        Harris {
            width,
            height,
            row: vec![0; 3 * width],
            ring: vec![0.0; 3 * 5 * width],
            resp: vec![0.0; 3 * width],
            hmax: vec![0.0; 3 * width],
            cell_x: (0..width)
                .map(|x| cell_of(x as f64, 0.0, width, height) as u8)
                .collect(),
            cell_y: (0..height)
                .map(|y| (cell_of(0.0, y as f64, width, height) / GRID_COLS) as u8)
                .collect(),
            cells: vec![empty; CELLS * CELL_CAP],
            counts: [0; CELLS],
        }
    }

    /// Detects the corners of `img` (which must be this detector's size); read them with
    /// [`Self::cell`].
    pub fn detect(&mut self, img: &FrameBuf, cfg: &HarrisConfig) {
        self.detect_integer(img, cfg);
        for cell in 0..CELLS {
            for i in 0..self.counts[cell] {
                let c = &mut self.cells[cell * CELL_CAP + i];
                let [x, y] = subpixel(img, c);
                c.x = x;
                c.y = y;
            }
        }
    }

    /// [`Self::detect`] without the sub-pixel refinement: every corner's x, y are its
    /// integer pixel; refine the ones used with [`subpixel`]. (Förstner's windows were
    /// half the detector's time, for the ~2000 corners kept of which a frame starts ~40
    /// tracks.)
    pub fn detect_integer(&mut self, img: &FrameBuf, cfg: &HarrisConfig) {
        self.detect_integer_in(img, cfg, &[true; CELLS]);
    }

    /// [`Self::detect_integer`] in the `open` cells only; the others get no corners. A
    /// cell's corners depend on the pixels within 4 px of it only (gradients 1, smoothing
    /// 2, suppression 1), so each run of open cells along a grid row is computed over its
    /// rectangle and that margin, giving the corners the whole image would give it.
    /// (Tracking keeps most cells at their quota: a frame of the bench opens a third.)
    pub fn detect_integer_in(&mut self, img: &FrameBuf, cfg: &HarrisConfig, open: &[bool; CELLS]) {
        debug_assert_eq!(img.data.len(), self.width * self.height);
        self.counts = [0; CELLS];
        let (w, h) = (self.width, self.height);
        if w < 2 * BORDER + 1 || h < 2 * BORDER + 1 {
            return;
        }
        let first = |cells: &[u8], c: usize| cells.iter().position(|&v| v as usize >= c);
        for gy in 0..GRID_ROWS {
            let y0 = first(&self.cell_y, gy).unwrap_or(h).max(BORDER);
            let y1 = first(&self.cell_y, gy + 1).unwrap_or(h).min(h - BORDER);
            let mut gx = 0;
            while gx < GRID_COLS {
                if !open[gy * GRID_COLS + gx] {
                    gx += 1;
                    continue;
                }
                let run = gx;
                while gx < GRID_COLS && open[gy * GRID_COLS + gx] {
                    gx += 1;
                }
                let x0 = first(&self.cell_x, run).unwrap_or(w).max(BORDER);
                let x1 = first(&self.cell_x, gx).unwrap_or(w).min(w - BORDER);
                if x0 < x1 && y0 < y1 {
                    self.response(&img.data, cfg, (x0, x1), (y0, y1));
                }
            }
        }
    }

    /// The corners of the pixels x0..x1 × y0..y1 (inside the border) from R = det M −
    /// k (tr M)² of the structure tensor M: Sobel gradients (÷8: grey levels per pixel),
    /// their products smoothed by [1 4 6 4 1]/16 along x then y. Up to the x smoothing
    /// every value is an integer / 1024 below 2²⁴ / 1024, exact in f32, so that part runs
    /// in integers (no conversion per input pixel) and gives the floats a float pass
    /// would; the y smoothing rounds, in f32. One pass down the rectangle: each row's
    /// products are smoothed along x into a ring of five rows, from which the response of
    /// the row two above is smoothed along y, so the working set stays in cache; the row
    /// above that one then has the responses around it and its corners are taken
    /// ([`Self::maxima`]). Each stage is computed over the columns the next one reads
    /// (suppression x0 − 1.., responses and x smoothing the same, products x0 − 3..).
    fn response(
        &mut self,
        img: &[u8],
        cfg: &HarrisConfig,
        (x0, x1): (usize, usize),
        (y0, y1): (usize, usize),
    ) {
        const K: [f32; 5] = [1.0 / 16.0, 4.0 / 16.0, 6.0 / 16.0, 4.0 / 16.0, 1.0 / 16.0];
        let w = self.width;
        let k = cfg.k;
        for y in y0 - 3..y1 + 3 {
            sobel_products(img, w, y, (x0 - 3, x1 + 3), &mut self.row);
            let slot = y % 5;
            // x smoothing over x0 − 1..x1 + 1
            let (a, n) = (x0 - 1, x1 - x0 + 2);
            for ch in 0..3 {
                let src = &self.row[ch * w + a - 2..ch * w + a + n + 2];
                let s: [&[i32]; 5] = std::array::from_fn(|i| &src[i..i + n]);
                let o = (ch * 5 + slot) * w + a;
                let d = &mut self.ring[o..o + n];
                for i in 0..n {
                    let m = s[0][i] + 4 * s[1][i] + 6 * s[2][i] + 4 * s[3][i] + s[4][i];
                    d[i] = m as f32 * (1.0 / 1024.0);
                }
            }
            if y < y0 + 1 {
                continue;
            }
            let c = y - 2;
            let ring = &self.ring;
            // every slice cut to the same range first, so the loop has no bounds checks
            // and vectorises
            let rows = |ch: usize| -> [&[f32]; 5] {
                std::array::from_fn(|i| {
                    let o = (ch * 5 + (c + i - 2) % 5) * w + a;
                    &ring[o..o + n]
                })
            };
            let (sa, sb, sm) = (rows(0), rows(1), rows(2));
            let resp = &mut self.resp[(c % 3) * w..(c % 3 + 1) * w];
            let out = &mut resp[a..a + n];
            for i in 0..n {
                let v = |r: &[&[f32]; 5]| {
                    K[0] * r[0][i]
                        + K[1] * r[1][i]
                        + K[2] * r[2][i]
                        + K[3] * r[3][i]
                        + K[4] * r[4][i]
                };
                let (xx, yy, xy) = (v(&sa), v(&sb), v(&sm));
                let tr = xx + yy;
                out[i] = xx * yy - xy * xy - k * tr * tr;
            }
            // x ± 1 maxima over x0..x1
            let n = x1 - x0;
            let (l, mid, r) = (
                &resp[x0 - 1..x0 - 1 + n],
                &resp[x0..x0 + n],
                &resp[x0 + 1..x0 + 1 + n],
            );
            let hm = &mut self.hmax[(c % 3) * w + x0..(c % 3) * w + x0 + n];
            for i in 0..n {
                hm[i] = max(max(l[i], mid[i]), r[i]);
            }
            if c > y0 {
                self.maxima(c - 1, (x0, x1), cfg);
            }
        }
    }

    /// Takes the corners of row y, x0..x1 (3×3 maxima above the threshold, as the ring
    /// holds the responses and x ± 1 maxima of rows y − 1..=y + 1): 16 pixels compared
    /// at once into a bit mask, whose set bits (few) are visited.
    fn maxima(&mut self, y: usize, (x0, x1): (usize, usize), cfg: &HarrisConfig) {
        const RUN: usize = 16;
        let w = self.width;
        let cap = cfg.per_cell.min(CELL_CAP);
        if cap == 0 {
            return; // no corners wanted (and `insert` needs room for one)
        }
        let row = |r: usize| (r % 3) * w;
        let (o, om, op) = (row(y), row(y - 1), row(y + 1));
        let mut x = x0;
        while x < x1 {
            let n = RUN.min(x1 - x);
            let mut bits = 0u32;
            if n == RUN {
                let s: &[f32; RUN] = self.resp[o + x..o + x + RUN].try_into().unwrap();
                let a: &[f32; RUN] = self.hmax[om + x..om + x + RUN].try_into().unwrap();
                let b: &[f32; RUN] = self.hmax[o + x..o + x + RUN].try_into().unwrap();
                let c: &[f32; RUN] = self.hmax[op + x..op + x + RUN].try_into().unwrap();
                for i in 0..RUN {
                    let m = max(max(a[i], b[i]), c[i]);
                    bits |= (((s[i] > cfg.threshold) & (s[i] >= m)) as u32) << i;
                }
            } else {
                for i in 0..n {
                    let j = x + i;
                    let m = max(max(self.hmax[om + j], self.hmax[o + j]), self.hmax[op + j]);
                    let s = self.resp[o + j];
                    bits |= (((s > cfg.threshold) & (s >= m)) as u32) << i;
                }
            }
            while bits != 0 {
                let i = bits.trailing_zeros() as usize;
                bits &= bits - 1;
                self.insert(x + i, y, self.resp[o + x + i], cap);
            }
            x += n;
        }
    }

    /// The corners of one cell (row-major cell index), strongest first.
    pub fn cell(&self, cell: usize) -> &[Corner] {
        &self.cells[cell * CELL_CAP..cell * CELL_CAP + self.counts[cell]]
    }

    fn insert(&mut self, x: usize, y: usize, s: f32, cap: usize) {
        let cell = self.cell_y[y] as usize * GRID_COLS + self.cell_x[x] as usize;
        let list = &mut self.cells[cell * CELL_CAP..cell * CELL_CAP + cap];
        let n = self.counts[cell];
        if n == cap && list[cap - 1].score >= s {
            return;
        }
        let mut i = n.min(cap - 1);
        while i > 0 && list[i - 1].score < s {
            list[i] = list[i - 1];
            i -= 1;
        }
        list[i] = Corner {
            x: x as f64,
            y: y as f64,
            ix: x as i32,
            iy: y as i32,
            score: s,
        };
        self.counts[cell] = (n + 1).min(cap);
    }
}

/// The larger of two responses (never NaN): one `maxps`, where `f32::max` adds NaN
/// handling to every lane.
#[inline]
fn max(a: f32, b: f32) -> f32 {
    if a > b { a } else { b }
}

/// The sub-pixel position (Förstner) of a corner of `img` found by [`Harris`].
pub fn subpixel(img: &FrameBuf, c: &Corner) -> [f64; 2] {
    let (x, y) = forstner(
        &img.data,
        img.width as usize,
        img.height as usize,
        c.ix,
        c.iy,
    );
    [x, y]
}

/// 64 gx², 64 gy², 64 gx·gy of row y, pixels x0..x1 (gx, gy: Sobel ÷ 8) into `out` (three
/// rows of w, at the pixels' own x; 0 < x0, x1 < w).
fn sobel_products(img: &[u8], w: usize, y: usize, (x0, x1): (usize, usize), out: &mut [i32]) {
    let n = x1 - x0;
    let row = |r: usize, dx: usize| &img[r * w + x0 - 1 + dx..r * w + x0 - 1 + dx + n];
    let (a0, a1, a2) = (row(y - 1, 0), row(y - 1, 1), row(y - 1, 2));
    let (b0, b2) = (row(y, 0), row(y, 2));
    let (c0, c1, c2) = (row(y + 1, 0), row(y + 1, 1), row(y + 1, 2));
    let (xx, rest) = out.split_at_mut(w);
    let (yy, xy) = rest.split_at_mut(w);
    let (xx, yy, xy) = (&mut xx[x0..x1], &mut yy[x0..x1], &mut xy[x0..x1]);
    for i in 0..n {
        let f = |r: &[u8]| r[i] as i32;
        let gx = f(a2) + 2 * f(b2) + f(c2) - f(a0) - 2 * f(b0) - f(c0);
        let gy = f(c0) + 2 * f(c1) + f(c2) - f(a0) - 2 * f(a1) - f(a2);
        xx[i] = gx * gx;
        yy[i] = gy * gy;
        xy[i] = gx * gy;
    }
}

/// Förstner's sub-pixel corner: q minimising Σ (g_i · (q − p_i))² over a 7×7 window of
/// central-difference gradients g_i, re-centred on q while q leaves the window's central
/// pixel (the response maximum can sit a pixel off the junction). Falls back to the
/// integer pixel when a window is degenerate or q wanders off.
fn forstner(img: &[u8], w: usize, h: usize, cx: i32, cy: i32) -> (f64, f64) {
    let (mut px, mut py) = (cx, cy);
    for _ in 0..3 {
        let Some((qx, qy)) = forstner_window(img, w, h, px, py) else {
            break;
        };
        if (qx - cx as f64).abs() > 2.0 || (qy - cy as f64).abs() > 2.0 {
            break;
        }
        // a corner half-way between pixels is central enough for either window
        if (qx - px as f64).abs() <= 0.6 && (qy - py as f64).abs() <= 0.6 {
            return (qx, qy);
        }
        (px, py) = (qx.round() as i32, qy.round() as i32);
    }
    (cx as f64, cy as f64)
}

fn forstner_window(img: &[u8], w: usize, h: usize, cx: i32, cy: i32) -> Option<(f64, f64)> {
    let r = FORSTNER_R;
    if cx - r < 1 || cy - r < 1 || cx + r + 1 >= w as i32 || cy + r + 1 >= h as i32 {
        return None;
    }
    // twice the central differences, in integers (no conversion per pixel): the sums of
    // the halves are these / 4, exactly (every term and partial sum is a small multiple
    // of 1/4), so the result is the one a float loop gives
    const N: usize = 2 * FORSTNER_R as usize + 1;
    let row = |y: i32| -> &[u8; N + 2] {
        let o = y as usize * w + (cx - r - 1) as usize;
        img[o..o + N + 2].try_into().unwrap()
    };
    let (mut a, mut b, mut c, mut bx, mut by) = (0i32, 0i32, 0i32, 0i32, 0i32);
    for y in cy - r..=cy + r {
        let (up, mid, down) = (row(y - 1), row(y), row(y + 1));
        let dy = y - cy;
        for i in 0..N {
            let gx = mid[i + 2] as i32 - mid[i] as i32;
            let gy = down[i + 1] as i32 - up[i + 1] as i32;
            let dx = i as i32 - r;
            a += gx * gx;
            b += gx * gy;
            c += gy * gy;
            bx += gx * gx * dx + gx * gy * dy;
            by += gx * gy * dx + gy * gy * dy;
        }
    }
    let [a, b, c, bx, by] = [a, b, c, bx, by].map(|v| v as f64 * 0.25);
    let det = a * c - b * b;
    if !(det > 1e-6 * (a + c) * (a + c)) {
        return None;
    }
    let (qx, qy) = ((c * bx - b * by) / det, (a * by - b * bx) / det);
    Some((cx as f64 + qx, cy as f64 + qy))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The detector written plainly: whole-image buffers, a 3×3 maximum per pixel, each
    /// cell's candidates stably sorted by decreasing score.
    fn reference(img: &FrameBuf, cfg: &HarrisConfig) -> Vec<Vec<(i32, i32, f32)>> {
        const K: [f32; 5] = [1.0 / 16.0, 4.0 / 16.0, 6.0 / 16.0, 4.0 / 16.0, 1.0 / 16.0];
        let (w, h) = (img.width as usize, img.height as usize);
        let px = |x: usize, y: usize| img.data[y * w + x] as f32;
        let mut prod = vec![[0f32; 3]; w * h];
        for y in 1..h - 1 {
            for x in 1..w - 1 {
                let gx = (px(x + 1, y - 1) + 2.0 * px(x + 1, y) + px(x + 1, y + 1)
                    - px(x - 1, y - 1)
                    - 2.0 * px(x - 1, y)
                    - px(x - 1, y + 1))
                    * 0.125;
                let gy = (px(x - 1, y + 1) + 2.0 * px(x, y + 1) + px(x + 1, y + 1)
                    - px(x - 1, y - 1)
                    - 2.0 * px(x, y - 1)
                    - px(x + 1, y - 1))
                    * 0.125;
                prod[y * w + x] = [gx * gx, gy * gy, gx * gy];
            }
        }
        let mut sx = vec![[0f32; 3]; w * h];
        for y in 1..h - 1 {
            for x in 2..w - 2 {
                for ch in 0..3 {
                    sx[y * w + x][ch] = (0..5).fold(0.0, |a, i| {
                        let v = K[i] * prod[y * w + x + i - 2][ch];
                        if i == 0 { v } else { a + v }
                    });
                }
            }
        }
        let mut resp = vec![0f32; w * h];
        for y in 3..h - 3 {
            for x in 3..w - 3 {
                let v = |ch: usize| {
                    (0..5).fold(0.0, |a, i| {
                        let v = K[i] * sx[(y + i - 2) * w + x][ch];
                        if i == 0 { v } else { a + v }
                    })
                };
                let (xx, yy, xy) = (v(0), v(1), v(2));
                let tr = xx + yy;
                resp[y * w + x] = xx * yy - xy * xy - cfg.k * tr * tr;
            }
        }
        let mut cells = vec![Vec::new(); CELLS];
        for y in BORDER..h - BORDER {
            for x in BORDER..w - BORDER {
                let s = resp[y * w + x];
                let mut m = f32::MIN;
                for dy in 0..3 {
                    for dx in 0..3 {
                        m = m.max(resp[(y + dy - 1) * w + x + dx - 1]);
                    }
                }
                if s > cfg.threshold && s >= m {
                    cells[cell_of(x as f64, y as f64, w, h)].push((x as i32, y as i32, s));
                }
            }
        }
        for c in cells.iter_mut() {
            c.sort_by(|a, b| b.2.total_cmp(&a.2));
            c.truncate(cfg.per_cell.min(CELL_CAP));
        }
        cells
    }

    #[test]
    fn detect_integer_equals_the_plain_detector_in_any_cells() {
        for (w, h, seed, blur) in [(97, 71, 1u64, 0), (160, 120, 2, 1), (128, 96, 3, 2)] {
            let mut img = FrameBuf::new(w, h);
            let mut s = seed;
            let noise: Vec<u8> = (0..w * h)
                .map(|_| {
                    s = s
                        .wrapping_mul(6364136223846793005)
                        .wrapping_add(1442695040888963407);
                    (s >> 56) as u8
                })
                .collect();
            // box blur: fewer, stronger corners besides pure noise
            let (wu, hu) = (w as usize, h as usize);
            for y in 0..hu {
                for x in 0..wu {
                    let (mut sum, mut n) = (0u32, 0u32);
                    for yy in y.saturating_sub(blur)..(y + blur + 1).min(hu) {
                        for xx in x.saturating_sub(blur)..(x + blur + 1).min(wu) {
                            sum += noise[yy * wu + xx] as u32;
                            n += 1;
                        }
                    }
                    img.data[y * wu + x] = (sum / n) as u8;
                }
            }
            let cfg = HarrisConfig {
                per_cell: 40,
                ..HarrisConfig::default()
            };
            let want = reference(&img, &cfg);
            let mut harris = Harris::new(wu, hu);
            // all cells, then scattered subsets (runs of one and several cells, the
            // image edges) of which the closed cells must get nothing
            for pattern in [u64::MAX, 0x5a5a_3c3c_0f0f, 0xf0f0_0101_8181, 1 | 1 << 47] {
                let open: [bool; CELLS] = std::array::from_fn(|c| pattern >> c & 1 == 1);
                harris.detect_integer_in(&img, &cfg, &open);
                let mut total = 0;
                for (cell, want) in want.iter().enumerate() {
                    let got: Vec<_> = harris
                        .cell(cell)
                        .iter()
                        .map(|c| (c.ix, c.iy, c.score))
                        .collect();
                    let want = if open[cell] { &want[..] } else { &[] };
                    assert_eq!(got, want, "{w}×{h} cell {cell} pattern {pattern:x}");
                    total += got.len();
                }
                assert!(
                    pattern != u64::MAX || total > 50,
                    "{w}×{h}: {total} corners"
                );
            }
        }
    }
}
