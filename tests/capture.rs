//! Frame sources: the synthetic camera (pairs, stalls, drops, clock jumps), PGM files,
//! the dataset source, and the V4L2 source's error paths (these machines have no video
//! device, so opening one is tested only on what is not one).

use srecal::calib::Nominal;
use srecal::capture::dataset::{self, DatasetSource, Side};
use srecal::capture::pgm;
use srecal::capture::synthetic::{self, Pacing, PairOptions, Synthetic, SyntheticConfig};
use srecal::capture::v4l2::{Converter, Reconnecting, V4l2Source};
use srecal::capture::{CaptureError, FrameBuf, FrameMeta, FrameSource};
use srecal::config::{CameraDevice, PixelFormat};
use srecal::dataset::{Dataset, DatasetInfo, Epoch, Skipped};
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::time::{Duration, Instant};

const T: Duration = Duration::from_secs(5);

fn small() -> SyntheticConfig {
    SyntheticConfig {
        width: 64,
        height: 48,
        fps: 10.0,
        start_ns: Some(5_000_000_000),
        ..SyntheticConfig::default()
    }
}

fn grab(src: &mut impl FrameSource, n: usize) -> Vec<(FrameMeta, FrameBuf)> {
    (0..n)
        .map(|_| {
            let mut buf = FrameBuf::default();
            let m = src.next_frame(&mut buf, T).expect("a synthetic frame");
            (m, buf)
        })
        .collect()
}

#[test]
fn synthetic_pair_shares_sequence_with_offset_and_jitter() {
    let right = PairOptions {
        offset_ns: 1_000_000,
        jitter_ns: 200_000,
        disparity_px: 7,
    };
    let (mut l, mut r) = synthetic::pair(small(), right).unwrap();
    let (ls, rs) = (grab(&mut l, 20), grab(&mut r, 20));
    let mut jittered = 0;
    for (k, ((lm, lb), (rm, rb))) in ls.iter().zip(&rs).enumerate() {
        assert_eq!(lm.sequence, k as u32);
        assert_eq!(rm.sequence, lm.sequence);
        assert_eq!(lm.t_mono_ns, 5_000_000_000 + k as u64 * 100_000_000);
        let d = rm.t_mono_ns as i64 - lm.t_mono_ns as i64 - 1_000_000;
        assert!(
            d.abs() <= 200_000,
            "right offset {d} ns off the configured one"
        );
        jittered += (d != 0) as usize;
        assert_eq!((lm.width, lm.height, lb.data.len()), (64, 48, 64 * 48));
        // the right camera sees the texture 7 px further right
        for y in 0..48 {
            let (lrow, rrow) = (&lb.data[y * 64..][..64], &rb.data[y * 64..][..64]);
            assert_eq!(&rrow[..64 - 7], &lrow[7..]);
        }
    }
    assert!(jittered > 10, "jitter should move most right stamps");
    // one generator: the same configuration gives the same frames again
    let (mut l2, _) = synthetic::pair(small(), right).unwrap();
    assert_eq!(grab(&mut l2, 3)[2].1.data, ls[2].1.data);
}

#[test]
fn synthetic_pattern_is_textured_and_moves_by_its_velocity() {
    let mut s = Synthetic::new(small()).unwrap();
    let f = grab(&mut s, 2);
    let (a, b) = (&f[0].1.data, &f[1].1.data);
    let distinct = {
        let mut seen = [false; 256];
        a.iter().for_each(|&p| seen[p as usize] = true);
        seen.iter().filter(|&&s| s).count()
    };
    assert!(distinct > 20, "only {distinct} grey levels");
    // velocity (2, 1): frame 1 at (x, y) is frame 0 at (x + 2, y + 1)
    for y in 0..47 {
        assert_eq!(&b[y * 64..][..62], &a[(y + 1) * 64 + 2..][..62]);
    }
}

