//! One epoch of the whole calibration, as the offline run and the daemon both do it:
//! step 1, the drift monitors and their re-opening, step 2 on the poses step 1 has
//! finished with, the health state, and the calibration document. Pure: the caller
//! brings the rows, the epoch time and the sensor flags.

use crate::calib::StereoCalibration;
use crate::camera::NI;
use crate::camera::RadialCamera;
use crate::dataset::{GpsIns, Row};
use crate::document::{Document, DriftDoc, HealthState};
use crate::drift::{Group, GroupStat, JumpTest, MAX_WINDOW, ScoreTest};
use crate::estimator::{Config, EpochReport, Estimator, Mode};
use crate::geodesy::Tangent;
use crate::health::{DriftNews, HealthLimits, HealthMachine, assess};
use crate::isolation::Reopening;
use crate::layout::{BASELINE, CALIB, CALIB_DIM, LEFT, RIGHT, WINDOW};
use crate::report::{document, sigma_summary};
use crate::so3;
use crate::state::calib_difference;
use crate::system::filter::{EpochPair, NP, param_difference};
use crate::system::track::TrackConfig;
use crate::system::{GpsInsTrack, PushOutcome, SystemConfig, SystemEstimator};
use heapless::Deque;
use nalgebra::{Matrix3, SMatrix, SVector};

/// Step 1's groups, in the calibration block's layout order.
pub const STEREO_GROUPS: [Group; 3] = [
    Group {
        name: "left intrinsics",
        flag: "DRIFT_INTRINSICS",
        first: LEFT - CALIB,
        len: NI,
    },
    Group {
        name: "right intrinsics",
        flag: "DRIFT_INTRINSICS",
        first: RIGHT - CALIB,
        len: NI,
    },
    Group {
        name: "stereo baseline and rotation",
        flag: "DRIFT_STEREO",
        first: BASELINE - CALIB,
        len: 5,
    },
];

/// Step 2's group: the bore-sight (a knock turns a camera on its mount far more than it
/// moves it, and the lever arm is often partly unobserved).
pub const SYSTEM_GROUPS: [Group; 1] = [Group {
    name: "bore-sight",
    flag: "DRIFT_BORESIGHT",
    first: 3,
    len: 3,
}];

#[derive(Clone, Copy, Debug)]
pub struct DriftConfig {
    pub enabled: bool,
    /// Epochs summed by the sliding test.
    pub window: usize,
    /// False-alarm probability per epoch and group.
    pub alpha: f64,
    /// A detected group is re-opened with process noise of this fraction of its prior 1σ.
    pub reopen_fraction: f64,
    /// With a group alarming, the others significant at this level are re-opened too.
    pub companion_alpha: f64,
    /// Epochs after a re-opening at which the groups that did not move get their
    /// information back ([`crate::isolation`]), and the level of that test.
    pub isolate_after: u32,
    pub isolation_alpha: f64,
}

impl Default for DriftConfig {
    /// α = 1e-9: over 27,000 epochs × 4 groups the union bound allows 1e-4 false alarms
    /// if the statistics were exactly χ²; the margin is for their heavier real tails.
    fn default() -> Self {
        DriftConfig {
            enabled: true,
            window: 8,
            alpha: 1e-9,
            reopen_fraction: 0.25,
            companion_alpha: 1e-3,
            isolate_after: 30,
            isolation_alpha: 1e-3,
        }
    }
}

/// Where step 2's GPS/INS solution comes from.
enum Navigation {
    /// A recorded track, known up front (offline, replays).
    Track(GpsInsTrack),
    /// Live: the solution interpolated to each epoch comes with the epoch; n is the
    /// tangent frame at the first one.
    Live {
        cfg: TrackConfig,
        tangent: Option<Tangent>,
    },
}

/// Pairs over which step 2's rejection rate is judged (10 s at 7.5 Hz).
const STEP2_RECENT: usize = 75;

/// Step 2 beside step 1: fed with each pose as it leaves step 1's window.
struct Step2 {
    nav: Navigation,
    estimator: SystemEstimator,
    drift: ScoreTest<NP, 1>,
    jump: JumpTest,
    /// Whether each of the last pairs was refused (gate or invalid input). A GPS/INS
    /// error model that does not fit the solution (e.g. Gauss–Markov assumed, white
    /// errors delivered) shows as a high rate: the few pairs that pass are a biased
    /// selection, so the estimate must not be trusted.
    recent: Deque<bool, STEP2_RECENT>,
    /// Epochs since a pair last entered `recent`: after STEP2_RECENT of them (the track
    /// ended, the solution stopped) `recent` says nothing of now and is forgotten.
    idle: usize,
}

