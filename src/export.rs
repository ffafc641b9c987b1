//! Export a calibration document to the camera models of other tools: Kalibr
//! (pinhole-radtan camchain), OpenCV (`cv::FileStorage` YAML as written by a
//! `stereoCalibrate` workflow) and ROS (`camera_info` YAML, plumb_bob).
//!
//! # It is a fit, not a relabelling
//! Our radial model (conventions.md) corrects OBSERVED coordinates:
//! ū' = ū·(1 − K(r)), r = |observed offset|, ray (ū', v̄', f). The other tools use a FORWARD
//! model on the normalised IDEAL point x = (ū'/f, v̄'/f):
//! x_d = x·(1 + k1 ρ² + k2 ρ⁴ + k3 ρ⁶) + tangential(p1, p2), ρ = |x|, pixel = f·x_d + c.
//! The two families do not contain each other, so the forward coefficients are fitted:
//! - the pinhole part is copied: fx = fy = f, cx, cy exactly as in the document;
//! - p1 = p2 = 0 (our model has no decentering);
//! - k1, k2 (Kalibr radtan: it has no k3) or k1, k2, k3 (OpenCV, ROS plumb_bob) minimise
//!   the pixel error |forward(ideal(u, v)) − (u, v)|² over a grid of observed pixels (every
//!   8 px plus the last row and column). The error is linear in the k's:
//!   f·x·(k1 ρ² + k2 ρ⁴ + k3 ρ⁶) = (u, v) − (f·x + c), solved by SVD least squares.
//!
//! [`Exported::fit_rms_px`] is the RMS of that error over the grid. [`Exported::fit_max_px`]
//! is its maximum over the WHOLE image (to the outer edges of its corner pixels): besides
//! the grid, the error is swept along the radius in 0.05 px steps from the principal
//! point's distance to the image to its farthest corner, each local maximum refined by golden-section search. (Both models
//! are radial about the same centre with fx = fy, so the error depends on r only and the
//! sweep covers every pixel.) Mapping any pixel of the image observed → ideal with our
//! model and back with the exported coefficients is therefore within `fit_max_px`.
//!
//! # Transform conventions
//! Ours (conventions.md): C_cR^cL = `rotation_right_to_left` (v_L = C_cR^cL v_R) and
//! b = `baseline_m`, the right camera centre in the left frame; so a point's coordinates
//! are x_L = C_cR^cL x_R + b, i.e. x_R = C_cL^cR (x_L − b) with C_cL^cR = (C_cR^cL)ᵀ.
//! - OpenCV `R`, `T` (stereoCalibrate: x2 = R x1 + T, camera 1 = left, 2 = right):
//!   R = C_cL^cR, T = −C_cL^cR b.
//! - Kalibr `T_cn_cnm1` of cam1 (cam0 = left, cam1 = right; p_cam1 = T p_cam0, 4×4
//!   homogeneous): [C_cL^cR | −C_cL^cR b; 0 0 0 1] — the same R, T.
//! - Kalibr `T_cam_imu` (camchain-imucam, p_cam = T p_imu), written only when the document
//!   has `system`: with la = la_L^b (left centre in b) and C_c^b, p_b = C_c^b p_cL + la, so
//!   cam0: [C_b^c | −C_b^c la] (C_b^c = (C_c^b)ᵀ); cam1: T_cn_cnm1 · T_cam0_imu =
//!   [C_cL^cR C_b^c | −C_cL^cR (C_b^c la + b)]. `timeshift_cam_imu` is written as 0.
//!   Kalibr's "imu" is here srecal's body frame b (forward-right-down, where the GPS/INS
//!   solution refers): an IMU whose own axes differ needs its C_imu^b composed in.
//!
//! Units of b: `baseline_m` is in step 1's datum units (its x is the nominal). When the
//! document has `system` its scale s_c is known and every export uses the metric
//! baseline s_c·b (the lever arm is metric, so the imu–camera chain needs it); without
//! `system` the datum baseline is written as is. [`Exported::notes`] says which.
//!
//! ROS: one `camera_info` per camera, rectified for `stereo_image_proc`: R_i
//! (`rectification_matrix`, x_rect = R_i x_cam) are Bouguet's, as OpenCV's `stereoRectify`
//! computes them (each camera turned by half the stereo rotation, then both about the
//! same axis until their x axes lie along the baseline); P_i (`projection_matrix`) share
//! f' = the smaller focal length and a principal point where the two image centres'
//! rays land on average (zero disparity at infinity; stereoRectify's f' and c' differ a
//! little, its R do not), and the right one carries Tx = −f'·B, B the baseline's length.
//! So a rectified point has the same row in both images and disparity f'·B / depth. A
//! vertical rig (baseline mostly along y) is rectified along y with Ty = −f'·B, as OpenCV
//! does; `stereo_image_proc` reads only Tx, and a note says so.
//!
//! Numbers are written with the shortest digits that read back to the same f64, always
//! with a '.' and, in exponent form, a signed exponent (`5.0e-7`), so YAML 1.1 readers
//! (PyYAML, used by Kalibr and rospy) see floats, not strings.

