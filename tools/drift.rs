//! Drift detection figures, printed as Markdown tables.
//!
//!     cargo run --release --example drift -- bumps [seeds=3] [at=300] [epochs=600]
//!     cargo run --release --example drift -- nominal [runs=45] [epochs=600] [points=850]
//!
//! `bumps`: per seed, a 0.1° stereo-rotation bump, a 1 px principal-point shift of the
//! right camera and a 0.2° bore-sight bump at epoch 300 of 600 (paper preset, 7.5 Hz,
//! Gauss–Markov GPS/INS errors τ = 20 s): the epochs to the expected flag, other flags
//! raised, and the group's error against the truth just before the bump and 100 epochs
//! after it. `nominal`: runs × epochs without a bump (seeds 1000…); every DRIFT_* flag
//! raised is a false alarm. `trace seed stereo|principal|boresight [at] [epochs]`: one
//! bump run epoch by epoch; `fresh [seeds] [epochs]`: the errors without a bump, the
//! convergence a re-opening competes with. `step2 [seeds] [epochs] [points]`: step 2's
//! errors and |error|/σ through the whole chain, its scale against step 1's own
//! trajectory, and its pairs' mean χ² per degree of freedom (≈ 1 when step 1's pose
//! covariances fit) (MODEL=white: step 2 assumes white GPS/INS errors; GNSS=white: they are;
//! NOISE=px: pixel noise; INIT=truth: step 1 starts at the truth; STEP1=1: step 1's
//! focal-length error along the way). `scale [seeds]
//! [epochs] [points]`: step 1's trajectory scale against the truth and its 1σ from step
//! 1's covariance. MODE=paper runs step 1 in paper mode; HOLD_UP_TO=n sets its
//! `hold_up_to`; REOPEN=x sets the re-opening's
//! fraction of the prior 1σ; FIRST=n starts `nominal` and `scale` at seed n. Bumps also
//! print the group's σ before and after.

use srecal::calib::{StereoCalibration, SystemCalibration};
use srecal::calibrator::{Calibrator, DriftConfig};
use srecal::dataset::Dataset;
use srecal::estimator::{EpochStats, Mode};
use srecal::offline::{PriorSigmas, config, nominal_calibration, system_inputs};
use srecal::sim::{Bump, GnssNoise, SimOptions, SimTruth, simulate_with_truth};
use srecal::so3;
use srecal::system::ErrorModel;

#[derive(Clone, Copy, PartialEq)]
enum Kind {
    Stereo,
    Principal,
    Boresight,
}

impl Kind {
    fn flag(self) -> &'static str {
        match self {
            Kind::Stereo => "DRIFT_STEREO",
            Kind::Principal => "DRIFT_INTRINSICS",
            Kind::Boresight => "DRIFT_BORESIGHT",
        }
    }

    fn bump(self, epoch: u32) -> Bump {
        let mut b = Bump {
            epoch,
            ..Bump::default()
        };
        match self {
            Kind::Stereo => b.rotvec_deg = [0.0, 0.1, 0.0],
            Kind::Principal => b.right_principal_px = [1.0, 0.0],
            Kind::Boresight => b.boresight_rotvec_deg = [0.0, 0.2, 0.0],
        }
        b
    }

    /// The group's error: degrees for rotations, px for the principal point.
    /// The group's reported 1σ in the units of [`Self::error`] (root of the summed
    /// variances of its components).
    fn sigma(self, cal: &Calibrator) -> f64 {
        use srecal::layout::{CALIB, RIGHT, ROT_RL};
        let cov = cal.estimator().calib_covariance();
        let sum = |first: usize, n: usize| (first..first + n).map(|i| cov[(i, i)]).sum::<f64>();
        match self {
            Kind::Stereo => sum(ROT_RL - CALIB, 3).sqrt().to_degrees(),
            Kind::Principal => sum(RIGHT - CALIB + 1, 2).sqrt(),
            Kind::Boresight => cal
                .system_estimator()
                .and_then(|s| s.estimate())
                .map_or(f64::NAN, |e| {
                    e.sigma[3..6].iter().map(|s| s * s).sum::<f64>().sqrt()
                })
                .to_degrees(),
        }
    }

    fn error(
        self,
        cal: &StereoCalibration,
        sys: Option<&SystemCalibration>,
        truth: &SimTruth,
        k: u32,
    ) -> f64 {
        let st = truth.stereo_at(k);
        match self {
            Kind::Stereo => angle_deg(&cal.rot_rl, &st.rot_rl),
            Kind::Principal => {
                let (a, b) = (cal.right.to_params(), st.right.to_params());
                (a.cx - b.cx).hypot(a.cy - b.cy)
            }
            Kind::Boresight => {
                let sy = match &truth.bumped_system {
                    Some((e, s)) if k >= *e => s,
                    _ => &truth.system,
                };
                sys.map_or(f64::NAN, |s| angle_deg(&s.rot_cb, &sy.rot_cb))
            }
        }
    }
}

