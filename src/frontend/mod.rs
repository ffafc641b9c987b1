//! The image front end: Harris corners bucketed over the image, epipolar SAD stereo
//! matching under the current calibration estimate, and temporal matching predicted by
//! the GPS/INS (or IMU) motion, producing the 4-view rows (left/right at k−1 and k, with
//! track ids) that [`crate::estimator::Estimator::process`] consumes.
//!
//! Per stereo frame, [`FrontEnd::process`]:
//! 1. tracks every feature of the previous frame: predicted into the current left image
//!    from the motion and its stereo depth, searched over a small window, refined; with a
//!    motion, a feature predicted outside either image has left the view and its track
//!    ends (searching about its old pixel instead locked onto look-alikes: half of the
//!    outlier rows on the rendered replica, a periodic façade translating by about its
//!    period per epoch);
//! 2. matches each tracked feature into the current right image (epipolar band,
//!    left-right check); a feature that fails either step ends its track. Both matches
//!    (and the stereo match of a new corner) are checked for a depth discontinuity
//!    across the patch ([`stereo::neighbours_consistent`]): the patches a few px to
//!    either side (in stereo also above and below) must move like the centre (occlusion
//!    edges were most of the outlier rows on the rendered replica);
//! 3. with a motion, rejects tracks whose left or right pixel departs from its
//!    prediction by more than `gate_px` after removing the median departure (the
//!    motion's own error moves all predictions alike);
//! 4. emits one row per surviving track: its pixels at k−1 are exactly those its row of
//!    k−1 carried for k−1 (conventions.md: consecutive rows of one track share them);
//! 5. detects corners and starts new tracks (stereo-matched) in the grid cells that
//!    hold fewer than their share of features, away from existing ones.
//!
//! Every buffer is allocated by [`FrontEnd::new`]; `process` does not allocate.

pub mod evaluate;
pub mod harris;
pub mod image;
pub mod sad;
pub mod stereo;
pub mod subpixel;
pub mod synthetic;
pub mod temporal;

use crate::calib::ray_and_inverse_depth;
use crate::calib::{StereoCalibration, SystemCalibration};
use crate::capture::FrameBuf;
use crate::dataset::Row;
use crate::pose::Pose;
use harris::{CELLS, Harris, HarrisConfig, cell_of};
use image::{Exposure, Padded};
use nalgebra::{Matrix3, Vector3};
use std::time::Instant;
use stereo::{MatchLimits, StereoMatcher, StereoReject, StereoSearch};
use temporal::{Feature, TemporalMatcher, predict};

/// Most features (tracks) alive at once, and so most rows per frame.
pub const MAX_FEATURES: usize = 1024;

/// The left camera's motion from the previous exposure (k−1) to this one (k): a point
/// with coordinates x_{k−1} in the left camera frame cL at k−1 (conventions.md: OpenCV
/// axes) has coordinates x_k = rot · x_{k−1} + trans in cL at k. So rot = C_{c,k−1}^{c,k}
/// = (C_{c,k}^{n'})ᵀ C_{c,k−1}^{n'} and trans = −(C_{c,k}^{n'})ᵀ ΔX_k, in the units of
/// the calibration's baseline (datum units: metres / s_c).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RelativeMotion {
    pub rot: Matrix3<f64>,
    pub trans: Vector3<f64>,
}

impl RelativeMotion {
    /// From the left camera poses (C_c^{n'}, X_L^{n'}) at k−1 and k.
    pub fn from_poses(prev: &Pose, cur: &Pose) -> RelativeMotion {
        let ct = cur.rot.transpose();
        RelativeMotion {
            rot: ct * prev.rot,
            trans: ct * (prev.pos - cur.pos),
        }
    }

    /// From GPS/INS body poses (C_b^n, X_b^n in metres) at k−1 and k through the system
    /// calibration: C_c^n = C_b^n · C_c^b, X_L^n = X_b^n + C_b^n · la, then metres →
    /// datum units by 1/s_c.
    pub fn from_body(prev: &Pose, cur: &Pose, sys: &SystemCalibration) -> RelativeMotion {
        let cam = |b: &Pose| Pose {
            rot: b.rot * sys.rot_cb,
            pos: (b.pos + b.rot * sys.lever_arm) / sys.scale,
        };
        RelativeMotion::from_poses(&cam(prev), &cam(cur))
    }
}