// NaN-safe tests are written `!(x > 0.0)` on purpose, as in camera.rs.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use crate::camera::{CameraModel, RadialCamera};
use crate::document::{CameraDoc, Document, HealthState};
use nalgebra::{DMatrix, DVector, Matrix3, Matrix4, Vector2, Vector3};
use std::fmt::Write;

/// Target tool.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Format {
    /// `camchain.yaml` (+ `camchain-imucam.yaml` with `system`), pinhole-radtan, k1 k2.
    Kalibr,
    /// `stereo_opencv.yaml`, FileStorage: K1 D1 K2 D2 R T, D = k1 k2 p1 p2 k3.
    OpenCv,
    /// `left.yaml`, `right.yaml`: camera_info, plumb_bob, D = k1 k2 p1 p2 k3.
    Ros,
}

impl Format {
    pub fn name(self) -> &'static str {
        match self {
            Format::Kalibr => "kalibr",
            Format::OpenCv => "opencv",
            Format::Ros => "ros",
        }
    }

    /// How many radial coefficients the format can carry (Kalibr radtan has no k3).
    pub fn radial_terms(self) -> usize {
        match self {
            Format::Kalibr => 2,
            Format::OpenCv | Format::Ros => 3,
        }
    }
}

impl std::str::FromStr for Format {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s.to_ascii_lowercase().as_str() {
            "kalibr" => Ok(Format::Kalibr),
            "opencv" => Ok(Format::OpenCv),
            "ros" => Ok(Format::Ros),
            _ => Err(format!(
                "unknown export format {s:?}: expected kalibr, opencv or ros"
            )),
        }
    }
}

impl std::fmt::Display for Format {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// The exported files and how well the fitted forward model follows ours.
#[derive(Clone, Debug)]
pub struct Exported {
    pub format: Format,
    /// (suggested file name, content).
    pub files: Vec<(String, String)>,
    /// Per camera [left, right]: RMS over the grid of |forward(ideal(px)) − px|, px.
    pub fit_rms_px: [f64; 2],
    /// Per camera: the maximum of the same error over the whole image, px.
    pub fit_max_px: [f64; 2],
    /// Per camera, the distortion as written, in OpenCV order [k1, k2, p1, p2, k3]
    /// (k3 = 0 for Kalibr; p1 = p2 = 0 always).
    pub distortion: [[f64; 5]; 2],
    /// Things a person should know (units of the baseline, health state, …).
    pub notes: Vec<String>,
}

impl Exported {
    /// Print-ready figures, one line per camera, then the notes.
    pub fn summary(&self) -> String {
        let mut s = String::new();
        let terms = match self.format {
            Format::Kalibr => "k1 k2",
            _ => "k1 k2 k3",
        };
        for (i, name) in ["left", "right"].iter().enumerate() {
            let _ = writeln!(
                s,
                "{name:<5} {} fit ({terms}): RMS {:.4} px, max {:.4} px",
                self.format, self.fit_rms_px[i], self.fit_max_px[i]
            );
        }
        for n in &self.notes {
            let _ = writeln!(s, "note: {n}");
        }
        for (f, _) in &self.files {
            let _ = writeln!(s, "file: {f}");
        }
        s
    }
}

/// Why a document cannot be exported.
#[derive(Clone, Debug, PartialEq)]
pub enum ExportError {
    /// A number used by the export is NaN or infinite (path as in the document).
    NonFinite { path: String },
    /// f ≤ 0.
    FocalNotPositive { camera: &'static str, f: f64 },
    /// Width or height below 2 px.
    ImageSize { width: u32, height: u32 },
    /// A quaternion whose norm is not 1 (to 1e-3).
    Quaternion { path: String, norm: f64 },
    /// `system.scale` ≤ 0.
    Scale { scale: f64 },
    /// Our observed → ideal radial map stops increasing (or crosses zero) at this radius
    /// inside the image: no forward model can represent it.
    ModelFolds {
        camera: &'static str,
        radius_px: f64,
    },
    /// The least-squares fit produced no finite answer.
    FitFailed { camera: &'static str },
}

impl std::fmt::Display for ExportError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            ExportError::NonFinite { path } => {
                write!(f, "cannot export: {path} is not a finite number")
            }
            ExportError::FocalNotPositive { camera, f: v } => write!(
                f,
                "cannot export: {camera}.f = {v} px, the focal length must be positive"
            ),
            ExportError::ImageSize { width, height } => write!(
                f,
                "cannot export: image size {width}x{height} px, width and height must be at least 2"
            ),
            ExportError::Quaternion { path, norm } => write!(
                f,
                "cannot export: {path} has norm {norm}, not a unit quaternion"
            ),
            ExportError::Scale { scale } => write!(
                f,
                "cannot export: system.scale = {scale}, the scale must be positive"
            ),
            ExportError::ModelFolds { camera, radius_px } => write!(
                f,
                "cannot export: the {camera} camera's radial correction folds at r = {radius_px:.1} px \
                 from the principal point, inside the image (the ideal radius stops increasing); \
                 no forward distortion model can represent it"
            ),
            ExportError::FitFailed { camera } => write!(
                f,
                "cannot export: the distortion fit of the {camera} camera has no finite solution"
            ),
        }
    }
}

