//! The world of the image simulation, in n (NED, metres): a street along the simulated
//! route with building fronts on both sides, a paved road plane and poles at the kerbs.
//!
//! Everything but the road is vertical, so a ray is cast in the horizontal plane (2-D
//! segment and circle tests) and its height checked at the hit. [`Caster`] sorts one
//! viewpoint's primitives into azimuth buckets ordered by distance, so a ray tests the
//! one or two primitives that can be nearest and stops.

use super::texture::{Facade, Footprint, Paving, Shade, Tiles, pole_shade};
use crate::sim::{T0, Trajectory};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

/// The road plane's z in n (m, down): 1.6–3.6 m below the camera centres of the route,
/// whose heights stay within about ±1.2 m of the first fix.
pub const ROAD_Z: f64 = 2.8;
/// Fronts stand this far from the route's centreline (plus a set-back per building).
/// Below the 8 m corner radius, so the offset curves of the corners do not fold.
pub const HALF_STREET: f64 = 6.0;
const SETBACK_MAX: f64 = 1.2;
/// Poles stand this far from the centreline.
const KERB: f64 = 5.2;
/// The street starts this long before epoch 0 (s) and ends this far past the last
/// epoch's position (m): farther than a camera sees down a street.
const BEHIND_S: f64 = 5.0;
const AHEAD_M: f64 = 90.0;
/// Centreline sampling step (s, ≈ 0.13 m) and the chord tolerance of the fronts (m).
const DT: f64 = 0.01;
const CHORD_TOL: f64 = 0.002;
/// Primitives farther than this from a viewpoint are not considered (m).
const RANGE_MAX: f64 = 200.0;

/// A vertical wall from the road up to `top`: the segment a → a + q, texture coordinate
/// `u0` at a.
#[derive(Clone, Debug)]
pub struct Wall {
    pub a: [f64; 2],
    pub q: [f64; 2],
    pub len: f64,
    pub u0: f64,
    pub top: f64,
    pub facade: u32,
}

#[derive(Clone, Debug)]
pub struct Pole {
    pub c: [f64; 2],
    pub r: f64,
    pub top: f64,
    pub seed: u64,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Surface {
    Road,
    Wall(u32),
    Pole(u32),
}

impl Surface {
    /// 1 for the road, then walls, then poles (0 is left for the sky).
    pub fn code(self) -> u32 {
        match self {
            Surface::Road => 1,
            Surface::Wall(i) => 2 + 2 * i,
            Surface::Pole(i) => 3 + 2 * i,
        }
    }
}

/// A ray's nearest hit: P = O + t·d.
#[derive(Clone, Copy, Debug)]
pub struct Hit {
    pub t: f64,
    pub point: [f64; 3],
    pub surface: Surface,
}

#[derive(Clone, Debug)]
pub struct Scene {
    pub walls: Vec<Wall>,
    pub poles: Vec<Pole>,
    pub facades: Vec<Facade>,
    pub road: Paving,
}

fn cross(a: [f64; 2], b: [f64; 2]) -> f64 {
    a[0] * b[1] - a[1] * b[0]
}

fn dist(a: [f64; 2], b: [f64; 2]) -> f64 {
    let (x, y) = (a[0] - b[0], a[1] - b[1]);
    (x * x + y * y).sqrt()
}

impl Wall {
    fn new(a: [f64; 2], b: [f64; 2], u0: f64, top: f64, facade: u32) -> Wall {
        let q = [b[0] - a[0], b[1] - a[1]];
        Wall {
            a,
            q,
            len: q[0].hypot(q[1]),
            u0,
            top,
            facade,
        }
    }

    fn dir(&self) -> [f64; 2] {
        [self.q[0] / self.len, self.q[1] / self.len]
    }

    /// Horizontal distance s along the unit direction e from o, if the ray crosses.
    fn hit(&self, o: [f64; 2], e: [f64; 2]) -> Option<f64> {
        let den = cross(e, self.q);
        if den.abs() < 1e-15 {
            return None;
        }
        let r = [self.a[0] - o[0], self.a[1] - o[1]];
        let s = cross(r, self.q) / den;
        let w = cross(r, e) / den;
        // a hair of overlap so a ray through a shared end point cannot slip between
        (s > 1e-9 && (-1e-9..=1.0 + 1e-9).contains(&w)).then_some(s)
    }

