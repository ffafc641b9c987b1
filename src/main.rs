//! `srecal`: a thin command line over the library.

use clap::{Parser, Subcommand, ValueEnum};
use srecal::calib::paper_sre2;
use srecal::calibrator::{Calibrator, DriftConfig};
use srecal::dataset::Dataset;
use srecal::document::Document;
use srecal::estimator::Mode;
use srecal::offline::{PriorSigmas, config, nominal_calibration, run_from, system_inputs};
use srecal::persist::{Session, resume_calibrator};
use srecal::report::table;
use srecal::sim::{Bump, SimOptions, simulate};
use srecal::system::{ErrorModel, TrackConfig};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    name = "srecal",
    version,
    about = "Stereo camera auto-calibration with scale restraint equations (Gopaul, Wang & Hu 2016), recursive and in fixed memory"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Clone, Copy, ValueEnum)]
enum ModeArg {
    /// Null-space-projected reprojection residuals: all 5 constraints of a 4-view point, Gaussian noise (default)
    Full,
    /// The paper's two scale restraint equations per 4-view correspondence (Gauss–Helmert whitening)
    Paper,
}

#[derive(Clone, Copy, ValueEnum)]
enum InitArg {
    /// The paper's initialisation: corrections 0, nominal baseline, rotation 0
    Nominal,
    /// Start at the dataset's truth.json (a check of the estimator, not a use case)
    Truth,
}

