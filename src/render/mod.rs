//! Image-level simulation: the simulated street rendered through the TRUE camera model
//! (distortion included) into 8-bit stereo images, with truth queries for the front end.
//!
//! ```no_run
//! use srecal::render::{RenderOptions, Renderer, Side};
//! use srecal::sim::{SimOptions, simulate_with_truth};
//! let (_dataset, truth) = simulate_with_truth(&SimOptions::paper(1));
//! let r = Renderer::new(&truth, RenderOptions::default());
//! let img = r.render(0, Side::Left).unwrap(); // FrameBuf, 640×480 grey
//! if let Some(p) = r.surface_point(0, Side::Left, [100.0, 50.0]) {
//!     let _px_right = r.project(0, Side::Right, &p); // None if outside or occluded
//! }
//! ```
//!
//! API (signatures stable; the front end is tested against them):
//! - [`Renderer::new`]`(&SimTruth, RenderOptions)`; [`Renderer::epochs`], [`Renderer::size`].
//! - [`Renderer::render`]`(epoch, Side) -> Option<FrameBuf>`: the image with noise
//!   (`None` for an epoch outside the simulation); [`Renderer::render_clean`] without
//!   noise or quantisation.
//! - [`Renderer::surface_point`]`(epoch, Side, [u, v]) -> Option<Vector3>`: the point of
//!   the scene seen at that pixel (same ray cast as the images; `None`: sky).
//! - [`Renderer::project`]`(epoch, Side, &point) -> Option<[u, v]>`: the observed pixel
//!   of a point through the true camera, `None` when behind the camera, outside the image
//!   area [−0.5, w − 0.5] × [−0.5, h − 0.5] or hidden by a nearer surface (1 mm tolerance).
//! - [`Renderer::pose`], [`Renderer::model`]: a camera's true pose in n and true model.
//! - [`Renderer::glass_corners`]: window-glass corners an image sees, with their true
//!   pixels (for corner-localisation tests and benches).
//! - [`Renderer::write_images`]`(dir)`: `left/NNNNNN.pgm`, `right/NNNNNN.pgm` (P5).
//!
//! World points are in n (NED, metres; the simulator's world), not in n' — use
//! [`Renderer::to_nprime`] for the estimator's frame (datum units). Pixels follow
//! conventions.md: u right, v down, origin at the centre of the top-left pixel.
//!
//! Camera poses come from `SimTruth::camera_poses` (left, n', datum units) mapped to n
//! by `rot_nprime_to_n`, `origin_nprime_in_n` and the true scale; the right camera from
//! `SimTruth::stereo_at(epoch)` (bumps included): C_R = C_L·C_cR^cL, centre X_L +
//! C_L·s·b_LR. A pixel is one ray whose texture is box-filtered over the pixel's footprint
//! (pattern edges are area-weighted), 2×2 such rays where that footprint meets a pattern
//! edge, or N×N (default 4×4) where it meets an occlusion or silhouette edge. Rendered
//! window corners sit within a few hundredths of a pixel of [`Renderer::project`].

mod raster;
mod scene;
mod texture;

use crate::camera::{CameraModel, RadialCamera};
use crate::capture::FrameBuf;
use crate::sim::{HEIGHT, SimTruth, WIDTH};
use nalgebra::{Matrix3, Vector3};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use rand_distr::StandardNormal;
use raster::View;
use scene::{Caster, Scene};
use std::path::Path;
use std::sync::OnceLock;

#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Side {
    Left,
    Right,
}

impl Side {
    fn index(self) -> usize {
        self as usize
    }
}

/// Image noise 1σ of the default, grey levels: a well-exposed 8-bit camera. It leaves the
/// 850 strongest corners of an image localised to a median 0.012 px by noise alone
/// (11×11 Lucas–Kanade, `cargo run --release --example render_bench`); the paper's
/// 0.5 px would take σ ≈ 60, images of mostly noise clipped at 0 and 255 (which biases
/// dark edges), so the 0.5 px-equivalent is left to `--image-noise` and the matcher's
/// own error, which the front end measures against [`Renderer::project`].
pub const DEFAULT_NOISE_SIGMA: f64 = 2.0;

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RenderOptions {
    /// Scene layout, textures and image noise.
    pub seed: u64,
    /// Gaussian image noise 1σ (grey levels), added before rounding to 8 bits.
    pub noise_sigma: f64,
    /// Rays per pixel along each axis (N×N) at occlusion and silhouette edges; elsewhere
    /// one ray per pixel with its texture box-filtered over the pixel.
    pub supersample: u32,
}