impl std::error::Error for ExportError {}

/// Grid spacing of the fit, px.
const GRID_STEP: u32 = 8;
/// Radial sweep step for the maximum, px.
const SWEEP_STEP_PX: f64 = 0.05;
/// Far more than a fit of 3 columns needs.
const SVD_MAX_ITERATIONS: usize = 1000;

/// Export `doc` for images of `width` × `height` px in `format`.
pub fn export(
    doc: &Document,
    width: u32,
    height: u32,
    format: Format,
) -> Result<Exported, ExportError> {
    check(doc, width, height)?;
    let n = format.radial_terms();
    let fits = [
        fit_camera("left", &doc.left, width, height, n)?,
        fit_camera("right", &doc.right, width, height, n)?,
    ];
    let distortion = fits.map(|f| [f.k[0], f.k[1], 0.0, 0.0, f.k[2]]);
    let geo = Geometry::new(doc);

    let mut notes = Vec::new();
    if geo.metric {
        notes.push(format!(
            "baseline written in metres: system.scale {} x stereo.baseline_m = [{}, {}, {}] m",
            doc.system.as_ref().map_or(1.0, |s| s.scale),
            geo.b.x,
            geo.b.y,
            geo.b.z
        ));
    } else {
        notes.push(format!(
            "no system calibration: baseline written in step 1's datum units \
             (stereo.baseline_m = [{}, {}, {}], x held at its nominal), not scaled to metres",
            geo.b.x, geo.b.y, geo.b.z
        ));
    }
    if doc.health.state != HealthState::Calibrated {
        notes.push(format!(
            "the document's health state is {:?}, not CALIBRATED: a consumer should not apply it yet",
            doc.health.state
        ));
    }
    for (i, name) in ["left", "right"].iter().enumerate() {
        if fits[i].max > 0.1 {
            notes.push(format!(
                "{name}: the {format} distortion model follows srecal's to {:.3} px RMS but \
                 only to {:.3} px at worst (the largest radii, i.e. the image corners)",
                fits[i].rms, fits[i].max
            ));
        }
    }
    if format == Format::Kalibr {
        notes.push(
            "Kalibr radtan carries k1 k2 only (no k3): the fit residual is what that costs"
                .to_string(),
        );
    }

    let header = Header {
        doc,
        format,
        fits: &fits,
        width,
        height,
    };
    let files = match format {
        Format::Kalibr => kalibr_files(&header, &geo, &distortion),
        Format::OpenCv => vec![(
            "stereo_opencv.yaml".to_string(),
            opencv_file(&header, &geo, &distortion),
        )],
        Format::Ros => {
            let rect = Rectification::new(doc, &geo, width, height);
            if rect.vertical {
                notes.push(
                    "ROS: a vertical rig is rectified along columns (Ty = -f'B in the right \
                     projection_matrix); stereo_image_proc reads only Tx and gets no depth"
                        .to_string(),
                );
            }
            vec![
                (
                    "left.yaml".to_string(),
                    ros_file(&header, 0, &doc.left, &distortion[0], &geo, &rect),
                ),
                (
                    "right.yaml".to_string(),
                    ros_file(&header, 1, &doc.right, &distortion[1], &geo, &rect),
                ),
            ]
        }
    };
    Ok(Exported {
        format,
        files,
        fit_rms_px: fits.map(|f| f.rms),
        fit_max_px: fits.map(|f| f.max),
        distortion,
        notes,
    })
}

// ---------------------------------------------------------------------------------------
// validation

