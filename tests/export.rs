//! Export to Kalibr / OpenCV / ROS: the files parse back to what was written, the fitted
//! forward model follows ours within the reported residual, and the stereo (and imu)
//! transforms agree with conventions.md.

use nalgebra::{Matrix3, Matrix4, Vector2, Vector3, Vector4};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use srecal::calib::{Nominal, StereoCalibration, paper_truth, sim_system_truth};
use srecal::camera::{CameraModel, RadialCamera, RadialParams};
use srecal::document::{
    CameraDoc, Document, HealthDoc, HealthState, RotationDoc, SCHEMA, StereoDoc, StereoSigma,
    SystemDoc, SystemSigma,
};
use srecal::export::{ExportError, Exported, Format, export};

const NOMINAL: Nominal = Nominal {
    f0: 686.2,
    cx0: 319.5,
    cy0: 239.5,
};
const W: u32 = 640;
const H: u32 = 480;

fn truth() -> StereoCalibration {
    paper_truth(NOMINAL)
}

fn paper_doc(with_system: bool) -> Document {
    let st = truth();
    let cam = |c: &RadialCamera| CameraDoc::new(&c.to_params(), &RadialParams::default());
    let system = with_system.then(|| {
        let s = sim_system_truth();
        SystemDoc {
            lever_arm_m: s.lever_arm.into(),
            scale: s.scale,
            rotation_camera_to_body: RotationDoc::from_matrix(&s.rot_cb),
            sigma: SystemSigma {
                lever_arm_m: [0.0; 3],
                scale: 0.0,
                rotvec_deg: [0.0; 3],
            },
        }
    });
    Document {
        drift: None,
        schema: SCHEMA.to_string(),
        t: 0.0,
        epoch: 0,
        left: cam(&st.left),
        right: cam(&st.right),
        stereo: StereoDoc {
            baseline_m: st.baseline.into(),
            rotation_right_to_left: RotationDoc::from_matrix(&st.rot_rl),
            sigma: StereoSigma {
                baseline_m: [0.0; 3],
                rotvec_deg: [0.0; 3],
            },
        },
        system,
        health: HealthDoc {
            state: HealthState::Calibrated,
            flags: Vec::new(),
        },
    }
}

// ---------------------------------------------------------------------------------------
// a tiny YAML reader for the subset these files use: block maps, block sequences of flow
// lists ("- [a, b]", also at the key's own indent, as PyYAML writes), flow lists of
// scalars, `!!tags` (ignored), full-line `#` comments, the `%YAML` directive and `---`.

#[derive(Debug, Clone)]
enum Y {
    Map(Vec<(String, Y)>),
    Seq(Vec<Y>),
    Str(String),
}

fn parse_yaml(text: &str) -> Y {
    let lines: Vec<(usize, String)> = text
        .lines()
        .filter(|l| !l.starts_with('%') && l.trim() != "---")
        .filter(|l| !l.trim_start().starts_with('#') && !l.trim().is_empty())
        .map(|l| {
            assert!(!l.contains('\t'), "tab in {l:?}");
            assert!(!l.contains(" #"), "trailing comment in {l:?}");
            (l.len() - l.trim_start().len(), l.trim().to_string())
        })
        .collect();
    let mut i = 0;
    let y = block(&lines, &mut i, 0);
    assert_eq!(i, lines.len(), "unparsed line {:?}", lines.get(i));
    y
}

fn is_item(s: &str) -> bool {
    s.starts_with("- ")
}

fn block(lines: &[(usize, String)], i: &mut usize, indent: usize) -> Y {
    assert_eq!(lines[*i].0, indent);
    if is_item(&lines[*i].1) {
        let mut items = Vec::new();
        while *i < lines.len() && lines[*i].0 == indent && is_item(&lines[*i].1) {
            items.push(inline(&lines[*i].1[2..]));
            *i += 1;
        }
        return Y::Seq(items);
    }
    let mut map: Vec<(String, Y)> = Vec::new();
    while *i < lines.len() && lines[*i].0 == indent && !is_item(&lines[*i].1) {
        let line = &lines[*i].1;
        let (key, rest) = match line.split_once(": ") {
            Some((k, r)) => (k.to_string(), r.trim().to_string()),
            None => {
                let k = line
                    .strip_suffix(':')
                    .unwrap_or_else(|| panic!("no key in {line:?}"));
                (k.to_string(), String::new())
            }
        };
        *i += 1;
        let rest = if rest.starts_with("!!") {
            rest.split_once(' ')
                .map_or("", |(_, r)| r)
                .trim()
                .to_string()
        } else {
            rest
        };
        let value = if rest.is_empty() {
            let deeper = *i < lines.len()
                && (lines[*i].0 > indent || (lines[*i].0 == indent && is_item(&lines[*i].1)));
            assert!(deeper, "key {key:?} has no value");
            let ci = lines[*i].0;
            block(lines, i, ci)
        } else {
            inline(&rest)
        };
        assert!(map.iter().all(|(k, _)| *k != key), "duplicate key {key:?}");
        map.push((key, value));
    }
    assert!(
        *i >= lines.len() || lines[*i].0 < indent,
        "bad indentation at {:?}",
        lines[*i]
    );
    Y::Map(map)
}