fn angle_deg(a: &nalgebra::Matrix3<f64>, b: &nalgebra::Matrix3<f64>) -> f64 {
    so3::log(&(a.transpose() * b)).norm().to_degrees()
}

pub struct Outcome {
    pub first_flag: Option<u32>,
    pub other_flags: Vec<(u32, String)>,
    pub before: f64,
    pub after: f64,
    /// The group's 1σ at the same two epochs.
    pub sigma_before: f64,
    pub sigma_after: f64,
}

/// The simulation of a run: Gauss–Markov GPS/INS errors (τ = 20 s), white with
/// GNSS=white; NOISE=px sets the pixel noise.
fn options(seed: u64, epochs: usize, points: usize, bump: Option<Bump>) -> SimOptions {
    let mut o = SimOptions {
        epochs,
        points_per_epoch: points,
        bump,
        gnss_noise: GnssNoise::GaussMarkov { tau_s: 20.0 },
        ..SimOptions::paper(seed)
    };
    if std::env::var("GNSS").as_deref() == Ok("white") {
        o.gnss_noise = GnssNoise::White;
    }
    if let Some(px) = std::env::var("NOISE").ok().and_then(|s| s.parse().ok()) {
        o.pixel_sigma = px;
    }
    o
}

/// What step 2 assumes of the GPS/INS errors: the default, white with MODEL=white.
fn error_model() -> ErrorModel {
    match std::env::var("MODEL").as_deref() {
        Ok("white") => ErrorModel::White,
        _ => ErrorModel::DEFAULT,
    }
}

fn calibrator(ds: &Dataset) -> Calibrator {
    Calibrator::new(
        nominal_calibration(ds),
        step1_config(ds),
        system_inputs(ds, error_model().into()),
        DriftConfig {
            reopen_fraction: std::env::var("REOPEN")
                .ok()
                .and_then(|s| s.parse().ok())
                .unwrap_or(DriftConfig::default().reopen_fraction),
            ..DriftConfig::default()
        },
    )
}

/// The first seed of a run of seeds: `default`, or FIRST=n.
fn first_seed(default: u64) -> u64 {
    std::env::var("FIRST")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(default)
}

/// Step 1's configuration: [`mode`], and HOLD_UP_TO=n for its `hold_up_to`.
fn step1_config(ds: &Dataset) -> srecal::estimator::Config {
    let mut c = config(ds, mode(), &PriorSigmas::default());
    if let Some(n) = std::env::var("HOLD_UP_TO")
        .ok()
        .and_then(|s| s.parse().ok())
    {
        c.hold_up_to = n;
    }
    c
}

/// Step 1's mode: full, or paper with MODE=paper.
fn mode() -> Mode {
    match std::env::var("MODE").as_deref() {
        Ok("paper") => Mode::Paper,
        _ => Mode::Full,
    }
}

/// Runs a dataset; `watch(epoch, calibrator, flags)` sees every epoch.
fn drive(ds: &Dataset, mut watch: impl FnMut(u32, &Calibrator, &[String])) {
    drive_stats(ds, |k, cal, flags, _| watch(k, cal, flags));
}

