//! Calibration from images: per epoch the stereo pair (rendered or read from PGM files),
//! the image front end guided by the CURRENT calibration estimate and by the motion the
//! GPS/INS predicts, and its rows into a [`Calibrator`].
//!
//! The motion comes from the GPS/INS body poses through a NOMINAL system calibration
//! (the rig's design mounting, lever arm and scale), not from the previous epoch's
//! estimate: it exists from the second frame on, does not depend on the vision
//! being right (a wrong estimate would steer the temporal search away from the true
//! matches and reinforce itself), and its error from the nominal mounting moves every
//! prediction nearly alike, which the front end's median-centred gate removes. Without
//! body poses the front end searches its wider no-motion window.
//!
//! Buffers (the two frames, the front end's images and features, the calibrator) are
//! allocated once per run; the renderer itself returns a new image per call, which is
//! copied into the run's frames.

use crate::calib::SystemCalibration;
use crate::calibrator::{Calibrator, DriftConfig};
use crate::capture::FrameBuf;
use crate::dataset::{Dataset, Epoch, Row};
use crate::document::Document;
use crate::estimator::{EpochReport, Mode};
use crate::frontend::{Config, FrameStats, FrontEnd, Geometry, RelativeMotion};
use crate::metrics::{ideal_map_error, map_error};
use crate::offline::{PriorSigmas, config, nominal_calibration, system_inputs};
use crate::pose::Pose;
use crate::render::{RenderOptions, Renderer, Side};
use crate::report::{sigma_summary, table};
use crate::sim::{SimOptions, SimTruth, simulate_with_truth};
use crate::system::ErrorModel;
use nalgebra::{Matrix3, Vector3};
use std::fmt::Write;
use std::path::PathBuf;
use std::time::Instant;

/// Where the stereo pair of an epoch comes from.
pub trait StereoFrames {
    /// Image width and height (px).
    fn size(&self) -> (u32, u32);
    /// Fills `left` and `right` (already of [`size`](Self::size)) with the pair of `epoch`.
    fn load(&mut self, epoch: u32, left: &mut FrameBuf, right: &mut FrameBuf)
    -> Result<(), String>;
}

/// The simulated street rendered through the true cameras, the two sides on two threads.
pub struct Rendered<'a>(pub &'a Renderer);

impl StereoFrames for Rendered<'_> {
    fn size(&self) -> (u32, u32) {
        self.0.size()
    }

    fn load(
        &mut self,
        epoch: u32,
        left: &mut FrameBuf,
        right: &mut FrameBuf,
    ) -> Result<(), String> {
        let r = self.0;
        let (l, rt) = std::thread::scope(|s| {
            let rt = s.spawn(|| r.render(epoch, Side::Right));
            let l = r.render(epoch, Side::Left);
            (l, rt.join().ok().flatten())
        });
        let missing = || format!("epoch {epoch} is outside the rendered simulation");
        copy_into(&l.ok_or_else(missing)?, left)?;
        copy_into(&rt.ok_or_else(missing)?, right)
    }
}

fn copy_into(src: &FrameBuf, dst: &mut FrameBuf) -> Result<(), String> {
    if (src.width, src.height) != (dst.width, dst.height) || src.data.len() != dst.data.len() {
        return Err(format!(
            "frame is {}×{}, expected {}×{}",
            src.width, src.height, dst.width, dst.height
        ));
    }
    dst.data.copy_from_slice(&src.data);
    Ok(())
}

/// A dataset folder's `left/NNNNNN.pgm` and `right/NNNNNN.pgm` (as
/// `srecal simulate --images` and `Renderer::write_images` write them).
pub struct PgmFolder {
    pub dir: PathBuf,
    pub width: u32,
    pub height: u32,
    file: Vec<u8>,
}

impl PgmFolder {
    pub fn new(dir: impl Into<PathBuf>, width: u32, height: u32) -> PgmFolder {
        PgmFolder {
            dir: dir.into(),
            width,
            height,
            file: Vec::new(),
        }
    }
}

impl StereoFrames for PgmFolder {
    fn size(&self) -> (u32, u32) {
        (self.width, self.height)
    }