#[derive(Subcommand)]
enum Command {
    /// Simulate the paper's set-up (Fig. 8) and calibrate it, printing estimate ± sigma, truth and the paper's SRE2 figures
    Demo {
        #[arg(long, default_value_t = 1)]
        seed: u64,
        #[arg(long, value_enum, default_value_t = ModeArg::Full)]
        mode: ModeArg,
        #[arg(long, value_enum, default_value_t = InitArg::Nominal)]
        init: InitArg,
        /// Log every epoch's measurement counts, rejections and χ² to stderr
        #[arg(short, long)]
        verbose: bool,
        /// Calibrate from rendered stereo images through the image front end instead of the simulated correspondences (≈0.45 s CPU per stereo pair to render)
        #[arg(long)]
        images: bool,
        /// Epochs of the --images run (default 40, not the paper's 92: rendering dominates)
        #[arg(long, requires = "images")]
        epochs: Option<usize>,
    },
    /// Write a simulated dataset folder (conventions.md layout) with truth.json
    Simulate {
        /// Scenario; only the paper's simulation set-up exists
        #[arg(long, default_value = "paper")]
        preset: String,
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Output dataset folder (created)
        #[arg(long)]
        out: PathBuf,
        /// Mean 4-view correspondences per epoch (the paper: ≈185 for SRE1, ≈850 for SRE2)
        #[arg(long, default_value_t = 850)]
        points: usize,
        /// Pixel noise 1σ (px)
        #[arg(long, default_value_t = 0.5)]
        noise: f64,
        /// Fraction of rows replaced by wrong matches
        #[arg(long, default_value_t = 0.0)]
        outliers: f64,
        #[arg(long, default_value_t = 92)]
        epochs: usize,
        /// Epoch from which the stereo rotation is bumped (with --bump-deg)
        #[arg(long)]
        bump_epoch: Option<u32>,
        /// The bump as a rotation vector in degrees: X,Y,Z (each within ±10)
        #[arg(long, value_delimiter = ',', default_values_t = [0.1, 0.0, 0.0], allow_negative_numbers = true)]
        bump_deg: Vec<f64>,
        /// Also render left/NNNNNN.pgm and right/NNNNNN.pgm through the true cameras
        #[arg(long)]
        images: bool,
        /// Correlation time (s) of the GPS/INS errors (first-order Gauss–Markov); 0: white
        #[arg(long, default_value_t = 20.0)]
        gnss_correlation_s: f64,
        /// Image noise 1σ in grey levels (with --images)
        #[arg(long, default_value_t = srecal::render::DEFAULT_NOISE_SIGMA, requires = "images")]
        image_noise: f64,
    },
    /// Validate a configuration file (devices, rates, tolerances, priors, outputs, persistence) without running; warns of output and state folders `run` would refuse on this machine
    CheckConfig {
        /// TOML configuration, e.g. config/vehicle.toml
        file: PathBuf,
    },
    /// Run on the vehicle: cameras, GPS/INS and outputs of the configuration, until SIGINT/SIGTERM (then the state is saved and the outputs flushed)
    Run {
        /// TOML configuration (see config/vehicle.toml); a camera device "synthetic" is the test pattern
        #[arg(long)]
        config: PathBuf,
    },
    /// Replay a recording through the same pipeline: a srecal dataset folder, a KITTI raw drive (…_sync) or an EuRoC sequence (mav0); documents as JSON Lines on stdout
    Replay {
        dataset: PathBuf,
        /// At the recorded pace, dropping what a lagging stage cannot take (as on the vehicle); default: as fast as it goes, nothing dropped
        #[arg(long)]
        realtime: bool,
        /// Write only the last document
        #[arg(long)]
        last: bool,
    },
    /// Record what the sensors deliver into a dataset folder (left/ right/ PGM images, epochs.csv, gpsins.csv, dataset.toml), until SIGINT/SIGTERM or --seconds
    Record {
        /// Dataset folder (created)
        out: PathBuf,
        #[arg(long)]
        config: PathBuf,
        #[arg(long)]
        seconds: Option<f64>,
    },
    /// List what a V4L2 camera offers: identity, capabilities, pixel formats, sizes, frame rates
    ProbeCamera {
        /// /dev/videoN, a /dev/v4l/by-id/… path, or a bare /dev/v4l/by-id name
        device: String,
    },
    /// Decode a capture of a GPS/INS serial stream (NMEA 0183, $PASHR, NovAtel ASCII) and print each record as JSON Lines, then a summary on stderr
    GnssDecode {
        /// Capture file, or - for standard input
        input: PathBuf,
    },
    /// Write a calibration document as Kalibr camchain, OpenCV FileStorage or ROS camera_info YAML (the radial model is fitted; the fit residual is printed)
    Export {
        /// A calibration document (srecal.calibration/1)
        calibration: PathBuf,
        #[arg(long, value_parser = ["kalibr", "opencv", "ros"])]
        format: String,
        /// Image width in pixels (documents do not carry it)
        #[arg(long)]
        width: u32,
        /// Image height in pixels
        #[arg(long)]
        height: u32,
        /// Folder for the files (created); default the current folder
        #[arg(long, default_value = ".")]
        out: PathBuf,
    },
    /// Calibrate a dataset folder: step 1 (stereo), and step 2 (lever arm, bore-sight, scale) when it has gpsins.csv; writes calibration documents
    Calibrate {
        /// Dataset folder (conventions.md: dataset.toml, epochs.csv, tracks.csv, optional gpsins.csv, truth.json)
        dataset: PathBuf,
        #[arg(long, value_enum, default_value_t = ModeArg::Full)]
        mode: ModeArg,
        /// Write the final calibration document here
        #[arg(long)]
        out: Option<PathBuf>,
        /// Write one calibration document per epoch here (JSON Lines)
        #[arg(long)]
        stream: Option<PathBuf>,
        #[arg(long, value_enum, default_value_t = InitArg::Nominal)]
        init: InitArg,
        /// Configuration file as the daemon's (config/vehicle.toml; every table optional, validated like check-config): its [prior] (f_px, c_px, k1, k2, k3, baseline_m, rot_deg: 1σ about nominal) and [gnss] error_correlation_s (GPS/INS error correlation time, s, default 20; 0 = white) and max_gap_s (longest interval between GPS/INS records step 2 interpolates across, s, default 0.25) are used
        #[arg(long)]
        config: Option<PathBuf>,
        /// Log every epoch's measurement counts, rejections and χ² to stderr
        #[arg(short, long)]
        verbose: bool,
        /// Save the calibration and filter state here (atomically) every --save-every-s, at the end and at SIGINT/SIGTERM (then exit 0)
        #[arg(long)]
        state: Option<PathBuf>,
        /// Seconds between saves of --state (0: after every epoch)
        #[arg(long, default_value_t = 60.0, requires = "state")]
        save_every_s: f64,
        /// Continue from --state when it holds a usable state (else say why and use the prior)
        #[arg(long, requires = "state")]
        resume: bool,
        /// For tests: sleep this many ms after each epoch, so that a run lasts
        #[arg(long, hide = true, default_value_t = 0)]
        pace_ms: u64,
    },
}