/// What the front end knows about the rig for one frame.
#[derive(Clone, Copy, Debug)]
pub struct Geometry<'a> {
    /// The current calibration estimate.
    pub calib: &'a StereoCalibration,
    /// 1σ (px) of the vertical position of the epipolar curve under the estimate's
    /// uncertainty; the stereo search band is ± ⌈3σ⌉ + 1 rows (at most 12).
    pub epipolar_sigma_px: f64,
    /// The motion since the previous frame, when a GPS/INS or IMU provides it.
    pub motion: Option<&'a RelativeMotion>,
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Config {
    pub harris: HarrisConfig,
    /// Features kept alive (≤ [`MAX_FEATURES`]), shared equally among the grid cells.
    pub max_features: usize,
    /// Nearest stereo depth searched (baseline units): sets the disparity range.
    pub min_depth: f64,
    pub limits: MatchLimits,
    /// Uniqueness ratio of temporal matches (best < ratio · runner-up), which need less
    /// of it than stereo ones: the departure gate checks them against the prediction.
    pub temporal_uniqueness: f64,
    /// Temporal search half-window (px) about a motion prediction, and without one.
    pub radius: i32,
    pub radius_no_motion: i32,
    /// Nearest a new corner may be to an existing feature (px).
    pub min_distance_px: f64,
    /// Largest departure (px) of a track's pixels from the motion prediction after the
    /// median departure is removed; `f64::INFINITY` disables the gate.
    pub gate_px: f64,
    /// Depth-discontinuity check of stereo matches (new and continued tracks): the
    /// patches this many px to either side of a corner must match within `edge_tol_px`
    /// of its own displacement ([`stereo::neighbours_consistent`]); 0 disables it.
    pub edge_offset_px: i32,
    pub edge_tol_px: i32,
    /// Largest mean SAD (grey levels) of a neighbour's best match in that check.
    pub edge_max_mean_sad: f64,
    /// The same check on temporal matches (the image motion of the neighbours), with
    /// its own offset (0 disables it; negative: the neighbours left and right only) and
    /// the same tolerance.
    pub temporal_edge_offset_px: i32,
    /// Whether the stereo check also applies to continued tracks (else to new ones only).
    pub edge_continued: bool,
    /// Largest departure (px) of a track's disparity change (right departure minus left
    /// departure, u and v) from its prediction after the median is removed: the
    /// 4-view depth consistency (a point transported by the motion keeps its depth);
    /// `f64::INFINITY` disables it.
    pub disparity_gate_px: f64,
}

impl Default for Config {
    fn default() -> Self {
        Config {
            harris: HarrisConfig {
                per_cell: 60,
                ..HarrisConfig::default()
            },
            max_features: 900,
            min_depth: 4.0,
            // measured on the rendered replica (frontend_sim): 24 / 0.9 / 3 px left
            // 7.2 % outlier rows, these 5.5 % at two thirds of the rows; with the
            // discontinuity check (5 px stereo, 3 px temporal) and 60 corners per cell
            // 6 px apart, 3.97 % at 176 rows per epoch (5.51 % at 185 before); ending
            // the tracks predicted out of view, 2.00 % at 173 (the rest: corners on
            // occluding edges, 0.63 % with ±0.5 px attribution, see frontend_sim)
            limits: MatchLimits {
                max_mean_sad: 20.0,
                uniqueness: 0.8,
            },
            // 0.8 as in stereo ended a quarter of the tracks per epoch as ambiguous on
            // the replica's brick and window texture; 0.9: 213 rows per epoch against
            // 173, 1.79 % outliers against 2.00 % (0.55 % against 0.63 % with ±0.5 px)
            temporal_uniqueness: 0.9,
            radius: 6,
            radius_no_motion: 15,
            min_distance_px: 6.0,
            gate_px: 2.0,
            edge_offset_px: 5,
            edge_tol_px: 1,
            edge_max_mean_sad: 30.0,
            // left and right neighbours only: the check compares horizontal motion,
            // which the vertical ones add little to (image_acceptance, seeds 1–5: ray
            // map 0.21–0.61 px against 0.26–0.66 with all four, wrong rows 0.60–0.94 %
            // against 0.49–0.93 %), at 4 % of the frame time
            temporal_edge_offset_px: -3,
            edge_continued: true,
            disparity_gate_px: f64::INFINITY,
        }
    }
}

