//! Sub-pixel refinement of an integer SAD match: Gauss–Newton on the 11×11 patch
//! (translation and an intensity offset), with the template's own gradients standing in
//! for the target's (the inverse-compositional approximation: the 3×3 normal matrix is
//! built once). A parabola through SAD costs locks onto integer positions by up to
//! ~0.1 px on smooth texture; this converges to a few hundredths.

use super::image::{HALF, PATCH, PATCH_LEN, Padded};

const MAX_ITER: usize = 6;
const DONE: f32 = 0.005;
/// A refinement that wanders farther than this from its integer start failed.
const MAX_SHIFT: f32 = 1.5;

/// The template and its gradients are stored in rows of [`W`] (the patch's 11 columns and
/// zeros), so that the per-column accumulators below fill whole vector registers.
const W: usize = 16;
const LEN: usize = PATCH * W;

/// The refinement's buffers, owned by a matcher: every call overwrites them whole, so
/// they are never zeroed (on the stack they were 5 KB of memset per refinement).
#[derive(Clone, Debug)]
pub struct Refiner {
    t: [f32; LEN],
    gx: [f32; LEN],
    gy: [f32; LEN],
    /// The 12 rows of `dst` a patch's bilinear samples span, as floats, and the integer
    /// position they were converted for (within one refinement: its steps mostly stay
    /// within the same pixel).
    rows: [[f32; W + 1]; PATCH + 1],
    rows_at: Option<(i32, i32)>,
}

impl Default for Refiner {
    fn default() -> Self {
        Refiner {
            t: [0.0; LEN],
            gx: [0.0; LEN],
            gy: [0.0; LEN],
            rows: [[0.0; W + 1]; PATCH + 1],
            rows_at: None,
        }
    }
}

impl Refiner {
    /// Sub-pixel position in `dst` of the patch centred on the integer pixel (tx, ty) of
    /// `src`, starting from the integer match (x, y). Both patches must be inside their
    /// images ([`Padded::patch_inside`]). `None` for a flat patch or one that does not
    /// converge near the start.
    pub fn refine(
        &mut self,
        src: &Padded,
        tx: i32,
        ty: i32,
        dst: &Padded,
        x: i32,
        y: i32,
    ) -> Option<[f64; 2]> {
        let (t, gx, gy) = (&mut self.t, &mut self.gx, &mut self.gy);
        // whole rows of W lanes (the padding lanes masked to 0) and per-column sums of the
        // normal matrix, so that both vectorise; the columns are summed after
        let mask: [f32; W] = std::array::from_fn(|c| if c < PATCH { 1.0 } else { 0.0 });
        let mut acc = [[0f32; W]; 5];
        for r in 0..PATCH {
            let o = src.index(tx - HALF - 1, ty - HALF + r as i32);
            let s = src.stride;
            let row: &[u8; W + 2] = src.data[o..o + W + 2].try_into().unwrap();
            let up: &[u8; W] = src.data[o - s + 1..o - s + 1 + W].try_into().unwrap();
            let down: &[u8; W] = src.data[o + s + 1..o + s + 1 + W].try_into().unwrap();
            let k = r * W;
            let (tt, ggx, ggy): (&mut [f32; W], &mut [f32; W], &mut [f32; W]) = (
                (&mut t[k..k + W]).try_into().unwrap(),
                (&mut gx[k..k + W]).try_into().unwrap(),
                (&mut gy[k..k + W]).try_into().unwrap(),
            );
            for c in 0..W {
                tt[c] = row[c + 1] as f32 * mask[c];
                ggx[c] = 0.5 * (row[c + 2] as f32 - row[c] as f32) * mask[c];
                ggy[c] = 0.5 * (down[c] as f32 - up[c] as f32) * mask[c];
                acc[0][c] += ggx[c] * ggx[c];
                acc[1][c] += ggx[c] * ggy[c];
                acc[2][c] += ggy[c] * ggy[c];
                acc[3][c] += ggx[c];
                acc[4][c] += ggy[c];
            }
        }
        let [sxx, sxy, syy, sx, sy] = acc.map(|a| a.iter().map(|&v| v as f64).sum::<f64>());
        // normal matrix of J = [gx, gy, −1]
        let h = [
            [sxx, sxy, -sx],
            [sxy, syy, -sy],
            [-sx, -sy, PATCH_LEN as f64],
        ];
        let hinv = inverse3(&h)?;
        let (mut px, mut py) = (x as f32, y as f32);
        self.rows_at = None; // another `dst`, perhaps
        for _ in 0..MAX_ITER {
            let b = self.residual_moments(dst, px, py)?;
            let mut d = [0f32; 3];
            for a in 0..3 {
                d[a] = -(hinv[a][0] * b[0] + hinv[a][1] * b[1] + hinv[a][2] * b[2]) as f32;
            }
            px += d[0];
            py += d[1];
            if !((px - x as f32).abs() <= MAX_SHIFT && (py - y as f32).abs() <= MAX_SHIFT) {
                return None;
            }
            if d[0].abs() < DONE && d[1].abs() < DONE {
                break;
            }
        }
        Some([px as f64, py as f64])
    }