    /// Least distance from o of the part of the wall within bucket b's wedge, if both
    /// wedge edges cross the wall's line.
    fn wedge_dist(&self, o: [f64; 2], b: usize) -> Option<f64> {
        let r = [self.a[0] - o[0], self.a[1] - o[1]];
        let at = |k: usize| {
            let e = direction(k as f64 * 4.0 / BUCKETS as f64);
            let den = cross(e, self.q);
            (den.abs() > 1e-12).then(|| cross(r, e) / den)
        };
        let (w0, w1) = (at(b)?, at(b + 1)?);
        let (lo, hi) = (w0.min(w1).clamp(0.0, 1.0), w0.max(w1).clamp(0.0, 1.0));
        let w = ((-r[0] * self.q[0] - r[1] * self.q[1]) / (self.len * self.len)).clamp(lo, hi);
        Some(dist(
            o,
            [self.a[0] + w * self.q[0], self.a[1] + w * self.q[1]],
        ))
    }

    fn min_dist(&self, o: [f64; 2]) -> f64 {
        let r = [o[0] - self.a[0], o[1] - self.a[1]];
        let w = ((r[0] * self.q[0] + r[1] * self.q[1]) / (self.len * self.len)).clamp(0.0, 1.0);
        dist(o, [self.a[0] + w * self.q[0], self.a[1] + w * self.q[1]])
    }
}

impl Pole {
    fn hit(&self, o: [f64; 2], e: [f64; 2]) -> Option<f64> {
        let m = [o[0] - self.c[0], o[1] - self.c[1]];
        let b = e[0] * m[0] + e[1] * m[1];
        let disc = b * b - (m[0] * m[0] + m[1] * m[1] - self.r * self.r);
        let s = -b - disc.max(-1.0).sqrt();
        (disc >= 0.0 && s > 1e-9).then_some(s)
    }
}

// ---------------------------------------------------------------- building the street

/// The route's centreline: (north, east) and heading, from 5 s before epoch 0 to
/// [`AHEAD_M`] past `last` (the last epoch's body position).
fn centreline(traj: &Trajectory, last: [f64; 2]) -> Vec<([f64; 2], f64)> {
    let mut out: Vec<([f64; 2], f64)> = Vec::new();
    let (mut len, mut reached) = (0.0, None);
    let mut t = T0 - BEHIND_S;
    // the last position lies on the path; the cap only guards against a broken truth
    while t < T0 + 3600.0 {
        let (_, x) = traj.body(t);
        let p = [x.x, x.y];
        if let Some((q, _)) = out.last() {
            len += dist(p, *q);
        }
        out.push((p, traj.euler(t).2));
        if reached.is_none() && dist(p, last) < 0.5 {
            reached = Some(len);
        }
        if reached.is_some_and(|r| len - r > AHEAD_M) {
            break;
        }
        t += DT;
    }
    out
}

/// The point `d` to the right of a centreline sample (negative: left).
fn offset((p, psi): ([f64; 2], f64), d: f64) -> [f64; 2] {
    [p[0] - d * psi.sin(), p[1] + d * psi.cos()]
}

fn line_dist(p: [f64; 2], a: [f64; 2], b: [f64; 2]) -> f64 {
    let q = [b[0] - a[0], b[1] - a[1]];
    cross(q, [p[0] - a[0], p[1] - a[1]]).abs() / q[0].hypot(q[1]).max(1e-12)
}

/// Indices of a polyline's vertices kept so every dropped point is within `tol` of its
/// chord (greedy).
fn simplify(p: &[[f64; 2]], tol: f64) -> Vec<usize> {
    let mut keep = vec![0];
    let mut i = 0;
    while i + 1 < p.len() {
        let mut j = i + 1;
        while j + 1 < p.len() && (i + 1..=j).all(|k| line_dist(p[k], p[i], p[j + 1]) <= tol) {
            j += 1;
        }
        keep.push(j);
        i = j;
    }
    keep
}

fn random_facade(rng: &mut StdRng) -> Facade {
    let base = rng.gen_range(125.0..195.0);
    let bricks = rng.gen_bool(0.6).then(|| {
        let (pa, pb, m) = (
            rng.gen_range(0.22..0.30),
            rng.gen_range(0.075..0.095),
            0.014,
        );
        Tiles {
            pa,
            pb,
            shift: 0.5,
            rect: [m / 2.0, pa - m / 2.0, m / 2.0, pb - m / 2.0],
        }
    });
    let (pa, pb) = (rng.gen_range(2.4..3.6), rng.gen_range(3.0..3.6));
    let frame_value = if rng.gen_bool(0.7) {
        rng.gen_range(200.0..240.0)
    } else {
        rng.gen_range(30.0..55.0)
    };
    Facade {
        seed: rng.r#gen(),
        base,
        bricks,
        windows: Tiles {
            pa,
            pb,
            shift: 0.0,
            rect: [0.22 * pa, 0.78 * pa, 0.25 * pb, 0.82 * pb],
        },
        frame: rng.gen_range(0.07..0.12),
        frame_value,
    }
}

impl Scene {
    /// The street along `traj` up to past `last` (the last epoch's body position in n),
    /// laid out and textured from `seed`.
    pub fn along_route(traj: &Trajectory, last: [f64; 2], seed: u64) -> Scene {
        let mut rng = StdRng::seed_from_u64(seed ^ 0x05EE_D0F5_CE7E);
        let cl = centreline(traj, last);
        let mut s = vec![0.0];
        for w in cl.windows(2) {
            s.push(s.last().unwrap() + dist(w[0].0, w[1].0));
        }
        let mut scene = Scene {
            walls: Vec::new(),
            poles: Vec::new(),
            facades: Vec::new(),
            road: Paving {
                seed: rng.r#gen(),
                stones: Tiles {
                    pa: 0.9,
                    pb: 0.6,
                    shift: 0.5,
                    rect: [0.02, 0.88, 0.02, 0.58],
                },
            },
        };
        for side in [-1.0, 1.0] {
            scene.fronts(&cl, &s, side, &mut rng);
            scene.kerb(&cl, &s, side, &mut rng);
        }
        scene
    }