fn inline(s: &str) -> Y {
    let s = s.trim();
    if let Some(inner) = s.strip_prefix('[') {
        let inner = inner.strip_suffix(']').expect("closed flow list");
        assert!(!inner.contains('['), "nested flow lists are not used");
        Y::Seq(
            inner
                .split(',')
                .map(|x| Y::Str(x.trim().to_string()))
                .collect(),
        )
    } else {
        Y::Str(s.to_string())
    }
}

/// PyYAML's (YAML 1.1) float: a '.', and an exponent only with a sign.
fn is_yaml11_float(s: &str) -> bool {
    let s = s.strip_prefix(['-', '+']).unwrap_or(s);
    let (mant, exp) = match s.split_once(['e', 'E']) {
        Some((m, e)) => (m, Some(e)),
        None => (s, None),
    };
    let Some((int, frac)) = mant.split_once('.') else {
        return false;
    };
    let digits = |x: &str| x.chars().all(|c| c.is_ascii_digit());
    let exp_ok = exp.is_none_or(|e| {
        (e.starts_with('+') || e.starts_with('-')) && e.len() > 1 && digits(&e[1..])
    });
    !int.is_empty() && digits(int) && digits(frac) && exp_ok
}

impl Y {
    fn get(&self, key: &str) -> &Y {
        match self {
            Y::Map(m) => m
                .iter()
                .find(|(k, _)| k == key)
                .map(|(_, v)| v)
                .unwrap_or_else(|| panic!("no key {key:?}")),
            _ => panic!("not a map looking for {key:?}"),
        }
    }
    fn has(&self, key: &str) -> bool {
        matches!(self, Y::Map(m) if m.iter().any(|(k, _)| k == key))
    }
    fn str(&self) -> &str {
        match self {
            Y::Str(s) => s,
            _ => panic!("not a scalar: {self:?}"),
        }
    }
    fn f64(&self) -> f64 {
        let s = self.str();
        assert!(is_yaml11_float(s), "{s:?} is not a YAML 1.1 float");
        s.parse().unwrap()
    }
    fn int(&self) -> u32 {
        self.str().parse().unwrap()
    }
    fn seq(&self) -> &[Y] {
        match self {
            Y::Seq(v) => v,
            _ => panic!("not a sequence: {self:?}"),
        }
    }
    fn floats(&self) -> Vec<f64> {
        self.seq().iter().map(Y::f64).collect()
    }
    fn ints(&self) -> Vec<u32> {
        self.seq().iter().map(Y::int).collect()
    }
    fn mat4(&self) -> Matrix4<f64> {
        let rows = self.seq();
        assert_eq!(rows.len(), 4);
        Matrix4::from_fn(|i, j| {
            let r = rows[i].floats();
            assert_eq!(r.len(), 4);
            r[j]
        })
    }
    /// A `!!opencv-matrix` or ROS {rows, cols, data} node, row-major.
    fn matrix(&self, rows: u32, cols: u32) -> Vec<f64> {
        assert_eq!(self.get("rows").int(), rows);
        assert_eq!(self.get("cols").int(), cols);
        if self.has("dt") {
            assert_eq!(self.get("dt").str(), "d");
        }
        let d = self.get("data").floats();
        assert_eq!(d.len(), (rows * cols) as usize);
        d
    }
}

fn file<'a>(e: &'a Exported, name: &str) -> &'a str {
    &e.files
        .iter()
        .find(|(n, _)| n == name)
        .unwrap_or_else(|| {
            panic!(
                "no file {name}: {:?}",
                e.files.iter().map(|f| &f.0).collect::<Vec<_>>()
            )
        })
        .1
}