/// `calibrate --state`: where and how often to save, whether to resume.
#[derive(Default)]
struct Persisting {
    state: Option<PathBuf>,
    save_every_s: f64,
    resume: bool,
    pace_ms: u64,
}

fn main() -> ExitCode {
    match run(Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("srecal: {e}");
            ExitCode::FAILURE
        }
    }
}

type Result<T> = std::result::Result<T, String>;

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Demo {
            seed,
            mode,
            init,
            verbose,
            images,
            epochs,
        } => {
            if images {
                let mode = match mode {
                    ModeArg::Full => Mode::Full,
                    ModeArg::Paper => Mode::Paper,
                };
                let truth_start = matches!(init, InitArg::Truth);
                let n = epochs.unwrap_or(40);
                let d = srecal::imaging::demo(seed, n, mode, truth_start, verbose)?;
                return emit(&d.summary());
            }
            let ds = simulate(&SimOptions::paper(seed));
            eprintln!(
                "simulated the paper preset: seed {seed}, {} epochs, {} correspondences",
                ds.epochs.len(),
                ds.rows.len()
            );
            calibrate_dataset(
                &ds,
                mode,
                init,
                &PriorSigmas::default(),
                ErrorModel::DEFAULT.into(),
                None,
                None,
                verbose,
                &Persisting::default(),
            )
        }
        Command::Simulate {
            preset,
            seed,
            out,
            points,
            noise,
            outliers,
            epochs,
            bump_epoch,
            bump_deg,
            images,
            image_noise,
            gnss_correlation_s,
        } => {
            if preset != "paper" {
                return Err(format!(
                    "unknown preset {preset:?}: the only preset is \"paper\""
                ));
            }
            if bump_deg.len() != 3 || !bump_deg.iter().all(|d| d.abs() <= 10.0) {
                return Err(format!(
                    "--bump-deg takes three angles X,Y,Z in degrees, each within ±10; found {bump_deg:?}"
                ));
            }
            let o = SimOptions {
                points_per_epoch: points,
                pixel_sigma: noise,
                outlier_fraction: outliers,
                epochs,
                bump: bump_epoch.map(|epoch| Bump {
                    epoch,
                    rotvec_deg: [bump_deg[0], bump_deg[1], bump_deg[2]],
                    ..Bump::default()
                }),
                gnss_noise: match gnss_correlation_s {
                    0.0 => srecal::sim::GnssNoise::White,
                    t if t.is_finite() && t > 0.0 => {
                        srecal::sim::GnssNoise::GaussMarkov { tau_s: t }
                    }
                    t => {
                        return Err(format!(
                            "--gnss-correlation-s must be 0 (white) or a time > 0 s, found {t}"
                        ));
                    }
                },
                ..SimOptions::paper(seed)
            };
            check_sim(&o)?;
            if !(image_noise >= 0.0 && image_noise.is_finite()) {
                return Err("--image-noise must be a finite number ≥ 0 (grey levels)".into());
            }
            let (ds, truth) = srecal::sim::simulate_with_truth(&o);
            ds.write(&out)
                .map_err(|e| format!("cannot write the dataset to {}: {e}", out.display()))?;
            if images {
                let options = srecal::render::RenderOptions {
                    seed,
                    noise_sigma: image_noise,
                    ..Default::default()
                };
                srecal::render::Renderer::new(&truth, options)
                    .write_images(&out)
                    .map_err(|e| format!("cannot write the images to {}: {e}", out.display()))?;
            }
            eprintln!(
                "wrote {}: {} epochs, {} correspondences",
                out.display(),
                ds.epochs.len(),
                ds.rows.len()
            );
            Ok(())
        }
        Command::CheckConfig { file } => {
            let cfg =
                srecal::config::load(&file).map_err(|e| format!("{}: {e}", file.display()))?;
            for r in srecal::daemon::refusals_here(&cfg) {
                eprintln!("warning: `srecal run` would refuse it here: {r}");
            }
            emit(&format!("{}: valid\n{}", file.display(), cfg.summary()))
        }
        Command::Run { config } => {
            let cfg =
                srecal::config::load(&config).map_err(|e| format!("{}: {e}", config.display()))?;
            let summary = srecal::daemon::run(&cfg)?;
            eprintln!("srecal: stopped\n{summary}");
            Ok(())
        }
        Command::Replay {
            dataset,
            realtime,
            last,
        } => {
            let sink: Box<dyn srecal::pipeline::Sink> = if last {
                Box::new(srecal::pipeline::NullSink)
            } else {
                Box::new(srecal::pipeline::StdoutSink::default())
            };
            let progress = std::io::IsTerminal::is_terminal(&std::io::stderr());
            let summary = srecal::daemon::replay(&dataset, realtime, progress, sink)?;
            eprintln!("{summary}");
            match (&summary.last, last) {
                (Some(doc), true) => emit(&(doc.to_json_pretty() + "\n")),
                (None, _) => Err(format!("{}: no document came out", dataset.display())),
                _ => Ok(()),
            }
        }
        Command::Record {
            out,
            config,
            seconds,
        } => {
            let cfg =
                srecal::config::load(&config).map_err(|e| format!("{}: {e}", config.display()))?;
            let r = srecal::daemon::record(&out, &cfg, seconds)?;
            eprintln!(
                "srecal: wrote {}: {} epochs, {} images, {} GPS/INS solutions ({} write errors)\n{}",
                out.display(),
                r.epochs,
                r.images,
                r.gpsins,
                r.write_errors,
                r.summary
            );
            Ok(())
        }
        Command::ProbeCamera { device } => {
            emit(&srecal::capture::v4l2::probe(&device).map_err(|e| e.to_string())?)
        }
        Command::GnssDecode { input } => {
            let out = std::io::stdout().lock();
            let summary = if input.as_os_str() == "-" {
                srecal::gnss::decode(std::io::stdin().lock(), out)
            } else {
                let f = std::fs::File::open(&input)
                    .map_err(|e| format!("cannot open {}: {e}", input.display()))?;
                srecal::gnss::decode(std::io::BufReader::new(f), out)
            };
            match summary {
                Ok(summary) => eprintln!("{summary}"),
                // the reader of our output went away (e.g. `| head`): not an error
                Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => {}
                Err(e) => return Err(format!("decoding {} failed: {e}", input.display())),
            }
            Ok(())
        }
        Command::Export {
            calibration,
            format,
            width,
            height,
            out,
        } => {
            let text = std::fs::read_to_string(&calibration)
                .map_err(|e| format!("cannot read {}: {e}", calibration.display()))?;
            let doc = Document::from_json(&text)
                .map_err(|e| format!("{}: {e}", calibration.display()))?;
            let format: srecal::export::Format = format.parse().map_err(|e| format!("{e}"))?;
            let ex =
                srecal::export::export(&doc, width, height, format).map_err(|e| e.to_string())?;
            std::fs::create_dir_all(&out)
                .map_err(|e| format!("cannot create {}: {e}", out.display()))?;
            for (name, content) in &ex.files {
                write_atomic(&out.join(name), content)?;
            }
            emit(&ex.summary())
        }
        Command::Calibrate {
            dataset,
            mode,
            out,
            stream,
            init,
            config,
            verbose,
            state,
            save_every_s,
            resume,
            pace_ms,
        } => {
            let ds = Dataset::read(&dataset).map_err(|e| e.to_string())?;
            if let Some(note) = ds.skipped_note() {
                eprintln!("srecal: {note}");
            }
            let (prior, errors) = match config {
                Some(p) => read_calibrate_config(&p)?,
                None => (PriorSigmas::default(), ErrorModel::DEFAULT.into()),
            };
            calibrate_dataset(
                &ds,
                mode,
                init,
                &prior,
                errors,
                out.as_deref(),
                stream.as_deref(),
                verbose,
                &Persisting {
                    state,
                    save_every_s,
                    resume,
                    pace_ms,
                },
            )
        }
    }
}

