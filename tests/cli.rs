//! The `srecal` binary end to end: real files, real process, real exit codes.

use std::io::Write;
use std::path::PathBuf;
use std::process::{Command, Stdio};

fn srecal() -> Command {
    Command::new(env!("CARGO_BIN_EXE_srecal"))
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("srecal-cli-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

#[test]
fn help_explains_every_subcommand() {
    let out = srecal().arg("--help").output().unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    for sub in [
        "demo",
        "simulate",
        "calibrate",
        "gnss-decode",
        "export",
        "check-config",
    ] {
        assert!(text.contains(sub), "{sub} missing from --help");
        let o = srecal().args([sub, "--help"]).output().unwrap();
        assert!(o.status.success() && o.stdout.len() > 100, "{sub} --help");
    }
}

#[test]
fn simulate_then_calibrate_writes_documents() {
    let dir = tmp("run");
    let ok = srecal()
        .args([
            "simulate", "--seed", "3", "--epochs", "20", "--points", "150", "--out",
        ])
        .arg(&dir)
        .status()
        .unwrap();
    assert!(ok.success());
    let (out, stream) = (dir.join("calibration.json"), dir.join("epochs.jsonl"));
    let o = srecal()
        .arg("calibrate")
        .arg(&dir)
        .arg("--out")
        .arg(&out)
        .arg("--stream")
        .arg(&stream)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let table = String::from_utf8_lossy(&o.stdout);
    assert!(
        table.contains("truth") && table.contains("paper SRE2") && table.contains("ray map error"),
        "{table}"
    );
    let doc =
        srecal::document::Document::from_json(&std::fs::read_to_string(&out).unwrap()).unwrap();
    assert_eq!(doc.epoch, 19);
    let lines = std::fs::read_to_string(&stream).unwrap();
    assert_eq!(lines.lines().count(), 20);
    for l in lines.lines() {
        srecal::document::Document::from_json(l).unwrap();
    }
    for (format, file) in [
        ("kalibr", "camchain.yaml"),
        ("opencv", "stereo_opencv.yaml"),
        ("ros", "left.yaml"),
    ] {
        let o = srecal()
            .arg("export")
            .arg(&out)
            .args([
                "--format", format, "--width", "640", "--height", "480", "--out",
            ])
            .arg(dir.join(format))
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        assert!(String::from_utf8_lossy(&o.stdout).contains("RMS"));
        assert!(
            std::fs::read_to_string(dir.join(format).join(file))
                .unwrap()
                .contains("480")
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// White GPS/INS errors calibrated under the default (Gauss–Markov) model raise
/// `OUTLIERS_HIGH`; `--config` with `[gnss] error_correlation_s = 0` models them and the
/// flag stays off; a bad value is refused with its key.
#[test]
fn calibrate_takes_the_gps_ins_error_model_from_its_config() {
    let dir = tmp("white");
    let ok = srecal()
        .args([
            "simulate",
            "--seed",
            "4",
            "--epochs",
            "80",
            "--points",
            "150",
            "--gnss-correlation-s",
            "0",
            "--out",
        ])
        .arg(&dir)
        .status()
        .unwrap();
    assert!(ok.success());
    let flagged = |config: Option<&str>| {
        let stream = dir.join("epochs.jsonl");
        let mut cmd = srecal();
        cmd.arg("calibrate").arg(&dir).arg("--stream").arg(&stream);
        if let Some(text) = config {
            let f = dir.join("srecal.toml");
            std::fs::write(&f, text).unwrap();
            cmd.arg("--config").arg(f);
        }
        let o = cmd.output().unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        std::fs::read_to_string(&stream)
            .unwrap()
            .lines()
            .filter(|l| l.contains("OUTLIERS_HIGH"))
            .count()
    };
    assert!(flagged(None) > 10);
    assert_eq!(flagged(Some("[gnss]\nerror_correlation_s = 0\n")), 0);
    let f = dir.join("bad.toml");
    std::fs::write(&f, "[gnss]\nerror_correlation_s = -3\n").unwrap();
    let o = srecal()
        .arg("calibrate")
        .arg(&dir)
        .arg("--config")
        .arg(&f)
        .output()
        .unwrap();
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && e.contains("error_correlation_s"),
        "{e}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn bad_input_is_a_clear_error_not_a_panic() {
    let o = srecal()
        .args(["calibrate", "/nonexistent/dataset"])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(1));
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains("dataset.toml") && !e.contains("panicked"), "{e}");

    let dir = tmp("bad");
    assert!(
        srecal()
            .args(["simulate", "--epochs", "5", "--points", "50", "--out"])
            .arg(&dir)
            .status()
            .unwrap()
            .success()
    );
    let tracks = dir.join("tracks.csv");
    let mut text = std::fs::read_to_string(&tracks).unwrap();
    text.push_str("3,12.5,abc,1,2,3,4,5,6,7\n");
    std::fs::write(&tracks, text).unwrap();
    let o = srecal().arg("calibrate").arg(&dir).output().unwrap();
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && e.contains("tracks.csv") && e.contains("column 3"),
        "{e}"
    );
    let o = srecal()
        .args(["simulate", "--outliers", "2", "--out"])
        .arg(&dir)
        .output()
        .unwrap();
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains("--outliers"));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn check_config_accepts_the_shipped_files_and_names_a_bad_key() {
    let root = env!("CARGO_MANIFEST_DIR");
    for f in ["config/vehicle.toml", "config/sim.toml"] {
        let o = srecal()
            .arg("check-config")
            .arg(format!("{root}/{f}"))
            .output()
            .unwrap();
        assert!(
            o.status.success(),
            "{f}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
    }
    let bad = tmp("badcfg.toml");
    std::fs::write(&bad, "[sync]\npair_tolerance_ms = 120\n").unwrap();
    let o = srecal().arg("check-config").arg(&bad).output().unwrap();
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && e.contains("sync.pair_tolerance_ms"),
        "{e}"
    );
    let _ = std::fs::remove_file(&bad);
}

/// A valid file whose output folder is missing here is valid, with a warning that
/// names the key `run` would refuse.
#[test]
fn check_config_warns_of_folders_run_would_refuse() {
    let cfg = tmp("missing-out.toml");
    let plain = tmp("plain-file");
    std::fs::write(&plain, "").unwrap();
    std::fs::write(
        &cfg,
        format!(
            "[outputs]\nfile = \"/nonexistent-srecal/calibration.jsonl\"\n\
             [persistence]\nstate_dir = \"{}/state\"\n",
            plain.display()
        ),
    )
    .unwrap();
    let o = srecal().arg("check-config").arg(&cfg).output().unwrap();
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{e}");
    assert!(
        e.contains("outputs.file") && e.contains("/nonexistent-srecal does not exist"),
        "{e}"
    );
    assert!(
        e.contains("persistence.state_dir") && e.contains("is not a directory"),
        "{e}"
    );
    let _ = std::fs::remove_file(&cfg);
    let _ = std::fs::remove_file(&plain);
}

#[test]
fn gnss_decode_reads_stdin() {
    let mut child = srecal()
        .args(["gnss-decode", "-"])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    child
        .stdin
        .take()
        .unwrap()
        .write_all(b"$GPGGA,123519,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,*47\r\njunk\xff\r\n$GPGGA,bad*00\r\n")
        .unwrap();
    let o = child.wait_with_output().unwrap();
    assert!(o.status.success());
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(
        out.contains("\"source\":\"GGA\"") && out.contains("\"lat_deg\":48.1173"),
        "{out}"
    );
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("1 bad checksum"),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
}

/// `srecal run` whose stdout nobody reads (a stuck consumer, journald): the file output
/// goes on and SIGTERM still ends the run (before, the file stopped at 51 lines, the
/// watchdog raised STAGE_STALLED, and SIGTERM left the process hanging).
#[test]
fn run_with_an_unread_stdout_keeps_its_other_outputs_and_stops() {
    let dir = tmp("unread-stdout");
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("docs.jsonl");
    let config = dir.join("run.toml");
    std::fs::write(
        &config,
        format!(
            "[cameras.left]\ndevice = \"synthetic\"\nwidth = 160\nheight = 120\nfps = 20.0\n\
             [cameras.right]\ndevice = \"synthetic\"\nwidth = 160\nheight = 120\nfps = 20.0\n\
             [camera]\nf0 = 171.5\ncx0 = 79.5\ncy0 = 59.5\n\
             [gnss]\nport = \"{}\"\n\
             [outputs]\nstdout = true\nfile = \"{}\"\nrate_hz = 100.0\n\
             [persistence]\nstate_dir = \"{}\"\n",
            dir.join("no-such-port").display(),
            file.display(),
            dir.join("state").display()
        ),
    )
    .unwrap();
    let mut child = srecal()
        .arg("run")
        .arg("--config")
        .arg(&config)
        .stdout(Stdio::piped()) // never read
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let lines = || {
        std::fs::read_to_string(&file)
            .map(|s| s.lines().count())
            .unwrap_or(0)
    };
    // 20 documents a second of ≈ 1.6 kB: a 64 kB pipe is full in 2 s
    std::thread::sleep(std::time::Duration::from_secs(5));
    let n = lines();
    assert!(n > 70, "the file output stalled at {n} lines");
    let pid = child.id() as libc::pid_t;
    assert_eq!(unsafe { libc::kill(pid, libc::SIGTERM) }, 0);
    let t0 = std::time::Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        if t0.elapsed() > std::time::Duration::from_secs(10) {
            let _ = child.kill();
            panic!("still running 10 s after SIGTERM");
        }
        std::thread::sleep(std::time::Duration::from_millis(50));
    };
    assert!(status.success(), "{status:?}");
    let _ = std::fs::remove_dir_all(&dir);
}