/// Per camera: fx, fy, cx, cy and [k1, k2, p1, p2, k3], as read back from the files.
struct ReadBack {
    pinhole: [[f64; 4]; 2],
    dist: [[f64; 5]; 2],
    /// x2 = R x1 + T.
    rt: Option<(Matrix3<f64>, Vector3<f64>)>,
    /// ROS: per camera the rectification R and projection P (row-major 3 × 4).
    rect: Option<[(Matrix3<f64>, [f64; 12]); 2]>,
}

fn k_of(k: &[f64]) -> [f64; 4] {
    assert_eq!([k[1], k[3], k[6], k[7], k[8]], [0.0, 0.0, 0.0, 0.0, 1.0]);
    [k[0], k[4], k[2], k[5]]
}

fn read_back(e: &Exported) -> ReadBack {
    match e.format {
        Format::OpenCv => {
            let text = file(e, "stereo_opencv.yaml");
            assert!(text.starts_with("%YAML:1.0\n"));
            let y = parse_yaml(text);
            assert_eq!(y.get("image_width").int(), W);
            assert_eq!(y.get("image_height").int(), H);
            let d = |k: &str| -> [f64; 5] { y.get(k).matrix(1, 5).try_into().unwrap() };
            let r = y.get("R").matrix(3, 3);
            let t = y.get("T").matrix(3, 1);
            ReadBack {
                pinhole: [
                    k_of(&y.get("K1").matrix(3, 3)),
                    k_of(&y.get("K2").matrix(3, 3)),
                ],
                dist: [d("D1"), d("D2")],
                rt: Some((Matrix3::from_row_slice(&r), Vector3::from_row_slice(&t))),
                rect: None,
            }
        }
        Format::Ros => {
            let one = |name: &str| {
                let y = parse_yaml(file(e, &format!("{name}.yaml")));
                assert_eq!(y.get("image_width").int(), W);
                assert_eq!(y.get("image_height").int(), H);
                assert_eq!(y.get("camera_name").str(), name);
                assert_eq!(y.get("distortion_model").str(), "plumb_bob");
                let k = y.get("camera_matrix").matrix(3, 3);
                let r = Matrix3::from_row_slice(&y.get("rectification_matrix").matrix(3, 3));
                assert!(
                    (r.transpose() * r - Matrix3::identity()).norm() < 1e-12
                        && r.determinant() > 0.0
                );
                let p: [f64; 12] = y.get("projection_matrix").matrix(3, 4).try_into().unwrap();
                // [f' 0 cx' Tx; 0 f' cy' Ty; 0 0 1 0]
                assert_eq!(
                    [p[1], p[4], p[8], p[9], p[10], p[11]],
                    [0.0, 0.0, 0.0, 0.0, 1.0, 0.0]
                );
                assert_eq!(p[0], p[5]);
                let d: [f64; 5] = y
                    .get("distortion_coefficients")
                    .matrix(1, 5)
                    .try_into()
                    .unwrap();
                (k_of(&k), d, (r, p))
            };
            let (l, r) = (one("left"), one("right"));
            assert_eq!((l.2.1[3], l.2.1[7]), (0.0, 0.0), "the left P has no T");
            assert_eq!(&l.2.1[..3], &r.2.1[..3], "one projection but for T");
            ReadBack {
                pinhole: [l.0, r.0],
                dist: [l.1, r.1],
                rt: None,
                rect: Some([l.2, r.2]),
            }
        }
        Format::Kalibr => {
            let y = parse_yaml(file(e, "camchain.yaml"));
            let cam = |name: &str| {
                let c = y.get(name);
                assert_eq!(c.get("camera_model").str(), "pinhole");
                assert_eq!(c.get("distortion_model").str(), "radtan");
                assert_eq!(c.get("resolution").ints(), vec![W, H]);
                assert!(!c.has("T_cam_imu"));
                let i: [f64; 4] = c.get("intrinsics").floats().try_into().unwrap();
                let d = c.get("distortion_coeffs").floats();
                assert_eq!(d.len(), 4);
                (i, [d[0], d[1], d[2], d[3], 0.0], c)
            };
            let (l, r) = (cam("cam0"), cam("cam1"));
            assert_eq!(l.2.get("cam_overlaps").ints(), vec![1]);
            assert_eq!(r.2.get("cam_overlaps").ints(), vec![0]);
            assert!(!l.2.has("T_cn_cnm1"));
            let t = r.2.get("T_cn_cnm1").mat4();
            assert_eq!(t.row(3), Vector4::new(0.0, 0.0, 0.0, 1.0).transpose());
            ReadBack {
                pinhole: [l.0, r.0],
                dist: [l.1, r.1],
                rt: Some((
                    t.fixed_view::<3, 3>(0, 0).into_owned(),
                    t.fixed_view::<3, 1>(0, 3).into_owned(),
                )),
                rect: None,
            }
        }
    }
}