impl Step2 {
    /// The refused fraction of the recent pairs, once there are enough of them.
    fn reject_fraction(&self) -> Option<f64> {
        (self.recent.len() >= STEP2_RECENT / 3)
            .then(|| self.recent.iter().filter(|&&r| r).count() as f64 / self.recent.len() as f64)
    }
}

impl Step2 {
    fn new(nav: Navigation, cfg: SystemConfig, drift: &DriftConfig) -> Self {
        Step2 {
            nav,
            estimator: SystemEstimator::new(cfg),
            drift: ScoreTest::new(SYSTEM_GROUPS, drift.window, 2 * drift.window, drift.alpha),
            jump: JumpTest::new(drift.alpha),
            recent: Deque::new(),
            idle: 0,
        }
    }
}

pub struct Calibrator {
    est: Estimator<RadialCamera>,
    step2: Option<Step2>,
    drift: ScoreTest<CALIB_DIM, 3>,
    drift_cfg: DriftConfig,
    health: HealthMachine,
    limits: HealthLimits,
    /// Epoch times for step 2, which gets a pose only when step 1 has finished with it.
    times: Deque<(u32, f64, Option<GpsIns>), 32>,
    /// Recent documents: "before" of a drift is the one at the start of the window.
    history: Deque<Document, 17>,
    drift_doc: Option<DriftDoc>,
    /// Step 1 re-opened a group: the poses it finishes with until this epoch carry the
    /// re-convergence, which step 2's jump test must not read as a knock.
    step2_quiet_until: u32,
    /// The last epoch's per-group statistics (step 1's three, then step 2's).
    pub stats: [GroupStat; 4],
    /// Step 1's calibration and marginal square-root information before each of the
    /// last epochs (emptied by a re-opening), and its last re-opening, with the
    /// calibration from before the epochs that alarmed, until isolated.
    past: Deque<(StereoCalibration, SMatrix<f64, CALIB_DIM, CALIB_DIM>), { MAX_WINDOW + 1 }>,
    reopening: Option<(Reopening<CALIB_DIM, 3>, StereoCalibration)>,
}

impl Calibrator {
    pub fn new(
        init: StereoCalibration,
        cfg: Config,
        system: Option<(GpsInsTrack, SystemConfig)>,
        drift_cfg: DriftConfig,
    ) -> Self {
        Self::from_estimator(Estimator::new(init, cfg), system, drift_cfg)
    }

    pub fn from_estimator(
        est: Estimator<RadialCamera>,
        system: Option<(GpsInsTrack, SystemConfig)>,
        mut drift_cfg: DriftConfig,
    ) -> Self {
        if est.config().mode == Mode::Paper && drift_cfg.enabled {
            // The tests need consistent sigmas: paper mode's first-order Gauss–Helmert
            // weights are not (heavy χ² tails at low parallax), and its nominal runs alarm
            // (3 step-1 and 2 bore-sight alarms in 1800 epochs). Statistics still computed.
            eprintln!(
                "srecal: drift detection is off in paper mode (its sigmas are not consistent enough to test against)"
            );
            drift_cfg.enabled = false;
        }
        Calibrator {
            est,
            step2: system.map(|(track, cfg)| Step2::new(Navigation::Track(track), cfg, &drift_cfg)),
            drift: ScoreTest::new(
                STEREO_GROUPS,
                drift_cfg.window,
                2 * drift_cfg.window,
                drift_cfg.alpha,
            ),
            drift_cfg,
            health: HealthMachine::default(),
            limits: HealthLimits::default(),
            times: Deque::new(),
            history: Deque::new(),
            drift_doc: None,
            step2_quiet_until: 0,
            stats: [GroupStat::default(); 4],
            past: Deque::new(),
            reopening: None,
        }
    }

    pub fn estimator(&self) -> &Estimator<RadialCamera> {
        &self.est
    }

    /// Step 1's and step 2's estimators, e.g. to save them.
    pub fn into_parts(self) -> (Estimator<RadialCamera>, Option<SystemEstimator>) {
        (self.est, self.step2.map(|s| s.estimator))
    }