/// Counts of one frame.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct FrameStats {
    /// Corners detected in the cells open for new tracks.
    pub corners: usize,
    /// Features of the previous frame offered for tracking.
    pub offered: usize,
    /// Tracks ended because the motion predicts them out of either image.
    pub left_view: usize,
    /// Tracks whose temporal search failed.
    pub lost_temporal: usize,
    pub lost_stereo: usize,
    pub rejected_gate: usize,
    /// Rows emitted (tracks continued into this frame).
    pub rows: usize,
    pub new_tracks: usize,
    /// New corners that failed stereo matching, by the left-right check among others.
    pub new_rejected: usize,
    pub new_rejected_lr: usize,
    pub features: usize,
    /// Wall time (µs) of the stages: continuing tracks (temporal and stereo matching of
    /// the previous features, the gate), corner detection (integer corners), starting new
    /// tracks (sub-pixel refinement of the corners used, stereo).
    pub micros_track: u32,
    pub micros_detect: u32,
    pub micros_start: u32,
}

#[derive(Clone, Debug, PartialEq)]
pub enum FrontEndError {
    /// An image of another size than the front end was built for.
    FrameSize {
        expected: (u32, u32),
        got: (u32, u32),
    },
    /// The calibration or motion holds a NaN or infinity.
    NonFinite,
    /// Frames smaller than [`MIN_SIDE`] on a side hold no usable patch.
    TooSmall { got: (u32, u32) },
}

/// Smallest image side the front end takes (px): a patch, its margin, and room to move.
pub const MIN_SIDE: u32 = 16;

impl std::fmt::Display for FrontEndError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            FrontEndError::FrameSize { expected, got } => write!(
                f,
                "frame is {}×{}, the front end was built for {}×{}",
                got.0, got.1, expected.0, expected.1
            ),
            FrontEndError::NonFinite => write!(f, "calibration or motion is not finite"),
            FrontEndError::TooSmall { got } => write!(
                f,
                "frame is {}×{}: the front end needs at least {MIN_SIDE}×{MIN_SIDE}",
                got.0, got.1
            ),
        }
    }
}

impl std::error::Error for FrontEndError {}

/// A continued track before the gate: the feature now and its pixels at k−1, with the
/// departures of its left and right pixels from their predictions.
#[derive(Clone, Copy, Debug)]
struct Candidate {
    feature: Feature,
    prev: [f64; 4],
    departure: [f64; 4],
}

pub struct FrontEnd {
    width: u32,
    height: u32,
    cfg: Config,
    harris: Harris,
    left: Padded,
    right: Padded,
    prev_left: Padded,
    stereo: StereoMatcher,
    temporal: TemporalMatcher,
    prev: Vec<Feature>,
    cur: Vec<Feature>,
    candidates: Vec<Candidate>,
    scratch: Vec<f64>,
    rows: Vec<Row>,
    occupancy: Occupancy,
    per_cell: [usize; CELLS],
    next_id: u64,
    prev_epoch: Option<u32>,
    /// The exposure of `prev_left` as captured.
    prev_exposure: Exposure,
}

impl FrontEnd {
    pub fn new(width: u32, height: u32, cfg: Config) -> FrontEnd {
        let (w, h) = (width as usize, height as usize);
        FrontEnd {
            width,
            height,
            cfg: Config {
                max_features: cfg.max_features.min(MAX_FEATURES),
                ..cfg
            },
            harris: Harris::new(w, h),
            left: Padded::new(w, h),
            right: Padded::new(w, h),
            prev_left: Padded::new(w, h),
            stereo: StereoMatcher::default(),
            temporal: TemporalMatcher::default(),
            prev: Vec::with_capacity(MAX_FEATURES),
            cur: Vec::with_capacity(MAX_FEATURES),
            candidates: Vec::with_capacity(MAX_FEATURES),
            scratch: Vec::with_capacity(MAX_FEATURES),
            rows: Vec::with_capacity(MAX_FEATURES),
            occupancy: Occupancy::new(w, h, cfg.min_distance_px),
            per_cell: [0; CELLS],
            next_id: 0,
            prev_epoch: None,
            prev_exposure: Exposure::NONE,
        }
    }