/// OpenCV's forward model (all five coefficients), independent of the crate's.
fn opencv_forward(pin: &[f64; 4], d: &[f64; 5], x: &Vector2<f64>) -> Vector2<f64> {
    let [k1, k2, p1, p2, k3] = *d;
    let (a, b) = (x.x, x.y);
    let r2 = a * a + b * b;
    let radial = 1.0 + k1 * r2 + k2 * r2 * r2 + k3 * r2 * r2 * r2;
    let xd = a * radial + 2.0 * p1 * a * b + p2 * (r2 + 2.0 * a * a);
    let yd = b * radial + p1 * (r2 + 2.0 * b * b) + 2.0 * p2 * a * b;
    Vector2::new(pin[0] * xd + pin[2], pin[1] * yd + pin[3])
}

fn ideal(c: &RadialCamera, px: &Vector2<f64>) -> Vector2<f64> {
    let r = c.unproject(px).ray;
    Vector2::new(r.x / r.z, r.y / r.z)
}

const FORMATS: [Format; 3] = [Format::Kalibr, Format::OpenCv, Format::Ros];

/// OpenCV's `undistortPoints` without R and P: the normalised ideal point whose forward
/// model gives `px`, by Newton with a numerical Jacobian.
fn undistort(pin: &[f64; 4], d: &[f64; 5], px: &Vector2<f64>) -> Vector2<f64> {
    let mut x = Vector2::new((px.x - pin[2]) / pin[0], (px.y - pin[3]) / pin[1]);
    for _ in 0..20 {
        let e = opencv_forward(pin, d, &x) - px;
        let h = 1e-7;
        let jx =
            (opencv_forward(pin, d, &(x + Vector2::new(h, 0.0))) - opencv_forward(pin, d, &x)) / h;
        let jy =
            (opencv_forward(pin, d, &(x + Vector2::new(0.0, h))) - opencv_forward(pin, d, &x)) / h;
        let j = nalgebra::Matrix2::from_columns(&[jx, jy]);
        x -= j.try_inverse().unwrap() * e;
    }
    x
}