fn check(doc: &Document, width: u32, height: u32) -> Result<(), ExportError> {
    let finite = |path: String, v: &[f64]| -> Result<(), ExportError> {
        for (i, x) in v.iter().enumerate() {
            if !x.is_finite() {
                let path = if v.len() > 1 {
                    format!("{path}[{i}]")
                } else {
                    path.clone()
                };
                return Err(ExportError::NonFinite { path });
            }
        }
        Ok(())
    };
    let unit = |path: &str, q: &[f64; 4]| -> Result<(), ExportError> {
        finite(path.to_string(), q)?;
        let norm = q.iter().map(|x| x * x).sum::<f64>().sqrt();
        if !((norm - 1.0).abs() <= 1e-3) {
            return Err(ExportError::Quaternion {
                path: path.to_string(),
                norm,
            });
        }
        Ok(())
    };
    for (name, c) in [("left", &doc.left), ("right", &doc.right)] {
        for (k, x) in [
            ("f", c.f),
            ("cx", c.cx),
            ("cy", c.cy),
            ("k1", c.k1),
            ("k2", c.k2),
            ("k3", c.k3),
        ] {
            finite(format!("{name}.{k}"), &[x])?;
        }
        if !(c.f > 0.0) {
            return Err(ExportError::FocalNotPositive {
                camera: name,
                f: c.f,
            });
        }
    }
    finite("stereo.baseline_m".into(), &doc.stereo.baseline_m)?;
    unit(
        "stereo.rotation_right_to_left.quat_wxyz",
        &doc.stereo.rotation_right_to_left.quat_wxyz,
    )?;
    if let Some(s) = &doc.system {
        finite("system.lever_arm_m".into(), &s.lever_arm_m)?;
        finite("system.scale".into(), &[s.scale])?;
        if !(s.scale > 0.0) {
            return Err(ExportError::Scale { scale: s.scale });
        }
        unit(
            "system.rotation_camera_to_body.quat_wxyz",
            &s.rotation_camera_to_body.quat_wxyz,
        )?;
    }
    if width < 2 || height < 2 {
        return Err(ExportError::ImageSize { width, height });
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------
// the fit

#[derive(Clone, Copy, Debug)]
struct Fit {
    /// k1, k2, k3 (k3 = 0 when only two terms are fitted).
    k: [f64; 3],
    rms: f64,
    max: f64,
}

/// Our model of one camera: observed pixel → normalised ideal point (ray x/z, y/z).
struct Lens {
    cam: RadialCamera,
    f: f64,
    c: Vector2<f64>,
}

impl Lens {
    fn new(d: &CameraDoc) -> Lens {
        Lens {
            // nominal = the values themselves: the internal scaling is irrelevant here
            cam: RadialCamera::from_params(d.f, d.cx, d.cy, &d.params()),
            f: d.f,
            c: Vector2::new(d.cx, d.cy),
        }
    }

    fn ideal(&self, px: &Vector2<f64>) -> Vector2<f64> {
        let r = self.cam.unproject(px).ray;
        Vector2::new(r.x / r.z, r.y / r.z)
    }

    /// The OpenCV / plumb_bob / radtan forward model with fx = fy = f (p1 = p2 = 0).
    fn forward(&self, k: &[f64; 3], x: &Vector2<f64>) -> Vector2<f64> {
        let r2 = x.norm_squared();
        let g = 1.0 + r2 * (k[0] + r2 * (k[1] + r2 * k[2]));
        self.c + x * (g * self.f)
    }

    fn error(&self, k: &[f64; 3], px: &Vector2<f64>) -> f64 {
        (self.forward(k, &self.ideal(px)) - px).norm()
    }
}

/// Sample positions 0, 8, 16, … and the last pixel, n − 1.
fn grid(n: u32) -> Vec<f64> {
    let mut g: Vec<f64> = (0..n).step_by(GRID_STEP as usize).map(f64::from).collect();
    if !(n - 1).is_multiple_of(GRID_STEP) {
        g.push(f64::from(n - 1));
    }
    g
}

fn fit_camera(
    name: &'static str,
    d: &CameraDoc,
    width: u32,
    height: u32,
    terms: usize,
) -> Result<Fit, ExportError> {
    let lens = Lens::new(d);
    let (us, vs) = (grid(width), grid(height));

    // Fold check (and the radial sweep used for the maximum below).
    // the image reaches half a pixel beyond the outer pixel centres (conventions.md)
    let (lo, hi) = (
        Vector2::new(-0.5, -0.5),
        Vector2::new(f64::from(width) - 0.5, f64::from(height) - 0.5),
    );
    let nearest = Vector2::new(lens.c.x.clamp(lo.x, hi.x), lens.c.y.clamp(lo.y, hi.y));
    let r_min = (nearest - lens.c).norm();
    let corners = [lo, hi, Vector2::new(lo.x, hi.y), Vector2::new(hi.x, lo.y)];
    let far = corners
        .iter()
        .copied()
        .max_by(|a, b| (a - lens.c).norm().total_cmp(&(b - lens.c).norm()))
        .expect("four corners");
    let r_max = (far - lens.c).norm();
    let dir = if r_max > 0.0 {
        (far - lens.c) / r_max
    } else {
        Vector2::new(1.0, 0.0)
    };
    let at = |r: f64| lens.c + dir * r;
    let steps = ((r_max - r_min) / SWEEP_STEP_PX).ceil().max(1.0) as usize;
    let radii: Vec<f64> = (0..=steps)
        .map(|i| r_min + (r_max - r_min) * i as f64 / steps as f64)
        .collect();
    let mut prev_ideal: f64 = -1.0;
    for &r in &radii {
        let rho = lens.ideal(&at(r)).norm() * lens.f;
        if !rho.is_finite() || (r > 0.0 && !(rho > prev_ideal.max(0.0))) {
            return Err(ExportError::ModelFolds {
                camera: name,
                radius_px: r,
            });
        }
        prev_ideal = rho;
    }

    // Least squares: 2 rows per grid point, `terms` unknowns.
    let npts = us.len() * vs.len();
    let mut a = DMatrix::<f64>::zeros(2 * npts, terms);
    let mut b = DVector::<f64>::zeros(2 * npts);
    let mut row = 0;
    let mut pts = Vec::with_capacity(npts);
    for &v in &vs {
        for &u in &us {
            let px = Vector2::new(u, v);
            let x = lens.ideal(&px);
            let r2 = x.norm_squared();
            let base = lens.c + x * lens.f;
            for j in 0..2 {
                let mut p = r2;
                for t in 0..terms {
                    a[(row + j, t)] = lens.f * x[j] * p;
                    p *= r2;
                }
                b[row + j] = px[j] - base[j];
            }
            row += 2;
            pts.push(px);
        }
    }
    // Column scaling keeps the SVD's rank threshold meaningful.
    let scale: Vec<f64> = (0..terms)
        .map(|t| {
            let n = a.column(t).norm();
            if n > 0.0 { n } else { 1.0 }
        })
        .collect();
    for (t, s) in scale.iter().enumerate() {
        a.column_mut(t).scale_mut(1.0 / s);
    }
    // A lens the grid maps to no finite point makes the SVD panic (NaN singular values),
    // and nalgebra's `svd` iterates without limit, for ever on some finite extremes
    // (a principal point 2·10⁹ px away): both are a failed fit.
    if !a.iter().chain(b.iter()).all(|x| x.is_finite()) {
        return Err(ExportError::FitFailed { camera: name });
    }
    let sol = a
        .try_svd(true, true, f64::EPSILON, SVD_MAX_ITERATIONS)
        .ok_or(ExportError::FitFailed { camera: name })?
        .solve(&b, 1e-12)
        .map_err(|_| ExportError::FitFailed { camera: name })?;
    let mut k = [0.0; 3];
    for t in 0..terms {
        k[t] = sol[t] / scale[t];
    }
    if k.iter().any(|x| !x.is_finite()) {
        return Err(ExportError::FitFailed { camera: name });
    }

    // Residuals: RMS over the grid, maximum over the image.
    let mut sum2 = 0.0;
    let mut max: f64 = 0.0;
    for px in &pts {
        let e = lens.error(&k, px);
        sum2 += e * e;
        max = max.max(e);
    }
    let rms = (sum2 / pts.len() as f64).sqrt();
    let e_r = |r: f64| lens.error(&k, &at(r));
    let errs: Vec<f64> = radii.iter().map(|&r| e_r(r)).collect();
    max = errs.iter().copied().fold(max, f64::max);
    // Between samples the error can exceed the sampled maximum only by about
    // |e''|·step²/8 (≪ 1e-9 px), and only next to the largest sampled local maxima: refine
    // the few largest (a lens without distortion has thousands of rounding-noise maxima).
    let mut peaks: Vec<usize> = (1..errs.len().saturating_sub(1))
        .filter(|&i| errs[i] >= errs[i - 1] && errs[i] >= errs[i + 1])
        .collect();
    peaks.sort_by(|&a, &b| errs[b].total_cmp(&errs[a]));
    for &i in peaks.iter().take(8) {
        max = max.max(golden_max(&e_r, radii[i - 1], radii[i + 1]));
    }
    if !(rms.is_finite() && max.is_finite()) {
        return Err(ExportError::FitFailed { camera: name });
    }
    Ok(Fit { k, rms, max })
}

/// The maximum of a unimodal `g` on [a, b] (golden-section search), including the ends.
fn golden_max(g: &impl Fn(f64) -> f64, mut a: f64, mut b: f64) -> f64 {
    let phi = (5f64.sqrt() - 1.0) / 2.0;
    let mut best = g(a).max(g(b));
    let mut c = b - phi * (b - a);
    let mut d = a + phi * (b - a);
    let (mut gc, mut gd) = (g(c), g(d));
    for _ in 0..60 {
        if gc > gd {
            b = d;
            d = c;
            gd = gc;
            c = b - phi * (b - a);
            gc = g(c);
        } else {
            a = c;
            c = d;
            gc = gd;
            d = a + phi * (b - a);
            gd = g(d);
        }
        best = best.max(gc).max(gd);
        if b - a < 1e-9 {
            break;
        }
    }
    best
}

// ---------------------------------------------------------------------------------------
// geometry

struct Geometry {
    /// C_cL^cR (= OpenCV R).
    r: Matrix3<f64>,
    /// The baseline as written (metric when `system` is present).
    b: Vector3<f64>,
    metric: bool,
    /// p_cam1 = t_10 p_cam0.
    t_10: Matrix4<f64>,
    /// p_cam = T p_imu, [cam0, cam1], with `system`.
    t_cam_imu: Option<[Matrix4<f64>; 2]>,
}

fn homogeneous(r: &Matrix3<f64>, t: &Vector3<f64>) -> Matrix4<f64> {
    let mut m = Matrix4::identity();
    m.fixed_view_mut::<3, 3>(0, 0).copy_from(r);
    m.fixed_view_mut::<3, 1>(0, 3).copy_from(t);
    m
}

impl Geometry {
    fn new(doc: &Document) -> Geometry {
        let c_rl = doc.stereo.rotation_right_to_left.to_matrix();
        let r = c_rl.transpose();
        let scale = doc.system.as_ref().map(|s| s.scale);
        let b = Vector3::from(doc.stereo.baseline_m) * scale.unwrap_or(1.0);
        let t_10 = homogeneous(&r, &(-(r * b)));
        let t_cam_imu = doc.system.as_ref().map(|s| {
            let c_bc = s.rotation_camera_to_body.to_matrix().transpose();
            let la = Vector3::from(s.lever_arm_m);
            let t0 = homogeneous(&c_bc, &(-(c_bc * la)));
            [t0, t_10 * t0]
        });
        Geometry {
            r,
            b,
            metric: scale.is_some(),
            t_10,
            t_cam_imu,
        }
    }

    fn t(&self) -> Vector3<f64> {
        -(self.r * self.b)
    }
}

// ---------------------------------------------------------------------------------------
// writing

/// Shortest round-trip digits, always a YAML 1.1 float: a '.', and a signed exponent.
pub fn yaml_float(x: f64) -> String {
    if x == 0.0 {
        return "0.0".to_string();
    }
    let a = x.abs();
    if (1e-4..1e15).contains(&a) {
        let s = format!("{x}");
        if s.contains('.') { s } else { s + ".0" }
    } else {
        let s = format!("{x:e}");
        let (m, e) = s.split_once('e').expect("exponent form");
        let m = if m.contains('.') {
            m.to_string()
        } else {
            format!("{m}.0")
        };
        let e = if e.starts_with('-') {
            e.to_string()
        } else {
            format!("+{e}")
        };
        format!("{m}e{e}")
    }
}

fn flow(v: &[f64]) -> String {
    let items: Vec<String> = v.iter().map(|&x| yaml_float(x)).collect();
    format!("[{}]", items.join(", "))
}

fn k_row_major(c: &CameraDoc) -> [f64; 9] {
    [c.f, 0.0, c.cx, 0.0, c.f, c.cy, 0.0, 0.0, 1.0]
}

fn mat_rows<const R: usize, const C: usize>(m: &nalgebra::SMatrix<f64, R, C>) -> Vec<Vec<f64>> {
    (0..R)
        .map(|i| (0..C).map(|j| m[(i, j)]).collect())
        .collect()
}

struct Header<'a> {
    doc: &'a Document,
    format: Format,
    fits: &'a [Fit; 2],
    width: u32,
    height: u32,
}

impl Header<'_> {
    /// `#` comment lines at column 0.
    fn comments(&self, extra: &[&str]) -> String {
        let d = self.doc;
        let mut s = String::new();
        let _ = writeln!(
            s,
            "# srecal export ({}) of {} t = {} epoch {} health {:?}",
            self.format, d.schema, d.t, d.epoch, d.health.state
        );
        let _ = writeln!(
            s,
            "# distortion fitted to srecal's inverse radial model over {}x{} px; p1 = p2 = 0",
            self.width, self.height
        );
        for (i, name) in ["left", "right"].iter().enumerate() {
            let _ = writeln!(
                s,
                "#   {name}: fit RMS {:.4} px, max {:.4} px",
                self.fits[i].rms, self.fits[i].max
            );
        }
        for e in extra {
            let _ = writeln!(s, "# {e}");
        }
        s
    }
}