    /// Step 2 on a live GPS/INS solution that comes with each epoch
    /// ([`epoch_with_nav`](Self::epoch_with_nav)) instead of a recorded track.
    pub fn with_live_step2(mut self, cfg: SystemConfig) -> Self {
        // each end is the synchroniser's solution at an exposure (within its own
        // max_gnss_gap_s of a record): the interval between them, however long frames
        // dropped made it, is no gap to interpolate across
        let nav = Navigation::Live {
            cfg: TrackConfig {
                max_gap_s: f64::INFINITY,
                ..cfg.error_model.into()
            },
            tangent: None,
        };
        self.step2 = Some(Step2::new(nav, cfg, &self.drift_cfg));
        self
    }

    /// A calibration resumed after `last` (the saved document). A converged one is
    /// tested for drift from its first epoch: a knock while srecal was down must not
    /// pass as CALIBRATED through the warm-up (with it, a +0.3 px cy shift at the resume
    /// stayed CALIBRATED, 7σ off, for 14 epochs: `tests/persist.rs`). One saved while
    /// re-calibrating after a drift stays so, with its flags and its open drift report,
    /// until it re-converges (and its tests warm up: it is still far from linear).
    pub fn resumed(mut self, last: &Document) -> Self {
        let known: Vec<&'static str> = STEREO_GROUPS
            .iter()
            .chain(&SYSTEM_GROUPS)
            .map(|g| g.flag)
            .collect();
        self.health = HealthMachine::resumed(&last.health, &known);
        if self.health.recalibrating() {
            self.drift_doc = last.drift.clone().filter(|d| d.after.is_none());
        } else {
            self.drift.skip_warmup();
            if let Some(s2) = self.step2.as_mut() {
                s2.drift.skip_warmup();
            }
        }
        self
    }

    /// Live step 2 ([`with_live_step2`](Self::with_live_step2)) continuing the calibration
    /// of a saved one, in this run's frames ([`SystemEstimator::in_new_frames`]); a
    /// snapshot that does not restore is said and step 2 starts afresh.
    pub fn continuing_live_step2(self, snap: &crate::persist::SystemState) -> Self {
        let Some(cfg) = self.step2.as_ref().map(|s| *s.estimator.config()) else {
            return self;
        };
        match SystemEstimator::restore(cfg, snap) {
            Ok(e) => {
                let mut cal = self.with_system_estimator(e.in_new_frames());
                if !cal.health.recalibrating() {
                    // converged already, as in `resumed`
                    if let Some(s2) = cal.step2.as_mut() {
                        s2.drift.skip_warmup();
                    }
                }
                cal
            }
            Err(e) => {
                eprintln!("srecal: saved step-2 state not usable ({e}); step 2 starts afresh");
                self
            }
        }
    }

    /// Replaces step 2's estimator (a resumed one); no effect without step 2's inputs.
    pub fn with_system_estimator(mut self, estimator: SystemEstimator) -> Self {
        if let Some(s2) = self.step2.as_mut() {
            s2.estimator = estimator;
        }
        self
    }

    pub fn system_estimator(&self) -> Option<&SystemEstimator> {
        self.step2.as_ref().map(|s| &s.estimator)
    }

    /// One epoch: its rows, its time on the GPS/INS clock, and the flags the sensors
    /// raise (`GNSS_TIMEOUT`, `CAMERA_TIMEOUT`, `TIME_SYNC`, …), which hold the state out
    /// of `CALIBRATED`.
    pub fn epoch(
        &mut self,
        index: u32,
        t: f64,
        rows: &[Row],
        sensor_flags: &[&str],
    ) -> (Document, EpochReport) {
        self.epoch_with_nav(index, t, rows, sensor_flags, None)
    }