/// A stereo calibration's points seen through its ROS camera_info files as
/// `stereo_image_proc` rectifies them: each observed pixel undistorted with K and D,
/// turned by R, projected by P's 3 × 3 part. The two rows agree, the disparity is f'·B
/// over the rectified depth, and both pixels are where P projects the point itself.
fn check_rectified_rows(st: &StereoCalibration, vertical: bool) {
    let doc = Document {
        left: CameraDoc::new(&st.left.to_params(), &RadialParams::default()),
        right: CameraDoc::new(&st.right.to_params(), &RadialParams::default()),
        stereo: StereoDoc {
            baseline_m: st.baseline.into(),
            rotation_right_to_left: RotationDoc::from_matrix(&st.rot_rl),
            ..paper_doc(false).stereo
        },
        ..paper_doc(false)
    };
    let e = export(&doc, W, H, Format::Ros).unwrap();
    assert_eq!(
        e.notes.iter().any(|n| n.contains("vertical rig")),
        vertical,
        "{:?}",
        e.notes
    );
    let rb = read_back(&e);
    let rect = rb.rect.unwrap();
    let tol = 1.5 * (e.fit_max_px[0] + e.fit_max_px[1]) + 1e-6;
    let (along, across) = if vertical { (1, 0) } else { (0, 1) };
    let b = -rect[1].1[3 + 4 * along] / rect[1].1[0];
    assert!((b - st.baseline.norm()).abs() < 1e-9, "B {b}");
    let mut rng = StdRng::seed_from_u64(7);
    let mut worst = [0.0f64; 3];
    let mut n = 0;
    while n < 300 {
        let x = Vector3::new(
            rng.gen_range(-8.0..8.0),
            rng.gen_range(-6.0..6.0),
            rng.gen_range(4.0..30.0),
        );
        let xr = st.rot_rl.transpose() * (x - st.baseline);
        let (Some(pl), Some(pr)) = (st.left.project(&x), st.right.project(&xr)) else {
            continue;
        };
        let inside = |p: &Vector2<f64>| {
            p.x >= 0.0 && p.y >= 0.0 && p.x <= f64::from(W) - 1.0 && p.y <= f64::from(H) - 1.0
        };
        if !(inside(&pl.pixel) && inside(&pr.pixel)) {
            continue;
        }
        n += 1;
        let seen = |i: usize, px: &Vector2<f64>| {
            let u = undistort(&rb.pinhole[i], &rb.dist[i], px);
            let ray = rect[i].0 * Vector3::new(u.x, u.y, 1.0);
            let p = &rect[i].1;
            Vector2::new(p[0] * ray.x / ray.z + p[2], p[5] * ray.y / ray.z + p[6])
        };
        let (ul, ur) = (seen(0, &pl.pixel), seen(1, &pr.pixel));
        let xrect = rect[0].0 * x;
        let project = |p: &[f64; 12]| {
            let h = nalgebra::Matrix3x4::from_row_slice(p) * xrect.push(1.0);
            Vector2::new(h.x / h.z, h.y / h.z)
        };
        let disparity = rect[0].1[0] * b / xrect.z;
        worst[0] = worst[0].max((ul[across] - ur[across]).abs());
        worst[1] = worst[1].max((ul[along] - ur[along] - disparity).abs());
        worst[2] = worst[2].max(
            (ul - project(&rect[0].1))
                .norm()
                .max((ur - project(&rect[1].1)).norm()),
        );
    }
    eprintln!(
        "rectified (vertical {vertical}): row {:.4} px, disparity {:.4} px, against P {:.4} px (tolerance {tol:.4})",
        worst[0], worst[1], worst[2]
    );
    assert!(worst.iter().all(|&w| w <= tol), "{worst:?} > {tol}");
}

/// The ROS export's rectification aligns the rows of a rig with a real stereo rotation
/// and a baseline off the x axis (the paper's truth), and a vertical rig's columns.
#[test]
fn ros_rectification_aligns_rows_and_gives_the_disparity() {
    check_rectified_rows(&truth(), false);
    let mut vertical = truth();
    vertical.baseline = Vector3::new(0.02, 0.45, -0.01);
    check_rectified_rows(&vertical, true);
}

// ---------------------------------------------------------------------------------------

#[test]
fn files_parse_back_to_what_was_written() {
    let doc = paper_doc(false);
    for fmt in FORMATS {
        let e = export(&doc, W, H, fmt).unwrap();
        let rb = read_back(&e);
        for (i, c) in [&doc.left, &doc.right].iter().enumerate() {
            assert_eq!(rb.pinhole[i], [c.f, c.f, c.cx, c.cy], "{fmt} pinhole {i}");
            assert_eq!(rb.dist[i], e.distortion[i], "{fmt} distortion {i}");
            assert_eq!([rb.dist[i][2], rb.dist[i][3]], [0.0, 0.0]);
        }
        if fmt == Format::Kalibr {
            assert_eq!(e.distortion[0][4], 0.0, "radtan has no k3");
            assert_eq!(e.files.len(), 1, "no camchain-imucam without system");
        }
        if fmt != Format::Kalibr {
            assert!(e.distortion[0][4] != 0.0);
        }
        println!("{}", e.summary());
    }
}

#[test]
fn all_written_numbers_are_exact_yaml11_floats() {
    use srecal::export::yaml_float;
    for x in [
        0.0,
        -0.0,
        1.0,
        -1.0,
        686.2,
        0.65,
        5e-7,
        4.5e-19,
        -3.2e-5,
        1e-4,
        9.99e-5,
        1e15,
        1.5e20,
        -2.0e-300,
        0.1 + 0.2,
    ] {
        let s = yaml_float(x);
        assert!(is_yaml11_float(&s), "{x} -> {s}");
        assert_eq!(s.parse::<f64>().unwrap(), x, "{s}");
    }
}