fn drive_stats(ds: &Dataset, mut watch: impl FnMut(u32, &Calibrator, &[String], &EpochStats)) {
    let mut cal = calibrator(ds);
    for e in &ds.epochs {
        let (doc, rep) = cal.epoch(e.index, e.t, ds.rows_of(e.index), &[]);
        watch(e.index, &cal, &doc.health.flags, &rep.stats);
    }
}

fn bump_run(seed: u64, kind: Kind, at: u32, epochs: usize, points: usize) -> Outcome {
    let (ds, truth) = simulate_with_truth(&options(seed, epochs, points, Some(kind.bump(at))));
    let mut out = Outcome {
        first_flag: None,
        other_flags: Vec::new(),
        before: f64::NAN,
        after: f64::NAN,
        sigma_before: f64::NAN,
        sigma_after: f64::NAN,
    };
    drive(&ds, |k, cal, flags| {
        let sys = cal
            .system_estimator()
            .and_then(|s| s.estimate())
            .map(|e| e.calibration);
        if k + 1 == at {
            out.before = kind.error(cal.estimator().calibration(), sys.as_ref(), &truth, k);
            out.sigma_before = kind.sigma(cal);
        }
        if k == at + 100 {
            out.after = kind.error(cal.estimator().calibration(), sys.as_ref(), &truth, k);
            out.sigma_after = kind.sigma(cal);
        }
        for f in flags.iter().filter(|f| f.starts_with("DRIFT_")) {
            if f == kind.flag() && k >= at && out.first_flag.is_none() {
                out.first_flag = Some(k - at);
            } else if f != kind.flag() || k < at {
                if !out.other_flags.iter().any(|(_, g)| g == f) {
                    out.other_flags.push((k, f.clone()));
                }
            }
        }
    });
    out
}

fn bumps(seeds: u64, at: u32, epochs: usize) {
    println!(
        "| seed | bump | epochs to flag | other flags (epoch) | error before | error +100 | ratio | σ before | σ +100 |"
    );
    println!("|---|---|---|---|---|---|---|---|---|");
    // per bump kind: Σ error² before and after, Σ σ² before and after
    let mut sums = [[0.0; 4]; 3];
    for seed in 1..=seeds {
        for (j, (kind, name, unit)) in [
            (Kind::Stereo, "stereo rotation 0.1°", "°"),
            (Kind::Principal, "right cx 1 px", "px"),
            (Kind::Boresight, "bore-sight 0.2°", "°"),
        ]
        .into_iter()
        .enumerate()
        {
            let o = bump_run(seed, kind, at, epochs, 850);
            for (acc, x) in
                sums[j]
                    .iter_mut()
                    .zip([o.before, o.after, o.sigma_before, o.sigma_after])
            {
                *acc += x * x;
            }
            let others: Vec<String> = o
                .other_flags
                .iter()
                .map(|(k, f)| format!("{f} ({k})"))
                .collect();
            println!(
                "| {seed} | {name} | {} | {} | {:.4} {unit} | {:.4} {unit} | {:.2} | {:.4} | {:.4} |",
                o.first_flag.map_or("—".into(), |k| k.to_string()),
                if others.is_empty() {
                    "none".into()
                } else {
                    others.join(", ")
                },
                o.before,
                o.after,
                o.after / o.before,
                o.sigma_before,
                o.sigma_after
            );
        }
    }
    for (name, [b, a, sb, sa]) in ["stereo rotation", "right cx", "bore-sight"]
        .iter()
        .zip(sums)
    {
        println!(
            "RMS over seeds, {name}: after/before = {:.2} (its σ: {:.2})",
            (a / b).sqrt(),
            (sa / sb).sqrt()
        );
    }
}