    /// [`epoch`](Self::epoch) with the GPS/INS solution at the epoch's time, for a live
    /// step 2 ([`with_live_step2`](Self::with_live_step2)).
    pub fn epoch_with_nav(
        &mut self,
        index: u32,
        t: f64,
        rows: &[Row],
        sensor_flags: &[&str],
        nav: Option<GpsIns>,
    ) -> (Document, EpochReport) {
        // an epoch again, or out of order: step 1 leaves it out, and so do the drift
        // tests' windows and step 2's times (a statistic of 0 on near-full degrees of
        // freedom would only dilute the window)
        let placed = self
            .est
            .state()
            .slots
            .last()
            .is_none_or(|s| index > s.epoch);
        if placed {
            if self.past.is_full() {
                self.past.pop_front();
            }
            let before = (
                self.est.calibration().clone(),
                self.est.calib_sqrt_information(),
            );
            let _ = self.past.push_back(before);
        }
        let mut rep = self.est.process(index, rows);
        let mut detected: heapless::Vec<&'static str, 4> = heapless::Vec::new();
        if placed && finite(&self.est) && !rep.stats.diverged && index >= 2 {
            let (cal, r) = self.est.before_new_measurements();
            let prior = (cal.clone(), *r);
            self.monitor_stereo(&prior.0, &prior.1, rows, &mut rep, &mut detected);
        }
        if placed && detected.is_empty() {
            self.isolate(index, rows);
        }
        let cov = self.est.calib_covariance();
        let finite = finite(&self.est);
        if placed {
            if self.times.is_full() {
                self.times.pop_front();
            }
            let _ = self.times.push_back((index, t, nav));
        }
        let sigma = sigma_summary(self.est.calibration(), &cov);
        let mut health = assess(&rep.stats, &sigma, finite, &self.limits);
        health
            .flags
            .extend(sensor_flags.iter().map(|f| f.to_string()));
        if !sensor_flags.is_empty() && health.state == HealthState::Calibrated {
            health.state = HealthState::Degraded;
        }
        let mut doc = document(self.est.calibration(), &cov, t, index, health);
        if self.health.recalibrating() {
            // the poses step 1 finishes with carry its re-convergence until WINDOW epochs
            // after it has settled
            self.step2_quiet_until = self.step2_quiet_until.max(index + WINDOW as u32 + 2);
        }
        if rep.stats.accepted < self.limits.min_accepted {
            // the poses around a LOW_FEATURES epoch rest on a handful of points: the jump
            // test's scale, learnt from ordinary epochs, does not describe them
            self.step2_quiet_until = self.step2_quiet_until.max(index + 1);
        }
        let gnss_ok = !sensor_flags.contains(&"GNSS_TIMEOUT");
        if let Some(s2) = self.step2.as_mut() {
            s2.idle += 1;
        }
        if gnss_ok {
            self.push_step2(&rep, &mut detected);
        }
        if let Some(s2) = self.step2.as_mut().filter(|s| s.idle >= STEP2_RECENT) {
            s2.recent.clear(); // OUTLIERS_HIGH of pairs long gone would stay for ever
        }
        self.fill_system(&mut doc);
        doc.health = self.health.step(
            doc.health,
            DriftNews {
                detected: &detected,
                armed: self.drift_armed(),
            },
        );
        self.track_drift(&mut doc, &detected);
        if self.history.is_full() {
            self.history.pop_front();
        }
        let _ = self.history.push_back(doc.clone());
        (doc, rep)
    }