#[test]
fn forward_model_reproduces_ours_within_the_reported_maximum() {
    let doc = paper_doc(false);
    let st = truth();
    let mut rng = StdRng::seed_from_u64(7);
    for fmt in FORMATS {
        let e = export(&doc, W, H, fmt).unwrap();
        let rb = read_back(&e);
        for (i, cam) in [&st.left, &st.right].iter().enumerate() {
            let mut worst: f64 = 0.0;
            let mut probes: Vec<Vector2<f64>> = (0..20000)
                .map(|_| {
                    Vector2::new(
                        rng.gen_range(0.0..(W - 1) as f64),
                        rng.gen_range(0.0..(H - 1) as f64),
                    )
                })
                .collect();
            probes.extend([
                Vector2::new(0.0, 0.0),
                Vector2::new((W - 1) as f64, (H - 1) as f64),
                Vector2::new(0.0, (H - 1) as f64),
                Vector2::new((W - 1) as f64, 0.0),
            ]);
            for px in &probes {
                let back = opencv_forward(&rb.pinhole[i], &rb.dist[i], &ideal(cam, px));
                worst = worst.max((back - px).norm());
            }
            assert!(
                worst <= e.fit_max_px[i] + 1e-9,
                "{fmt} camera {i}: {worst} > reported {}",
                e.fit_max_px[i]
            );
            // the reported maximum is attained (it is not a loose bound)
            assert!(
                worst > 0.9 * e.fit_max_px[i],
                "{fmt} {i}: {worst} vs {}",
                e.fit_max_px[i]
            );
            assert!(e.fit_rms_px[i] <= e.fit_max_px[i]);
        }
    }
}

#[test]
fn fit_residual_is_small_for_the_paper_lens() {
    let doc = paper_doc(false);
    let full = export(&doc, W, H, Format::OpenCv).unwrap();
    let ros = export(&doc, W, H, Format::Ros).unwrap();
    let kalibr = export(&doc, W, H, Format::Kalibr).unwrap();
    for (name, e) in [("opencv", &full), ("ros", &ros), ("kalibr", &kalibr)] {
        println!(
            "{name}: rms {:?} px, max {:?} px, D left {:?}, D right {:?}",
            e.fit_rms_px, e.fit_max_px, e.distortion[0], e.distortion[1]
        );
    }
    assert_eq!(full.distortion, ros.distortion);
    // The paper's lens moves the corners by ~37 px (K ≈ 0.09 at r = 403 px); a 3-term
    // forward polynomial inverts our 3-term inverse polynomial to 0.019 px RMS over the
    // grid, but only to 0.27 px (left) / 0.24 px (right) in the extreme corners (0.16 % of
    // the pixels are off by more than 0.1 px). Kalibr's k1 k2: 0.117 px RMS, 1.25 px max.
    // Checked independently of this crate (plain least squares in Python).
    for i in 0..2 {
        assert!(full.fit_rms_px[i] < 0.025, "{:?}", full.fit_rms_px);
        assert!(full.fit_max_px[i] < 0.3, "{:?}", full.fit_max_px);
        // fewer terms cannot fit better
        assert!(kalibr.fit_rms_px[i] >= full.fit_rms_px[i] - 1e-12);
        assert!(kalibr.fit_rms_px[i] < 0.15, "{:?}", kalibr.fit_rms_px);
        assert!(kalibr.fit_max_px[i] < 1.5, "{:?}", kalibr.fit_max_px);
    }
    // away from the corners the 5-coefficient model is far better than 0.1 px
    let st = truth();
    let d = &full.distortion[0];
    let c = &doc.left;
    let pin = [c.f, c.f, c.cx, c.cy];
    let mut inner: f64 = 0.0;
    for v in (0..H).step_by(4) {
        for u in (0..W).step_by(4) {
            let px = Vector2::new(u as f64, v as f64);
            if (px - Vector2::new(c.cx, c.cy)).norm() < 320.0 {
                let e = (opencv_forward(&pin, d, &ideal(&st.left, &px)) - px).norm();
                inner = inner.max(e);
            }
        }
    }
    println!("opencv left: max within r < 320 px: {inner:.4} px");
    assert!(inner < 0.05, "{inner}");
}

#[test]
fn an_undistorted_lens_exports_zero_distortion() {
    let mut doc = paper_doc(false);
    for c in [&mut doc.left, &mut doc.right] {
        (c.k1, c.k2, c.k3) = (0.0, 0.0, 0.0);
    }
    for fmt in FORMATS {
        let e = export(&doc, W, H, fmt).unwrap();
        for i in 0..2 {
            assert!(e.fit_max_px[i] < 1e-9, "{fmt}: {:?}", e.fit_max_px);
            assert!(
                e.distortion[i].iter().all(|k| k.abs() < 1e-12),
                "{:?}",
                e.distortion
            );
        }
    }
}