    pub fn config(&self) -> &Config {
        &self.cfg
    }

    /// The rows of the last processed frame (epoch k: pixels at k and k−1, track ids).
    pub fn rows(&self) -> &[Row] {
        &self.rows
    }

    /// The features alive after the last frame (their pixels at that frame).
    pub fn features(&self) -> &[Feature] {
        &self.prev
    }

    /// Processes the stereo frame of `epoch`. Tracks continue only from `epoch − 1`;
    /// after a gap every track ends (rows need both epochs) and new ones start.
    pub fn process(
        &mut self,
        epoch: u32,
        left: &FrameBuf,
        right: &FrameBuf,
        geo: &Geometry<'_>,
    ) -> Result<FrameStats, FrontEndError> {
        self.check(left, right, geo)?;
        std::mem::swap(&mut self.left, &mut self.prev_left);
        self.left.load(left);
        self.right.load(right);
        // the right image and the previous left (used only against this left, and only
        // now) take this left image's exposure: SAD compares raw grey levels
        let exposure = self.left.exposure();
        self.right.match_exposure(&self.right.exposure(), &exposure);
        let prev = std::mem::replace(&mut self.prev_exposure, exposure);
        let continues = self
            .prev_epoch
            .is_some_and(|p| p.checked_add(1) == Some(epoch));
        if continues {
            self.prev_left.match_exposure(&prev, &exposure);
        }
        self.rows.clear();
        self.cur.clear();
        let mut stats = FrameStats::default();
        let t0 = Instant::now();
        if continues {
            self.continue_tracks(geo, &mut stats);
            self.gate(geo, &mut stats);
            self.emit(epoch, &mut stats);
        }
        let t1 = Instant::now();
        let open = self.open_cells();
        self.harris.detect_integer_in(left, &self.cfg.harris, &open);
        let t2 = Instant::now();
        self.start_tracks(left, geo, &mut stats);
        let micros = |a: Instant, b: Instant| (b - a).as_micros().min(u32::MAX as u128) as u32;
        stats.micros_track = micros(t0, t1);
        stats.micros_detect = micros(t1, t2);
        stats.micros_start = micros(t2, Instant::now());
        std::mem::swap(&mut self.prev, &mut self.cur);
        self.prev_epoch = Some(epoch);
        stats.features = self.prev.len();
        Ok(stats)
    }

    fn check(
        &self,
        left: &FrameBuf,
        right: &FrameBuf,
        geo: &Geometry<'_>,
    ) -> Result<(), FrontEndError> {
        for img in [left, right] {
            if img.width < MIN_SIDE || img.height < MIN_SIDE {
                return Err(FrontEndError::TooSmall {
                    got: (img.width, img.height),
                });
            }
            if img.width != self.width
                || img.height != self.height
                || img.data.len() != self.width as usize * self.height as usize
            {
                return Err(FrontEndError::FrameSize {
                    expected: (self.width, self.height),
                    got: (img.width, img.height),
                });
            }
        }
        let c = geo.calib;
        let finite = c
            .left
            .p
            .iter()
            .chain(c.right.p.iter())
            .all(|x| x.is_finite())
            && c.baseline
                .iter()
                .chain(c.rot_rl.iter())
                .all(|x| x.is_finite())
            && geo.epipolar_sigma_px.is_finite()
            && geo
                .motion
                .is_none_or(|m| m.rot.iter().chain(m.trans.iter()).all(|x| x.is_finite()));
        if finite {
            Ok(())
        } else {
            Err(FrontEndError::NonFinite)
        }
    }

