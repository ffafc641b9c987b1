//! Step-1 health: a pure function of the filter's own evidence. A consumer may apply a
//! calibration only in `CALIBRATED`, so that state needs small sigmas AND residuals that
//! agree with the noise model.

use crate::document::{HealthDoc, HealthState};
use crate::estimator::EpochStats;

/// Limits for `CALIBRATED` (file units) and for the flags.
#[derive(Clone, Copy, Debug)]
pub struct HealthLimits {
    pub max_sigma_f_px: f64,
    pub max_sigma_c_px: f64,
    pub max_sigma_rot_deg: f64,
    /// The baseline's direction (its y/z sigmas over its length): 0.5° is 5.7 mm on the
    /// paper's 0.65 m, 0.26 px at 15 m.
    pub max_sigma_baseline_deg: f64,
    /// Each camera's ray map ([`crate::metrics::ray_map_sigma`]): all six intrinsics
    /// together, so that k1..k3 count too.
    pub max_sigma_map_px: f64,
    /// Step 2 (absolute: "observed" is relative to the prior, and a loose prior made
    /// loose estimates observed): lever arm per axis (m), bore-sight per axis (deg),
    /// scale (relative).
    pub max_sigma_lever_m: f64,
    pub max_sigma_boresight_deg: f64,
    pub max_sigma_scale: f64,
    /// χ²/dof of the accepted measurements above this means the model does not fit.
    pub max_chi2_per_dof: f64,
    pub min_accepted: usize,
    pub max_reject_fraction: f64,
}

impl Default for HealthLimits {
    fn default() -> Self {
        HealthLimits {
            max_sigma_f_px: 1.0,
            max_sigma_c_px: 0.5,
            max_sigma_rot_deg: 0.02,
            max_sigma_baseline_deg: 0.5,
            max_sigma_map_px: 0.3,
            max_sigma_lever_m: 0.1,
            max_sigma_boresight_deg: 0.1,
            max_sigma_scale: 0.005,
            max_chi2_per_dof: 1.5,
            min_accepted: 20,
            max_reject_fraction: 0.3,
        }
    }
}

/// Largest sigmas of the calibration, file units.
#[derive(Clone, Copy, Debug)]
pub struct SigmaSummary {
    pub f_px: f64,
    pub c_px: f64,
    pub rot_deg: f64,
    /// The baseline's direction: the larger of its y and z sigmas over its length.
    pub baseline_deg: f64,
    /// The larger of the two cameras' ray-map sigmas.
    pub map_px: f64,
}

pub fn assess(
    stats: &EpochStats,
    sigma: &SigmaSummary,
    finite: bool,
    lim: &HealthLimits,
) -> HealthDoc {
    let mut flags = Vec::new();
    if !finite {
        return HealthDoc {
            state: HealthState::Fault,
            flags: vec!["DIVERGED".into()],
        };
    }
    if stats.diverged {
        flags.push("DIVERGED".to_string());
    }
    if stats.accepted < lim.min_accepted {
        flags.push("LOW_FEATURES".to_string());
    }
    let rejected: usize = stats.rejected.iter().sum();
    if stats.measurements > 0
        && rejected as f64 > lim.max_reject_fraction * stats.measurements as f64
    {
        flags.push("OUTLIERS_HIGH".to_string());
    }
    let fits = stats.dof == 0 || stats.chi2 / (stats.dof as f64) < lim.max_chi2_per_dof;
    let small = sigma.f_px < lim.max_sigma_f_px
        && sigma.c_px < lim.max_sigma_c_px
        && sigma.rot_deg < lim.max_sigma_rot_deg
        && sigma.baseline_deg < lim.max_sigma_baseline_deg
        && sigma.map_px < lim.max_sigma_map_px;
    let state = if stats.epoch < 2 {
        HealthState::Initialising
    } else if small && fits && flags.is_empty() {
        HealthState::Calibrated
    } else if small && !flags.is_empty() {
        HealthState::Degraded
    } else {
        HealthState::Converging
    };
    HealthDoc { state, flags }
}