impl Default for RenderOptions {
    fn default() -> Self {
        RenderOptions {
            seed: 1,
            noise_sigma: DEFAULT_NOISE_SIGMA,
            supersample: 4,
        }
    }
}

/// A window-glass corner (truth for corner tests): the glass lies towards `along` and
/// `up` (unit vectors in n) from `point` (n, m), framed by a `frame_m` wide frame.
#[derive(Clone, Copy, Debug)]
pub struct GlassCorner {
    pub point: Vector3<f64>,
    pub pixel: [f64; 2],
    pub along: Vector3<f64>,
    pub up: Vector3<f64>,
    pub frame_m: f64,
    pub frame_value: f64,
    pub glass_value: f64,
}

struct Camera {
    view: View,
    model: RadialCamera,
    caster: OnceLock<Caster>,
}

pub struct Renderer {
    scene: Scene,
    cameras: Vec<[Camera; 2]>,
    options: RenderOptions,
    /// n' → n: X_n = rot·s·X_n' + origin.
    rot_nprime_to_n: Matrix3<f64>,
    origin: Vector3<f64>,
    scale: f64,
}

impl Renderer {
    pub fn new(truth: &SimTruth, options: RenderOptions) -> Renderer {
        let (rot0, x0, s) = (
            truth.rot_nprime_to_n,
            truth.origin_nprime_in_n,
            truth.system.scale,
        );
        let cameras = truth
            .camera_poses()
            .iter()
            .enumerate()
            .map(|(k, p)| {
                let cal = truth.stereo_at(k as u32);
                let rot = rot0 * p.rot;
                let centre = rot0 * p.pos * s + x0;
                let camera = |rot, centre, model: &RadialCamera| Camera {
                    view: View {
                        rot,
                        centre,
                        camera: model.to_params(),
                    },
                    model: *model,
                    caster: OnceLock::new(),
                };
                [
                    camera(rot, centre, &cal.left),
                    camera(
                        rot * cal.rot_rl,
                        centre + rot * cal.baseline * s,
                        &cal.right,
                    ),
                ]
            })
            .collect();
        let last = truth.bodies.last().map_or([0.0; 2], |b| [b.pos.x, b.pos.y]);
        Renderer {
            scene: Scene::along_route(&truth.trajectory, last, options.seed),
            cameras,
            options,
            rot_nprime_to_n: rot0,
            origin: x0,
            scale: s,
        }
    }

    pub fn epochs(&self) -> u32 {
        self.cameras.len() as u32
    }

    /// Image width and height (px).
    pub fn size(&self) -> (u32, u32) {
        (WIDTH, HEIGHT)
    }

    pub fn options(&self) -> &RenderOptions {
        &self.options
    }

    fn camera(&self, epoch: u32, side: Side) -> Option<(&Camera, &Caster)> {
        let c = &self.cameras.get(epoch as usize)?[side.index()];
        let caster = c
            .caster
            .get_or_init(|| Caster::new(&self.scene, c.view.origin()));
        Some((c, caster))
    }

    /// C_c^n and the centre in n (m) of a camera at an epoch.
    pub fn pose(&self, epoch: u32, side: Side) -> Option<(Matrix3<f64>, Vector3<f64>)> {
        let c = &self.cameras.get(epoch as usize)?[side.index()];
        Some((c.view.rot, c.view.centre))
    }

    /// The true camera model of a side (the one the images are rendered through).
    pub fn model(&self, epoch: u32, side: Side) -> Option<RadialCamera> {
        Some(self.cameras.get(epoch as usize)?[side.index()].model)
    }

    /// A point in n (m) in the estimator's frame n' (datum units).
    pub fn to_nprime(&self, point: &Vector3<f64>) -> Vector3<f64> {
        self.rot_nprime_to_n.transpose() * (point - self.origin) / self.scale
    }

    /// Noise-free grey levels (row-major, not quantised).
    pub fn render_clean(&self, epoch: u32, side: Side) -> Option<Vec<f32>> {
        let (c, caster) = self.camera(epoch, side)?;
        Some(raster::render(
            &self.scene,
            caster,
            &c.view,
            self.size(),
            self.options.supersample,
        ))
    }

    /// The 8-bit image: the clean one plus Gaussian noise, rounded and clamped.
    pub fn render(&self, epoch: u32, side: Side) -> Option<FrameBuf> {
        let clean = self.render_clean(epoch, side)?;
        let mut rng = StdRng::seed_from_u64(texture::hash(
            self.options.seed,
            epoch as i64,
            side.index() as i64,
            11,
        ));
        let sigma = self.options.noise_sigma;
        let (w, h) = self.size();
        let mut buf = FrameBuf::new(w, h);
        for (o, &v) in buf.data.iter_mut().zip(&clean) {
            let noise = if sigma > 0.0 {
                sigma * rng.sample::<f64, _>(StandardNormal)
            } else {
                0.0
            };
            *o = (v as f64 + noise).round().clamp(0.0, 255.0) as u8;
        }
        Some(buf)
    }