    /// Step 1's score tests; a group that alarms is re-opened now.
    fn monitor_stereo(
        &mut self,
        prior: &StereoCalibration,
        r_prior: &SMatrix<f64, CALIB_DIM, CALIB_DIM>,
        rows: &[Row],
        rep: &mut EpochReport,
        detected: &mut heapless::Vec<&'static str, 4>,
    ) {
        let info = r_prior.transpose() * r_prior;
        let delta = calib_difference(self.est.calibration(), prior).into();
        let stats = self.drift.observe(
            &info,
            &self.est.calib_covariance(),
            &delta,
            &SMatrix::zeros(),
        );
        self.stats[..3].copy_from_slice(&stats);
        if !self.drift_cfg.enabled {
            return;
        }
        // One change often alarms several correlated groups (a right-camera principal
        // point shift and a stereo rotation about y move the right image alike): when one
        // alarms, re-open every group whose window is significant at `companion_alpha`
        // too — re-opening only the one that crossed first lets it absorb the other's
        // change — and undo the epoch, whose rows span the change.
        if !stats.iter().any(|s| s.alarm) {
            return;
        }
        let suspect = |s: &GroupStat| {
            s.alarm
                || (s.sum_dof > 0
                    && s.sum
                        > crate::chi2::quantile(s.sum_dof, 1.0 - self.drift_cfg.companion_alpha))
        };
        let prior_sigma = self.est.config().prior_sigma;
        let mut sigma = SVector::<f64, CALIB_DIM>::zeros();
        let reopened: [bool; 3] = core::array::from_fn(|k| suspect(&stats[k]));
        for (_, g) in STEREO_GROUPS
            .iter()
            .enumerate()
            .filter(|(k, _)| reopened[*k])
        {
            for i in g.first..g.first + g.len {
                sigma[i] = self.drift_cfg.reopen_fraction * prior_sigma[i];
            }
            if !detected.contains(&g.flag) {
                let _ = detected.push(g.flag);
            }
        }
        if !detected.is_empty() {
            // what the groups knew one epoch before the window that alarmed: the epochs
            // in it may already carry the change (a bump at epoch 300 alarms at 301, and
            // epoch 300's update already had bumped views in its tracks)
            let epoch = rep.stats.epoch;
            if let Some((re, _)) = self.reopening.as_mut() {
                re.extend(epoch, reopened, &sigma);
            } else {
                let back = self.past.len().checked_sub(1 + self.drift_cfg.window);
                self.reopening = back.and_then(|k| self.past.iter().nth(k)).map(|(cal, r)| {
                    let re = Reopening::new(epoch, STEREO_GROUPS, reopened, *r, sigma);
                    (re, cal.clone())
                });
            }
            self.past.clear();
            self.est.reopen_after_drift(rows, &sigma, &mut rep.stats);
            self.drift.reset();
            self.step2_quiet_until = rep.stats.epoch.saturating_add(WINDOW as u32 + 2);
        }
    }

    /// `isolate_after` epochs after a re-opening: the groups the data now show did not
    /// move get back what the re-opening took from them.
    fn isolate(&mut self, epoch: u32, rows: &[Row]) {
        let due = |(r, _): &(Reopening<CALIB_DIM, 3>, StereoCalibration)| {
            epoch >= r.epoch.saturating_add(self.drift_cfg.isolate_after)
        };
        let Some((reopening, before)) = self.reopening.take_if(|r| due(r)) else {
            return;
        };
        let d = calib_difference(self.est.calibration(), &before).into();
        let cov = self.est.calib_covariance();
        let Some(v) = reopening.decide(&d, &cov, self.drift_cfg.isolation_alpha) else {
            eprintln!(
                "srecal: epoch {epoch}: the drift of epoch {}: no smaller set of groups \
                 explains it; all re-opened groups re-converge on the new data alone",
                reopening.epoch
            );
            return;
        };
        self.est.fuse_calibration(&before, &v.rows, rows);
        let names = |moved: bool| -> Vec<&str> {
            STEREO_GROUPS
                .iter()
                .zip(v.moved)
                .zip(reopening.reopened())
                .filter(|((_, m), r)| *r && *m == moved)
                .map(|((g, _), _)| g.name)
                .collect()
        };
        let moved = names(true);
        eprintln!(
            "srecal: epoch {epoch}: the drift of epoch {} moved {}; the {} get back what they \
             knew before it (χ² {:.1} < {:.1}, {} dof)",
            reopening.epoch,
            if moved.is_empty() {
                "nothing".to_string()
            } else {
                moved.join(", ")
            },
            names(false).join(", "),
            v.chi2,
            v.threshold,
            v.dof
        );
    }