fn baseline_comment(geo: &Geometry) -> String {
    if geo.metric {
        "translations in metres (stereo.baseline_m scaled by system.scale)".to_string()
    } else {
        "translations in step 1's datum units (stereo.baseline_m, no system scale yet)".to_string()
    }
}

fn kalibr_camera(
    s: &mut String,
    c: &CameraDoc,
    d: &[f64; 5],
    w: u32,
    h: u32,
    overlaps: u32,
    topic: &str,
) {
    let _ = writeln!(s, "  camera_model: pinhole");
    let _ = writeln!(s, "  intrinsics: {}", flow(&[c.f, c.f, c.cx, c.cy]));
    let _ = writeln!(s, "  distortion_model: radtan");
    let _ = writeln!(
        s,
        "  distortion_coeffs: {}",
        flow(&[d[0], d[1], d[2], d[3]])
    );
    let _ = writeln!(s, "  resolution: [{w}, {h}]");
    let _ = writeln!(s, "  cam_overlaps: [{overlaps}]");
    let _ = writeln!(s, "  rostopic: {topic}");
}

fn kalibr_matrix(s: &mut String, key: &str, m: &Matrix4<f64>) {
    let _ = writeln!(s, "  {key}:");
    for r in mat_rows(m) {
        let _ = writeln!(s, "  - {}", flow(&r));
    }
}