fn nominal(runs: u64, epochs: usize, points: usize) {
    let mut alarms = Vec::new();
    let mut total = 0;
    let mut max_ratio = [0.0f64; 4];
    let first = first_seed(1000);
    for seed in first..first + runs {
        let (ds, _) = simulate_with_truth(&options(seed, epochs, points, None));
        drive(&ds, |k, cal, flags| {
            total += 1;
            for (m, s) in max_ratio.iter_mut().zip(cal.stats.iter()) {
                if s.sum_dof > 0 {
                    *m = m.max(s.sum / s.threshold);
                }
            }
            for f in flags.iter().filter(|f| f.starts_with("DRIFT_")) {
                alarms.push((seed, k, f.clone()));
            }
        });
        eprintln!(
            "seed {seed}: {total} epochs so far, {} alarms",
            alarms.len()
        );
    }
    println!(
        "| runs | epochs each | epochs in all | false alarms | max window sum / threshold (L, R, stereo, mount) |"
    );
    println!("|---|---|---|---|---|");
    println!(
        "| {runs} | {epochs} | {total} | {} | {:.2}, {:.2}, {:.2}, {:.2} |",
        alarms.len(),
        max_ratio[0],
        max_ratio[1],
        max_ratio[2],
        max_ratio[3]
    );
    for (seed, k, f) in alarms {
        println!("false alarm: seed {seed} epoch {k} {f}");
    }
}

/// The statistics without re-opening: mean T/dof per group and the alarms that would fire.
fn diag(seed: u64, epochs: usize) {
    let bump = std::env::var("BUMP")
        .ok()
        .map(|_| Kind::Boresight.bump(300));
    let (ds, _) = simulate_with_truth(&options(seed, epochs, 850, bump));
    let mut cal = Calibrator::new(
        nominal_calibration(&ds),
        config(&ds, Mode::Full, &PriorSigmas::default()),
        system_inputs(&ds, error_model().into()),
        DriftConfig {
            enabled: false,
            ..DriftConfig::default()
        },
    );
    let mut acc = [(0.0, 0usize, 0usize); 4];
    for e in &ds.epochs {
        cal.epoch(e.index, e.t, ds.rows_of(e.index), &[]);
        for (a, s) in acc.iter_mut().zip(cal.stats.iter()) {
            a.0 += s.t;
            a.1 += s.dof;
            a.2 += s.alarm as usize;
        }
        if e.index % 50 == 0 || cal.stats[3].alarm || (290..340).contains(&e.index) {
            let s = &cal.stats[3];
            let obs = cal
                .system_estimator()
                .and_then(|s| s.estimate())
                .map(|e| e.observed);
            eprintln!(
                "{}: mount T {:.1}/{} sum {:.1}/{} thr {:.1} {obs:?}",
                e.index, s.t, s.dof, s.sum, s.sum_dof, s.threshold
            );
        }
    }
    for (name, a) in ["left", "right", "stereo", "mount"].iter().zip(acc) {
        println!(
            "{name}: mean T/dof {:.2}, alarms {}",
            a.0 / a.1.max(1) as f64,
            a.2
        );
    }
}

/// Without a bump: the groups' errors at given epochs, the convergence a re-opening
/// competes with.
fn fresh(seeds: u64, epochs: usize) {
    println!("| seed | epoch | stereo rotation ° | right c px | bore-sight ° |");
    println!("|---|---|---|---|---|");
    for seed in 1..=seeds {
        let (ds, truth) = simulate_with_truth(&options(seed, epochs, 850, None));
        drive(&ds, |k, cal, _| {
            if [50, 100, 149, 250].contains(&k) {
                let sys = cal
                    .system_estimator()
                    .and_then(|s| s.estimate())
                    .map(|e| e.calibration);
                let e = [Kind::Stereo, Kind::Principal, Kind::Boresight]
                    .map(|kind| kind.error(cal.estimator().calibration(), sys.as_ref(), &truth, k));
                println!("| {seed} | {k} | {:.4} | {:.4} | {:.4} |", e[0], e[1], e[2]);
            }
        });
    }
}