    /// Hands step 2 the pose step 1 has finished with, and tests the mounting for drift.
    fn push_step2(&mut self, rep: &EpochReport, detected: &mut heapless::Vec<&'static str, 4>) {
        let (Some(s2), Some(fp)) = (self.step2.as_mut(), rep.finalised.as_ref()) else {
            return;
        };
        let at = |k: u32| self.times.iter().find(|(e, _, _)| *e == k);
        let (Some(&(_, t0, g0)), Some(&(_, t1, g1))) = (at(fp.epoch), at(fp.epoch + 1)) else {
            return;
        };
        // Only a fully observed bore-sight is tested: releasing a held direction moves
        // the estimate in a way no linear test expects.
        let observed = |s: &SystemEstimator| {
            s.estimate()
                .is_some_and(|e| e.observed[3..6].iter().all(|&o| o))
        };
        let before = observed(&s2.estimator)
            .then(|| s2.estimator.param_state())
            .flatten();
        let sens_before = s2.estimator.consider_sensitivity();
        let pair = match &mut s2.nav {
            Navigation::Track(track) => EpochPair::from_final_pose(fp, t0, t1, track),
            Navigation::Live { cfg, tangent } => {
                let (Some(g0), Some(g1)) = (g0, g1) else {
                    return; // no solution at one end (GNSS_TIMEOUT): step 1 only
                };
                let frame = *tangent.get_or_insert(Tangent {
                    lat: g0.lat_deg,
                    lon: g0.lon_deg,
                    h: g0.h_m,
                });
                GpsInsTrack::in_frame(&[g0, g1], *cfg, frame)
                    .ok()
                    .and_then(|track| EpochPair::from_final_pose(fp, t0, t1, &track))
            }
        };
        let Some(pair) = pair else {
            return;
        };
        let quiet = fp.epoch < self.step2_quiet_until;
        if quiet {
            s2.jump.reset();
        }
        let jumped = !quiet
            && s2.estimator.param_state().is_some_and(|(c, _)| {
                let (e, sigma) = rotation_residual(&pair, &c.rot_cb);
                s2.jump.observe(e, sigma)
            });
        let refused = match s2.estimator.push(&pair) {
            PushOutcome::Buffered => None,
            PushOutcome::Updated { .. } => Some(false),
            PushOutcome::Rejected { .. } | PushOutcome::Invalid => Some(true),
        };
        if let Some(r) = refused {
            if s2.recent.is_full() {
                s2.recent.pop_front();
            }
            let _ = s2.recent.push_back(r);
            s2.idle = 0;
        }
        if jumped {
            self.reopen_boresight(detected);
            return;
        }
        let Some(s2) = self.step2.as_mut() else {
            return;
        };
        if !observed(&s2.estimator) {
            s2.drift.reset();
            return;
        }
        let (Some((cal0, r0)), Some((cal1, _))) = (before, s2.estimator.param_state()) else {
            return;
        };
        let cov_post = param_covariance(s2);
        // step 1's calibration error moved the estimate by (S⁺ − S⁻)·u: in a turn, where
        // the pairs inform the bore-sight most, it pulls them all one way, which the test
        // would otherwise read as a knock (`tests/drift.rs`, seed 3 at 400 points, a
        // 90° corner: 1.03 × its threshold without a bump; 0.75 with this)
        let shared = match (sens_before, s2.estimator.consider_sensitivity()) {
            (Some(a), Some(b)) => (b - a) * (b - a).transpose(),
            _ => SMatrix::zeros(),
        };
        let stats = s2.drift.observe(
            &(r0.transpose() * r0),
            &cov_post,
            &param_difference(&cal1, &cal0),
            &shared,
        );
        self.stats[3] = stats[0];
        if stats[0].alarm {
            self.reopen_boresight(detected);
        }
    }

    fn reopen_boresight(&mut self, detected: &mut heapless::Vec<&'static str, 4>) {
        let Some(s2) = self.step2.as_mut().filter(|_| self.drift_cfg.enabled) else {
            return;
        };
        let g = SYSTEM_GROUPS[0];
        let prior = s2.estimator.estimate().map_or([0.0; NP], |e| e.prior_sigma);
        let sigma: [f64; 3] =
            core::array::from_fn(|i| self.drift_cfg.reopen_fraction * prior[g.first + i]);
        s2.estimator.reopen(g.first, &sigma);
        s2.drift.reset();
        s2.jump.reset();
        let _ = detected.push(g.flag);
    }

    /// Whether every enabled drift test can alarm (step 2's counts once it tests, i.e.
    /// once the bore-sight is observed: until then LOW_EXCITATION holds the state).
    fn drift_armed(&self) -> bool {
        !self.drift_cfg.enabled
            || (self.drift.armed()
                && self.step2.as_ref().is_none_or(|s| {
                    s.drift.armed() || s.estimator.estimate().is_none_or(|e| e.low_excitation)
                }))
    }