fn kalibr_files(h: &Header, geo: &Geometry, d: &[[f64; 5]; 2]) -> Vec<(String, String)> {
    let doc = h.doc;
    let bc = baseline_comment(geo);
    let chain = |imu: Option<&[Matrix4<f64>; 2]>| {
        let mut extra = vec![
            "cam0 = left, cam1 = right; T_cn_cnm1: p_cam1 = T p_cam0 = [C_cL^cR | -C_cL^cR b]",
            bc.as_str(),
        ];
        if imu.is_some() {
            extra.push("T_cam_imu: p_cam = T p_imu; cam0 [C_b^c | -C_b^c la_L^b], cam1 = T_cn_cnm1 T_cam0_imu");
            extra.push("imu = srecal's body frame b (forward-right-down, the GPS/INS solution's): compose C_imu^b if the IMU's axes differ");
            extra.push("timeshift_cam_imu: not estimated by srecal, written as 0");
        }
        let mut s = h.comments(&extra);
        let _ = writeln!(s, "cam0:");
        if let Some(t) = imu {
            kalibr_matrix(&mut s, "T_cam_imu", &t[0]);
        }
        kalibr_camera(
            &mut s,
            &doc.left,
            &d[0],
            h.width,
            h.height,
            1,
            "/cam0/image_raw",
        );
        if imu.is_some() {
            let _ = writeln!(s, "  timeshift_cam_imu: 0.0");
        }
        let _ = writeln!(s, "cam1:");
        if let Some(t) = imu {
            kalibr_matrix(&mut s, "T_cam_imu", &t[1]);
        }
        kalibr_matrix(&mut s, "T_cn_cnm1", &geo.t_10);
        kalibr_camera(
            &mut s,
            &doc.right,
            &d[1],
            h.width,
            h.height,
            0,
            "/cam1/image_raw",
        );
        if imu.is_some() {
            let _ = writeln!(s, "  timeshift_cam_imu: 0.0");
        }
        s
    };
    let mut files = vec![("camchain.yaml".to_string(), chain(None))];
    if let Some(t) = &geo.t_cam_imu {
        files.push(("camchain-imucam.yaml".to_string(), chain(Some(t))));
    }
    files
}

