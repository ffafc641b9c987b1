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
        && sigma.rot_deg < lim.max_sigma_rot_deg;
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

/// The health state over time: `assess` judges one epoch; this adds what needs memory —
/// a detected drift holds `DRIFT_SUSPECTED` for its epoch and `RECALIBRATING` (with its
/// `DRIFT_*` flags) until the re-opened groups are small again and the fit is good.
#[derive(Clone, Debug, Default)]
pub struct HealthMachine {
    /// Flags of the groups being re-calibrated after a drift.
    drifting: Vec<&'static str>,
}

/// What the drift monitors said this epoch.
#[derive(Clone, Copy, Debug, Default)]
pub struct DriftNews<'a> {
    /// Flags of groups whose alarm fired this epoch (re-opened by the caller).
    pub detected: &'a [&'static str],
}

impl HealthMachine {
    pub fn recalibrating(&self) -> bool {
        !self.drifting.is_empty()
    }

    /// One epoch: `now` is `assess`'s verdict (plus the sensor flags); returns the state
    /// to publish.
    pub fn step(&mut self, mut now: HealthDoc, news: DriftNews<'_>) -> HealthDoc {
        for f in news.detected {
            if !self.drifting.contains(f) {
                self.drifting.push(f);
            }
        }
        if now.state == HealthState::Fault || now.state == HealthState::Initialising {
            return now;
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

    #[test]
    fn drift_suspected_then_recalibrating_until_calibrated() {
        let mut m = HealthMachine::default();
        let calibrated = m.step(doc(HealthState::Calibrated), DriftNews::default());
        assert_eq!(calibrated.state, HealthState::Calibrated);
        let hit = m.step(
            doc(HealthState::Calibrated),
            DriftNews {
                detected: &["DRIFT_STEREO"],
            },
        );
        assert_eq!(hit.state, HealthState::DriftSuspected);
        assert_eq!(hit.flags, ["DRIFT_STEREO"]);
        for state in [HealthState::Converging, HealthState::Degraded] {
            let d = m.step(doc(state), DriftNews::default());
            assert_eq!(d.state, HealthState::Recalibrating, "from {state:?}");
            assert_eq!(d.flags, ["DRIFT_STEREO"]);
        }
        let back = m.step(doc(HealthState::Calibrated), DriftNews::default());
        assert_eq!(back.state, HealthState::Calibrated);
        assert!(back.flags.is_empty() && !m.recalibrating());
    }

    #[test]
    fn a_fault_is_never_masked() {
        let mut m = HealthMachine::default();
        let d = m.step(
            doc(HealthState::Fault),
            DriftNews {
                detected: &["DRIFT_BORESIGHT"],
            },
        );
        assert_eq!(d.state, HealthState::Fault);
        // the drift is remembered: not CALIBRATED before the re-opened group converged
        let d = m.step(doc(HealthState::Converging), DriftNews::default());
        assert_eq!(d.state, HealthState::Recalibrating);
    }
}