    /// Building lots along one side: each a front at its own set-back, height and
    /// texture, joined to the previous one by the side wall of the nearer building.
    fn fronts(&mut self, cl: &[([f64; 2], f64)], s: &[f64], side: f64, rng: &mut StdRng) {
        let mut prev: Option<([f64; 2], f64, u32, f64)> = None;
        let mut i = 0;
        while i + 1 < cl.len() {
            let lot = rng.gen_range(5.0..14.0);
            let setback = rng.gen_range(0.0..SETBACK_MAX);
            let top = ROAD_Z - rng.gen_range(9.0..24.0);
            let mut j = i;
            while j + 1 < cl.len() && s[j] - s[i] < lot {
                j += 1;
            }
            let pts: Vec<[f64; 2]> = (i..=j)
                .map(|k| offset(cl[k], side * (HALF_STREET + setback)))
                .collect();
            let id = self.facades.len() as u32;
            self.facades.push(random_facade(rng));
            if let Some((end, sb, pid, ptop)) = prev {
                let (f, t) = if sb < setback { (pid, ptop) } else { (id, top) };
                if dist(end, pts[0]) > 1e-6 {
                    self.walls.push(Wall::new(end, pts[0], 0.0, t, f));
                }
            }
            let keep = simplify(&pts, CHORD_TOL);
            let mut u = 0.0;
            for w in keep.windows(2) {
                let wall = Wall::new(pts[w[0]], pts[w[1]], u, top, id);
                u += wall.len;
                self.walls.push(wall);
            }
            prev = Some((pts[pts.len() - 1], setback, id, top));
            i = j;
        }
    }

    fn kerb(&mut self, cl: &[([f64; 2], f64)], s: &[f64], side: f64, rng: &mut StdRng) {
        let mut at = rng.gen_range(3.0..10.0);
        let mut k = 0;
        while let Some(step) = s[k..].iter().position(|&x| x >= at) {
            k += step;
            self.poles.push(Pole {
                c: offset(cl[k], side * KERB),
                r: rng.gen_range(0.08..0.15),
                top: ROAD_Z - rng.gen_range(4.5..7.0),
                seed: rng.r#gen(),
            });
            at += rng.gen_range(8.0..16.0);
        }
    }