fn random_point(rng: &mut StdRng) -> Vector3<f64> {
    Vector3::new(
        rng.gen_range(-5.0..5.0),
        rng.gen_range(-3.0..3.0),
        rng.gen_range(1.0..40.0),
    )
}

/// x_R = C_cR^cL^T (x_L − b), with b scaled by system.scale when the document has one.
fn right_from_left(doc: &Document, x_l: &Vector3<f64>) -> Vector3<f64> {
    let c_rl = doc.stereo.rotation_right_to_left.to_matrix();
    let s = doc.system.as_ref().map_or(1.0, |s| s.scale);
    let b = Vector3::from(doc.stereo.baseline_m) * s;
    c_rl.transpose() * (x_l - b)
}

#[test]
fn opencv_r_t_take_left_points_to_right() {
    for with_system in [false, true] {
        let doc = paper_doc(with_system);
        let e = export(&doc, W, H, Format::OpenCv).unwrap();
        let (r, t) = read_back(&e).rt.unwrap();
        assert!((r * r.transpose() - Matrix3::identity()).norm() < 1e-14);
        let mut rng = StdRng::seed_from_u64(1);
        for _ in 0..100 {
            let x_l = random_point(&mut rng);
            let want = right_from_left(&doc, &x_l);
            let got = r * x_l + t;
            assert!(
                (got - want).norm() < 1e-12 * (1.0 + want.norm()),
                "{got} vs {want}"
            );
        }
        // the right centre (x_R = 0) is b in the left frame
        let s = doc.system.as_ref().map_or(1.0, |s| s.scale);
        let centre = -r.transpose() * t;
        assert!((centre - Vector3::from(doc.stereo.baseline_m) * s).norm() < 1e-14);
        // T is in metres with a system scale, in datum units without (said in the notes)
        assert!(e.notes[0].contains(if with_system { "metres" } else { "datum" }));
    }
}

#[test]
fn kalibr_t_cn_cnm1_takes_cam0_points_to_cam1() {
    let doc = paper_doc(false);
    let e = export(&doc, W, H, Format::Kalibr).unwrap();
    let (r, t) = read_back(&e).rt.unwrap();
    let mut rng = StdRng::seed_from_u64(2);
    for _ in 0..100 {
        let x_l = random_point(&mut rng);
        let want = right_from_left(&doc, &x_l);
        assert!((r * x_l + t - want).norm() < 1e-12 * (1.0 + want.norm()));
    }
    // the same R, T as OpenCV's
    let cv = read_back(&export(&doc, W, H, Format::OpenCv).unwrap())
        .rt
        .unwrap();
    assert_eq!((r, t), cv);
}

#[test]
fn kalibr_imucam_t_cam_imu_takes_imu_points_to_each_camera() {
    let doc = paper_doc(true);
    let e = export(&doc, W, H, Format::Kalibr).unwrap();
    assert_eq!(e.files.len(), 2);
    let chain = parse_yaml(file(&e, "camchain.yaml"));
    let imucam = parse_yaml(file(&e, "camchain-imucam.yaml"));
    let sys = doc.system.as_ref().unwrap();
    let c_cb = sys.rotation_camera_to_body.to_matrix();
    let la = Vector3::from(sys.lever_arm_m);
    let t0 = imucam.get("cam0").get("T_cam_imu").mat4();
    let t1 = imucam.get("cam1").get("T_cam_imu").mat4();
    let t10 = imucam.get("cam1").get("T_cn_cnm1").mat4();
    assert_eq!(t10, chain.get("cam1").get("T_cn_cnm1").mat4());
    for c in ["cam0", "cam1"] {
        assert_eq!(imucam.get(c).get("timeshift_cam_imu").f64(), 0.0);
        assert_eq!(
            imucam.get(c).get("intrinsics").floats(),
            chain.get(c).get("intrinsics").floats()
        );
    }
    let mut rng = StdRng::seed_from_u64(3);
    let h = |t: &Matrix4<f64>, p: &Vector3<f64>| (t * p.push(1.0)).xyz();
    for _ in 0..100 {
        let p_b = random_point(&mut rng);
        // p_b = C_c^b p_cL + la_L^b
        let p_l = c_cb.transpose() * (p_b - la);
        let p_r = right_from_left(&doc, &p_l);
        assert!((h(&t0, &p_b) - p_l).norm() < 1e-12 * (1.0 + p_l.norm()));
        assert!((h(&t1, &p_b) - p_r).norm() < 1e-12 * (1.0 + p_r.norm()));
    }
    // the left camera centre is at la in b
    let centre = -t0.fixed_view::<3, 3>(0, 0).transpose() * t0.fixed_view::<3, 1>(0, 3);
    assert!((centre - la).norm() < 1e-14);
}