#[test]
fn synthetic_drops_and_clock_jumps() {
    let mut s = Synthetic::new(small()).unwrap();
    let c = s.control();
    let mut buf = FrameBuf::default();
    assert_eq!(s.next_frame(&mut buf, T).unwrap().sequence, 0);
    c.drop_frames(3);
    let m = s.next_frame(&mut buf, T).unwrap();
    assert_eq!(m.sequence, 4);
    assert_eq!(m.t_mono_ns, 5_400_000_000);
    c.jump_clock(-2_000_000_000);
    let m = s.next_frame(&mut buf, T).unwrap();
    assert_eq!((m.sequence, m.t_mono_ns), (5, 3_500_000_000));
}

#[test]
fn synthetic_stall_times_out_within_the_timeout_then_resumes() {
    let cfg = SyntheticConfig {
        fps: 100.0,
        pacing: Pacing::RealTime,
        start_ns: None,
        ..small()
    };
    let (mut l, mut r) = synthetic::pair(cfg, PairOptions::default()).unwrap();
    let mut buf = FrameBuf::default();
    let first = l.next_frame(&mut buf, T).unwrap();
    r.control().set_stalled(true);
    let t0 = Instant::now();
    let e = r.next_frame(&mut buf, Duration::from_millis(150));
    let waited = t0.elapsed();
    assert!(matches!(e, Err(CaptureError::Timeout)), "{e:?}");
    assert!(
        waited >= Duration::from_millis(150),
        "gave up after {waited:?}"
    );
    assert!(waited < Duration::from_secs(3), "took {waited:?}");
    r.control().set_stalled(false);
    let m = r.next_frame(&mut buf, T).unwrap();
    assert!(m.sequence >= 10, "frames due while stalled are lost: {m:?}");
    // host times: CLOCK_MONOTONIC, like a driver's
    let now = synthetic::monotonic_ns();
    assert!(first.t_mono_ns <= now && now - first.t_mono_ns < 60_000_000_000);
}

#[test]
fn synthetic_real_time_pacing_waits_for_each_frame() {
    let cfg = SyntheticConfig {
        fps: 100.0,
        pacing: Pacing::RealTime,
        ..small()
    };
    let mut s = Synthetic::new(cfg).unwrap();
    let t0 = Instant::now();
    let f = grab(&mut s, 6);
    assert!(
        t0.elapsed() >= Duration::from_millis(50),
        "{:?}",
        t0.elapsed()
    );
    let seq: Vec<u32> = f.iter().map(|(m, _)| m.sequence).collect();
    assert_eq!(seq, [0, 1, 2, 3, 4, 5]);
    // a short timeout before the next frame is due is a timeout, not a frame
    let mut buf = FrameBuf::default();
    let e = s.next_frame(&mut buf, Duration::ZERO);
    assert!(matches!(e, Err(CaptureError::Timeout)), "{e:?}");
}

#[test]
fn synthetic_rejects_bad_configurations() {
    for (cfg, needle) in [
        (
            SyntheticConfig {
                width: 0,
                ..small()
            },
            "size",
        ),
        (
            SyntheticConfig {
                fps: 0.0,
                ..small()
            },
            "fps",
        ),
        (
            SyntheticConfig {
                fps: f64::NAN,
                ..small()
            },
            "fps",
        ),
    ] {
        let e = Synthetic::new(cfg).err().expect("an error").to_string();
        assert!(e.contains(needle), "{e}");
    }
    let jitter = PairOptions {
        jitter_ns: 30_000_000,
        ..PairOptions::default()
    };
    let e = synthetic::pair(small(), jitter).err().unwrap().to_string();
    assert!(e.contains("jitter"), "{e}");
}

// ---------------------------------------------------------------------------------
// PGM

fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("srecal-capture-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn frame(seed: u64, w: u32, h: u32) -> FrameBuf {
    let cfg = SyntheticConfig {
        width: w,
        height: h,
        seed,
        ..small()
    };
    grab(&mut Synthetic::new(cfg).unwrap(), 1).remove(0).1
}