    fn load(
        &mut self,
        epoch: u32,
        left: &mut FrameBuf,
        right: &mut FrameBuf,
    ) -> Result<(), String> {
        for (side, buf) in [("left", left), ("right", right)] {
            let p = self.dir.join(side).join(format!("{epoch:06}.pgm"));
            crate::capture::pgm::read_into(&p, &mut self.file, buf).map_err(|e| e.to_string())?;
            if (buf.width, buf.height) != (self.width, self.height) {
                return Err(format!(
                    "{} is {}×{}, expected {}×{}",
                    p.display(),
                    buf.width,
                    buf.height,
                    self.width,
                    self.height
                ));
            }
        }
        Ok(())
    }
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ImagingOptions {
    pub frontend: Config,
    /// Bounds (px) of the 1σ vertical epipolar uncertainty handed to the front end; the
    /// value itself comes from the estimate's covariance (principal points and stereo
    /// rotation), so the stereo band narrows as the calibration converges.
    pub epipolar_sigma_px: (f64, f64),
}

impl Default for ImagingOptions {
    /// The front end's defaults with its motion gate widened from 2 to 4 px; epipolar σ
    /// floor 1 px (band ±4 rows: distortion and the model's own error), ceiling 3 px
    /// (band ±10: the nominal start is ≈7 px off vertically at worst on the paper set-up).
    ///
    /// The gate assumes the motion's error moves every prediction alike, which holds for
    /// an accurate system calibration, not for the nominal mounting (scale 1 against
    /// 0.983, bore-sight 0.6° off, no lever arm): the departures then grow with the
    /// point's depth and image radius, and a 2 px gate keeps a depth-selected subset. On
    /// the paper demo (40 epochs, seed 1; the front end of 2026-12-14 ~05:10) the 2 px
    /// gate biased both focal lengths by −15 px (9σ; ray map error 6.1 / 5.9 px), 4 px
    /// gave 1.25 / 1.33 px, no gate 1.61 / 1.57 px (earlier front end: 0.87 px); with the
    /// TRUE system calibration the 2 px gate gave 1.27 / 1.28 px.
    fn default() -> Self {
        ImagingOptions {
            frontend: Config {
                gate_px: 4.0,
                ..Config::default()
            },
            epipolar_sigma_px: (1.0, 3.0),
        }
    }
}

/// What [`calibrate_images`] hands its observer after each epoch.
pub struct EpochView<'a> {
    pub epoch: u32,
    pub rows: &'a [Row],
    pub stats: &'a FrameStats,
    pub doc: &'a Document,
    pub report: &'a EpochReport,
}

#[derive(Debug, Default)]
pub struct ImageRun {
    pub docs: Vec<Document>,
    pub stats: Vec<FrameStats>,
    /// Wall time (s) of loading / rendering the frames, the front end and the calibrator.
    pub seconds_frames: f64,
    pub seconds_frontend: f64,
    pub seconds_calibrator: f64,
}

/// The nominal system calibration of the simulated rig: its design mounting (camera z
/// along body x, x along y, y along z), no lever arm, scale 1 (the nominal baseline is
/// taken as exact) — what is known before step 2 has estimated anything.
pub fn sim_nominal_system() -> SystemCalibration {
    SystemCalibration {
        lever_arm: Vector3::zeros(),
        rot_cb: Matrix3::new(0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0),
        scale: 1.0,
    }
}

/// The 1σ (px) of the vertical epipolar position under the calibrator's covariance.
fn epipolar_sigma(cal: &Calibrator, bounds: (f64, f64)) -> f64 {
    let est = cal.estimator();
    let s = sigma_summary(est.calibration(), &est.calib_covariance());
    let f = est.calibration().left.f0;
    let v = (2.0 * s.c_px * s.c_px + (f * s.rot_deg.to_radians()).powi(2)).sqrt();
    if v.is_finite() {
        v.clamp(bounds.0, bounds.1)
    } else {
        bounds.1
    }
}

