//! Procedural textures, box-filtered over a sample's footprint in texture space.
//!
//! Every pattern is made of axis-aligned rectangles on a (possibly row-shifted) grid, so
//! the fraction of a footprint box that a rectangle covers is exact: a step edge crosses
//! 50 % where the edge is, whatever the footprint's size, and sub-pixel positions in the
//! image mean something. Values are grey levels (0..255) before noise.

/// A filtered grey level and whether the footprint met a pattern edge (a partly covered
/// rectangle): only then can smaller footprints give a different mean.
pub type Shade = (f64, bool);

fn partial(c: f64) -> bool {
    c > 0.0 && c < 1.0
}

/// The box a sample covers in texture coordinates (m): centre and half-widths.
#[derive(Clone, Copy, Debug)]
pub struct Footprint {
    pub a: f64,
    pub b: f64,
    pub ha: f64,
    pub hb: f64,
}

/// splitmix64 of a seed and a few integers: the per-cell random values.
pub fn hash(seed: u64, i: i64, j: i64, salt: u64) -> u64 {
    let mut z = seed
        ^ (i as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
        ^ (j as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F)
        ^ salt.wrapping_mul(0x1656_67B1_9E37_79F9);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// A hash as a number in [0, 1).
pub fn unit(h: u64) -> f64 {
    (h >> 11) as f64 / (1u64 << 53) as f64
}

/// Fraction of [c − h, c + h] inside [x0, x1] (h > 0).
fn cover(c: f64, h: f64, x0: f64, x1: f64) -> f64 {
    ((c + h).min(x1) - (c - h).max(x0)).max(0.0) / (2.0 * h)
}

/// Fraction of [c − h, c + h] covered by the stripes [k·p + r0, k·p + r1], any h: the
/// difference of the stripes' cumulative length.
pub fn stripes(c: f64, h: f64, p: f64, r0: f64, r1: f64) -> f64 {
    let cum = |x: f64| {
        let k = (x / p).floor();
        k * (r1 - r0) + (x - k * p - r0).clamp(0.0, r1 - r0)
    };
    (cum(c + h) - cum(c - h)) / (2.0 * h)
}

/// Smallest half-width a footprint is given, so that a degenerate one stays a box.
const MIN_HALF: f64 = 1e-7;

/// Cells of size `pa × pb`, odd rows shifted by `shift · pa`, each holding the rectangle
/// `rect` = [a0, a1] × [b0, b1] (cell-relative) with a value drawn per cell.
#[derive(Clone, Copy, Debug)]
pub struct Tiles {
    pub pa: f64,
    pub pb: f64,
    pub shift: f64,
    pub rect: [f64; 4],
}

/// Most cells per axis a footprint is filtered over cell by cell; beyond, the caller
/// takes the pattern's mean (the cells are then far below a pixel).
const MAX_CELLS: i64 = 3;

impl Tiles {
    /// Σ coverage · value(i, j) and Σ coverage over the cells the footprint touches, or
    /// `None` when it spans more than [`MAX_CELLS`] cells on an axis.
    pub fn filter(&self, fp: &Footprint, value: impl Fn(i64, i64) -> f64) -> Option<(f64, f64)> {
        let (ha, hb) = (fp.ha.max(MIN_HALF), fp.hb.max(MIN_HALF));
        let j0 = ((fp.b - hb) / self.pb).floor() as i64;
        let j1 = ((fp.b + hb) / self.pb).floor() as i64;
        if j1 - j0 >= MAX_CELLS || (2.0 * ha) > MAX_CELLS as f64 * self.pa {
            return None;
        }
        let [a0, a1, b0, b1] = self.rect;
        let (mut sum, mut cov) = (0.0, 0.0);
        for j in j0..=j1 {
            let cb = cover(fp.b, hb, j as f64 * self.pb + b0, j as f64 * self.pb + b1);
            if cb == 0.0 {
                continue;
            }
            let off = if j.rem_euclid(2) == 1 {
                self.shift * self.pa
            } else {
                0.0
            };
            let i0 = ((fp.a - ha - off) / self.pa).floor() as i64;
            let i1 = ((fp.a + ha - off) / self.pa).floor() as i64;
            for i in i0..=i1 {
                let base = i as f64 * self.pa + off;
                let c = cb * cover(fp.a, ha, base + a0, base + a1);
                if c > 0.0 {
                    sum += c * value(i, j);
                    cov += c;
                }
            }
        }
        Some((sum, cov))
    }

    /// Fraction of a cell the rectangle covers.
    pub fn area(&self) -> f64 {
        let [a0, a1, b0, b1] = self.rect;
        (a1 - a0) * (b1 - b0) / (self.pa * self.pb)
    }
}

/// Smooth value noise (bilinear between lattice values with a smoothstep), in [−1, 1].
pub fn value_noise(seed: u64, a: f64, b: f64, scale: f64) -> f64 {
    let (x, y) = (a / scale, b / scale);
    let (i, j) = (x.floor(), y.floor());
    let s = |t: f64| t * t * (3.0 - 2.0 * t);
    let (fx, fy) = (s(x - i), s(y - j));
    let (i, j) = (i as i64, j as i64);
    let v = |di: i64, dj: i64| 2.0 * unit(hash(seed, i + di, j + dj, 7)) - 1.0;
    let top = v(0, 0) + fx * (v(1, 0) - v(0, 0));
    let bottom = v(0, 1) + fx * (v(1, 1) - v(0, 1));
    top + fy * (bottom - top)
}

/// A building front: bricks or plaster, a grid of framed windows, low-contrast noise.
#[derive(Clone, Debug)]
pub struct Facade {
    pub seed: u64,
    /// Plaster or brick grey level.
    pub base: f64,
    /// Brick grid (the rectangle is the brick, the rest mortar), if a brick front.
    pub bricks: Option<Tiles>,
    pub windows: Tiles,
    /// Frame width around each window's glass (m).
    pub frame: f64,
    pub frame_value: f64,
}

/// Mortar is this much darker than the bricks' mean.
const MORTAR_DARKER: f64 = 45.0;
/// Per-brick spread of grey levels (±).
const BRICK_SPREAD: f64 = 22.0;

impl Facade {
    pub fn shade(&self, fp: &Footprint) -> Shade {
        let w = &self.windows;
        let [a0, a1, b0, b1] = w.rect;
        let f = self.frame;
        let framed = Tiles {
            rect: [a0 - f, a1 + f, b0 - f, b1 + f],
            ..*w
        };
        let (cf, cg, sg) = match framed.filter(fp, |_, _| 1.0) {
            // most samples: plain wall, no window within the footprint
            Some((0.0, _)) => (0.0, 0.0, 0.0),
            Some((cf, _)) => match w.filter(fp, |i, j| self.glass(i, j)) {
                Some((sg, cg)) => (cf, cg, sg),
                None => (cf, w.area(), w.area() * 70.0),
            },
            None => (framed.area(), w.area(), w.area() * 70.0),
        };
        let (wall, wall_edge) = if cf < 1.0 {
            let (v, e) = self.wall(fp);
            (v + 6.0 * value_noise(self.seed, fp.a, fp.b, 0.45), e)
        } else {
            (0.0, false)
        };
        let edge = partial(cf) || partial(cg) || wall_edge;
        (wall * (1.0 - cf) + self.frame_value * (cf - cg) + sg, edge)
    }

    /// Grey level of the glass of window (i, j): mostly dark, some lit.
    pub fn glass(&self, i: i64, j: i64) -> f64 {
        let u = unit(hash(self.seed, i, j, 3));
        if u < 0.15 {
            200.0 + 40.0 * u
        } else {
            25.0 + 60.0 * u
        }
    }

    fn wall(&self, fp: &Footprint) -> Shade {
        let Some(t) = &self.bricks else {
            return (self.base, false);
        };
        let mortar = self.base - MORTAR_DARKER;
        let brick = |i: i64, j: i64| {
            self.base + BRICK_SPREAD * (2.0 * unit(hash(self.seed, i, j, 1)) - 1.0)
        };
        match t.filter(fp, brick) {
            Some((s, c)) => (mortar * (1.0 - c) + s, partial(c)),
            None => (mortar + t.area() * (self.base - mortar), false),
        }
    }
}

/// The street: paving stones in running bond with dark joints.
#[derive(Clone, Debug)]
pub struct Paving {
    pub seed: u64,
    pub stones: Tiles,
}

impl Paving {
    pub fn shade(&self, fp: &Footprint) -> Shade {
        const JOINT: f64 = 50.0;
        let stone = |i: i64, j: i64| 80.0 + 70.0 * unit(hash(self.seed, i, j, 2));
        let (v, edge) = match self.stones.filter(fp, stone) {
            Some((s, c)) => (JOINT * (1.0 - c) + s, partial(c)),
            None => (JOINT + self.stones.area() * 65.0, false),
        };
        (v + 5.0 * value_noise(self.seed, fp.a, fp.b, 0.3), edge)
    }
}

/// A pole: light and dark bands up its height (b), uniform around it.
pub fn pole_shade(seed: u64, fp: &Footprint) -> Shade {
    const PERIOD: f64 = 0.6;
    let dark = stripes(fp.b, fp.hb.max(MIN_HALF), PERIOD, 0.0, 0.3);
    (
        210.0 - 165.0 * dark + 4.0 * value_noise(seed, fp.a, fp.b, 0.2),
        partial(dark),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stripes_match_direct_integration() {
        for &(c, h) in &[(0.1, 0.05), (0.29, 0.02), (1.0, 0.7), (-0.4, 0.3)] {
            let n = 200_000;
            let inside = (0..n)
                .filter(|k| {
                    let x = c - h + 2.0 * h * (*k as f64 + 0.5) / n as f64;
                    (x / 0.6 - (x / 0.6).floor()) * 0.6 < 0.3
                })
                .count();
            let direct = inside as f64 / n as f64;
            assert!(
                (stripes(c, h, 0.6, 0.0, 0.3) - direct).abs() < 1e-4,
                "{c} {h}"
            );
        }
    }

    #[test]
    fn a_footprint_centred_on_an_edge_is_half_covered() {
        let t = Tiles {
            pa: 1.0,
            pb: 1.0,
            shift: 0.5,
            rect: [0.2, 0.8, 0.2, 0.8],
        };
        let fp = Footprint {
            a: 0.2,
            b: 0.5,
            ha: 0.01,
            hb: 0.01,
        };
        let (_, c) = t.filter(&fp, |_, _| 1.0).unwrap();
        assert!((c - 0.5).abs() < 1e-12);
        // odd rows are shifted by half a cell
        let fp = Footprint {
            b: 1.5,
            a: 0.7,
            ..fp
        };
        let (_, c) = t.filter(&fp, |_, _| 1.0).unwrap();
        assert!((c - 0.5).abs() < 1e-12);
    }
}