    /// Grey level of a hit seen along d, filtered over the footprint that the offsets
    /// `du`, `dv` of the ray (half a sample each way) sweep on the surface.
    pub fn shade(&self, hit: &Hit, d: &[f64; 3], du: &[f64; 3], dv: &[f64; 3]) -> Shade {
        let p = hit.point;
        let (normal, ea, eb, a, b) = match hit.surface {
            Surface::Road => (
                [0.0, 0.0, 1.0],
                [1.0, 0.0, 0.0],
                [0.0, 1.0, 0.0],
                p[0],
                p[1],
            ),
            Surface::Wall(i) => {
                let w = &self.walls[i as usize];
                let e = w.dir();
                let a = w.u0 + (p[0] - w.a[0]) * e[0] + (p[1] - w.a[1]) * e[1];
                (
                    [-e[1], e[0], 0.0],
                    [e[0], e[1], 0.0],
                    [0.0, 0.0, -1.0],
                    a,
                    ROAD_Z - p[2],
                )
            }
            Surface::Pole(i) => {
                let c = &self.poles[i as usize];
                let n = [(p[0] - c.c[0]) / c.r, (p[1] - c.c[1]) / c.r];
                let a = c.r * n[1].atan2(n[0]);
                (
                    [n[0], n[1], 0.0],
                    [-n[1], n[0], 0.0],
                    [0.0, 0.0, -1.0],
                    a,
                    ROAD_Z - p[2],
                )
            }
        };
        let dot = |x: &[f64; 3], y: &[f64; 3]| x[0] * y[0] + x[1] * y[1] + x[2] * y[2];
        let nd = dot(&normal, d);
        // ∂P = t·(∂d − d·(n·∂d)/(n·d)): the ray offset carried onto the plane
        let carry = |dd: &[f64; 3]| {
            let k = if nd.abs() > 1e-12 {
                dot(&normal, dd) / nd
            } else {
                0.0
            };
            [0, 1, 2].map(|i| hit.t * (dd[i] - d[i] * k))
        };
        let (pu, pv) = (carry(du), carry(dv));
        let fp = Footprint {
            a,
            b,
            ha: dot(&pu, &ea).abs() + dot(&pv, &ea).abs(),
            hb: dot(&pu, &eb).abs() + dot(&pv, &eb).abs(),
        };
        match hit.surface {
            Surface::Road => self.road.shade(&fp),
            Surface::Wall(i) => self.facades[self.walls[i as usize].facade as usize].shade(&fp),
            Surface::Pole(i) => pole_shade(self.poles[i as usize].seed, &fp),
        }
    }
}

/// A corner of a window's glass: the glass lies towards `along` and `up` from it.
#[derive(Clone, Copy, Debug)]
pub struct GlassCorner {
    pub point: [f64; 3],
    pub along: [f64; 3],
    pub up: [f64; 3],
    /// Width (m) and grey level of the frame around the glass.
    pub frame: f64,
    pub frame_value: f64,
    /// Grey level of the glass.
    pub glass_value: f64,
}

impl Scene {
    /// Glass corners on walls within `range` (m, horizontally) of `near`, at least
    /// `margin` (m) from their wall segment's ends.
    pub fn glass_corners(&self, near: [f64; 2], range: f64, margin: f64) -> Vec<GlassCorner> {
        let mut out = Vec::new();
        for w in &self.walls {
            if w.min_dist(near) > range || w.len < 2.0 * margin {
                continue;
            }
            let fa = &self.facades[w.facade as usize];
            let t = &fa.windows;
            let [a0, a1, b0, b1] = t.rect;
            let e = w.dir();
            let rows = ((ROAD_Z - w.top) / t.pb).floor() as i64;
            let first = (w.u0 / t.pa).floor() as i64;
            let last = ((w.u0 + w.len) / t.pa).floor() as i64;
            for i in first..=last {
                for j in 0..rows {
                    for (ca, sa) in [(a0, 1.0), (a1, -1.0)] {
                        for (cb, sb) in [(b0, 1.0), (b1, -1.0)] {
                            let a = i as f64 * t.pa + ca;
                            let b = j as f64 * t.pb + cb;
                            if a < w.u0 + margin || a > w.u0 + w.len - margin {
                                continue;
                            }
                            let x = a - w.u0;
                            out.push(GlassCorner {
                                point: [w.a[0] + x * e[0], w.a[1] + x * e[1], ROAD_Z - b],
                                along: [sa * e[0], sa * e[1], 0.0],
                                up: [0.0, 0.0, -sb],
                                frame: fa.frame,
                                frame_value: fa.frame_value,
                                glass_value: fa.glass(i, j),
                            });
                        }
                    }
                }
            }
        }
        out
    }
}

// ---------------------------------------------------------------- casting

/// Azimuth buckets around a viewpoint.
const BUCKETS: usize = 2048;
const POLE_BIT: u32 = 1 << 31;

/// One viewpoint's primitives: per azimuth bucket, (lower bound of the horizontal
/// distance, primitive) in increasing distance.
#[derive(Clone, Debug)]
pub struct Caster {
    o: [f64; 3],
    start: Vec<u32>,
    entries: Vec<(f32, u32)>,
}

/// A cheap monotone stand-in for the azimuth of (x, y): the "diamond angle" in [0, 4),
/// counter-clockwise from +x like atan2 (no transcendental per ray).
fn pseudo_angle(x: f64, y: f64) -> f64 {
    let l = x.abs() + y.abs();
    if l == 0.0 {
        return 0.0;
    }
    match (x >= 0.0, y >= 0.0) {
        (true, true) => y / l,
        (false, true) => 1.0 - x / l,
        (false, false) => 2.0 - y / l,
        (true, false) => 3.0 + x / l,
    }
}

/// A direction whose pseudo-angle is p (the inverse of [`pseudo_angle`] up to length).
fn direction(p: f64) -> [f64; 2] {
    let p = p.rem_euclid(4.0);
    match p {
        p if p < 1.0 => [1.0 - p, p],
        p if p < 2.0 => [1.0 - p, 2.0 - p],
        p if p < 3.0 => [p - 3.0, 2.0 - p],
        p => [p - 3.0, p - 4.0],
    }
}

fn bucket(x: f64, y: f64) -> usize {
    ((pseudo_angle(x, y) * (BUCKETS as f64 / 4.0)) as usize).min(BUCKETS - 1)
}

/// The buckets from the one of direction `from` counter-clockwise to that of `to`, one
/// more on each side.
fn bucket_arc(from: [f64; 2], to: [f64; 2]) -> impl Iterator<Item = usize> {
    let (b0, b1) = (bucket(from[0], from[1]), bucket(to[0], to[1]));
    let n = ((b1 + BUCKETS - b0) % BUCKETS + 3).min(BUCKETS);
    let start = b0 + BUCKETS - 1;
    (0..n).map(move |k| (start + k) % BUCKETS)
}

impl Caster {
    pub fn new(scene: &Scene, o: [f64; 3]) -> Caster {
        let o2 = [o[0], o[1]];
        let rel = |p: [f64; 2]| [p[0] - o[0], p[1] - o[1]];
        // (distance, code, first direction, last direction) counter-clockwise
        let mut prims: Vec<(f64, u32, [f64; 2], [f64; 2])> = Vec::new();
        for (i, w) in scene.walls.iter().enumerate() {
            let d = w.min_dist(o2);
            if d > RANGE_MAX {
                continue;
            }
            let (a, b) = (rel(w.a), rel([w.a[0] + w.q[0], w.a[1] + w.q[1]]));
            let arc = if d < 1e-3 {
                // standing on the wall: every direction
                ([1.0, 0.0], [1.0, -1e-9])
            } else if cross(a, b) >= 0.0 {
                (a, b)
            } else {
                (b, a)
            };
            prims.push((d, i as u32, arc.0, arc.1));
        }
        for (i, p) in scene.poles.iter().enumerate() {
            let c = rel(p.c);
            let dc = (c[0] * c[0] + c[1] * c[1]).sqrt();
            if dc - p.r > RANGE_MAX {
                continue;
            }
            let arc = if dc > p.r * 1.01 {
                // the tangent directions: c rotated by ∓ asin(r / dc)
                let (sn, cs) = ((p.r / dc), (1.0 - (p.r / dc).powi(2)).sqrt());
                let rot = |s: f64| [cs * c[0] - s * c[1], s * c[0] + cs * c[1]];
                (rot(-sn), rot(sn))
            } else {
                ([1.0, 0.0], [1.0, -1e-9])
            };
            prims.push(((dc - p.r).max(0.0), i as u32 | POLE_BIT, arc.0, arc.1));
        }
        // (bucket, lower bound of the distance within the bucket's wedge, code)
        let mut items: Vec<(u32, f32, u32)> = Vec::new();
        for p in &prims {
            let arc: Vec<usize> = bucket_arc(p.2, p.3).collect();
            let n = arc.len();
            for (k, &b) in arc.iter().enumerate() {
                // between the end buckets both wedge edges cross the wall
                let local = (p.1 & POLE_BIT == 0 && k >= 2 && k + 2 < n)
                    .then(|| scene.walls[p.1 as usize].wedge_dist(o2, b))
                    .flatten();
                // rounded down, so it stays a lower bound
                let d = ((local.unwrap_or(p.0) - 1e-3).max(0.0)) as f32;
                items.push((b as u32, d, p.1));
            }
        }
        items.sort_by(|x, y| x.0.cmp(&y.0).then(x.1.total_cmp(&y.1)));
        let mut count = vec![0u32; BUCKETS + 1];
        for it in &items {
            count[it.0 as usize + 1] += 1;
        }
        for b in 0..BUCKETS {
            count[b + 1] += count[b];
        }
        let entries = items.iter().map(|it| (it.1, it.2)).collect();
        Caster {
            o,
            start: count,
            entries,
        }
    }