impl HealthLimits {
    /// Whether step 2's sigmas (lever arm m, bore-sight rad, scale; state order) are all
    /// small enough for `CALIBRATED` (NaN is not).
    pub fn system_small(&self, sigma: &[f64; 7]) -> bool {
        let lim = [
            self.max_sigma_lever_m,
            self.max_sigma_boresight_deg.to_radians(),
            self.max_sigma_scale,
        ];
        sigma
            .iter()
            .enumerate()
            .all(|(i, s)| *s < lim[(i / 3).min(2)])
    }
}

/// The health state over time: `assess` judges one epoch; this adds what needs memory —
/// a detected drift holds `DRIFT_SUSPECTED` for its epoch and `RECALIBRATING` (with its
/// `DRIFT_*` flags) until the re-opened groups are small again and the fit is good.
#[derive(Clone, Debug, Default)]
pub struct HealthMachine {
    /// Flags of the groups being re-calibrated after a drift.
    drifting: Vec<&'static str>,
}

/// What the drift monitors said this epoch.
#[derive(Clone, Copy, Debug)]
pub struct DriftNews<'a> {
    /// Flags of groups whose alarm fired this epoch (re-opened by the caller).
    pub detected: &'a [&'static str],
    /// Every drift test can alarm (none is warming up after its start or a reset).
    pub armed: bool,
}

