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
