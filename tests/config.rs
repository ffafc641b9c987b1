//! The daemon config: shipped files, defaults, and that every error names its key.

use srecal::config::{self, Config, ConfigError, PixelFormat, Protocol, Trigger};
use std::path::Path;

fn shipped(name: &str) -> Config {
    let p = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("config")
        .join(name);
    config::load(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

#[test]
fn vehicle_file_loads_and_validates() {
    let c = shipped("vehicle.toml");
    assert!(c.cameras.left.device_path().starts_with("/dev/v4l/by-id"));
    assert!(c.gnss.port.starts_with("/dev/serial/by-id/"));
    assert_eq!(c.outputs.udp.as_deref(), Some("127.0.0.1:5600"));
    assert!(!c.outputs.allow_remote);
    assert_eq!(c.persistence.state_dir, Path::new("/var/lib/srecal"));
    assert_eq!(c.cameras.right.trigger, Trigger::External);
    assert_eq!(c.gnss.protocol, vec![Protocol::Nmea, Protocol::Pashr]);
    assert!(c.system.nominal().is_some());
    let s = c.gnss.serial_config();
    assert_eq!(s.baud, 115_200);
    let sum = c.summary();
    assert!(
        sum.contains("/dev/v4l/by-id/usb-Example_Stereo_Left"),
        "{sum}"
    );
    assert!(sum.contains("udp 127.0.0.1:5600"), "{sum}");
}

/// The GPS/INS error model: Gauss–Markov with the configured time, white at 0.
#[test]
fn gnss_error_correlation_selects_the_error_model() {
    use srecal::system::ErrorModel;
    assert_eq!(
        shipped("vehicle.toml").gnss.error_model(),
        ErrorModel::GaussMarkov { tau_s: 20.0 }
    );
    assert_eq!(Config::default().gnss.error_model(), ErrorModel::DEFAULT);
    let c = config::parse("[gnss]\nerror_correlation_s = 0\n").unwrap();
    assert_eq!(c.gnss.error_model(), ErrorModel::White);
    assert!(c.summary().contains("errors white"), "{}", c.summary());
    let c = config::parse("[gnss]\nerror_correlation_s = 45.5\n").unwrap();
    assert_eq!(
        c.gnss.error_model(),
        ErrorModel::GaussMarkov { tau_s: 45.5 }
    );
}

#[test]
fn sim_file_loads_and_keeps_the_prior() {
    let c = shipped("sim.toml");
    let d = srecal::offline::PriorSigmas::default();
    let p = c.prior;
    assert_eq!(
        [p.f_px, p.c_px, p.k1, p.k2, p.k3, p.baseline_m, p.rot_deg],
        [d.f_px, d.c_px, d.k1, d.k2, d.k3, d.baseline_m, d.rot_deg]
    );
    assert_eq!(c.camera.left(), [686.2, 319.5, 239.5]);
    assert_eq!(c.stereo.baseline_nominal_m, [0.65, 0.0, 0.0]);
    assert!(c.system.nominal().is_none());
}

#[test]
fn default_validates_and_empty_file_is_default() {
    Config::default().validate().unwrap();
    let c = config::parse("").unwrap();
    assert_eq!(c.cameras, Config::default().cameras);
    assert_eq!(c.gnss, Config::default().gnss);
    assert!(!Config::default().summary().is_empty());
}

#[test]
fn overrides_and_vector_baseline() {
    let c = config::parse(
        "[camera]\nf0 = 700.0\n[camera.right]\nf0 = 710.0\ncx0 = 300\n\
         [stereo]\nbaseline_nominal_m = [0.5, 0.01, -0.02]\n\
         [cameras.left]\ndevice = \"cam-left\"\npixel_format = \"MJPEG\"\n",
    )
    .unwrap();
    assert_eq!(c.camera.left()[0], 700.0);
    assert_eq!(c.camera.right(), [710.0, 300.0, 239.5]);
    assert_eq!(c.stereo.baseline_nominal_m, [0.5, 0.01, -0.02]);
    assert_eq!(c.cameras.left.pixel_format, PixelFormat::Mjpeg);
    assert_eq!(
        c.cameras.left.device_path(),
        Path::new("/dev/v4l/by-id/cam-left")
    );
}

/// Parses `text`, expects an error naming `key`, returns its message.
fn bad(text: &str, key: &str) -> String {
    let e = config::parse(text).expect_err(text);
    let msg = e.to_string();
    assert_eq!(e.key(), Some(key), "{text:?} -> {msg}");
    assert!(msg.contains(key), "{text:?} -> {msg}");
    msg
}

#[test]
fn every_error_names_its_key() {
    let m = bad("[cameras.left]\nfps = -5\n", "cameras.left.fps");
    assert!(m.contains("(0, 240]") && m.contains("-5"), "{m}");

    let m = bad(
        "[cameras.right]\npixel_format = \"RGB3\"\n",
        "cameras.right.pixel_format",
    );
    assert!(m.contains("GREY") && m.contains("RGB3"), "{m}");

    let m = bad("[gnss]\nbaud = 12345\n", "gnss.baud");
    assert_eq!(
        m,
        "gnss.baud: 12345 is not a standard rate (4800, 9600, 19200, 38400, 57600, \
         115200, 230400, 460800, 921600)"
    );

    let m = bad(
        "[gnss]\nerror_correlation_s = -1\n",
        "gnss.error_correlation_s",
    );
    assert!(m.contains("[0, 3600]"), "{m}");

    let m = bad(
        "[sync]\npair_tolerance_ms = 120\n",
        "sync.pair_tolerance_ms",
    );
    assert_eq!(
        m,
        "sync.pair_tolerance_ms: must be within (0, 50], found 120"
    );

    let m = bad("[outputs]\nudp = \"192.168.1.20:5600\"\n", "outputs.udp");
    assert!(m.contains("allow_remote"), "{m}");
    config::parse("[outputs]\nudp = \"192.168.1.20:5600\"\nallow_remote = true\n").unwrap();
    config::parse("[outputs]\nudp = \"localhost:5600\"\n").unwrap();
    config::parse("[outputs]\nudp = \"[::1]:5600\"\n").unwrap();
    bad("[outputs]\nudp = \"127.0.0.1\"\n", "outputs.udp");

    let m = bad("[cameras.left]\nfsp = 30\n", "cameras.left.fsp");
    assert!(m.contains("unknown field") && m.contains("line 2"), "{m}");
    bad("[gnss]\nbuad = 9600\n", "gnss.buad");
    bad("[prior]\nf = 1.0\n", "prior.f");

    let m = bad("[prior]\nk2 = 0\n", "prior.k2");
    assert!(m.contains("> 0"), "{m}");

    let m = bad("[cameras.left]\ndevice = \"\"\n", "cameras.left.device");
    assert!(m.contains("empty"), "{m}");

    // And more of the ranges.
    bad("[gnss]\nframing = \"9X1\"\n", "gnss.framing");
    bad("[gnss]\nprotocol = []\n", "gnss.protocol");
    bad("[gnss]\nprotocol = [\"ubx\"]\n", "gnss.protocol");
    bad("[gnss]\nport = \" \"\n", "gnss.port");
    bad("[estimator]\ngate_p = 1.0\n", "estimator.gate_p");
    bad("[estimator]\nhold_up_to = 4096\n", "estimator.hold_up_to");
    bad("[gnss]\nmax_gap_s = 0\n", "gnss.max_gap_s");
    bad("[estimator]\nmode = \"fast\"\n", "estimator.mode");
    bad("[estimator]\npixel_sigma = 0\n", "estimator.pixel_sigma");
    bad("[camera]\ncx0 = 700\n", "camera.cx0");
    bad("[camera.left]\nf0 = -1\n", "camera.left.f0");
    bad(
        "[stereo]\nbaseline_nominal_m = -0.65\n",
        "stereo.baseline_nominal_m[0]",
    );
    bad(
        "[system]\nlever_arm_sigma_m = [0.1, 0, 0.1]\n",
        "system.lever_arm_sigma_m[1]",
    );
    bad("[outputs]\nrate_hz = 0\n", "outputs.rate_hz");
    bad(
        "[persistence]\nsave_every_s = 0.1\n",
        "persistence.save_every_s",
    );
    bad("[cameras.left]\nwidth = 8\n", "cameras.left.width");
    bad(
        "[cameras.left]\ntrigger = \"free\"\n",
        "cameras.right.trigger",
    );
    bad(
        "[cameras.left]\ndevice = \"/dev/video2\"\n",
        "cameras.right.device",
    );
    bad("[camerass]\n", "camerass");
}

/// A diagonal rig is a valid configuration (step 1 from rows takes it) that `run` refuses:
/// its image front end searches along rows.
#[test]
fn a_diagonal_rig_is_refused_by_run_only() {
    let c = config::parse("[stereo]\nbaseline_nominal_m = [0.46, 0.46, 0.0]\n").unwrap();
    let why = srecal::daemon::refusals_here(&c);
    assert!(
        why.iter()
            .any(|w| w.contains("stereo.baseline_nominal_m") && w.contains("45.0°")),
        "{why:?}"
    );
    let e = srecal::daemon::run(&c).err().expect("refused");
    assert!(e.contains("side-by-side"), "{e}");
    let side_by_side =
        config::parse("[stereo]\nbaseline_nominal_m = [0.65, 0.01, -0.02]\n").unwrap();
    assert!(
        !srecal::daemon::refusals_here(&side_by_side)
            .iter()
            .any(|w| w.contains("stereo"))
    );
}

#[test]
fn syntax_error_reports_its_line() {
    let text = "[sync]\npair_tolerance_ms = 5\n\n[gnss\nbaud = 9600\n";
    let e = config::parse(text).unwrap_err();
    assert!(matches!(e, ConfigError::Toml { .. }), "{e:?}");
    assert_eq!(e.line(), Some(4), "{e}");
    assert!(e.to_string().starts_with("line 4, column"), "{e}");

    let e = config::parse("[gnss]\nbaud = 9600\nport = /dev/ttyS0\n").unwrap_err();
    assert_eq!(e.line(), Some(3), "{e}");
}

#[test]
fn missing_file_is_an_io_error() {
    let e = config::load(Path::new("/nonexistent/srecal.toml")).unwrap_err();
    assert!(matches!(e, ConfigError::Io { .. }));
    assert!(e.to_string().contains("/nonexistent/srecal.toml"));
    let _: &dyn std::error::Error = &e;
}
