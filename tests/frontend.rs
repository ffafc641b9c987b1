//! The image front end on synthetic images with exact truth (a checkerboard under a
//! homography, a textured plane rendered through distorted cameras) and on the real
//! KITTI / EuRoC samples in ../shared/data.

use nalgebra::{Matrix3, Vector3};
use srecal::calib::{Nominal, StereoCalibration, paper_truth};
use srecal::capture::FrameBuf;
use srecal::frontend::harris::{CELLS, Harris, HarrisConfig};
use srecal::frontend::synthetic::{PlaneScene, Texture};
use srecal::frontend::{Config, FrontEnd, FrontEndError, Geometry, RelativeMotion};
use srecal::pose::{Pose, left_view, right_view};
use srecal::so3;
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

// ---------------------------------------------------------------- counting allocator

struct Counting;

thread_local! {
    static ON: Cell<bool> = const { Cell::new(false) };
    static ALLOCS: Cell<usize> = const { Cell::new(0) };
}

fn counted() {
    if ON.try_with(Cell::get).unwrap_or(false) {
        ALLOCS.with(|c| c.set(c.get() + 1));
    }
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        counted();
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        counted();
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        counted();
        unsafe { System.realloc(ptr, layout, new_size) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

/// Allocations `f` makes on this thread.
fn allocations<R>(f: impl FnOnce() -> R) -> (R, usize) {
    ALLOCS.with(|c| c.set(0));
    ON.with(|c| c.set(true));
    let r = f();
    ON.with(|c| c.set(false));
    (r, ALLOCS.with(Cell::get))
}

// ---------------------------------------------------------------- scenes

const W: u32 = 640;
const H: u32 = 480;

fn nominal() -> Nominal {
    Nominal {
        f0: 686.2,
        cx0: 319.5,
        cy0: 239.5,
    }
}

/// The paper's true rig: k1 = 5e−7 px⁻² moves the image corners by ~30 px.
fn rig() -> StereoCalibration {
    paper_truth(nominal())
}

fn plane() -> PlaneScene {
    PlaneScene {
        texture: Texture {
            seed: 11,
            cell: 0.06,
        },
        depth: 10.0,
    }
}

fn render(scene: &PlaneScene, cal: &StereoCalibration, pose: &Pose) -> (FrameBuf, FrameBuf) {
    let (mut l, mut r) = (FrameBuf::new(W, H), FrameBuf::new(W, H));
    scene.render_stereo(cal, pose, &mut l, &mut r);
    (l, r)
}

fn geometry<'a>(cal: &'a StereoCalibration, motion: Option<&'a RelativeMotion>) -> Geometry<'a> {
    Geometry {
        calib: cal,
        epipolar_sigma_px: 0.3,
        motion,
    }
}

/// Where the left pixel `l` of the camera at `pose` truly is in the right image.
fn true_right(scene: &PlaneScene, cal: &StereoCalibration, pose: &Pose, l: [f64; 2]) -> [f64; 2] {
    let x = scene.surface_point(&cal.left, &left_view(pose), l).unwrap();
    PlaneScene::project(&cal.right, &right_view(pose, cal), &x).unwrap()
}

fn dist(a: [f64; 2], b: [f64; 2]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()
}

fn rms(v: &[f64]) -> f64 {
    (v.iter().map(|x| x * x).sum::<f64>() / v.len() as f64).sqrt()
}

// ---------------------------------------------------------------- corners

/// A checkerboard of `sq`-px squares under a homography, 8×8 samples per pixel, and its
/// inner corners in pixels.
fn checkerboard(w: u32, h: u32, sq: f64) -> (FrameBuf, Vec<[f64; 2]>) {
    // board (s, t) → image (u, v): rotation by 7°, shear, mild perspective
    let hm = Matrix3::new(0.99, -0.12, 23.3, 0.13, 0.97, 17.7, 2.0e-4, -1.0e-4, 1.0);
    let inv = hm.try_inverse().unwrap();
    let mut img = FrameBuf::new(w, h);
    const S: usize = 8;
    for v in 0..h as usize {
        for u in 0..w as usize {
            let mut sum = 0.0;
            for a in 0..S {
                for b in 0..S {
                    let p = inv
                        * Vector3::new(
                            u as f64 + (b as f64 + 0.5) / S as f64 - 0.5,
                            v as f64 + (a as f64 + 0.5) / S as f64 - 0.5,
                            1.0,
                        );
                    let (s, t) = (p.x / p.z / sq, p.y / p.z / sq);
                    let dark = (s.floor() as i64 + t.floor() as i64).rem_euclid(2) == 0;
                    sum += if dark { 50.0 } else { 200.0 };
                }
            }
            img.data[v * w as usize + u] = (sum / (S * S) as f64).round() as u8;
        }
    }
    let mut corners = Vec::new();
    for i in -20..40 {
        for j in -20..40 {
            let p = hm * Vector3::new(i as f64 * sq, j as f64 * sq, 1.0);
            let (u, v) = (p.x / p.z, p.y / p.z);
            if u > 12.0 && v > 12.0 && u < w as f64 - 13.0 && v < h as f64 - 13.0 {
                corners.push([u, v]);
            }
        }
    }
    (img, corners)
}

#[test]
fn harris_finds_checkerboard_corners_within_a_tenth_of_a_pixel() {
    let (w, h) = (320, 240);
    let (img, truth) = checkerboard(w, h, 24.0);
    let mut harris = Harris::new(w as usize, h as usize);
    harris.detect(&img, &HarrisConfig::default());
    let found: Vec<[f64; 2]> = (0..CELLS)
        .flat_map(|c| harris.cell(c).iter().map(|k| [k.x, k.y]))
        .collect();
    let mut errors = Vec::new();
    for t in &truth {
        let nearest = found
            .iter()
            .map(|f| dist(*f, *t))
            .fold(f64::INFINITY, f64::min);
        errors.push(nearest);
    }
    let worst = errors.iter().cloned().fold(0.0, f64::max);
    eprintln!(
        "{} corners: rms {:.3} px, worst {worst:.3} px",
        truth.len(),
        rms(&errors)
    );
    assert!(truth.len() > 80, "{} corners in view", truth.len());
    assert!(
        worst < 0.1,
        "worst corner error {worst:.3} px over {}",
        truth.len()
    );
    // nothing but the board's corners: every detection lies on a true corner
    let inner = |p: &[f64; 2]| {
        p[0] > 14.0 && p[1] > 14.0 && p[0] < w as f64 - 15.0 && p[1] < h as f64 - 15.0
    };
    let spurious = found
        .iter()
        .filter(|f| inner(f) && truth.iter().all(|t| dist(**f, *t) > 1.0))
        .count();
    assert!(
        spurious <= found.len() / 20,
        "{spurious} of {} detections off the corners",
        found.len()
    );
}

#[test]
fn bucketing_covers_every_grid_cell() {
    let cal = rig();
    let (l, _) = render(&plane(), &cal, &Pose::identity());
    let mut harris = Harris::new(W as usize, H as usize);
    let cfg = HarrisConfig::default();
    harris.detect(&l, &cfg);
    for c in 0..CELLS {
        let n = harris.cell(c).len();
        assert!(
            n >= cfg.per_cell / 2 && n <= cfg.per_cell,
            "cell {c}: {n} corners"
        );
    }
    // and the front end keeps features in every cell, image corners included
    let mut fe = FrontEnd::new(W, H, Config::default());
    let (l, r) = render(&plane(), &cal, &Pose::identity());
    fe.process(0, &l, &r, &geometry(&cal, None)).unwrap();
    let mut per_cell = [0usize; CELLS];
    for f in fe.features() {
        per_cell
            [srecal::frontend::harris::cell_of(f.left[0], f.left[1], W as usize, H as usize)] += 1;
    }
    // the left column's cells are matchable only right of the ~45 px disparity (the
    // right camera does not see farther left): fewer, but still some
    use srecal::frontend::harris::GRID_COLS;
    for (c, &n) in per_cell.iter().enumerate() {
        let need = if c % GRID_COLS == 0 { 2 } else { 8 };
        assert!(n >= need, "cell {c}: {n} features ({per_cell:?})");
    }
}

// ---------------------------------------------------------------- stereo

#[test]
fn stereo_recovers_known_disparity_under_distortion() {
    let (cal, scene, pose) = (rig(), plane(), Pose::identity());
    let (l, r) = render(&scene, &cal, &pose);
    let mut fe = FrontEnd::new(W, H, Config::default());
    let stats = fe.process(0, &l, &r, &geometry(&cal, None)).unwrap();
    let errors: Vec<f64> = fe
        .features()
        .iter()
        .map(|f| dist(f.right, true_right(&scene, &cal, &pose, f.left)))
        .collect();
    let worst = errors.iter().cloned().fold(0.0, f64::max);
    eprintln!(
        "{stats:?}; stereo error rms {:.4} worst {worst:.3} px",
        rms(&errors)
    );
    assert!(errors.len() > 500, "{} stereo matches", errors.len());
    assert!(
        rms(&errors) < 0.1,
        "stereo error rms {:.3} px",
        rms(&errors)
    );
    assert!(worst < 0.5, "worst stereo error {worst:.3} px");
    // the disparity really varies with the distortion: the corners differ from the centre
    let disp: Vec<f64> = fe
        .features()
        .iter()
        .map(|f| f.left[0] - f.right[0])
        .collect();
    let (lo, hi) = disp
        .iter()
        .fold((f64::INFINITY, 0.0f64), |(a, b), &d| (a.min(d), b.max(d)));
    assert!(hi - lo > 3.0, "disparity range {lo:.1}..{hi:.1}");
}

#[test]
fn left_right_check_rejects_occluded_points() {
    let (cal, scene, pose) = (rig(), plane(), Pose::identity());
    let (l, mut r) = render(&scene, &cal, &pose);
    // an occluder in front of the right camera only: a different texture over a block
    let other = PlaneScene {
        texture: Texture {
            seed: 99,
            cell: 0.06,
        },
        depth: 10.0,
    };
    let (_, r2) = render(&other, &cal, &pose);
    let (x0, x1, y0, y1) = (200usize, 400usize, 150usize, 330usize);
    for y in y0..y1 {
        for x in x0..x1 {
            r.data[y * W as usize + x] = r2.data[y * W as usize + x];
        }
    }
    let occluded = |p: [f64; 2]| {
        p[0] > x0 as f64 - 6.0
            && p[0] < x1 as f64 + 6.0
            && p[1] > y0 as f64 - 6.0
            && p[1] < y1 as f64 + 6.0
    };
    let (_, r_clean) = render(&scene, &cal, &pose);
    // the left-right check alone (no SAD or uniqueness limit) turns the block away
    let mut only_lr = Config::default();
    only_lr.limits.max_mean_sad = 255.0;
    only_lr.limits.uniqueness = 1.0;
    let lr = |right: &FrameBuf| {
        let mut fe = FrontEnd::new(W, H, only_lr);
        fe.process(0, &l, right, &geometry(&cal, None))
            .unwrap()
            .new_rejected_lr
    };
    let (lr_clean, lr_occluded) = (lr(&r_clean), lr(&r));
    eprintln!("left-right rejections: {lr_clean} clean, {lr_occluded} occluded");
    assert!(
        lr_occluded >= lr_clean + 50,
        "left-right rejections: {lr_occluded} occluded, {lr_clean} clean"
    );
    // with every check on, hardly any wrong match survives
    let mut fe = FrontEnd::new(W, H, Config::default());
    let stats = fe.process(0, &l, &r, &geometry(&cal, None)).unwrap();
    let wrong = fe
        .features()
        .iter()
        .filter(|f| dist(f.right, true_right(&scene, &cal, &pose, f.left)) > 1.0)
        .count();
    let in_occluder = fe
        .features()
        .iter()
        .filter(|f| occluded(true_right(&scene, &cal, &pose, f.left)))
        .count();
    eprintln!("{stats:?}; {wrong} wrong, {in_occluder} in the block");
    assert!(
        wrong * 100 <= fe.features().len(),
        "{wrong} wrong of {}",
        fe.features().len()
    );
}

/// A patch that straddles a depth discontinuity: a foreground (disparity 40 px) left of
/// left-image column 340 and a background (disparity 20 px) right of it, on per-pixel
/// random texture. Its centre matches (the foreground dominates), but the patches 5 px
/// to either side move by different disparities: the check turns it away, and keeps a
/// corner inside either surface.
#[test]
fn discontinuity_check_rejects_patches_straddling_a_depth_edge() {
    use srecal::frontend::image::Padded;
    use srecal::frontend::stereo::neighbours_consistent;
    let (w, h) = (640usize, 200usize);
    let tex = |x: usize, y: usize| {
        let mut z = (x as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
            ^ (y as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F);
        z ^= z >> 29;
        z = z.wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z ^= z >> 32;
        (z & 0xff) as u8
    };
    let mut lf = FrameBuf::new(w as u32, h as u32);
    let mut rf = FrameBuf::new(w as u32, h as u32);
    for y in 0..h {
        for x in 0..w {
            lf.data[y * w + x] = tex(x, y);
            // right pixel x sees left column x + disparity
            let src = if x < 300 { x + 40 } else { x + 20 };
            rf.data[y * w + x] = if src < w { tex(src, y) } else { 0 };
        }
    }
    let (mut l, mut r) = (Padded::new(w, h), Padded::new(w, h));
    l.load(&lf);
    r.load(&rf);
    let mut wide = srecal::frontend::sad::Wide::default();
    // inside the foreground and the background: consistent
    assert!(neighbours_consistent(
        &l,
        &r,
        (200, 100),
        (160, 100),
        5,
        1,
        30.0 * 121.0,
        0,
        &mut wide
    ));
    assert!(neighbours_consistent(
        &l,
        &r,
        (450, 100),
        (430, 100),
        5,
        1,
        30.0 * 121.0,
        0,
        &mut wide
    ));
    // on the edge, matched at the foreground disparity: its right neighbour is background
    assert!(!neighbours_consistent(
        &l,
        &r,
        (338, 100),
        (298, 100),
        5,
        1,
        30.0 * 121.0,
        0,
        &mut wide
    ));
}

// ---------------------------------------------------------------- temporal

/// Three epochs of the rig moving towards the plane while turning: left-camera poses.
fn trajectory() -> [Pose; 3] {
    std::array::from_fn(|k| Pose {
        rot: so3::from_rotvec_deg([0.3 * k as f64, 1.5 * k as f64, 0.2 * k as f64]),
        pos: Vector3::new(0.1 * k as f64, -0.05 * k as f64, 0.8 * k as f64),
    })
}

#[test]
fn temporal_rows_chain_and_agree_with_truth() {
    let (cal, scene, poses) = (rig(), plane(), trajectory());
    let mut fe = FrontEnd::new(W, H, Config::default());
    let mut rows_by_epoch = Vec::new();
    for (k, pose) in poses.iter().enumerate() {
        let (l, r) = render(&scene, &cal, pose);
        let motion = (k > 0).then(|| RelativeMotion::from_poses(&poses[k - 1], pose));
        let stats = fe
            .process(k as u32, &l, &r, &geometry(&cal, motion.as_ref()))
            .unwrap();
        eprintln!("epoch {k}: {stats:?}");
        rows_by_epoch.push(fe.rows().to_vec());
    }
    assert!(rows_by_epoch[0].is_empty());
    for k in 1..3 {
        let rows = &rows_by_epoch[k];
        assert!(rows.len() > 400, "epoch {k}: {} rows", rows.len());
        let mut err = Vec::new();
        for row in rows {
            assert_eq!(row.epoch, k as u32);
            // every pixel against the truth: the surface point of the previous left pixel
            let x = scene
                .surface_point(
                    &cal.left,
                    &left_view(&poses[k - 1]),
                    [row.prev[0], row.prev[1]],
                )
                .unwrap();
            let views = [
                (
                    left_view(&poses[k - 1]),
                    &cal.left,
                    [row.prev[0], row.prev[1]],
                ),
                (
                    right_view(&poses[k - 1], &cal),
                    &cal.right,
                    [row.prev[2], row.prev[3]],
                ),
                (left_view(&poses[k]), &cal.left, [row.cur[0], row.cur[1]]),
                (
                    right_view(&poses[k], &cal),
                    &cal.right,
                    [row.cur[2], row.cur[3]],
                ),
            ];
            for (view, cam, px) in views.iter().skip(1) {
                err.push(dist(*px, PlaneScene::project(cam, view, &x).unwrap()));
            }
        }
        let worst = err.iter().cloned().fold(0.0, f64::max);
        eprintln!(
            "epoch {k}: pixel error rms {:.4} worst {worst:.3}",
            rms(&err)
        );
        assert!(rms(&err) < 0.15, "epoch {k}: rms {:.3} px", rms(&err));
        assert!(worst < 1.0, "epoch {k}: worst {worst:.3} px");
    }
    // chaining: a track's row at 2 starts where its row at 1 ended, bit for bit
    let mut chained = 0;
    for row in &rows_by_epoch[2] {
        let id = row.track.unwrap();
        if let Some(before) = rows_by_epoch[1].iter().find(|r| r.track == Some(id)) {
            assert_eq!(before.cur, row.prev, "track {id}");
            chained += 1;
        }
    }
    assert!(chained > 300, "{chained} tracks chained over three epochs");
    // ids are unique within an epoch
    let mut ids: Vec<u64> = rows_by_epoch[2].iter().map(|r| r.track.unwrap()).collect();
    ids.sort_unstable();
    ids.dedup();
    assert_eq!(ids.len(), rows_by_epoch[2].len());
}

/// Grey levels mapped by `gain` and `offset` (clamped), as a camera exposing on its own
/// would differ.
fn exposed(img: &FrameBuf, gain: f64, offset: f64) -> FrameBuf {
    let mut out = img.clone();
    for v in &mut out.data {
        *v = (f64::from(*v) * gain + offset).round().clamp(0.0, 255.0) as u8;
    }
    out
}

/// The two cameras exposing on their own (the right image brighter, darker, of other
/// contrast) and an exposure step of the left camera between frames: stereo and temporal
/// matches are kept (a right image 20 grey levels brighter had 33 new tracks of 844, a
/// gain of 0.8 none; a 25 % step between frames ended every track).
#[test]
fn independent_exposures_keep_the_matches() {
    let (cal, scene, poses) = (rig(), plane(), trajectory());
    let frames: Vec<_> = poses[..2].iter().map(|p| render(&scene, &cal, p)).collect();
    let motion = RelativeMotion::from_poses(&poses[0], &poses[1]);
    let run = |right_as: (f64, f64), left_step: (f64, f64)| {
        let mut fe = FrontEnd::new(W, H, Config::default());
        let s0 = fe
            .process(
                0,
                &frames[0].0,
                &exposed(&frames[0].1, right_as.0, right_as.1),
                &geometry(&cal, None),
            )
            .unwrap();
        let l1 = exposed(&frames[1].0, left_step.0, left_step.1);
        let r1 = exposed(
            &frames[1].1,
            left_step.0 * right_as.0,
            left_step.1 + right_as.1,
        );
        let s1 = fe
            .process(1, &l1, &r1, &geometry(&cal, Some(&motion)))
            .unwrap();
        (s0.new_tracks, s1.rows)
    };
    let (new0, rows0) = run((1.0, 0.0), (1.0, 0.0));
    eprintln!("same exposure: {new0} new tracks, {rows0} rows");
    assert!(new0 > 500 && rows0 > 400);
    for (right_as, left_step) in [
        ((1.0, 20.0), (1.0, 0.0)),
        ((1.0, -25.0), (1.0, 0.0)),
        ((1.2, 0.0), (1.0, 0.0)),
        ((0.8, 0.0), (1.0, 0.0)),
        ((1.0, 0.0), (1.25, 0.0)),
        ((1.1, -10.0), (0.8, 15.0)),
    ] {
        let (new, rows) = run(right_as, left_step);
        eprintln!(
            "right ×{} {:+}, left step ×{} {:+}: {new} new tracks, {rows} rows",
            right_as.0, right_as.1, left_step.0, left_step.1
        );
        assert!(
            new as f64 >= 0.9 * new0 as f64 && rows as f64 >= 0.85 * rows0 as f64,
            "right ×{} {:+}, left ×{} {:+}: {new} new tracks, {rows} rows against {new0}, {rows0}",
            right_as.0,
            right_as.1,
            left_step.0,
            left_step.1
        );
    }
}

/// A long focal length: the disparity range from infinity to the nearest depth
/// searched is wider than the cost map, which now keeps the far end (a 1280×960 camera
/// at f = 2000 px found 1 track on a plane at 30 m, and 785 at 6 m).
#[test]
fn a_disparity_range_wider_than_the_map_keeps_the_far_field() {
    let (w, h) = (1280, 960);
    let cam = srecal::camera::RadialCamera::nominal(2000.0, 639.5, 479.5);
    let cal = StereoCalibration {
        left: cam.clone(),
        right: cam,
        baseline: Vector3::new(0.65, 0.0, 0.0),
        rot_rl: Matrix3::identity(),
    };
    for depth in [6.0, 30.0] {
        let scene = PlaneScene { depth, ..plane() };
        let (mut l, mut r) = (FrameBuf::new(w, h), FrameBuf::new(w, h));
        scene.render_stereo(&cal, &Pose::identity(), &mut l, &mut r);
        let s = FrontEnd::new(w, h, Config::default())
            .process(0, &l, &r, &geometry(&cal, None))
            .unwrap();
        eprintln!("plane at {depth} m: {s:?}");
        assert!(s.new_tracks > 300, "{depth} m: {} new tracks", s.new_tracks);
    }
}

/// A strong k1 whose model stops before the nearest depth searched at the image's left
/// edge: the curve ends nearer to infinity instead of the match being lost (the
/// leftmost 80 px held about half the features of the rest).
#[test]
fn the_image_edge_keeps_its_matches_under_strong_distortion() {
    let nominal = srecal::camera::RadialCamera::nominal(686.2, 319.5, 239.5);
    let mut p = nominal.to_params();
    p.k1 = 1e-6;
    let cam = srecal::camera::RadialCamera::from_params(686.2, 319.5, 239.5, &p);
    let cal = StereoCalibration {
        left: cam.clone(),
        right: cam,
        baseline: Vector3::new(0.65, 0.0, 0.0),
        rot_rl: Matrix3::identity(),
    };
    let scene = PlaneScene {
        depth: 20.0,
        ..plane()
    };
    let (l, r) = render(&scene, &cal, &Pose::identity());
    let mut fe = FrontEnd::new(W, H, Config::default());
    fe.process(0, &l, &r, &geometry(&cal, None)).unwrap();
    let mut bands = [0usize; 8];
    for f in fe.features() {
        bands[((f.left[0] / 80.0) as usize).min(7)] += 1;
    }
    let mut inner: Vec<usize> = bands[1..7].to_vec();
    inner.sort_unstable();
    eprintln!("features per 80 px band: {bands:?}");
    // of the leftmost band, the right camera sees all but its first disparity's width
    let seen = (80.0 - 686.2 * 0.65 / 20.0) / 80.0;
    assert!(
        bands[0] as f64 >= 0.9 * seen * inner[3] as f64,
        "left edge {} against a median {} ({seen:.2} of it in the right image)",
        bands[0],
        inner[3]
    );
}

/// `img` with the quarter right of `x0` and above `y1` set to `value` (glare, a wiper).
fn with_quarter(img: &FrameBuf, x0: u32, y1: u32, value: u8) -> FrameBuf {
    let mut out = img.clone();
    for y in 0..y1 {
        for x in x0..img.width {
            out.data[(y * img.width + x) as usize] = value;
        }
    }
    out
}

/// What only one view has (a saturated quarter in the right image, or in the left one
/// between frames) does not move the exposure mapping: the matches outside it are kept
/// (with the whole frame's statistics a saturated right quarter lost every match).
#[test]
fn one_sided_glare_keeps_the_matches_outside_it() {
    let (cal, scene, poses) = (rig(), plane(), trajectory());
    let frames: Vec<_> = poses[..2].iter().map(|p| render(&scene, &cal, p)).collect();
    let motion = RelativeMotion::from_poses(&poses[0], &poses[1]);
    let run = |r0: &FrameBuf, l1: &FrameBuf, r1: &FrameBuf| {
        let mut fe = FrontEnd::new(W, H, Config::default());
        let s0 = fe
            .process(0, &frames[0].0, r0, &geometry(&cal, None))
            .unwrap();
        let s1 = fe
            .process(1, l1, r1, &geometry(&cal, Some(&motion)))
            .unwrap();
        (s0.new_tracks, s1.rows)
    };
    let (new0, rows0) = run(&frames[0].1, &frames[1].0, &frames[1].1);
    let glare = |img: &FrameBuf| with_quarter(img, W / 2, H / 2, 255);
    let (new, _) = run(&glare(&frames[0].1), &frames[1].0, &frames[1].1);
    let (_, rows) = run(&frames[0].1, &glare(&frames[1].0), &frames[1].1);
    let dark = |img: &FrameBuf| with_quarter(img, W / 2, H / 2, 20);
    let (new_dark, _) = run(&dark(&frames[0].1), &frames[1].0, &frames[1].1);
    // a saturated top half of the left image: the target of both mappings
    let half = |img: &FrameBuf| with_quarter(img, 0, H / 2, 255);
    let new_left_half = FrontEnd::new(W, H, Config::default())
        .process(0, &half(&frames[0].0), &frames[0].1, &geometry(&cal, None))
        .unwrap()
        .new_tracks;
    eprintln!(
        "clean {new0} new, {rows0} rows; right quarter saturated {new} new, dark {new_dark}; \
         left quarter saturated between frames {rows} rows; left top half saturated \
         {new_left_half} new"
    );
    // about a quarter (a half) of the features see the spoilt quarter (half)
    for (got, clean, share, what) in [
        (new, new0, 0.75, "right quarter saturated: new tracks"),
        (new_dark, new0, 0.75, "right quarter dark: new tracks"),
        (rows, rows0, 0.75, "left quarter saturated: rows"),
        (
            new_left_half,
            new0,
            0.5,
            "left top half saturated: new tracks",
        ),
    ] {
        assert!(
            got as f64 >= 0.85 * share * clean as f64,
            "{what}: {got} of {clean}"
        );
    }
}

/// Most of the frame flat in both views (sky, a wall), the rest textured: the few
/// textured blocks still give the mapping (it needed half the blocks textured).
#[test]
fn a_mostly_flat_frame_still_gets_its_exposure_matched() {
    let (cal, scene, poses) = (rig(), plane(), trajectory());
    let (l, r) = render(&scene, &cal, &poses[0]);
    let sky = |img: &FrameBuf| with_quarter(img, 0, 3 * H / 4, 200);
    let (l, r) = (sky(&l), sky(&r));
    let new = |right: &FrameBuf| {
        FrontEnd::new(W, H, Config::default())
            .process(0, &l, right, &geometry(&cal, None))
            .unwrap()
            .new_tracks
    };
    let (same, brighter, darker) = (
        new(&r),
        new(&exposed(&r, 1.0, 20.0)),
        new(&exposed(&r, 0.8, 0.0)),
    );
    eprintln!("75 % flat: {same} new tracks; right +20 {brighter}, x0.8 {darker}");
    assert!(same > 100, "{same}");
    for got in [brighter, darker] {
        assert!(got as f64 >= 0.9 * same as f64, "{got} of {same}");
    }
}

#[test]
fn an_epoch_gap_ends_every_track() {
    let (cal, scene, poses) = (rig(), plane(), trajectory());
    let mut fe = FrontEnd::new(W, H, Config::default());
    let (l, r) = render(&scene, &cal, &poses[0]);
    fe.process(5, &l, &r, &geometry(&cal, None)).unwrap();
    let stats = fe.process(7, &l, &r, &geometry(&cal, None)).unwrap();
    assert!(fe.rows().is_empty() && stats.rows == 0 && stats.new_tracks > 0);
}

/// With a motion, a feature predicted out of the image has left the view: its track ends
/// rather than being searched about its old pixel. Here the same frame twice with a motion
/// that turns the camera 60° (every point leaves the ±25° field of view): a search about
/// the old pixels would find every feature unmoved and pass the median-centred gate.
#[test]
fn features_predicted_out_of_view_end_their_tracks() {
    let (cal, scene, poses) = (rig(), plane(), trajectory());
    let mut fe = FrontEnd::new(W, H, Config::default());
    let (l, r) = render(&scene, &cal, &poses[0]);
    fe.process(0, &l, &r, &geometry(&cal, None)).unwrap();
    let offered = fe.features().len();
    assert!(offered > 400, "{offered} features");
    let turn = RelativeMotion {
        rot: srecal::so3::from_rotvec_deg([0.0, 60.0, 0.0]),
        trans: nalgebra::Vector3::zeros(),
    };
    let stats = fe.process(1, &l, &r, &geometry(&cal, Some(&turn))).unwrap();
    assert_eq!(stats.offered, offered);
    assert_eq!(
        stats.rows, 0,
        "{} rows from features out of view",
        stats.rows
    );
    assert_eq!(stats.left_view, offered);
    // without a motion the same frame continues (almost) every track
    let (l2, r2) = render(&scene, &cal, &poses[0]);
    let mut fe = FrontEnd::new(W, H, Config::default());
    fe.process(0, &l2, &r2, &geometry(&cal, None)).unwrap();
    let stats = fe.process(1, &l2, &r2, &geometry(&cal, None)).unwrap();
    assert!(stats.rows > offered * 9 / 10, "{} of {offered}", stats.rows);
}

// ---------------------------------------------------------------- robustness, allocation

#[test]
fn bad_input_is_an_error_not_a_panic() {
    let cal = rig();
    let mut fe = FrontEnd::new(W, H, Config::default());
    let (l, r) = (FrameBuf::new(W, H), FrameBuf::new(320, 240));
    assert!(matches!(
        fe.process(0, &l, &r, &geometry(&cal, None)),
        Err(FrontEndError::FrameSize { .. })
    ));
    let mut bad = cal.clone();
    bad.baseline.x = f64::NAN;
    assert_eq!(
        fe.process(0, &l, &l, &geometry(&bad, None)),
        Err(FrontEndError::NonFinite)
    );
    // a blank frame gives no features, and no panic
    let stats = fe.process(1, &l, &l, &geometry(&cal, None)).unwrap();
    assert_eq!(stats.features, 0);
    // frames without room for a patch are refused, also by a front end built for them
    for (w, h) in [(0, 0), (0, 480), (8, 8), (640, 15)] {
        let tiny = FrameBuf::new(w, h);
        let mut fe = FrontEnd::new(w, h, Config::default());
        assert_eq!(
            fe.process(0, &tiny, &tiny, &geometry(&cal, None)),
            Err(FrontEndError::TooSmall { got: (w, h) }),
            "{w}×{h}"
        );
    }
    // no corners wanted, and an epipolar σ too large for an i32: no panic, no overflow
    let (scene, pose) = (plane(), Pose::identity());
    let (l, r) = render(&scene, &cal, &pose);
    let mut cfg = Config::default();
    cfg.harris.per_cell = 0;
    let stats = FrontEnd::new(W, H, cfg)
        .process(0, &l, &r, &geometry(&cal, None))
        .unwrap();
    assert_eq!(stats.features, 0);
    let huge = Geometry {
        epipolar_sigma_px: 1e12,
        ..geometry(&cal, None)
    };
    let stats = FrontEnd::new(W, H, Config::default())
        .process(0, &l, &r, &huge)
        .unwrap();
    assert!(stats.new_tracks > 100, "the band is capped: {stats:?}");
}

/// The live feature stage with a GPS/INS solution and a nominal system calibration (the
/// motion path) allocates nothing per epoch once its front end is built (it built a
/// two-record track, one allocation, every epoch).
#[test]
fn live_feature_stage_with_motion_does_not_allocate() {
    use srecal::calib::SystemCalibration;
    use srecal::capture::FrameMeta;
    use srecal::dataset::GpsIns;
    use srecal::imaging::FrontEndFeatures;
    use srecal::pipeline::{Epoch, FeatureInput, FrameMsg, TimeFrom};
    use srecal::sync::Side;
    let (cal, scene, poses) = (rig(), plane(), trajectory());
    let frames: Vec<_> = poses.iter().map(|p| render(&scene, &cal, p)).collect();
    // camera z forward = body x: C_c^b maps camera (x right, y down, z ahead) to body
    let sys = SystemCalibration {
        lever_arm: Vector3::zeros(),
        rot_cb: Matrix3::new(0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0),
        scale: 1.0,
    };
    let mut stage = FrontEndFeatures::new(cal.clone(), Some(sys));
    let msg = |side, buf: &FrameBuf, k: u32| FrameMsg {
        side,
        meta: FrameMeta {
            sequence: k,
            t_mono_ns: u64::from(k) * 100_000_000,
            width: W,
            height: H,
        },
        buf: buf.clone(),
        received_ns: 0,
    };
    let epochs: Vec<Epoch> = (0..9u32)
        .map(|k| {
            let (l, r) = &frames[if k == 0 { 0 } else { 1 + (k as usize + 1) % 2 }];
            Epoch {
                index: k,
                t: f64::from(k) * 0.1,
                time_from: TimeFrom::Recorded,
                nav: Some(GpsIns {
                    t: f64::from(k) * 0.1,
                    lat_deg: 45.0,
                    lon_deg: 7.0 + 1e-6 * f64::from(k),
                    h_m: 250.0,
                    roll_deg: 0.0,
                    pitch_deg: 0.0,
                    heading_deg: 90.0,
                    sd: None,
                }),
                left: msg(Side::Left, l, k),
                right: msg(Side::Right, r, k),
            }
        })
        .collect();
    let mut out = Vec::with_capacity(4096);
    for e in &epochs[..2] {
        out.clear();
        stage.rows(e, &mut out);
    }
    let (_, n) = allocations(|| {
        for e in &epochs[2..] {
            out.clear();
            stage.rows(e, &mut out);
        }
    });
    assert_eq!(
        n, 0,
        "{n} allocations in 7 epochs of the live feature stage"
    );
}

#[test]
fn steady_state_process_does_not_allocate() {
    let (cal, scene, poses) = (rig(), plane(), trajectory());
    let frames: Vec<_> = poses.iter().map(|p| render(&scene, &cal, p)).collect();
    let mut fe = FrontEnd::new(W, H, Config::default());
    let motion = RelativeMotion::from_poses(&poses[0], &poses[1]);
    let mut rows = 0;
    // warm-up, then frames 0,1,2,1,2,… (tracks continue, new ones start) counted
    fe.process(0, &frames[0].0, &frames[0].1, &geometry(&cal, None))
        .unwrap();
    let (_, n) = allocations(|| {
        for k in 1..8u32 {
            let (l, r) = &frames[1 + (k as usize + 1) % 2];
            let s = fe.process(k, l, r, &geometry(&cal, Some(&motion))).unwrap();
            rows += s.rows;
        }
    });
    assert!(
        rows > 100,
        "the counted frames must exercise tracking: {rows} rows"
    );
    assert_eq!(n, 0, "{n} allocations in 7 steady-state frames");
}

// ---------------------------------------------------------------- real samples

mod real {
    use super::*;
    use srecal::camera::RadialCamera;
    use srecal::frontend::evaluate::{Field, Radtan, epipolar_residual_px, euroc_stereo};
    use srecal::replay::{Frame, euroc, kitti};
    use std::path::{Path, PathBuf};

    fn data_dir() -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data")
    }

    /// An 8-bit PNG into `buf`; `flip`: upside down.
    fn load_png(path: &Path, buf: &mut FrameBuf, flip: bool) {
        let file = std::fs::File::open(path).unwrap();
        let mut reader = png::Decoder::new(file).read_info().unwrap();
        let mut data = vec![0; reader.output_buffer_size()];
        let info = reader.next_frame(&mut data).unwrap();
        assert_eq!(info.bit_depth, png::BitDepth::Eight, "{}", path.display());
        let channels = info.color_type.samples();
        buf.resize(info.width, info.height);
        let w = info.width as usize;
        let h = info.height as usize;
        for (i, px) in data.chunks_exact(channels).enumerate().take(w * h) {
            let (x, y) = (i % w, i / w);
            let row = if flip { h - 1 - y } else { y };
            buf.data[row * w + x] = px[0];
        }
    }

    /// (left pixel, residual) of every stereo match of every frame.
    fn residuals(
        frames: &[Frame],
        cal: &StereoCalibration,
        cfg: Config,
        sigma: f64,
        flip: bool,
        residual: impl Fn([f64; 2], [f64; 2]) -> f64,
    ) -> Vec<([f64; 2], f64)> {
        let (mut l, mut r) = (FrameBuf::default(), FrameBuf::default());
        load_png(&frames[0].left, &mut l, flip);
        let mut fe = FrontEnd::new(l.width, l.height, cfg);
        let mut out = Vec::new();
        for f in frames {
            load_png(&f.left, &mut l, flip);
            load_png(&f.right, &mut r, flip);
            let geo = Geometry {
                calib: cal,
                epipolar_sigma_px: sigma,
                motion: None,
            };
            fe.process(f.index, &l, &r, &geo).unwrap();
            out.extend(
                fe.features()
                    .iter()
                    .map(|ft| (ft.left, residual(ft.left, ft.right))),
            );
        }
        out
    }

    /// KITTI's rectified pair: v_R − v_L over all ten frames (`cargo run --release
    /// --example frontend_real` prints the tables). Measured: RMS 0.63 px — the issue's
    /// bound of 0.5 px is NOT met as written, because the pair is not perfectly rectified:
    /// its vertical disparity is a smooth field over the image (−1.6 px bottom left,
    /// +0.4 top left, −1.4 top right), about which the matches scatter by 0.17 px RMS.
    /// That the field is the pair's and not the matcher's: with both images upside down
    /// a rig's vertical disparity changes sign and mirrors, a matcher's bias in image
    /// coordinates would not; the two fitted fields agree to 0.01 px.
    #[test]
    fn kitti_vertical_disparity_is_the_pairs_smooth_field() {
        let drive =
            kitti::read(&data_dir().join("kitti-raw-mini/2011_09_26/2011_09_26_drive_0001_sync"))
                .unwrap();
        let c = &drive.calib;
        let cam = RadialCamera::nominal(c.fx, c.cx, c.cy);
        let cal = StereoCalibration {
            left: cam,
            right: cam,
            baseline: Vector3::new(c.baseline_m, 0.0, 0.0),
            rot_rl: Matrix3::identity(),
        };
        let cfg = Config {
            min_depth: 5.0,
            ..Config::default()
        };
        let dv = residuals(&drive.frames, &cal, cfg, 0.3, false, |l, r| r[1] - l[1]);
        let raw: Vec<f64> = dv.iter().map(|d| d.1).collect();
        let field = Field::fit(&dv, [c.cx, c.cy], c.fx).unwrap();
        let about: Vec<f64> = dv.iter().map(|&(p, v)| v - field.at(p)).collect();
        // upside down: pixel (u, v) → (u, H − 1 − v), disparity → −disparity
        let height = 375.0;
        let flipped = residuals(&drive.frames, &cal, cfg, 0.3, true, |l, r| r[1] - l[1]);
        let back: Vec<([f64; 2], f64)> = flipped
            .iter()
            .map(|&(p, v)| ([p[0], height - 1.0 - p[1]], -v))
            .collect();
        let mirrored = Field::fit(&back, [c.cx, c.cy], c.fx).unwrap();
        let mut worst: f64 = 0.0;
        for u in (0..1242).step_by(40) {
            for v in (0..375).step_by(25) {
                let p = [u as f64, v as f64];
                worst = worst.max((field.at(p) - mirrored.at(p)).abs());
            }
        }
        eprintln!(
            "KITTI: {} matches, v_R − v_L rms {:.3}, about the field {:.3}, field {:?}, flipped field differs by ≤ {worst:.3} px",
            dv.len(),
            rms(&raw),
            rms(&about),
            field.c
        );
        assert!(dv.len() > 10 * 300, "{} matches over 10 frames", dv.len());
        assert!(rms(&raw) < 0.7, "vertical disparity rms {:.3}", rms(&raw));
        assert!(rms(&about) < 0.25, "about the field rms {:.3}", rms(&about));
        assert!(
            worst < 0.05,
            "fields upright and upside down differ by {worst:.3} px"
        );
    }

    /// EuRoC under Kalibr's radtan models: the front end matched with its radial fit.
    #[test]
    fn euroc_epipolar_residual_under_kalibr_is_within_a_pixel() {
        let set = euroc::read(&data_dir().join("euroc-micro/mav0")).unwrap();
        let cal = euroc_stereo(&set);
        let (r0, r1) = (Radtan::from_euroc(&set.cam0), Radtan::from_euroc(&set.cam1));
        let t = set.right_to_left();
        let rot = t.fixed_view::<3, 3>(0, 0).into_owned();
        let b = set.baseline_m();
        let cfg = Config {
            min_depth: 0.8,
            ..Config::default()
        };
        let e: Vec<f64> = residuals(&set.frames, &cal, cfg, 1.0, false, |l, r| {
            epipolar_residual_px(&r0, &r1, &rot, &b, l, r)
        })
        .into_iter()
        .map(|d| d.1)
        .collect();
        eprintln!(
            "EuRoC: {} matches, epipolar residual rms {:.3}",
            e.len(),
            rms(&e)
        );
        assert!(e.len() > 40 * 100, "{} matches over 40 frames", e.len());
        assert!(rms(&e) <= 1.0, "epipolar residual rms {:.3} px", rms(&e));
    }

    /// The radtan inversion and the radial fit are sound: a pixel's ray reprojects onto
    /// it, and the fit follows Kalibr's map to within a few pixels at the corners.
    #[test]
    fn radtan_ray_inverts_the_kalibr_model() {
        let set = euroc::read(&data_dir().join("euroc-micro/mav0")).unwrap();
        let k = Radtan::from_euroc(&set.cam0);
        let fit = euroc_stereo(&set).left;
        for px in [[10.0, 10.0], [376.0, 240.0], [740.0, 470.0]] {
            let ray = k.ray(px);
            let [k1, k2, p1, p2] = k.d;
            let (x, y) = (ray.x, ray.y);
            let r2 = x * x + y * y;
            let g = 1.0 + k1 * r2 + k2 * r2 * r2;
            let xd = x * g + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x);
            let yd = y * g + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y;
            let back = [k.k[0] * xd + k.k[2], k.k[1] * yd + k.k[3]];
            assert!(dist(back, px) < 1e-6, "{px:?} -> {back:?}");
            use srecal::camera::CameraModel;
            let p = fit.project(&ray).unwrap().pixel;
            assert!(dist([p.x, p.y], px) < 4.0, "fit at {px:?}: {p}");
        }
    }
}