    /// The nearest surface along O + t·d (t > 0), or `None` for the sky.
    pub fn cast(&self, scene: &Scene, d: &[f64; 3]) -> Option<Hit> {
        let o = self.o;
        let h = (d[0] * d[0] + d[1] * d[1]).sqrt();
        let slope = if h > 1e-12 {
            d[2] / h
        } else {
            d[2].signum() * 1e12
        };
        let mut best = if slope > 0.0 {
            ((ROAD_Z - o[2]) / slope, Surface::Road)
        } else {
            (f64::INFINITY, Surface::Road)
        };
        if h > 1e-12 {
            let e = [d[0] / h, d[1] / h];
            let b = bucket(e[0], e[1]);
            let o2 = [o[0], o[1]];
            for &(dmin, code) in &self.entries[self.start[b] as usize..self.start[b + 1] as usize] {
                if dmin as f64 >= best.0 {
                    break;
                }
                let (s, top, surface) = if code & POLE_BIT != 0 {
                    let p = &scene.poles[(code & !POLE_BIT) as usize];
                    (p.hit(o2, e), p.top, Surface::Pole(code & !POLE_BIT))
                } else {
                    let w = &scene.walls[code as usize];
                    (w.hit(o2, e), w.top, Surface::Wall(code))
                };
                if let Some(s) = s.filter(|&s| s < best.0) {
                    let z = o[2] + s * slope;
                    if z >= top && z <= ROAD_Z {
                        best = (s, surface);
                    }
                }
            }
        }
        if !best.0.is_finite() {
            return None;
        }
        let t = if h > 1e-12 {
            best.0 / h
        } else {
            (ROAD_Z - o[2]) / d[2]
        };
        Some(Hit {
            t,
            point: [0, 1, 2].map(|i| o[i] + t * d[i]),
            surface: best.1,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn simplify_keeps_corners_and_drops_collinear_points() {
        let p: Vec<[f64; 2]> = (0..=10)
            .map(|i| [i as f64, 0.0])
            .chain((1..=5).map(|j| [10.0, j as f64]))
            .collect();
        assert_eq!(simplify(&p, 1e-9), vec![0, 10, 15]);
    }

    #[test]
    fn direction_inverts_pseudo_angle() {
        for k in 0..40 {
            let p = k as f64 * 0.1 + 0.03;
            let d = direction(p);
            assert!((pseudo_angle(d[0], d[1]) - p).abs() < 1e-12, "{p}");
        }
    }

    #[test]
    fn wall_and_pole_hits() {
        let w = Wall::new([5.0, -1.0], [5.0, 1.0], 0.0, 0.0, 0);
        assert!((w.hit([0.0, 0.0], [1.0, 0.0]).unwrap() - 5.0).abs() < 1e-12);
        assert!(w.hit([0.0, 0.0], [-1.0, 0.0]).is_none());
        assert!(w.hit([0.0, 0.0], [0.6, 0.8]).is_none());
        assert!((w.min_dist([0.0, 3.0]) - 29f64.sqrt()).abs() < 1e-12);
        let p = Pole {
            c: [10.0, 0.0],
            r: 0.5,
            top: 0.0,
            seed: 0,
        };
        assert!((p.hit([0.0, 0.0], [1.0, 0.0]).unwrap() - 9.5).abs() < 1e-12);
        assert!(p.hit([0.0, 0.0], [0.0, 1.0]).is_none());
    }
}