    fn search<'a>(&self, geo: &Geometry<'a>) -> StereoSearch<'a> {
        StereoSearch {
            calib: geo.calib,
            rho_max: 1.0 / self.cfg.min_depth.max(1e-3),
            // capped in f64: a huge σ must not overflow the cast
            band: ((3.0 * geo.epipolar_sigma_px.max(0.0)).ceil().min(11.0) as i32 + 1),
            window: self.cfg.radius,
            limits: self.cfg.limits,
            edge: self.edge(),
        }
    }

    fn edge(&self) -> Option<(i32, i32, f64)> {
        (self.cfg.edge_offset_px != 0).then_some((
            self.cfg.edge_offset_px,
            self.cfg.edge_tol_px,
            self.cfg.edge_max_mean_sad,
        ))
    }

    /// Steps 1–2: temporal then stereo matching of every previous feature.
    fn continue_tracks(&mut self, geo: &Geometry<'_>, stats: &mut FrameStats) {
        let mut search = self.search(geo);
        if !self.cfg.edge_continued {
            search.edge = None;
        }
        self.candidates.clear();
        stats.offered = self.prev.len();
        let (w, h) = (self.width as f64, self.height as f64);
        let inside = |p: [f64; 2]| p[0] >= 0.0 && p[1] >= 0.0 && p[0] <= w - 1.0 && p[1] <= h - 1.0;
        for f in &self.prev {
            let predicted = geo.motion.and_then(|m| predict(geo.calib, m, f));
            let (centre, radius) = match (geo.motion, predicted) {
                (None, _) => (f.left, self.cfg.radius_no_motion),
                (Some(_), Some(p)) if inside(p[0]) && inside(p[1]) => (p[0], self.cfg.radius),
                // with a motion, a point predicted out of either image (or of the model's
                // region) has left the view: searching about its old pixel instead would
                // lock onto whatever looks alike there (on the replica: a periodic
                // façade translating by about its period per epoch)
                (Some(_), _) => {
                    stats.left_view += 1;
                    continue;
                }
            };
            let Ok(left) = self.temporal.track(
                &self.prev_left,
                &self.left,
                f,
                centre,
                radius,
                &MatchLimits {
                    uniqueness: self.cfg.temporal_uniqueness,
                    ..self.cfg.limits
                },
                (self.cfg.temporal_edge_offset_px != 0).then_some((
                    self.cfg.temporal_edge_offset_px,
                    self.cfg.edge_tol_px,
                    self.cfg.edge_max_mean_sad,
                )),
            ) else {
                stats.lost_temporal += 1;
                continue;
            };
            // the right pixel moved like the left one, give or take the disparity change
            let expected =
                predicted.map(|p| [p[1][0] + left[0] - p[0][0], p[1][1] + left[1] - p[0][1]]);
            let Ok(m) = self
                .stereo
                .match_left(&self.left, &self.right, &search, left, expected)
            else {
                stats.lost_stereo += 1;
                continue;
            };
            let (ray, rho) = ray_and_inverse_depth(geo.calib, left, m.right);
            let departure = match predicted {
                Some(p) => [
                    left[0] - p[0][0],
                    left[1] - p[0][1],
                    m.right[0] - p[1][0],
                    m.right[1] - p[1][1],
                ],
                None => [0.0; 4],
            };
            self.candidates.push(Candidate {
                feature: Feature {
                    id: f.id,
                    left,
                    right: m.right,
                    ray,
                    rho,
                },
                prev: [f.left[0], f.left[1], f.right[0], f.right[1]],
                departure,
            });
        }
    }

    /// Step 3: the median-centred departure gate (only with a motion).
    fn gate(&mut self, geo: &Geometry<'_>, stats: &mut FrameStats) {
        if geo.motion.is_none() || !self.cfg.gate_px.is_finite() || self.candidates.is_empty() {
            return;
        }
        let disparity = |c: &Candidate, i: usize| match i {
            4 => c.departure[2] - c.departure[0],
            5 => c.departure[3] - c.departure[1],
            _ => c.departure[i],
        };
        let mut median = [0.0; 6];
        for (i, m) in median.iter_mut().enumerate() {
            self.scratch.clear();
            self.scratch
                .extend(self.candidates.iter().map(|c| disparity(c, i)));
            let mid = self.scratch.len() / 2;
            *m = *self.scratch.select_nth_unstable_by(mid, f64::total_cmp).1;
        }
        let gate = self.cfg.gate_px;
        let dgate = self.cfg.disparity_gate_px;
        let before = self.candidates.len();
        self.candidates.retain(|c| {
            (0..6).all(|i| (disparity(c, i) - median[i]).abs() <= if i < 4 { gate } else { dgate })
        });
        stats.rejected_gate = before - self.candidates.len();
    }

    /// Step 4: rows of the surviving tracks, which become this frame's features.
    fn emit(&mut self, epoch: u32, stats: &mut FrameStats) {
        for c in &self.candidates {
            let f = &c.feature;
            self.rows.push(Row {
                epoch,
                cur: [f.left[0], f.left[1], f.right[0], f.right[1]],
                prev: c.prev,
                track: Some(f.id),
            });
            self.cur.push(*f);
        }
        stats.rows = self.rows.len();
    }

    /// The grid cells that hold fewer than their share of the continued tracks: the
    /// only ones that take new tracks, and so the only ones corners are detected in.
    fn open_cells(&mut self) -> [bool; CELLS] {
        let (w, h) = (self.width as usize, self.height as usize);
        self.per_cell = [0; CELLS];
        for f in &self.cur {
            self.per_cell[cell_of(f.left[0], f.left[1], w, h)] += 1;
        }
        let room = self.cur.len() < self.cfg.max_features;
        std::array::from_fn(|c| room && self.per_cell[c] < self.quota())
    }

    fn quota(&self) -> usize {
        self.cfg.max_features.div_ceil(CELLS)
    }

    /// Step 5: new tracks from this frame's corners (detected in the open cells).
    fn start_tracks(&mut self, img: &FrameBuf, geo: &Geometry<'_>, stats: &mut FrameStats) {
        self.occupancy.clear();
        for f in &self.cur {
            self.occupancy.mark(f.left);
        }
        let quota = self.quota();
        let search = self.search(geo);
        for cell in 0..CELLS {
            for corner in self.harris.cell(cell) {
                stats.corners += 1;
                if self.per_cell[cell] >= quota || self.cur.len() >= self.cfg.max_features {
                    continue;
                }
                let p = harris::subpixel(img, corner);
                if self.occupancy.near(p) {
                    continue;
                }
                match self
                    .stereo
                    .match_left(&self.left, &self.right, &search, p, None)
                {
                    Ok(m) => {
                        let (ray, rho) = ray_and_inverse_depth(geo.calib, p, m.right);
                        self.cur.push(Feature {
                            id: self.next_id,
                            left: p,
                            right: m.right,
                            ray,
                            rho,
                        });
                        self.next_id += 1;
                        self.occupancy.mark(p);
                        self.per_cell[cell] += 1;
                        stats.new_tracks += 1;
                    }
                    Err(e) => {
                        stats.new_rejected += 1;
                        if e == StereoReject::LeftRight {
                            stats.new_rejected_lr += 1;
                        }
                    }
                }
            }
        }
    }
}