/// Step 2 through the whole calibrator (step 1 from the rows, not emulated): per seed
/// the error of each system parameter at the last epoch and its |error|/σ, and the scale
/// against step 1's own trajectory (s_c times its scale, see [`trajectory_scale`]): what
/// metric positions from step 1 through s_c are off by. MODEL=white configures step 2 for
/// white GPS/INS errors, GNSS=white simulates white ones.
fn step2(seeds: u64, epochs: usize, points: usize) {
    use srecal::system::PARAM_NAMES;
    println!(
        "| seed | {} | scale vs step 1's trajectory | pair χ² / 6 |",
        PARAM_NAMES.join(" | ")
    );
    println!("|---|{}", "---|".repeat(PARAM_NAMES.len() + 2));
    let mut max_z = [0.0f64; 7];
    for seed in 1..=seeds {
        let (ds, truth) = simulate_with_truth(&options(seed, epochs, points, None));
        // INIT=truth: step 1 starts at the true calibration
        let start = match std::env::var("INIT").as_deref() {
            Ok("truth") => truth.stereo.clone(),
            _ => nominal_calibration(&ds),
        };
        let mut cal = Calibrator::new(
            start,
            step1_config(&ds),
            system_inputs(&ds, error_model().into()),
            DriftConfig::default(),
        );
        let (mut num, mut den) = (0.0, 0.0);
        for e in &ds.epochs {
            let (_, rep) = cal.epoch(e.index, e.t, ds.rows_of(e.index), &[]);
            if let Some(fp) = rep.finalised {
                let k = fp.epoch as usize;
                let d_true = truth.cameras[k + 1].pos - truth.cameras[k].pos;
                num += (fp.next.pos - fp.pose.pos).dot(&d_true);
                den += d_true.norm_squared();
            }
            if std::env::var("STEP1").is_ok() && [91, 199, 399, 599, 999].contains(&e.index) {
                eprintln!(
                    "seed {seed} epoch {}: {}",
                    e.index,
                    focal_errors(&cal, &truth, e.index)
                );
            }
        }
        let Some(e) = cal.system_estimator().and_then(|s| s.estimate()) else {
            println!("| {seed} | no estimate |");
            continue;
        };
        let (c, t) = (&e.calibration, &truth.system);
        let dl = c.lever_arm - t.lever_arm;
        let dr = so3::log(&(t.rot_cb.transpose() * c.rot_cb));
        let err = [dl.x, dl.y, dl.z, dr.x, dr.y, dr.z, c.scale - t.scale];
        let cells: Vec<String> = (0..7)
            .map(|i| {
                let z = err[i] / e.sigma[i];
                max_z[i] = max_z[i].max(z.abs());
                let (v, unit) = match i {
                    0..=2 => (err[i] * 1e3, "mm"),
                    3..=5 => (err[i].to_degrees() * 1e3, "mdeg"),
                    // relative (σ, and so z, are absolute: s·σ_ln s)
                    _ => ((c.scale / t.scale - 1.0) * 1e6, "ppm"),
                };
                let held = if e.observed[i] { "" } else { " (held)" };
                format!("{v:+.1} {unit} ({z:+.2}σ){held}")
            })
            .collect();
        let metric = (c.scale / t.scale) * (num / den) - 1.0;
        println!(
            "| {seed} | {} | {:+.0} ppm | {:.2} |",
            cells.join(" | "),
            metric * 1e6,
            e.pair_chi2_mean / 6.0
        );
    }
    let z: Vec<String> = max_z.iter().map(|z| format!("{z:.2}")).collect();
    println!("| max abs z | {} | | |", z.join(" | "));
}

/// Step 1's focal-length errors at epoch `k` against the truth, in px and in its σ.
fn focal_errors(cal: &Calibrator, truth: &SimTruth, k: u32) -> String {
    let st = truth.stereo_at(k);
    let cov = cal.estimator().calib_covariance();
    let est = cal.estimator().calibration();
    let err = [
        est.left.to_params().f - st.left.to_params().f,
        est.right.to_params().f - st.right.to_params().f,
    ];
    let sd = [cov[(0, 0)].sqrt(), cov[(6, 6)].sqrt()];
    format!(
        "focal length error L {:+.3} px ({:+.2}σ), R {:+.3} px ({:+.2}σ), σ {:.3} px",
        err[0],
        err[0] / sd[0],
        err[1],
        err[1] / sd[1],
        sd[0]
    )
}