/// Calibrates from images: for each epoch its stereo pair from `frames`, the front end
/// under the calibrator's current estimate and (with `bodies`, the GPS/INS body poses
/// C_b^n, X_b^n in m, one per epoch index) the motion they predict through
/// `nominal_system`, then the rows into the calibrator. `observe` sees every epoch.
pub fn calibrate_images<F: StereoFrames>(
    epochs: &[Epoch],
    frames: &mut F,
    bodies: Option<&[Pose]>,
    nominal_system: &SystemCalibration,
    cal: &mut Calibrator,
    opts: &ImagingOptions,
    mut observe: impl FnMut(&EpochView<'_>),
) -> Result<ImageRun, String> {
    let (w, h) = frames.size();
    let mut left = FrameBuf::new(w, h);
    let mut right = FrameBuf::new(w, h);
    let mut fe = FrontEnd::new(w, h, opts.frontend);
    let mut run = ImageRun {
        docs: Vec::with_capacity(epochs.len()),
        stats: Vec::with_capacity(epochs.len()),
        ..ImageRun::default()
    };
    for e in epochs {
        let k = e.index;
        let t0 = Instant::now();
        frames.load(k, &mut left, &mut right)?;
        let t1 = Instant::now();
        let motion = bodies.and_then(|b| {
            let i = k.checked_sub(1)? as usize;
            Some(RelativeMotion::from_body(
                b.get(i)?,
                b.get(i + 1)?,
                nominal_system,
            ))
        });
        let geo = Geometry {
            calib: cal.estimator().calibration(),
            epipolar_sigma_px: epipolar_sigma(cal, opts.epipolar_sigma_px),
            motion: motion.as_ref(),
        };
        let stats = fe
            .process(k, &left, &right, &geo)
            .map_err(|err| format!("epoch {k}: front end: {err}"))?;
        let t2 = Instant::now();
        let (doc, report) = cal.epoch(k, e.t, fe.rows(), &[]);
        let t3 = Instant::now();
        run.seconds_frames += (t1 - t0).as_secs_f64();
        run.seconds_frontend += (t2 - t1).as_secs_f64();
        run.seconds_calibrator += (t3 - t2).as_secs_f64();
        observe(&EpochView {
            epoch: k,
            rows: fe.rows(),
            stats: &stats,
            doc: &doc,
            report: &report,
        });
        run.docs.push(doc);
        run.stats.push(stats);
    }
    Ok(run)
}

/// A row is an outlier when any of its four pixels lies more than 2 px from where the
/// surface point seen at its previous left pixel projects (true pose and model,
/// occlusion included), or when that point is not visible there (tools/frontend_sim.rs).
pub fn is_outlier(r: &Renderer, row: &Row) -> bool {
    let Some(prev) = row.epoch.checked_sub(1) else {
        return true;
    };
    match r.surface_point(prev, Side::Left, [row.prev[0], row.prev[1]]) {
        Some(x) => !explains(r, row, &x),
        None => true,
    }
}

/// [`is_outlier`], except that a row also passes when the surface point seen at some
/// pixel within `tol` px of its left k−1 pixel (8 points on that circle) projects within
/// 2 px of all four pixels: a corner on an occluding edge sits within a fraction of a
/// pixel of both surfaces, and the ray through its exact sub-pixel position may graze
/// past the foreground the other views saw (or, at a window's recess, hit a background
/// that the right camera sees hidden by a fraction of a pixel). With `tol` = 0.5 (a
/// pixel's own footprint) this counts the rows whose pixels no single surface point
/// explains: the wrong matches.
pub fn is_outlier_within(r: &Renderer, row: &Row, tol: f64) -> bool {
    if !is_outlier(r, row) {
        return false;
    }
    let prev = row.epoch - 1; // is_outlier is true for epoch 0
    (0..8).all(|i| {
        let a = i as f64 * std::f64::consts::FRAC_PI_4;
        let px = [row.prev[0] + tol * a.cos(), row.prev[1] + tol * a.sin()];
        r.surface_point(prev, Side::Left, px)
            .is_none_or(|x| !explains(r, row, &x))
    })
}

/// Whether the point x, visible in all four views of `row`, projects within 2 px of each.
fn explains(r: &Renderer, row: &Row, x: &Vector3<f64>) -> bool {
    let (k, prev) = (row.epoch, row.epoch - 1);
    let views = [
        (prev, Side::Left, [row.prev[0], row.prev[1]]),
        (prev, Side::Right, [row.prev[2], row.prev[3]]),
        (k, Side::Left, [row.cur[0], row.cur[1]]),
        (k, Side::Right, [row.cur[2], row.cur[3]]),
    ];
    views.iter().all(|(e, s, px)| {
        r.project(*e, *s, x)
            .is_some_and(|p| (p[0] - px[0]).hypot(p[1] - px[1]) <= 2.0)
    })
}

/// The simulation's true body poses (C_b^n, X_b^n in m), standing in for the GPS/INS.
pub fn body_poses(truth: &SimTruth) -> Vec<Pose> {
    truth
        .bodies
        .iter()
        .map(|b| Pose {
            rot: b.rot,
            pos: b.pos,
        })
        .collect()
}

/// The result of [`demo`]: the run, its dataset (with truth) and per-epoch outliers.
pub struct Demo {
    pub dataset: Dataset,
    pub run: ImageRun,
    /// Outlier rows per epoch against the renderer's truth: [`is_outlier`] and
    /// [`is_outlier_within`] ±0.5 px.
    pub outliers: Vec<[usize; 2]>,
    pub seconds: f64,
}

/// The paper's simulation over `epochs` epochs, rendered, calibrated from the images
/// from the nominal start (or the truth: a check), mode `mode`, default priors, step 2
/// on the GPS/INS.
pub fn demo(
    seed: u64,
    epochs: usize,
    mode: Mode,
    start_at_truth: bool,
    verbose: bool,
) -> Result<Demo, String> {
    if epochs < 2 {
        return Err("an image run needs at least 2 epochs".into());
    }
    let t0 = Instant::now();
    let (ds, truth) = simulate_with_truth(&SimOptions {
        epochs,
        ..SimOptions::paper(seed)
    });
    let renderer = Renderer::new(
        &truth,
        RenderOptions {
            seed,
            ..RenderOptions::default()
        },
    );
    let start = if start_at_truth {
        truth.stereo.clone()
    } else {
        nominal_calibration(&ds)
    };
    let mut cal = Calibrator::new(
        start,
        config(&ds, mode, &PriorSigmas::default()),
        system_inputs(&ds, ErrorModel::DEFAULT.into()),
        DriftConfig::default(),
    );
    let bodies = body_poses(&truth);
    let mut outliers = Vec::with_capacity(epochs);
    let run = calibrate_images(
        &ds.epochs,
        &mut Rendered(&renderer),
        Some(&bodies),
        &sim_nominal_system(),
        &mut cal,
        &ImagingOptions::default(),
        |v| {
            let count = |wrong: &dyn Fn(&Row) -> bool| v.rows.iter().filter(|r| wrong(r)).count();
            let bad = count(&|r| is_outlier(&renderer, r));
            outliers.push([bad, count(&|r| is_outlier_within(&renderer, r, 0.5))]);
            if verbose {
                let s = v.stats;
                let r = &v.report.stats;
                eprintln!(
                    "epoch {:4}: corners {:4} offered {:4} out of view {:4} lost temporal/stereo/gate {}/{}/{} rows {:4} outliers {:3} new {:4} | accepted {:4} chi2/dof {:.3} {:?}",
                    v.epoch,
                    s.corners,
                    s.offered,
                    s.left_view,
                    s.lost_temporal,
                    s.lost_stereo,
                    s.rejected_gate,
                    s.rows,
                    bad,
                    s.new_tracks,
                    r.accepted,
                    r.chi2 / r.dof.max(1) as f64,
                    v.doc.health.state
                );
            }
        },
    )?;
    Ok(Demo {
        dataset: ds,
        run,
        outliers,
        seconds: t0.elapsed().as_secs_f64(),
    })
}

impl Demo {
    /// Outlier rows over the run: [`is_outlier`], [`is_outlier_within`] ±0.5 px.
    pub fn outlier_counts(&self) -> [usize; 2] {
        self.outliers
            .iter()
            .fold([0, 0], |a, b| [a[0] + b[0], a[1] + b[1]])
    }

    /// Map errors (ray, ideal-point) left and right of the last document vs the truth.
    pub fn map_errors(&self) -> Option<[f64; 4]> {
        let ds = &self.dataset;
        let (last, truth) = (self.run.docs.last()?, ds.truth.as_ref()?);
        let (ln, rn) = (ds.info.left, ds.info.right);
        let (e, t) = (
            last.stereo_calibration(ln, rn),
            truth.stereo_calibration(ln, rn),
        );
        let (w, h) = (ds.info.width, ds.info.height);
        Some([
            map_error(&e.left, &t.left, w, h),
            map_error(&e.right, &t.right, w, h),
            ideal_map_error(&e.left, &t.left, w, h),
            ideal_map_error(&e.right, &t.right, w, h),
        ])
    }

    /// The text `srecal demo --images` prints: counts, timing, then the same table as
    /// `srecal demo` (estimate ± σ, truth, paper SRE2, map errors).
    pub fn summary(&self) -> String {
        let ds = &self.dataset;
        let run = &self.run;
        let n = run.stats.len();
        let tracked = n.saturating_sub(1).max(1) as f64; // epoch 0 has no rows
        let rows: usize = run.stats.iter().map(|s| s.rows).sum();
        let [bad, wrong] = self.outlier_counts();
        let min_rows = run.stats.iter().skip(1).map(|s| s.rows).min().unwrap_or(0);
        let max_rows = run.stats.iter().skip(1).map(|s| s.rows).max().unwrap_or(0);
        let corners: usize = run.stats.iter().map(|s| s.corners).sum();
        let mut s = String::new();
        let _ = writeln!(
            s,
            "images: {n} epochs in {:.1} s wall (frames {:.1} s, front end {:.2} s, calibrator {:.2} s)",
            self.seconds, run.seconds_frames, run.seconds_frontend, run.seconds_calibrator
        );
        let _ = writeln!(
            s,
            "front end: rows per epoch {:.0} (min {min_rows}, max {max_rows}), corners per epoch {:.0}, outliers vs the renderer's truth {bad} of {rows} ({:.2} %), of which no surface point within 0.5 px explains {wrong} ({:.2} %)",
            rows as f64 / tracked,
            corners as f64 / n.max(1) as f64,
            100.0 * bad as f64 / rows.max(1) as f64,
            100.0 * wrong as f64 / rows.max(1) as f64
        );
        if let Some(last) = run.docs.last() {
            let _ = writeln!(s, "health {:?} {:?}", last.health.state, last.health.flags);
            let paper = ds.truth.as_ref().map(|t| {
                let mut p = t.clone();
                crate::report::with_calibration(&mut p, &crate::calib::paper_sre2(ds.info.left));
                p
            });
            s += &table(
                last,
                ds.truth.as_ref(),
                paper.as_ref(),
                (ds.info.width, ds.info.height),
                (ds.info.left.camera(), ds.info.right.camera()),
            );
        }
        s
    }
}

/// The system calibration a configuration's or dataset's `[system]` nominals give: the
/// bore-sight is needed (without it the camera's motion cannot be told from the
/// body's), the lever arm defaults to 0 and the scale is taken as 1.
pub fn nominal_system(n: &crate::dataset::SystemNominal) -> Option<SystemCalibration> {
    Some(SystemCalibration {
        lever_arm: n
            .lever_arm_nominal_m
            .map_or(Vector3::zeros(), Vector3::from),
        rot_cb: crate::so3::from_rotvec_deg(n.rotvec_camera_to_body_nominal_deg?),
        scale: 1.0,
    })
}

/// The image front end as the live pipeline's feature stage: the rows of each paired
/// epoch from its two frames. Motion from the GPS/INS solution the synchroniser
/// interpolated to the previous and this exposure, through a nominal system calibration,
/// when both are there and the epochs are consecutive; otherwise none (the front end's
/// wider no-motion search). The stereo matching uses the calibration given at start
/// (nominal or resumed): the estimator's running estimate does not flow back to this
/// stage (yet), so `epipolar_sigma_px` should cover the start's uncertainty.
pub struct FrontEndFeatures {
    fe: Option<FrontEnd>,
    size: (u32, u32),
    cfg: Config,
    calib: crate::calib::StereoCalibration,
    system: Option<SystemCalibration>,
    pub epipolar_sigma_px: f64,
    prev: Option<(u32, crate::dataset::GpsIns)>,
    tangent: Option<crate::geodesy::Tangent>,
    rows_total: Option<std::sync::Arc<std::sync::atomic::AtomicU64>>,
    /// Epochs the front end refused (frame sizes, a non-finite calibration).
    errors: u64,
}

impl FrontEndFeatures {
    pub fn new(
        calib: crate::calib::StereoCalibration,
        system: Option<SystemCalibration>,
    ) -> FrontEndFeatures {
        FrontEndFeatures {
            fe: None,
            size: (0, 0),
            cfg: ImagingOptions::default().frontend,
            calib,
            system,
            epipolar_sigma_px: 3.0,
            prev: None,
            tangent: None,
            rows_total: None,
            errors: 0,
        }
    }

    pub fn with_config(mut self, cfg: Config) -> Self {
        self.cfg = cfg;
        self
    }

    /// Adds every epoch's row count to `counter` (monitoring, tests).
    pub fn with_counter(mut self, counter: std::sync::Arc<std::sync::atomic::AtomicU64>) -> Self {
        self.rows_total = Some(counter);
        self
    }

    fn motion(&mut self, epoch: &crate::pipeline::Epoch) -> Option<RelativeMotion> {
        let cur = epoch.nav;
        let prev = match cur {
            Some(g) => self.prev.replace((epoch.index, g)),
            None => self.prev.take(),
        };
        let sys = self.system.as_ref()?;
        let (pk, pg) = prev?;
        let cur = cur?;
        if pk.checked_add(1) != Some(epoch.index) {
            return None;
        }
        let tangent = *self.tangent.get_or_insert(crate::geodesy::Tangent {
            lat: pg.lat_deg,
            lon: pg.lon_deg,
            h: pg.h_m,
        });
        // each solution is at its exposure already: converted, not interpolated (a track
        // of the two cost an allocation per epoch)
        let (a, b) = (body_pose(&tangent, &pg)?, body_pose(&tangent, &cur)?);
        Some(RelativeMotion::from_body(&a, &b, sys))
    }

    /// Says the front end's error, at the 1st, 10th, 100th… time.
    fn refused(&mut self, e: &crate::frontend::FrontEndError) {
        self.errors += 1;
        if self.errors == 10u64.pow(self.errors.ilog10()) {
            eprintln!(
                "srecal: features: epoch refused by the front end, no rows ({} so far): {e}",
                self.errors
            );
        }
    }
}

/// A solution's body pose in the tangent frame n (C_b^n, X_b^n), if finite.
fn body_pose(tangent: &crate::geodesy::Tangent, g: &crate::dataset::GpsIns) -> Option<Pose> {
    let (rot, pos) = crate::system::track::body_in(tangent, g);
    (rot.iter().chain(pos.iter()).all(|x| x.is_finite())).then_some(Pose { rot, pos })
}

impl crate::pipeline::FeatureInput for FrontEndFeatures {
    fn rows(&mut self, epoch: &crate::pipeline::Epoch, out: &mut Vec<Row>) {
        let (l, r) = (&epoch.left.buf, &epoch.right.buf);
        let motion = self.motion(epoch);
        // a camera that changed its size rebuilds the front end; the other side then
        // differs from it until it changes too, which `process` refuses
        if self.fe.is_none() || self.size != (l.width, l.height) {
            self.fe = Some(FrontEnd::new(l.width, l.height, self.cfg));
            self.size = (l.width, l.height);
        }
        let Some(fe) = self.fe.as_mut() else {
            return;
        };
        let geo = Geometry {
            calib: &self.calib,
            epipolar_sigma_px: self.epipolar_sigma_px,
            motion: motion.as_ref(),
        };
        if let Err(e) = fe.process(epoch.index, l, r, &geo) {
            self.refused(&e);
            return;
        }
        let room = out.capacity().saturating_sub(out.len());
        let rows = fe.rows();
        out.extend_from_slice(&rows[..rows.len().min(room)]);
        if let Some(c) = &self.rows_total {
            c.fetch_add(
                rows.len().min(room) as u64,
                std::sync::atomic::Ordering::Relaxed,
            );
        }
    }
}
