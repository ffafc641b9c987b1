//! The front end's own copy of a grey frame: a zero border of [`PAD`] pixels on every
//! side, so that a block of SAD candidates or a bilinear sample near the image edge reads
//! memory without per-pixel bounds logic. Candidates whose patch leaves the image are
//! discarded by the searches; the border only keeps their reads in bounds.

use crate::capture::FrameBuf;

/// Border width (px): ≥ the reach of a 16-candidate SAD block past its last valid centre
/// (15 + HALF) and of a bilinear sample (1).
pub const PAD: usize = 32;

/// Patch side of the SAD and sub-pixel matchers (the 11×11).
pub const PATCH: usize = 11;
pub const HALF: i32 = (PATCH / 2) as i32;
pub const PATCH_LEN: usize = PATCH * PATCH;
/// Nearest a usable patch centre comes to the image edge: the patch plus the one pixel
/// its gradients and bilinear samples reach.
pub const MARGIN: i32 = HALF + 1;

/// Blocks across and down over which a frame's exposure is measured.
pub const EXPOSURE_GRID: (usize, usize) = (4, 4);
pub const EXPOSURE_BLOCKS: usize = EXPOSURE_GRID.0 * EXPOSURE_GRID.1;

/// A frame's grey-level (mean, standard deviation) per block of [`EXPOSURE_GRID`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Exposure {
    pub blocks: [(f64, f64); EXPOSURE_BLOCKS],
}

impl Exposure {
    /// Of a frame not seen (no mapping to or from it).
    pub const NONE: Exposure = Exposure {
        blocks: [(0.0, 0.0); EXPOSURE_BLOCKS],
    };

    /// (gain, offset), v ↦ gain·v + offset, turning this exposure into `target`: medians
    /// over the blocks with texture in both (standard deviation ≥ 4) of the gain, then of
    /// the offset at that gain. A block flat or clipped in either view (sky, glare, a
    /// saturated half) says nothing of the exposure and takes no part: with every block
    /// voting on the offset, a saturated top half of the left image moved mid-grey by
    /// +126 and lost every match. None with fewer than 3 such blocks.
    fn mapping_to(&self, target: &Exposure) -> Option<(f64, f64)> {
        let mut gains = [0.0; EXPOSURE_BLOCKS];
        let mut used = [0; EXPOSURE_BLOCKS];
        let mut n = 0;
        for (i, (o, t)) in self.blocks.iter().zip(&target.blocks).enumerate() {
            if o.1 >= 4.0 && t.1 >= 4.0 {
                gains[n] = t.1 / o.1;
                used[n] = i;
                n += 1;
            }
        }
        if n < 3 {
            return None;
        }
        let gain = median(&mut gains[..n]).clamp(0.25, 4.0);
        let mut offsets = [0.0; EXPOSURE_BLOCKS];
        for (k, &i) in used[..n].iter().enumerate() {
            offsets[k] = target.blocks[i].0 - gain * self.blocks[i].0;
        }
        Some((gain, median(&mut offsets[..n])))
    }
}

/// The (upper) median, as the front end's other medians.
fn median(v: &mut [f64]) -> f64 {
    let mid = v.len() / 2;
    *v.select_nth_unstable_by(mid, f64::total_cmp).1
}

#[derive(Clone, Debug)]
pub struct Padded {
    pub width: usize,
    pub height: usize,
    pub stride: usize,
    pub data: Vec<u8>,
}

impl Padded {
    pub fn new(width: usize, height: usize) -> Padded {
        let stride = width + 2 * PAD;
        Padded {
            width,
            height,
            stride,
            data: vec![0; stride * (height + 2 * PAD)],
        }
    }

    /// Copies a frame of this size in (the border stays zero).
    pub fn load(&mut self, src: &FrameBuf) {
        let w = self.width;
        for (y, row) in src.data.chunks_exact(w).take(self.height).enumerate() {
            let o = self.index(0, y as i32);
            self.data[o..o + w].copy_from_slice(row);
        }
    }

    /// Grey-level mean and standard deviation of each of the image's [`EXPOSURE_BLOCKS`]
    /// (a grid), from every 4th row: plenty for an exposure, at a quarter of the reads.
    pub fn exposure(&self) -> Exposure {
        let (gx, gy) = EXPOSURE_GRID;
        let mut acc = [(0u64, 0u64, 0u64); EXPOSURE_BLOCKS];
        for y in (0..self.height).step_by(4) {
            let o = self.index(0, y as i32);
            let row = &self.data[o..o + self.width];
            let by = y * gy / self.height.max(1);
            for bx in 0..gx {
                let seg = &row[bx * self.width / gx..(bx + 1) * self.width / gx];
                let a = &mut acc[by * gx + bx];
                for &v in seg {
                    a.0 += u64::from(v);
                    a.1 += u64::from(v) * u64::from(v);
                }
                a.2 += seg.len() as u64;
            }
        }
        Exposure {
            blocks: acc.map(|(sum, sq, n)| {
                let n = n.max(1) as f64;
                let mean = sum as f64 / n;
                (mean, (sq as f64 / n - mean * mean).max(0.0).sqrt())
            }),
        }
    }

    /// Maps the grey levels by the gain and offset that turn exposure `own` (this
    /// image's, [`exposure`](Self::exposure)) into `target`: the SAD matchers compare raw
    /// grey levels, and two cameras exposing on their own (or one camera's exposure step
    /// between frames) differ by about a gain and an offset over the whole frame (a right
    /// image 20 grey levels brighter lost 96 % of the stereo matches). Gain and offset are
    /// medians over the blocks: what only one view has (glare, a dark corner, a saturated
    /// quarter) moves a few blocks, not the mapping (with the whole frame's mean and
    /// deviation, a right image with a saturated quarter lost every match). The gain stays
    /// within [¼, 4], and a mapping that moves mid-grey by under 8 levels with a gain within
    /// 8 % leaves the image as it is: views of one exposure differ by what each sees.
    pub fn match_exposure(&mut self, own: &Exposure, target: &Exposure) {
        let Some((gain, offset)) = own.mapping_to(target) else {
            return;
        };
        if (gain - 1.0).abs() < 0.08 && (gain * 128.0 + offset - 128.0).abs() < 8.0 {
            return;
        }
        let lut: [u8; 256] =
            core::array::from_fn(|v| (v as f64 * gain + offset).round().clamp(0.0, 255.0) as u8);
        for y in 0..self.height as i32 {
            let o = self.index(0, y);
            for v in &mut self.data[o..o + self.width] {
                *v = lut[usize::from(*v)];
            }
        }
    }

    /// Offset of image pixel (x, y); valid for −PAD ≤ x, y < size + PAD.
    #[inline]
    pub fn index(&self, x: i32, y: i32) -> usize {
        (y + PAD as i32) as usize * self.stride + (x + PAD as i32) as usize
    }

    #[inline]
    pub fn at(&self, x: i32, y: i32) -> u8 {
        self.data[self.index(x, y)]
    }

    /// Whether an 11×11 patch centred on (x, y), and the pixel around it, lie inside
    /// the image.
    #[inline]
    pub fn patch_inside(&self, x: i32, y: i32) -> bool {
        x >= MARGIN
            && y >= MARGIN
            && x < self.width as i32 - MARGIN
            && y < self.height as i32 - MARGIN
    }
}