/// Step 1's trajectory scale against the truth: Σ ΔX_est · ΔX_true / Σ |ΔX_true|² over
/// the finalised increments (datum units), minus 1, in ppm, per seed.
fn trajectory_scale(seeds: u64, epochs: usize, points: usize) {
    println!("| seed | pixel σ | step-1 trajectory scale − 1 (ppm) | step 2's scale 1σ (ppm) |");
    println!("|---|---|---|---|");
    let first = first_seed(1);
    for seed in first..first + seeds {
        let o = options(seed, epochs, points, None);
        let (ds, truth) = simulate_with_truth(&o);
        let mut cal = calibrator(&ds);
        let (mut num, mut den) = (0.0, 0.0);
        for e in &ds.epochs {
            let (_, rep) = cal.epoch(e.index, e.t, ds.rows_of(e.index), &[]);
            if let Some(fp) = rep.finalised {
                let k = fp.epoch as usize;
                let d_est = fp.next.pos - fp.pose.pos;
                let d_true = truth.cameras[k + 1].pos - truth.cameras[k].pos;
                num += d_est.dot(&d_true);
                den += d_true.norm_squared();
            }
        }
        let sd = cal
            .system_estimator()
            .and_then(|s| s.estimate())
            .map_or(f64::NAN, |e| e.sigma[6] / e.calibration.scale);
        println!(
            "| {seed} | {} | {:+.0} | {:.0} |",
            o.pixel_sigma,
            (num / den - 1.0) * 1e6,
            sd * 1e6
        );
    }
}

/// Per epoch around a bump: the group's error and the flags raised.
fn trace(seed: u64, kind: Kind, at: u32, epochs: usize) {
    let (ds, truth) = simulate_with_truth(&options(seed, epochs, 850, Some(kind.bump(at))));
    drive_stats(&ds, |k, cal, flags, st| {
        let sys = cal
            .system_estimator()
            .and_then(|s| s.estimate())
            .map(|e| e.calibration);
        if k + 10 >= at {
            let err = kind.error(cal.estimator().calibration(), sys.as_ref(), &truth, k);
            let sums: Vec<String> = cal
                .stats
                .iter()
                .map(|s| format!("{:.2}", s.sum / s.threshold))
                .collect();
            let cov = cal.estimator().calib_covariance();
            let sd = |i: usize| cov[(i, i)].sqrt();
            let (cxr, roty) = (
                srecal::layout::RIGHT - srecal::layout::CALIB + 1,
                srecal::layout::ROT_RL - srecal::layout::CALIB + 1,
            );
            println!(
                "{k} {err:.4} σ {:.4} {:.5} [{}] acc {}/{} rej {:?} {}",
                sd(cxr),
                sd(roty),
                sums.join(" "),
                st.accepted,
                st.measurements,
                st.rejected,
                flags.join(",")
            );
        }
    });
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let num = |i: usize, d: u64| args.get(i).and_then(|s| s.parse().ok()).unwrap_or(d);
    match args.first().map(String::as_str) {
        Some("bumps") => bumps(num(1, 3), num(2, 300) as u32, num(3, 600) as usize),
        Some("trace") => {
            let kind = match args.get(2).map(String::as_str) {
                Some("principal") => Kind::Principal,
                Some("boresight") => Kind::Boresight,
                _ => Kind::Stereo,
            };
            trace(num(1, 1), kind, num(3, 150) as u32, num(4, 260) as usize)
        }
        Some("fresh") => fresh(num(1, 5), num(2, 260) as usize),
        Some("scale") => trajectory_scale(num(1, 5), num(2, 600) as usize, num(3, 850) as usize),
        Some("step2") => step2(num(1, 5), num(2, 600) as usize, num(3, 850) as usize),
        Some("diag") => diag(num(1, 1), num(2, 600) as usize),
        Some("nominal") => nominal(num(1, 45), num(2, 600) as usize, num(3, 850) as usize),
        _ => eprintln!(
            "usage: drift bumps [seeds] [at] [epochs] | drift diag [seed] [epochs] | drift nominal [runs] [epochs]"
        ),
    }
}
