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

/// A frame's grey-level mean and standard deviation.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Exposure {
    pub mean: f64,
    pub sd: f64,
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

    /// Mean and standard deviation of the image's grey levels (not the border's), from
    /// every 4th row: plenty for a whole frame's, at a quarter of the reads.
    pub fn exposure(&self) -> Exposure {
        let (mut sum, mut sq, mut n) = (0u64, 0u64, 0usize);
        for y in (0..self.height as i32).step_by(4) {
            n += self.width;
            let o = self.index(0, y);
            for &v in &self.data[o..o + self.width] {
                sum += u64::from(v);
                sq += u64::from(v) * u64::from(v);
            }
        }
        let n = n.max(1) as f64;
        let mean = sum as f64 / n;
        Exposure {
            mean,
            sd: (sq as f64 / n - mean * mean).max(0.0).sqrt(),
        }
    }

    /// Maps the grey levels by the gain and offset that give the image `target`'s mean
    /// and standard deviation: the SAD matchers compare raw grey levels, and two cameras
    /// exposing on their own (or one camera's exposure step between frames) differ by
    /// about a gain and an offset over the whole frame (a right image 20 grey levels
    /// brighter lost 96 % of the stereo matches). The gain stays within [¼, 4] (a
    /// nearly flat frame is not blown up into its noise). Views of one exposure differ
    /// too, by what each sees (on the rendered replica by up to 4 % and 7 grey levels;
    /// matching those cost 4 % of the rows, the central half's statistics differ more):
    /// within 8 % and 8 grey levels the image is left as it is.
    /// `own` is the image's [`exposure`](Self::exposure).
    pub fn match_exposure(&mut self, own: Exposure, target: Exposure) {
        let gain = if own.sd >= 1.0 && target.sd >= 1.0 {
            (target.sd / own.sd).clamp(0.25, 4.0)
        } else {
            1.0
        };
        if (gain - 1.0).abs() < 0.08 && (target.mean - own.mean).abs() < 8.0 {
            return;
        }
        let lut: [u8; 256] = core::array::from_fn(|v| {
            ((v as f64 - own.mean) * gain + target.mean)
                .round()
                .clamp(0.0, 255.0) as u8
        });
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