    /// The system block of the document.
    fn fill_system(&self, doc: &mut Document) {
        let Some(s2) = self.step2.as_ref() else {
            return;
        };
        let degrade = |doc: &mut Document, flag: &str, to: HealthState| {
            if !doc.health.flags.iter().any(|f| f == flag) {
                doc.health.flags.push(flag.into());
            }
            if doc.health.state == HealthState::Calibrated {
                doc.health.state = to;
            }
        };
        let Some(e) = s2.estimator.estimate() else {
            // the bore-sight waits for turns to start from
            degrade(doc, "LOW_EXCITATION", HealthState::Converging);
            return;
        };
        if !e.is_finite() {
            // no number a consumer could apply: step 1's part is still good
            degrade(doc, "DIVERGED", HealthState::Degraded);
            return;
        }
        doc.system = Some(e.to_system_doc());
        if s2
            .reject_fraction()
            .is_some_and(|f| f > self.limits.max_reject_fraction)
        {
            degrade(doc, "OUTLIERS_HIGH", HealthState::Degraded);
        }
        if e.low_excitation {
            // never CALIBRATED while a needed direction is not observed
            degrade(doc, "LOW_EXCITATION", HealthState::Converging);
        }
        if !self.limits.system_small(&e.sigma) && doc.health.state == HealthState::Calibrated {
            doc.health.state = HealthState::Converging;
        }
    }

    /// Opens a drift report at detection (with the values from the start of the window)
    /// and closes it with the re-converged values.
    fn track_drift(&mut self, doc: &mut Document, detected: &[&'static str]) {
        if !detected.is_empty() {
            let start = self.history.len().saturating_sub(self.drift_cfg.window);
            let before = self.history.iter().nth(start).unwrap_or(doc).values();
            let mut groups: Vec<String> = detected.iter().map(|s| s.to_string()).collect();
            if let Some(open) = self.drift_doc.as_ref().filter(|d| d.after.is_none()) {
                for g in &open.groups {
                    if !groups.contains(g) {
                        groups.push(g.clone());
                    }
                }
            }
            eprintln!(
                "srecal: epoch {}: drift detected ({}); the groups are re-opened",
                doc.epoch,
                groups.join(", ")
            );
            self.drift_doc = Some(DriftDoc {
                groups,
                detected_epoch: doc.epoch,
                before,
                after: None,
            });
        } else if let Some(d) = self.drift_doc.as_mut() {
            if d.after.is_some() {
                self.drift_doc = None; // reported once with its after-values
            } else if !self.health.recalibrating() {
                d.after = Some(doc.values());
                eprintln!(
                    "srecal: epoch {}: re-converged after the drift of epoch {}",
                    doc.epoch, d.detected_epoch
                );
            }
        }
        doc.drift = self.drift_doc.clone();
    }
}

/// e = log(B̂ᵀ · Ĉ_c^bᵀ ΔC_b Ĉ_c^b): the pair's camera rotation increment against the
/// body's seen through the bore-sight (camera frame at t1), and step 1's 1σ of it.
fn rotation_residual(pair: &EpochPair, rot_cb: &Matrix3<f64>) -> ([f64; 3], [f64; 3]) {
    let body = pair.nav0.rot_bn.transpose() * pair.nav1.rot_bn;
    let e = so3::log(&(pair.rot_rel.transpose() * rot_cb.transpose() * body * rot_cb));
    // the track's interpolation allowance at either end (non-zero next to a kink of the
    // angular rate, e.g. entering a sharp corner), on every axis: the robust scale of the
    // recent residuals cannot know it, and without it a 90° corner entered at 1.6 rad/s
    // read as a 0.5° jump (white GPS/INS errors, 250 points per epoch)
    let interp: f64 = [&pair.nav0, &pair.nav1]
        .iter()
        .flat_map(|n| n.sigma_interp[3..6].iter())
        .map(|s| s * s)
        .sum();
    (
        [e.x, e.y, e.z],
        core::array::from_fn(|i| {
            let var = pair.cov[(i, i)] + pair.sens.row(i).norm_squared();
            (var.max(0.0) + interp).sqrt()
        }),
    )
}

fn finite(est: &Estimator<RadialCamera>) -> bool {
    est.calib_covariance().iter().all(|x| x.is_finite())
        && est.calibration().baseline.iter().all(|x| x.is_finite())
}

/// Step 2's marginal parameter covariance in state order (internal units).
fn param_covariance(s2: &Step2) -> SMatrix<f64, NP, NP> {
    let Some((_, r)) = s2.estimator.param_state() else {
        return SMatrix::from_element(f64::NAN);
    };
    crate::system::filter::upper_inverse(&r)
        .map(|inv| inv * inv.transpose())
        .unwrap_or_else(|| SMatrix::from_element(f64::NAN))
}
