//! One camera at one epoch: its pose in n, its true intrinsics, and the pixel loop that
//! casts N×N rays per pixel through the true (distorted) model and box-averages them.

use super::scene::{Caster, Hit, Scene};
use crate::camera::RadialParams;
use nalgebra::{Matrix3, Vector3};

/// A camera's pose in n (C_c^n and its centre, m) and its true intrinsics (file units).
#[derive(Clone, Copy, Debug)]
pub struct View {
    pub rot: Matrix3<f64>,
    pub centre: Vector3<f64>,
    pub camera: RadialParams,
}

impl View {
    /// The camera-frame ray of an observed pixel, scaled to z = 1: conventions.md's
    /// ū' = ū·(1 − K), v̄' = v̄·(1 − K), x_c = (ū', v̄', f); and 1 − K.
    pub fn ray(&self, px: [f64; 2]) -> ([f64; 3], f64) {
        let q = &self.camera;
        let (x, y) = (px[0] - q.cx, px[1] - q.cy);
        let r2 = x * x + y * y;
        let g = 1.0 - r2 * (q.k1 + r2 * (q.k2 + r2 * q.k3));
        ([x * g / q.f, y * g / q.f, 1.0], g)
    }

    fn world(&self, v: &[f64; 3]) -> [f64; 3] {
        let r = &self.rot;
        [0, 1, 2].map(|i| r[(i, 0)] * v[0] + r[(i, 1)] * v[1] + r[(i, 2)] * v[2])
    }

    /// The world direction of a pixel (not unit length).
    pub fn direction(&self, px: [f64; 2]) -> [f64; 3] {
        self.world(&self.ray(px).0)
    }

    pub fn origin(&self) -> [f64; 3] {
        [self.centre.x, self.centre.y, self.centre.z]
    }
}

/// Sky grey level: bright, featureless, a little darker towards the horizon.
fn sky(d: &[f64; 3]) -> f64 {
    let n = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
    215.0 + 30.0 * (-d[2] / n).max(0.0)
}

/// What a ray saw: a surface code (0 sky, 1 road, then walls and poles), a grey level
/// filtered over ±`half` px, and whether that footprint met a texture edge.
fn sample(
    scene: &Scene,
    caster: &Caster,
    view: &View,
    px: [f64; 2],
    half: f64,
) -> (u32, f64, bool) {
    let (ray, g) = view.ray(px);
    let d = view.world(&ray);
    // the ray's offsets to the sample's edges; (1 − K)/f is the local pixel scale
    let k = half * g / view.camera.f;
    let r = &view.rot;
    let du = [r[(0, 0)] * k, r[(1, 0)] * k, r[(2, 0)] * k];
    let dv = [r[(0, 1)] * k, r[(1, 1)] * k, r[(2, 1)] * k];
    match caster.cast(scene, &d) {
        Some(hit) => {
            let (g, edge) = scene.shade(&hit, &d, &du, &dv);
            (hit.surface.code(), g, edge)
        }
        None => (0, sky(&d), false),
    }
}

/// Noise-free grey levels of the view, row-major. One ray per pixel whose texture is
/// box-filtered over the whole pixel; [`BASE`]² rays where that footprint meets a
/// texture edge; `n × n` where a neighbour saw another surface (an occlusion or
/// silhouette edge, which no texture filter can smooth).
pub fn render(scene: &Scene, caster: &Caster, view: &View, size: (u32, u32), n: u32) -> Vec<f32> {
    let (w, h) = (size.0 as usize, size.1 as usize);
    let mut out = vec![0.0f32; w * h];
    let mut code = vec![0u32; w * h];
    for v in 0..h {
        for u in 0..w {
            let (c, g, edge) = sample(scene, caster, view, [u as f64, v as f64], 0.5);
            out[v * w + u] = if edge {
                mean(scene, caster, view, [u, v], BASE)
            } else {
                g
            } as f32;
            code[v * w + u] = c;
        }
    }
    let n = n.max(1);
    if n <= 1 {
        return out;
    }
    for v in 0..h {
        for u in 0..w {
            let c = code[v * w + u];
            let edge = (v.saturating_sub(1)..(v + 2).min(h))
                .any(|y| (u.saturating_sub(1)..(u + 2).min(w)).any(|x| code[y * w + x] != c));
            if edge {
                out[v * w + u] = mean(scene, caster, view, [u, v], n) as f32;
            }
        }
    }
    out
}

/// Rays per pixel along each axis at texture edges. The textures are filtered over each
/// ray's footprint box, which over-covers a footprint sheared in texture space (a slanted
/// edge, the road at an angle); halving the box brings rendered corners from ~0.1 px to
/// ~0.02 px of where the camera puts them (tests/render.rs).
const BASE: u32 = 2;

/// The mean of n × n rays over a pixel.
fn mean(scene: &Scene, caster: &Caster, view: &View, [u, v]: [usize; 2], n: u32) -> f64 {
    let step = 1.0 / n as f64;
    let mut acc = 0.0;
    for sj in 0..n {
        for si in 0..n {
            let px = [
                u as f64 - 0.5 + (si as f64 + 0.5) * step,
                v as f64 - 0.5 + (sj as f64 + 0.5) * step,
            ];
            acc += sample(scene, caster, view, px, 0.5 * step).1;
        }
    }
    acc / (n * n) as f64
}

/// The hit seen at the centre of a pixel.
pub fn hit_at(scene: &Scene, caster: &Caster, view: &View, px: [f64; 2]) -> Option<Hit> {
    caster.cast(scene, &view.direction(px))
}