#[test]
fn pgm_round_trips_and_reads_comments() {
    let dir = scratch("pgm");
    let img = frame(3, 37, 11);
    let path = dir.join("a.pgm");
    pgm::write(&path, &img).unwrap();
    let back = pgm::read(&path).unwrap();
    assert_eq!((back.width, back.height), (37, 11));
    assert_eq!(back.data, img.data);
    // comments and any whitespace in the header
    let mut bytes = b"P5 # made by hand\n 3\t2 # size\n255\n".to_vec();
    bytes.extend_from_slice(&[0, 1, 2, 253, 254, 255, 99]); // a trailing byte is ignored
    let b = pgm::decode(&bytes).unwrap();
    assert_eq!(
        (b.width, b.height, b.data),
        (3, 2, vec![0, 1, 2, 253, 254, 255])
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn bad_pgm_gives_clear_errors() {
    for (bytes, needle) in [
        (&b""[..], "not a PGM"),
        (b"GIF89a", "not a PGM"),
        (b"P2\n2 2\n255\n0 0 0 0", "ASCII PGM"),
        (b"P6\n1 1\n255\nabc", "colour PPM"),
        (b"P5\n2 2\n65535\n", "16-bit"),
        (b"P5\n2 2\n0\n", "maxval 0"),
        (b"P5\n2 x\n255\n", "height"),
        (b"P5\n0 2\n255\n", "size 0"),
        (b"P5\n99999999999 2\n255\n", "too large"),
        (b"P5\n40000 40000\n255\n", "outside"),
        (b"P5\n2 2\n255\n\x01\x02\x03", "truncated: 3 of the 4"),
        (b"P5\n2 2\n255", "one whitespace byte"),
    ] {
        let e = pgm::decode(bytes).expect_err("an error").to_string();
        assert!(
            e.contains(needle),
            "{:?}: {e}",
            String::from_utf8_lossy(bytes)
        );
    }
    let missing = Path::new("/nonexistent/srecal/x.pgm");
    let e = pgm::read(missing).unwrap_err().to_string();
    assert!(
        e.contains("/nonexistent/srecal/x.pgm") && e.contains("cannot read"),
        "{e}"
    );
}

// ---------------------------------------------------------------------------------
// Dataset source

fn write_dataset(dir: &Path, n: u32) {
    let nominal = Nominal {
        f0: 100.0,
        cx0: 15.5,
        cy0: 11.5,
    };
    let ds = Dataset {
        info: DatasetInfo {
            width: 32,
            height: 24,
            left: nominal,
            right: nominal,
            pixel_sigma: 0.5,
            baseline_nominal_m: [0.5, 0.0, 0.0],
            system: None,
            description: "capture test".into(),
        },
        epochs: (0..n)
            .map(|i| Epoch {
                index: i,
                t: 1000.25 + 0.1 * i as f64,
            })
            .collect(),
        rows: Vec::new(),
        gpsins: Vec::new(),
        truth: None,
        skipped: Skipped::default(),
    };
    ds.write(dir).unwrap();
}

#[test]
fn dataset_source_reads_a_written_dataset_in_epoch_order() {
    let dir = scratch("dataset");
    write_dataset(&dir, 5);
    for e in 0..5 {
        dataset::write_image(&dir, Side::Left, e, &frame(e as u64, 32, 24)).unwrap();
        if e != 2 {
            dataset::write_image(&dir, Side::Right, e, &frame(100 + e as u64, 32, 24)).unwrap();
        }
    }
    let mut left = DatasetSource::open(&dir, Side::Left).unwrap();
    assert_eq!(left.len(), 5);
    let mut buf = FrameBuf::default();
    for e in 0..5u32 {
        let m = left.next_frame(&mut buf, T).unwrap();
        assert_eq!(m.sequence, e);
        let want = ((1000.25 + 0.1 * e as f64) * 1e9).round() as u64;
        assert_eq!(m.t_mono_ns, want);
        assert_eq!(buf.data, frame(e as u64, 32, 24).data);
    }
    assert!(matches!(
        left.next_frame(&mut buf, T),
        Err(CaptureError::End)
    ));
    // the missing right image is a dropped frame: a sequence gap
    let mut right = DatasetSource::open(&dir, Side::Right).unwrap();
    let seq: Vec<u32> = (0..4)
        .map(|_| right.next_frame(&mut buf, T).unwrap().sequence)
        .collect();
    assert_eq!(seq, [0, 1, 3, 4]);
    // an image of the wrong size names the file
    dataset::write_image(&dir, Side::Right, 1, &frame(1, 31, 24)).unwrap();
    let mut right = DatasetSource::open(&dir, Side::Right).unwrap();
    right.next_frame(&mut buf, T).unwrap();
    let e = right.next_frame(&mut buf, T).unwrap_err().to_string();
    assert!(e.contains("000001.pgm") && e.contains("31×24"), "{e}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn dataset_source_without_images_or_dataset_says_so() {
    let dir = scratch("dataset-empty");
    write_dataset(&dir, 3);
    let e = DatasetSource::open(&dir, Side::Left)
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("no left/NNNNNN.pgm image"), "{e}");
    let e = DatasetSource::open(&dir.join("nope"), Side::Left)
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("dataset.toml"), "{e}");
    std::fs::remove_dir_all(&dir).unwrap();
}

// ---------------------------------------------------------------------------------
// V4L2: error paths (no video device exists on these machines)

fn camera(device: &str) -> CameraDevice {
    CameraDevice {
        device: device.into(),
        ..CameraDevice::default()
    }
}

fn open_error(device: &str) -> String {
    match V4l2Source::open(&camera(device)) {
        Ok(_) => panic!("{device} opened as a camera"),
        Err(e) => e.to_string(),
    }
}

#[test]
fn opening_a_missing_camera_says_where_to_look() {
    let e = open_error("/dev/video-srecal-missing");
    assert!(
        e.contains("no such camera /dev/video-srecal-missing")
            && e.contains("check `ls /dev/v4l/by-id` and the cable"),
        "{e}"
    );
    // a bare name is a /dev/v4l/by-id name
    let e = open_error("usb-Nobody_Camera_0000-video-index0");
    assert!(
        e.contains("no such camera /dev/v4l/by-id/usb-Nobody_Camera_0000-video-index0"),
        "{e}"
    );
}

#[test]
fn opening_what_is_not_a_video_device_says_so() {
    let dir = scratch("notvideo");
    let file = dir.join("video0");
    std::fs::write(&file, b"not a camera").unwrap();
    for path in [file.to_str().unwrap(), "/dev/null", dir.to_str().unwrap()] {
        let e = open_error(path);
        assert!(e.contains(&format!("{path} is not a video device")), "{e}");
        assert!(e.contains("/dev/v4l/by-id"), "{e}");
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn reconnecting_retries_a_missing_camera_and_reports_why() {
    let attempts = Arc::new(AtomicUsize::new(0));
    let a = attempts.clone();
    let cam = camera("/dev/video-srecal-missing");
    let mut src = Reconnecting::new("left", Duration::from_millis(20), move || {
        a.fetch_add(1, Ordering::SeqCst);
        V4l2Source::open(&cam)
    });
    let mut buf = FrameBuf::default();
    let t0 = Instant::now();
    let e = src.next_frame(&mut buf, Duration::from_millis(120));
    assert!(t0.elapsed() >= Duration::from_millis(120));
    match e {
        Err(CaptureError::Disconnected(why)) => assert!(why.contains("no such camera"), "{why}"),
        other => panic!("{other:?}"),
    }
    assert!(attempts.load(Ordering::SeqCst) >= 2);
    assert!(!src.is_connected());
}

#[test]
fn reconnecting_comes_back_after_an_unplug() {
    let plugged = Arc::new(AtomicBool::new(true));
    let controls = Arc::new(std::sync::Mutex::new(Vec::new()));
    let (p, c) = (plugged.clone(), controls.clone());
    let mut src = Reconnecting::new("synthetic", Duration::from_millis(10), move || {
        if !p.load(Ordering::SeqCst) {
            return Err(CaptureError::Other("no such camera".into()));
        }
        let s = Synthetic::new(small())?;
        c.lock().unwrap().push(s.control());
        Ok(s)
    });
    let mut buf = FrameBuf::default();
    assert_eq!(src.next_frame(&mut buf, T).unwrap().sequence, 0);
    assert_eq!(src.next_frame(&mut buf, T).unwrap().sequence, 1);
    plugged.store(false, Ordering::SeqCst);
    controls.lock().unwrap()[0].set_unplugged(true);
    let e = src.next_frame(&mut buf, Duration::from_millis(50));
    assert!(
        matches!(&e, Err(CaptureError::Disconnected(w)) if w.contains("no such camera")),
        "{e:?}"
    );
    plugged.store(true, Ordering::SeqCst);
    // a fresh device: its sequence starts again
    assert_eq!(src.next_frame(&mut buf, T).unwrap().sequence, 0);
    assert_eq!(src.reconnects(), 1);
    assert_eq!(controls.lock().unwrap().len(), 2);
}

/// The daemon's cameras: opened at start-up by the caller, brought back by `open`.
#[test]
fn reconnecting_from_an_open_source_reopens_only_after_an_unplug() {
    let opens = Arc::new(AtomicUsize::new(0));
    let first = Synthetic::new(small()).unwrap();
    let control = first.control();
    let o = opens.clone();
    let mut src = Reconnecting::with_source(first, Duration::from_millis(10), move || {
        o.fetch_add(1, Ordering::SeqCst);
        Synthetic::new(small())
    });
    let mut buf = FrameBuf::default();
    assert!(src.is_connected());
    assert_eq!(src.next_frame(&mut buf, T).unwrap().sequence, 0);
    assert_eq!((opens.load(Ordering::SeqCst), src.reconnects()), (0, 0));
    control.set_unplugged(true);
    assert_eq!(src.next_frame(&mut buf, T).unwrap().sequence, 0);
    assert_eq!((opens.load(Ordering::SeqCst), src.reconnects()), (1, 1));
}

#[test]
fn probe_camera_on_a_missing_device_fails_with_the_reason() {
    let bin = env!("CARGO_BIN_EXE_srecal");
    for (dev, needle) in [
        (
            "/dev/video-srecal-missing",
            "no such camera /dev/video-srecal-missing",
        ),
        ("/dev/null", "/dev/null is not a video device"),
    ] {
        let out = std::process::Command::new(bin)
            .args(["probe-camera", dev])
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{dev}: exit {:?}", out.status);
        assert!(err.contains(needle), "{dev}: {err}");
        assert!(out.stdout.is_empty());
    }
}

#[test]
fn opening_a_camera_without_permission_names_the_video_group() {
    use std::os::unix::fs::{FileTypeExt, PermissionsExt};
    use std::os::unix::process::CommandExt;
    // a character device that others may not write: O_RDWR is refused with EACCES
    let closed = |p: &&&str| {
        std::fs::metadata(p)
            .is_ok_and(|m| m.file_type().is_char_device() && m.permissions().mode() & 0o002 == 0)
    };
    let Some(dev) = ["/dev/kmsg", "/dev/console", "/dev/mem"]
        .iter()
        .find(closed)
    else {
        eprintln!("skipped: no character device closed to other users here");
        return;
    };
    let bin = PathBuf::from(env!("CARGO_BIN_EXE_srecal"));
    let dir = scratch("permission");
    let mut cmd = if unsafe { libc::geteuid() } == 0 {
        // root may open anything: run as `nobody`, from a copy it can execute
        let copy = dir.join("srecal");
        std::fs::copy(&bin, &copy).unwrap();
        for p in [&dir, &copy] {
            std::fs::set_permissions(p, std::fs::Permissions::from_mode(0o755)).unwrap();
        }
        let mut c = std::process::Command::new(copy);
        c.uid(65534).gid(65534);
        c
    } else {
        std::process::Command::new(bin)
    };
    cmd.args(["probe-camera", dev]);
    // a test thread forking while the copy was open for writing leaves the child a
    // writable descriptor of it for an instant, and exec refuses it (ETXTBSY)
    let out = (0..50)
        .find_map(|_| match cmd.output() {
            Err(e) if e.kind() == std::io::ErrorKind::ExecutableFileBusy => {
                std::thread::sleep(std::time::Duration::from_millis(20));
                None
            }
            r => Some(r.unwrap()),
        })
        .expect("the copy stayed busy");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{dev}: {err}");
    assert!(
        err.contains(&format!(
            "permission denied on {dev}: add the user to the `video` group"
        )),
        "{err}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

// ---------------------------------------------------------------------------------
// Pixel formats

#[test]
fn grey_and_yuyv_frames_become_grey_at_any_stride() {
    let mut c = Converter::default();
    let mut buf = FrameBuf::default();
    // 3×2 GREY with 5 bytes a line
    let grey = [1, 2, 3, 0, 0, 4, 5, 6];
    c.convert(PixelFormat::Grey, 3, 2, 5, &grey, &mut buf)
        .unwrap();
    assert_eq!(buf.data, [1, 2, 3, 4, 5, 6]);
    // 2×2 YUYV with 6 bytes a line: Y0 U Y1 V
    let yuyv = [10, 128, 20, 128, 0, 0, 30, 1, 40, 2];
    c.convert(PixelFormat::Yuyv, 2, 2, 6, &yuyv, &mut buf)
        .unwrap();
    assert_eq!(buf.data, [10, 20, 30, 40]);
    let e = c
        .convert(PixelFormat::Yuyv, 2, 2, 6, &yuyv[..9], &mut buf)
        .unwrap_err();
    assert!(e.contains("short YUYV frame: 9 bytes"), "{e}");
    let e = c
        .convert(PixelFormat::Grey, 3, 2, 2, &grey, &mut buf)
        .unwrap_err();
    assert!(e.contains("short GREY frame"), "{e}");
}

fn jpeg(img: &FrameBuf, color: bool) -> Vec<u8> {
    let mut out = Vec::new();
    let enc = jpeg_encoder::Encoder::new(&mut out, 95);
    let (w, h) = (img.width as u16, img.height as u16);
    if color {
        let rgb: Vec<u8> = img.data.iter().flat_map(|&p| [p, p, p]).collect();
        enc.encode(&rgb, w, h, jpeg_encoder::ColorType::Rgb)
            .unwrap();
    } else {
        enc.encode(&img.data, w, h, jpeg_encoder::ColorType::Luma)
            .unwrap();
    }
    out
}

/// The JPEG without its DHT segments, as UVC cameras send MJPEG.
fn without_huffman_tables(j: &[u8]) -> Vec<u8> {
    let mut out = j[..2].to_vec();
    let mut i = 2;
    while j[i] == 0xff && j[i + 1] != 0xda {
        let len = 2 + u16::from_be_bytes([j[i + 2], j[i + 3]]) as usize;
        if j[i + 1] != 0xc4 {
            out.extend_from_slice(&j[i..i + len]);
        }
        i += len;
    }
    out.extend_from_slice(&j[i..]);
    assert!(out.len() < j.len(), "no DHT was removed");
    out
}

fn mean_abs_diff(a: &[u8], b: &[u8]) -> f64 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(&x, &y)| (x as f64 - y as f64).abs())
        .sum::<f64>()
        / a.len() as f64
}

#[test]
fn mjpeg_frames_decode_to_grey_with_or_without_huffman_tables() {
    let img = frame(9, 64, 48);
    let mut c = Converter::default();
    let mut buf = FrameBuf::default();
    for color in [false, true] {
        let j = jpeg(&img, color);
        c.convert(PixelFormat::Mjpeg, 64, 48, 0, &j, &mut buf)
            .unwrap();
        let d = mean_abs_diff(&buf.data, &img.data);
        assert!(d < 4.0, "colour {color}: mean |difference| {d}");
        let with_tables = buf.data.clone();
        c.convert(
            PixelFormat::Mjpeg,
            64,
            48,
            0,
            &without_huffman_tables(&j),
            &mut buf,
        )
        .unwrap();
        assert_eq!(buf.data, with_tables, "colour {color}");
    }
    let j = jpeg(&img, false);
    let e = c
        .convert(PixelFormat::Mjpeg, 32, 48, 0, &j, &mut buf)
        .unwrap_err();
    assert!(e.contains("MJPEG frame is 64×48"), "{e}");
    for bad in [
        &b""[..],
        b"\xff\xd8",
        &j[..j.len() / 3],
        b"garbage, not a jpeg",
    ] {
        let e = c
            .convert(PixelFormat::Mjpeg, 64, 48, 0, bad, &mut buf)
            .unwrap_err();
        assert!(e.contains("MJPEG"), "{e}");
    }
}

// ---------------------------------------------------------------------------------
// No allocation per frame in the steady state (a counting allocator, as tests/alloc.rs)

struct Counting;

thread_local! {
    static ON: Cell<bool> = const { Cell::new(false) };
    static ALLOCS: Cell<usize> = const { Cell::new(0) };
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if ON.try_with(Cell::get).unwrap_or(false) {
            ALLOCS.with(|c| c.set(c.get() + 1));
        }
        unsafe { System.alloc(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if ON.try_with(Cell::get).unwrap_or(false) {
            ALLOCS.with(|c| c.set(c.get() + 1));
        }
        unsafe { System.realloc(ptr, layout, new_size) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn allocations(f: impl FnOnce()) -> usize {
    ALLOCS.with(|c| c.set(0));
    ON.with(|c| c.set(true));
    f();
    ON.with(|c| c.set(false));
    ALLOCS.with(Cell::get)
}

#[test]
fn steady_state_frames_do_not_allocate() {
    let mut buf = FrameBuf::default();
    let mut s = Synthetic::new(small()).unwrap();
    s.next_frame(&mut buf, T).unwrap();
    let n = allocations(|| {
        for _ in 0..10 {
            s.next_frame(&mut buf, T).unwrap();
        }
    });
    assert_eq!(n, 0, "synthetic");

    let mut c = Converter::default();
    let grey = vec![7u8; 64 * 48];
    let yuyv = vec![7u8; 2 * 64 * 48];
    c.convert(PixelFormat::Yuyv, 64, 48, 128, &yuyv, &mut buf)
        .unwrap();
    let n = allocations(|| {
        c.convert(PixelFormat::Grey, 64, 48, 64, &grey, &mut buf)
            .unwrap();
        c.convert(PixelFormat::Yuyv, 64, 48, 128, &yuyv, &mut buf)
            .unwrap();
    });
    assert_eq!(n, 0, "GREY/YUYV conversion");

    let dir = scratch("alloc");
    write_dataset(&dir, 4);
    for e in 0..4 {
        dataset::write_image(&dir, Side::Left, e, &frame(e as u64, 32, 24)).unwrap();
    }
    let mut d = DatasetSource::open(&dir, Side::Left).unwrap();
    d.next_frame(&mut buf, T).unwrap();
    let n = allocations(|| {
        for _ in 0..3 {
            d.next_frame(&mut buf, T).unwrap();
        }
    });
    assert_eq!(n, 0, "dataset source");
    std::fs::remove_dir_all(&dir).unwrap();
}