/// Which parts of the image already hold a feature: one slot per square of side
/// `min_distance`, holding the first feature that fell in it.
struct Occupancy {
    cell: f64,
    cols: usize,
    rows: usize,
    slots: Vec<Option<[f64; 2]>>,
}

impl Occupancy {
    fn new(width: usize, height: usize, min_distance: f64) -> Occupancy {
        let cell = min_distance.max(1.0);
        let cols = (width as f64 / cell).ceil() as usize + 1;
        let rows = (height as f64 / cell).ceil() as usize + 1;
        Occupancy {
            cell,
            cols,
            rows,
            slots: vec![None; cols * rows],
        }
    }

    fn clear(&mut self) {
        self.slots.fill(None);
    }

    fn slot(&self, p: [f64; 2]) -> (usize, usize) {
        let c = ((p[0] / self.cell).max(0.0) as usize).min(self.cols - 1);
        let r = ((p[1] / self.cell).max(0.0) as usize).min(self.rows - 1);
        (c, r)
    }

    fn mark(&mut self, p: [f64; 2]) {
        let (c, r) = self.slot(p);
        let s = &mut self.slots[r * self.cols + c];
        if s.is_none() {
            *s = Some(p);
        }
    }

    /// Whether a feature lies within `cell` of p (the slots of p's and the 8 around).
    fn near(&self, p: [f64; 2]) -> bool {
        let (c, r) = self.slot(p);
        let d2 = self.cell * self.cell;
        for rr in r.saturating_sub(1)..(r + 2).min(self.rows) {
            for cc in c.saturating_sub(1)..(c + 2).min(self.cols) {
                if let Some(q) = self.slots[rr * self.cols + cc] {
                    if (q[0] - p[0]).powi(2) + (q[1] - p[1]).powi(2) < d2 {
                        return true;
                    }
                }
            }
        }
        false
    }
}