    /// The point of the scene (in n, m) seen at a pixel; `None` for the sky, an epoch
    /// outside the simulation or a non-finite pixel.
    pub fn surface_point(&self, epoch: u32, side: Side, pixel: [f64; 2]) -> Option<Vector3<f64>> {
        if !(pixel[0].is_finite() && pixel[1].is_finite()) {
            return None;
        }
        let (c, caster) = self.camera(epoch, side)?;
        raster::hit_at(&self.scene, caster, &c.view, pixel).map(|h| Vector3::from(h.point))
    }

    /// The observed pixel of a point (in n, m) through the true camera; `None` when it is
    /// behind the camera, outside the image area or hidden by a nearer surface.
    pub fn project(&self, epoch: u32, side: Side, point: &Vector3<f64>) -> Option<[f64; 2]> {
        let (c, caster) = self.camera(epoch, side)?;
        let rel = point - c.view.centre;
        let px = c.model.project(&(c.view.rot.transpose() * rel))?.pixel;
        let (w, h) = self.size();
        let inside =
            (-0.5..=w as f64 - 0.5).contains(&px.x) && (-0.5..=h as f64 - 0.5).contains(&px.y);
        if !inside {
            return None;
        }
        // P = O + t·rel is the point at t = 1; a hit more than 1 mm nearer hides it
        let hidden = caster
            .cast(&self.scene, &[rel.x, rel.y, rel.z])
            .is_some_and(|hit| hit.t < 1.0 - 1e-3 / rel.norm().max(1e-9));
        (!hidden).then_some([px.x, px.y])
    }

    /// Truth for corner tests: the window-glass corners on fronts within `range` (m) of
    /// the camera that it sees, each with its observed pixel; a corner counts as seen
    /// when it and the points `clear` (m) from it along both glass edges and the
    /// diagonal (inside and outside the glass) are all visible.
    pub fn glass_corners(
        &self,
        epoch: u32,
        side: Side,
        range: f64,
        clear: f64,
    ) -> Vec<GlassCorner> {
        let Some((c, _)) = self.camera(epoch, side) else {
            return Vec::new();
        };
        let o = c.view.origin();
        let v = |p: [f64; 3]| Vector3::from(p);
        self.scene
            .glass_corners([o[0], o[1]], range, clear)
            .into_iter()
            .filter_map(|g| {
                let (p, a, u) = (v(g.point), v(g.along), v(g.up));
                let px = self.project(epoch, side, &p)?;
                let around = [a, u, a + u, -a - u, -a, -u];
                around
                    .iter()
                    .all(|d| self.project(epoch, side, &(p + d * clear)).is_some())
                    .then_some(GlassCorner {
                        point: p,
                        pixel: px,
                        along: a,
                        up: u,
                        frame_m: g.frame,
                        frame_value: g.frame_value,
                        glass_value: g.glass_value,
                    })
            })
            .collect()
    }

    /// Writes `left/NNNNNN.pgm` and `right/NNNNNN.pgm` for every epoch into `dir`, the
    /// two sides on two threads.
    pub fn write_images(&self, dir: &Path) -> std::io::Result<()> {
        let job = |side: Side, name: &str| -> std::io::Result<()> {
            let sub = dir.join(name);
            std::fs::create_dir_all(&sub)?;
            for k in 0..self.epochs() {
                if let Some(img) = self.render(k, side) {
                    write_pgm(&sub.join(format!("{k:06}.pgm")), &img)?;
                }
            }
            Ok(())
        };
        std::thread::scope(|s| {
            let right = s.spawn(|| job(Side::Right, "right"));
            let left = job(Side::Left, "left");
            let right = right
                .join()
                .unwrap_or_else(|_| Err(std::io::Error::other("the right-image thread panicked")));
            left.and(right)
        })
    }
}

/// A P5 file, written to a temporary name and renamed (a reader never sees half a frame).
fn write_pgm(path: &Path, img: &FrameBuf) -> std::io::Result<()> {
    let mut bytes = Vec::with_capacity(img.data.len() + 32);
    crate::capture::pgm::encode(img, &mut bytes);
    let tmp = path.with_extension("pgm.tmp");
    std::fs::write(&tmp, &bytes)?;
    std::fs::rename(&tmp, path)
}