    /// Jᵀe for e = I(x + p) − T over the patch, with J = [gx, gy, −1]; I bilinear in `dst`.
    /// Accumulated per column (no float reduction in the inner loop, so it vectorises), the
    /// padding column masked out.
    fn residual_moments(&mut self, dst: &Padded, px: f32, py: f32) -> Option<[f64; 3]> {
        let (fx, fy) = (px.floor(), py.floor());
        let (ax, ay) = (px - fx, py - fy);
        let (w00, w01, w10, w11) = (
            (1.0 - ax) * (1.0 - ay),
            ax * (1.0 - ay),
            (1.0 - ax) * ay,
            ax * ay,
        );
        let (ix, iy) = (fx as i32, fy as i32);
        if !dst.patch_inside(ix, iy) || !dst.patch_inside(ix + 1, iy + 1) {
            return None;
        }
        let mask: [f32; W] = std::array::from_fn(|c| if c < PATCH { 1.0 } else { 0.0 });
        // the 12 rows the samples span, converted once (each row serves two patch rows)
        if self.rows_at != Some((ix, iy)) {
            for (j, row) in self.rows.iter_mut().enumerate() {
                let o = dst.index(ix - HALF, iy - HALF + j as i32);
                let src: &[u8; W + 1] = dst.data[o..o + W + 1].try_into().unwrap();
                for c in 0..W + 1 {
                    row[c] = src[c] as f32;
                }
            }
            self.rows_at = Some((ix, iy));
        }
        let rows = &self.rows;
        let (mut b0, mut b1, mut b2) = ([0f32; W], [0f32; W], [0f32; W]);
        for r in 0..PATCH {
            let (r0, r1) = (&rows[r], &rows[r + 1]);
            let k = r * W;
            let (tt, ggx, ggy): (&[f32; W], &[f32; W], &[f32; W]) = (
                self.t[k..k + W].try_into().unwrap(),
                self.gx[k..k + W].try_into().unwrap(),
                self.gy[k..k + W].try_into().unwrap(),
            );
            for c in 0..W {
                let v = w00 * r0[c] + w01 * r0[c + 1] + w10 * r1[c] + w11 * r1[c + 1];
                let e = (v - tt[c]) * mask[c];
                b0[c] += ggx[c] * e;
                b1[c] += ggy[c] * e;
                b2[c] -= e;
            }
        }
        let sum = |b: &[f32; W]| b.iter().map(|&v| v as f64).sum::<f64>();
        Some([sum(&b0), sum(&b1), sum(&b2)])
    }
}

/// Inverse of a symmetric 3×3 matrix; `None` when it is (nearly) singular: a patch
/// without texture in some direction cannot be refined.
fn inverse3(m: &[[f64; 3]; 3]) -> Option<[[f64; 3]; 3]> {
    let c = |i: usize, j: usize| {
        let (i1, i2) = ((i + 1) % 3, (i + 2) % 3);
        let (j1, j2) = ((j + 1) % 3, (j + 2) % 3);
        m[i1][j1] * m[i2][j2] - m[i1][j2] * m[i2][j1]
    };
    let det = m[0][0] * c(0, 0) + m[0][1] * c(0, 1) + m[0][2] * c(0, 2);
    let scale = m[0][0] * m[1][1] * m[2][2];
    if !(det > 1e-9 * scale) || !det.is_finite() {
        return None;
    }
    let mut inv = [[0.0; 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            inv[i][j] = c(j, i) / det;
        }
    }
    Some(inv)
}