fn opencv_matrix(s: &mut String, key: &str, rows: usize, cols: usize, data: &[f64]) {
    let _ = writeln!(s, "{key}: !!opencv-matrix");
    let _ = writeln!(s, "   rows: {rows}");
    let _ = writeln!(s, "   cols: {cols}");
    let _ = writeln!(s, "   dt: d");
    let _ = writeln!(s, "   data: {}", flow(data));
}

fn opencv_file(h: &Header, geo: &Geometry, d: &[[f64; 5]; 2]) -> String {
    let bc = baseline_comment(geo);
    let mut s = String::from("%YAML:1.0\n---\n");
    s += &h.comments(&[
        "camera 1 = left, camera 2 = right; D = k1 k2 p1 p2 k3",
        "R, T as stereoCalibrate: x2 = R x1 + T, R = C_cL^cR, T = -C_cL^cR b",
        bc.as_str(),
    ]);
    let _ = writeln!(s, "image_width: {}", h.width);
    let _ = writeln!(s, "image_height: {}", h.height);
    opencv_matrix(&mut s, "K1", 3, 3, &k_row_major(&h.doc.left));
    opencv_matrix(&mut s, "D1", 1, 5, &d[0]);
    opencv_matrix(&mut s, "K2", 3, 3, &k_row_major(&h.doc.right));
    opencv_matrix(&mut s, "D2", 1, 5, &d[1]);
    let r: Vec<f64> = mat_rows(&geo.r).concat();
    opencv_matrix(&mut s, "R", 3, 3, &r);
    let t = geo.t();
    opencv_matrix(&mut s, "T", 3, 1, &[t.x, t.y, t.z]);
    s
}