fn check_sim(o: &SimOptions) -> Result<()> {
    if !(o.pixel_sigma > 0.0 && o.pixel_sigma.is_finite()) {
        // it is also the dataset's stated pixel_sigma, which the estimator weights by
        return Err(
            "--noise must be a finite number > 0 (px; e.g. 1e-6 for noise-free data)".into(),
        );
    }
    if !(0.0..=0.9).contains(&o.outlier_fraction) {
        return Err("--outliers must be within 0..0.9".into());
    }
    if o.epochs < 2 || o.points_per_epoch == 0 {
        return Err("--epochs must be ≥ 2 and --points ≥ 1".into());
    }
    Ok(())
}

/// `calibrate --config`: the [prior] sigmas and how step 2 reads the GPS/INS solution
/// (`[gnss]`) of a daemon configuration file, validated as `check-config` does.
fn read_calibrate_config(path: &Path) -> Result<(PriorSigmas, TrackConfig)> {
    let cfg = srecal::config::load(path).map_err(|e| format!("{}: {e}", path.display()))?;
    Ok((cfg.prior, cfg.gnss.track_config()))
}

fn calibrate_dataset(
    ds: &Dataset,
    mode: ModeArg,
    init: InitArg,
    prior: &PriorSigmas,
    errors: TrackConfig,
    out: Option<&Path>,
    stream: Option<&Path>,
    verbose: bool,
    persisting: &Persisting,
) -> Result<()> {
    let mode = match mode {
        ModeArg::Full => Mode::Full,
        ModeArg::Paper => Mode::Paper,
    };
    let outputs = [
        (out, "--out"),
        (stream, "--stream"),
        (persisting.state.as_deref(), "--state"),
    ];
    for (p, what) in outputs {
        if let Some(p) = p {
            check_output(p, what)?;
        }
    }
    let mut stream_file = match stream {
        // whole lines reach the file as they are written, whenever the run ends
        Some(p) => Some(std::io::LineWriter::new(
            std::fs::File::create(p).map_err(|e| format!("cannot create {}: {e}", p.display()))?,
        )),
        None => None,
    };
    let mut write_err = None;
    let start = match (init, &ds.truth) {
        (InitArg::Nominal, _) => nominal_calibration(ds),
        (InitArg::Truth, Some(t)) => t.stereo_calibration(ds.info.left, ds.info.right),
        (InitArg::Truth, None) => {
            return Err("--init truth needs a truth.json in the dataset".into());
        }
    };
    let mut session = match &persisting.state {
        Some(p) => Some(Session::open(p, persisting.save_every_s)?),
        None => None,
    };
    let saved = session
        .as_ref()
        .filter(|_| persisting.resume)
        .and_then(|s| s.resume((ds.info.left, ds.info.right), ds.info.baseline_nominal_m[0]));
    let pace = std::time::Duration::from_millis(persisting.pace_ms);
    let cfg = config(ds, mode, prior);
    let cal = match &saved {
        Some(s) => resume_calibrator(s, cfg, system_inputs(ds, errors), DriftConfig::default()),
        None => Calibrator::new(
            start,
            cfg,
            system_inputs(ds, errors),
            DriftConfig::default(),
        ),
    };
    let outcome = run_from(ds, cal, saved.as_ref(), |doc, cal| {
        if let Some(f) = stream_file.as_mut() {
            if let Err(e) = writeln!(f, "{}", doc.to_json()) {
                write_err.get_or_insert(e);
            }
        }
        if !pace.is_zero() {
            std::thread::sleep(pace);
        }
        match session.as_mut() {
            Some(s) => s.after_epoch(doc, cal.estimator(), cal.system_estimator()),
            None => std::ops::ControlFlow::Continue(()),
        }
    });
    if let Some(s) = session.as_mut() {
        let ok = s.save_now(&outcome.last, &outcome.estimator, outcome.system.as_ref());
        if s.stopping() {
            eprintln!(
                "srecal: stopped by a signal after epoch {}; state {}",
                outcome.last.epoch,
                if ok { "saved" } else { "NOT saved" }
            );
        }
    }
    if let Some(e) = write_err {
        return Err(format!("writing the stream failed: {e}"));
    }
    if let Some(mut f) = stream_file {
        f.flush()
            .map_err(|e| format!("writing the stream failed: {e}"))?;
    }
    if let Some(p) = out {
        write_atomic(p, &outcome.last.to_json_pretty())?;
    }
    if verbose {
        for r in &outcome.reports {
            let s = &r.stats;
            eprintln!(
                "epoch {:4}: rows {:4} measurements {:4} accepted {:4} rejected parallax/depth/triangulation/gate {:?} chi2/dof {:.3} passes {} held {}{}",
                s.epoch,
                s.rows_in,
                s.measurements,
                s.accepted,
                s.rejected,
                s.chi2 / s.dof.max(1) as f64,
                s.passes,
                s.held,
                if s.diverged {
                    " DIVERGED: update undone"
                } else {
                    ""
                }
            );
        }
    }
    let rejected: usize = outcome
        .reports
        .iter()
        .map(|r| r.stats.rejected.iter().sum::<usize>())
        .sum();
    let accepted: usize = outcome.reports.iter().map(|r| r.stats.accepted).sum();
    let (chi2, dof) = outcome
        .reports
        .iter()
        .fold((0.0, 0), |(c, d), r| (c + r.stats.chi2, d + r.stats.dof));
    let summary = format!(
        "mode {:?}: {} epochs in {:.3} s ({:.2} ms/epoch); measurements accepted {accepted}, rejected {rejected}; chi2/dof {:.3}; health {:?} {:?}\n",
        mode,
        ds.epochs.len(),
        outcome.seconds,
        1e3 * outcome.seconds / ds.epochs.len().max(1) as f64,
        chi2 / dof.max(1) as f64,
        outcome.last.health.state,
        outcome.last.health.flags
    );
    let paper: Option<Document> = ds.truth.as_ref().map(|t| {
        let mut p = t.clone();
        let s = paper_sre2(ds.info.left);
        srecal::report::with_calibration(&mut p, &s);
        p
    });
    let nominal = (ds.info.left.camera(), ds.info.right.camera());
    let size = (ds.info.width, ds.info.height);
    emit(
        &(summary
            + &table(
                &outcome.last,
                ds.truth.as_ref(),
                paper.as_ref(),
                size,
                nominal,
            )),
    )
}

/// Write to stdout; a reader that went away (`| head`) is not an error, nor a panic.
fn emit(text: &str) -> Result<()> {
    match std::io::stdout().lock().write_all(text.as_bytes()) {
        Err(e) if e.kind() != std::io::ErrorKind::BrokenPipe => {
            Err(format!("writing to stdout failed: {e}"))
        }
        _ => Ok(()),
    }
}

/// Write atomically (`persist::write_atomic`: temporary file, fsync, rename, fsync the
/// folder), the error naming the file.
fn write_atomic(path: &Path, text: &str) -> Result<()> {
    srecal::persist::write_atomic(path, text.as_bytes())
        .map_err(|e| format!("cannot write {}: {e}", path.display()))
}

/// An output file of a run, checked before the run: its folder exists and it is not a
/// folder itself (found only at the end, a run's work was lost).
fn check_output(path: &Path, what: &str) -> Result<()> {
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    if !dir.is_dir() {
        return Err(format!(
            "{what} {}: the folder {} does not exist",
            path.display(),
            dir.display()
        ));
    }
    if path.is_dir() {
        return Err(format!(
            "{what} {}: is a folder; give a file name",
            path.display()
        ));
    }
    Ok(())
}