impl HealthMachine {
    /// The machine of a resumed run: the groups `last` (the saved document) was
    /// re-calibrating stay so until they re-converge (`known`: the drift flags).
    pub fn resumed(last: &HealthDoc, known: &[&'static str]) -> Self {
        let mut m = HealthMachine::default();
        for f in &last.flags {
            match known.iter().find(|k| **k == f) {
                Some(k) if !m.drifting.contains(k) => m.drifting.push(k),
                _ => {}
            }
        }
        m
    }

    pub fn recalibrating(&self) -> bool {
        !self.drifting.is_empty()
    }

    /// One epoch: `now` is `assess`'s verdict (plus the sensor flags); returns the state
    /// to publish. `CALIBRATED` needs armed drift tests: a consumer applies what that
    /// state carries because a knock would be noticed.
    pub fn step(&mut self, mut now: HealthDoc, news: DriftNews<'_>) -> HealthDoc {
        for f in news.detected {
            if !self.drifting.contains(f) {
                self.drifting.push(f);
            }
        }
        if now.state == HealthState::Fault || now.state == HealthState::Initialising {
            return now;
        }
        if now.state == HealthState::Calibrated && !news.armed {
            now.state = HealthState::Converging;
        }
        if !self.drifting.is_empty()
            && now.state == HealthState::Calibrated
            && news.detected.is_empty()
        {
            // re-converged: the re-opened groups are small again and the model fits
            self.drifting.clear();
            return now;
        }
        now.flags
            .extend(self.drifting.iter().map(|f| f.to_string()));
        if !news.detected.is_empty() {
            now.state = HealthState::DriftSuspected;
        } else if !self.drifting.is_empty() {
            now.state = HealthState::Recalibrating;
        }
        now
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn doc(state: HealthState) -> HealthDoc {
        HealthDoc {
            state,
            flags: Vec::new(),
        }
    }

    const QUIET: DriftNews<'static> = DriftNews {
        detected: &[],
        armed: true,
    };

    #[test]
    fn drift_suspected_then_recalibrating_until_calibrated() {
        let mut m = HealthMachine::default();
        let calibrated = m.step(doc(HealthState::Calibrated), QUIET);
        assert_eq!(calibrated.state, HealthState::Calibrated);
        let hit = m.step(
            doc(HealthState::Calibrated),
            DriftNews {
                detected: &["DRIFT_STEREO"],
                armed: false,
            },
        );
        assert_eq!(hit.state, HealthState::DriftSuspected);
        assert_eq!(hit.flags, ["DRIFT_STEREO"]);
        for state in [HealthState::Converging, HealthState::Degraded] {
            let d = m.step(doc(state), QUIET);
            assert_eq!(d.state, HealthState::Recalibrating, "from {state:?}");
            assert_eq!(d.flags, ["DRIFT_STEREO"]);
        }
        // converged, but the reset drift tests cannot alarm yet: a second knock now
        // would pass unnoticed
        let warming = DriftNews {
            detected: &[],
            armed: false,
        };
        let d = m.step(doc(HealthState::Calibrated), warming);
        assert_eq!(d.state, HealthState::Recalibrating);
        let back = m.step(doc(HealthState::Calibrated), QUIET);
        assert_eq!(back.state, HealthState::Calibrated);
        assert!(back.flags.is_empty() && !m.recalibrating());
        let mut fresh = HealthMachine::default();
        assert_eq!(
            fresh.step(doc(HealthState::Calibrated), warming).state,
            HealthState::Converging
        );
    }

    #[test]
    fn a_fault_is_never_masked() {
        let mut m = HealthMachine::default();
        let d = m.step(
            doc(HealthState::Fault),
            DriftNews {
                detected: &["DRIFT_BORESIGHT"],
                armed: false,
            },
        );
        assert_eq!(d.state, HealthState::Fault);
        // the drift is remembered: not CALIBRATED before the re-opened group converged
        let d = m.step(doc(HealthState::Converging), QUIET);
        assert_eq!(d.state, HealthState::Recalibrating);
    }

    #[test]
    fn a_resumed_machine_recalibrates_each_saved_group_once() {
        let last = HealthDoc {
            state: HealthState::Recalibrating,
            flags: vec!["DRIFT_INTRINSICS".into(), "LOW_FEATURES".into()],
        };
        // both cameras' intrinsics groups share the flag
        let known = ["DRIFT_INTRINSICS", "DRIFT_INTRINSICS", "DRIFT_STEREO"];
        let mut m = HealthMachine::resumed(&last, &known);
        let d = m.step(doc(HealthState::Converging), QUIET);
        assert_eq!(
            (d.state, d.flags),
            (
                HealthState::Recalibrating,
                vec!["DRIFT_INTRINSICS".to_string()]
            )
        );
    }

    #[test]
    fn step_2_limits_are_absolute() {
        let lim = HealthLimits::default();
        let small = [0.05, 0.05, 0.05, 1e-3, 1e-3, 1e-3, 1e-3];
        assert!(lim.system_small(&small));
        for (i, loose) in [
            (2, 0.2),
            (4, 0.11f64.to_radians()),
            (6, 0.01),
            (0, f64::NAN),
        ] {
            let mut s = small;
            s[i] = loose;
            assert!(!lim.system_small(&s), "{i}: {loose}");
        }
    }

    #[test]
    fn calibrated_needs_every_group_small() {
        let stats = EpochStats {
            epoch: 10,
            accepted: 500,
            measurements: 500,
            ..Default::default()
        };
        let lim = HealthLimits::default();
        let small = SigmaSummary {
            f_px: 0.5,
            c_px: 0.2,
            rot_deg: 0.01,
            baseline_deg: 0.01,
            map_px: 0.1,
        };
        assert_eq!(
            assess(&stats, &small, true, &lim).state,
            HealthState::Calibrated
        );
        for loose in [
            SigmaSummary {
                baseline_deg: 0.6,
                ..small
            },
            SigmaSummary {
                map_px: 0.5,
                ..small
            },
            SigmaSummary {
                map_px: f64::NAN,
                ..small
            },
        ] {
            assert_eq!(
                assess(&stats, &loose, true, &lim).state,
                HealthState::Converging,
                "{loose:?}"
            );
        }
    }
}