fn ros_matrix(s: &mut String, key: &str, rows: usize, cols: usize, data: &[f64]) {
    let _ = writeln!(s, "{key}:");
    let _ = writeln!(s, "  rows: {rows}");
    let _ = writeln!(s, "  cols: {cols}");
    let _ = writeln!(s, "  data: {}", flow(data));
}

/// The stereo rectification of the ROS export (see the module's notes).
struct Rectification {
    /// x_rect = r[i] · x_cam, [left, right].
    r: [Matrix3<f64>; 2],
    f: f64,
    c: Vector2<f64>,
    /// R_right·T: the left camera's centre in the rectified right frame, (−B, 0, 0) (or
    /// (0, −B, 0) for a vertical rig), which P_right carries as f'·t.
    t: Vector3<f64>,
    /// Whether the baseline lies along y (a vertical rig).
    vertical: bool,
}

impl Rectification {
    fn new(doc: &Document, geo: &Geometry, width: u32, height: u32) -> Rectification {
        // OpenCV's stereoRectify: x_R = R x_L + T, each camera turned half way
        let half = crate::so3::exp(&(crate::so3::log(&geo.r) * -0.5));
        let t = half * geo.t();
        let axis = if t.x.abs() > t.y.abs() { 0 } else { 1 };
        let mut u = Vector3::zeros();
        u[axis] = if t[axis] > 0.0 { 1.0 } else { -1.0 };
        let w = t.cross(&u);
        let turn = if w.norm() > 0.0 {
            crate::so3::exp(&(w * ((t[axis].abs() / t.norm()).acos() / w.norm())))
        } else {
            Matrix3::identity()
        };
        let r = [turn * half.transpose(), turn * half];
        let cams = [&doc.left, &doc.right];
        let f = doc.left.f.min(doc.right.f);
        // where each camera's image centre looks, in rectified pixels about c = 0
        let centre = Vector3::new(
            (f64::from(width) - 1.0) / 2.0,
            (f64::from(height) - 1.0) / 2.0,
            1.0,
        );
        let mut c = Vector2::zeros();
        for (ri, cam) in r.iter().zip(cams) {
            let ray = ri * Vector3::new(centre.x - cam.cx, centre.y - cam.cy, cam.f);
            c += (centre.xy() - ray.xy() * (f / ray.z)) / 2.0;
        }
        Rectification {
            r,
            f,
            c,
            t: r[1] * geo.t(),
            vertical: axis == 1,
        }
    }

    /// P of camera `i`: [f' 0 c'x Tx; 0 f' c'y Ty; 0 0 1 0], T = f'·t for the right one.
    fn projection(&self, i: usize) -> [f64; 12] {
        let (tx, ty) = if i == 1 {
            (self.f * self.t.x, self.f * self.t.y)
        } else {
            (0.0, 0.0)
        };
        let (f, cx, cy) = (self.f, self.c.x, self.c.y);
        [f, 0.0, cx, tx, 0.0, f, cy, ty, 0.0, 0.0, 1.0, 0.0]
    }
}

fn ros_file(
    h: &Header,
    i: usize,
    c: &CameraDoc,
    d: &[f64; 5],
    geo: &Geometry,
    rect: &Rectification,
) -> String {
    let name = ["left", "right"][i];
    let t = geo.t();
    let ext = format!(
        "stereo: x_right = R x_left + T, R = {}, T = {}",
        flow(&mat_rows(&geo.r).concat()),
        flow(&[t.x, t.y, t.z])
    );
    let bc = baseline_comment(geo);
    let mut s = h.comments(&[
        "rectified as OpenCV's stereoRectify (Bouguet): x_rect = rectification_matrix x_cam,",
        "projection_matrix shared by both cameras but for the right one's Tx = -f'*B",
        ext.as_str(),
        bc.as_str(),
    ]);
    let _ = writeln!(s, "image_width: {}", h.width);
    let _ = writeln!(s, "image_height: {}", h.height);
    let _ = writeln!(s, "camera_name: {name}");
    ros_matrix(&mut s, "camera_matrix", 3, 3, &k_row_major(c));
    let _ = writeln!(s, "distortion_model: plumb_bob");
    ros_matrix(&mut s, "distortion_coefficients", 1, 5, d);
    let r: Vec<f64> = mat_rows(&rect.r[i]).concat();
    ros_matrix(&mut s, "rectification_matrix", 3, 3, &r);
    ros_matrix(&mut s, "projection_matrix", 3, 4, &rect.projection(i));
    s
}