#[test]
fn nan_and_nonsense_are_errors_not_panics() {
    type Edit = Box<dyn Fn(&mut Document)>;
    let cases: Vec<(&str, Edit, ExportError)> = vec![
        (
            "k1 NaN",
            Box::new(|d| d.left.k1 = f64::NAN),
            ExportError::NonFinite {
                path: "left.k1".into(),
            },
        ),
        (
            "cy inf",
            Box::new(|d| d.right.cy = f64::INFINITY),
            ExportError::NonFinite {
                path: "right.cy".into(),
            },
        ),
        (
            "baseline NaN",
            Box::new(|d| d.stereo.baseline_m[1] = f64::NAN),
            ExportError::NonFinite {
                path: "stereo.baseline_m[1]".into(),
            },
        ),
        (
            "quaternion NaN",
            Box::new(|d| d.stereo.rotation_right_to_left.quat_wxyz[0] = f64::NAN),
            ExportError::NonFinite {
                path: "stereo.rotation_right_to_left.quat_wxyz[0]".into(),
            },
        ),
        (
            "lever arm NaN",
            Box::new(|d| d.system.as_mut().unwrap().lever_arm_m[2] = f64::NAN),
            ExportError::NonFinite {
                path: "system.lever_arm_m[2]".into(),
            },
        ),
        (
            "f zero",
            Box::new(|d| d.left.f = 0.0),
            ExportError::FocalNotPositive {
                camera: "left",
                f: 0.0,
            },
        ),
        (
            "f negative",
            Box::new(|d| d.right.f = -686.0),
            ExportError::FocalNotPositive {
                camera: "right",
                f: -686.0,
            },
        ),
        (
            "zero quaternion",
            Box::new(|d| d.stereo.rotation_right_to_left.quat_wxyz = [0.0; 4]),
            ExportError::Quaternion {
                path: "stereo.rotation_right_to_left.quat_wxyz".into(),
                norm: 0.0,
            },
        ),
        (
            "scale zero",
            Box::new(|d| d.system.as_mut().unwrap().scale = 0.0),
            ExportError::Scale { scale: 0.0 },
        ),
    ];
    for fmt in FORMATS {
        for (what, edit, want) in &cases {
            let mut doc = paper_doc(true);
            edit(&mut doc);
            let err = export(&doc, W, H, fmt).expect_err(what);
            assert_eq!(&err, want, "{what}");
            assert!(err.to_string().starts_with("cannot export"), "{err}");
        }
        let doc = paper_doc(true);
        assert_eq!(
            export(&doc, 0, H, fmt).unwrap_err(),
            ExportError::ImageSize {
                width: 0,
                height: H
            }
        );
        // a lens whose correction folds inside the image: d(r(1 − K))/dr = 1 − 3 k1 r² = 0 near r = 183 px
        let mut doc = paper_doc(false);
        doc.left.k1 = 1e-5;
        match export(&doc, W, H, fmt) {
            Err(ExportError::ModelFolds { camera, radius_px }) => {
                assert_eq!(camera, "left");
                assert!(radius_px > 100.0 && radius_px < 400.0, "{radius_px}");
            }
            other => panic!("{other:?}"),
        }
    }
    // NaN sigmas are not exported and do not block an export
    let mut doc = paper_doc(false);
    doc.left.sigma.k1 = f64::NAN;
    assert!(export(&doc, W, H, Format::OpenCv).is_ok());
}

#[test]
fn format_names_parse() {
    for fmt in FORMATS {
        assert_eq!(fmt.name().parse::<Format>().unwrap(), fmt);
    }
    assert_eq!("OpenCV".parse::<Format>().unwrap(), Format::OpenCv);
    assert!("matlab".parse::<Format>().is_err());
}
