//! Measurement models alone: zero residual at the truth on noise-free data, and every
//! analytic Jacobian against central finite differences.

use nalgebra::{SMatrix, Vector2, Vector3};
use srecal::calib::{Nominal, paper_truth};
use srecal::camera::{CameraModel, RadialCamera};
use srecal::layout::{CALIB, N, WINDOW, pose};
use srecal::pose::{Pose, left_view, right_view};
use srecal::reprojection::{Columns, Geometry, TrackFactor, project_out, residuals, triangulate};
use srecal::so3;
use srecal::sre::{LOCAL, sre_rows};
use srecal::srif::{Block, Gram, MAX_ROWS, StateVec};
use srecal::state::{Slot, State};

const NOM: Nominal = Nominal {
    f0: 686.2,
    cx0: 319.5,
    cy0: 239.5,
};

/// The 4-epoch scene most tests here use: its state and poses.
fn scene() -> (State<RadialCamera>, Vec<Pose>) {
    let s = state(4);
    let poses = s.slots.iter().map(|x| x.pose).collect();
    (s, poses)
}

/// Its columns: the first pose is the datum.
fn cols4() -> Columns<'static> {
    const FIXED: [bool; 4] = [true, false, false, false];
    Columns {
        pose0: pose(0),
        fixed: &FIXED,
    }
}

fn state(n: usize) -> State<RadialCamera> {
    let mut s = State::new(paper_truth(NOM));
    for k in 0..n {
        let t = k as f64;
        let rot = so3::exp(&Vector3::new(0.01 * t, 0.05 * t, -0.02 * t));
        let pos = Vector3::new(0.3 * t, -0.05 * t, 2.0 * t);
        s.slots
            .push(Slot {
                epoch: k as u32,
                pose: Pose { rot, pos },
                fixed: k == 0,
            })
            .unwrap();
    }
    s
}

fn observe(s: &State<RadialCamera>, p: &Vector3<f64>, k: usize) -> [f64; 4] {
    let c = &s.cal;
    let l = left_view(&s.slots[k].pose);
    let r = right_view(&s.slots[k].pose, c);
    let ul = c
        .left
        .project(&(l.rot.transpose() * (p - l.centre)))
        .unwrap()
        .pixel;
    let ur = c
        .right
        .project(&(r.rot.transpose() * (p - r.centre)))
        .unwrap()
        .pixel;
    [ul.x, ul.y, ur.x, ur.y]
}

fn points() -> Vec<Vector3<f64>> {
    vec![
        Vector3::new(-3.0, 3.0, 24.0),
        Vector3::new(6.0, -3.0, 22.0),
        Vector3::new(0.5, 0.2, 25.0),
        Vector3::new(-2.5, -3.0, 20.0),
    ]
}

fn unit(c: usize, h: f64) -> StateVec {
    let mut d = StateVec::zeros();
    d[c] = h;
    d
}

/// Global column of local SRE column `l` for poses in slots 1 (k−1) and 2 (k).
fn sre_global(l: usize) -> usize {
    if l < 6 {
        pose(1) + l
    } else if l < 12 {
        pose(2) + l - 6
    } else {
        CALIB + l - 12
    }
}

#[test]
fn sre_is_zero_at_truth_and_jacobians_match() {
    let s = state(3);
    let geo = Geometry::default();
    for p in points() {
        let (zp, zc) = (observe(&s, &p, 1), observe(&s, &p, 2));
        let r = sre_rows(
            &s.cal,
            &s.slots[1].pose,
            &s.slots[2].pose,
            &zc,
            &zp,
            0.5,
            &geo,
        )
        .unwrap();
        assert!(r.h.norm() < 1e-9 * 20.0, "h = {}", r.h);
        for l in 0..LOCAL {
            // λ differences of ~20 m carry ~1e-15 relative rounding: 1e-5 steps and a 1e-4
            // relative tolerance keep rounding and truncation both well below it
            let h = 1e-5;
            let eval = |d: f64| {
                let mut s2 = s.clone();
                s2.retract(&unit(sre_global(l), d));
                sre_rows(
                    &s2.cal,
                    &s2.slots[1].pose,
                    &s2.slots[2].pose,
                    &zc,
                    &zp,
                    0.5,
                    &geo,
                )
                .unwrap()
                .h
            };
            let fd = (eval(h) - eval(-h)) / (2.0 * h);
            let an = r.j.column(l);
            assert!(
                (fd - an).norm() < 1e-4 * (1.0 + fd.norm()),
                "col {l}: fd {fd} an {an}"
            );
        }
        for z in 0..8 {
            let h = 1e-3;
            let eval = |d: f64| {
                let (mut a, mut b) = (zc, zp);
                if z < 4 {
                    a[z] += d
                } else {
                    b[z - 4] += d
                }
                sre_rows(
                    &s.cal,
                    &s.slots[1].pose,
                    &s.slots[2].pose,
                    &a,
                    &b,
                    0.5,
                    &geo,
                )
                .unwrap()
                .h
            };
            let fd = (eval(h) - eval(-h)) / (2.0 * h);
            assert!(
                (fd - r.b.column(z)).norm() < 1e-6 * (1.0 + fd.norm()),
                "pixel {z}: {fd} vs {}",
                r.b.column(z)
            );
        }
    }
}

#[test]
fn reprojection_is_zero_at_truth_and_jacobians_match() {
    let (s, poses) = scene();
    let geo = Geometry::default();
    let cols = cols4();
    for p in points() {
        let obs: Vec<[f64; 4]> = (0..4).map(|k| observe(&s, &p, k)).collect();
        let (pt, chi2) = triangulate(&s.cal, &poses, &obs, 0.5, &geo).unwrap();
        assert!((pt - p).norm() < 1e-8 && chi2 < 1e-12, "{pt} {chi2}");
        let mut block = Block::zeros();
        let mut hp = SMatrix::<f64, MAX_ROWS, 3>::zeros();
        let rows = residuals(&s.cal, &poses, &obs, &pt, &cols, &mut block, &mut hp).unwrap();
        assert_eq!(rows, 16);
        let eval = |s2: &State<RadialCamera>, q: &Vector3<f64>| {
            let ps: Vec<Pose> = s2.slots.iter().map(|x| x.pose).collect();
            let (mut b, mut h2) = (Block::zeros(), SMatrix::<f64, MAX_ROWS, 3>::zeros());
            residuals(&s2.cal, &ps, &obs, q, &cols, &mut b, &mut h2).unwrap();
            b.column(N).into_owned()
        };
        for c in 0..N {
            if c < pose(WINDOW.min(4)) && c < 6 {
                continue; // datum pose: no columns
            }
            if c >= pose(4) && c < CALIB {
                continue;
            }
            let h = 1e-6;
            let (mut a, mut b) = (s.clone(), s.clone());
            a.retract(&unit(c, h));
            b.retract(&unit(c, -h));
            // e = z − π: the block holds +∂π/∂x
            let fd = -(eval(&a, &pt) - eval(&b, &pt)) / (2.0 * h);
            let an = block.column(c);
            assert!(
                (fd - an).norm() < 1e-5 * (1.0 + fd.norm()),
                "col {c}: {} vs {}",
                fd.norm(),
                an.norm()
            );
        }
        for k in 0..3 {
            let mut e = Vector3::zeros();
            e[k] = 1e-6;
            let fd = -(eval(&s, &(pt + e)) - eval(&s, &(pt - e))) / 2e-6;
            assert!(
                (fd - hp.column(k)).norm() < 1e-5 * (1.0 + fd.norm()),
                "point {k}"
            );
        }
    }
}

/// The track information formed from each view's non-zero columns (the Schur
/// complement of the point) is the Gram matrix of the rows the null-space projection
/// leaves, with the same χ²: on noisy pixels, off the point's optimum, for tracks of 2–4
/// epochs, with and without the datum pose.
#[test]
fn track_information_equals_projected_rows() {
    let s = state(5);
    let geo = Geometry::default();
    let poses: Vec<Pose> = s.slots.iter().map(|x| x.pose).collect();
    let sigma = 0.5;
    let mut k = 0.0;
    for (s0, m) in [(0, 4), (1, 4), (1, 2), (2, 3)] {
        let fixed: Vec<bool> = (s0..s0 + m).map(|j| s.slots[j].fixed).collect();
        let cols = Columns {
            pose0: pose(s0),
            fixed: &fixed,
        };
        for p in points() {
            let obs: Vec<[f64; 4]> = (s0..s0 + m)
                .map(|j| {
                    k += 1.0;
                    observe(&s, &p, j).map(|x| x + 0.7 * (k * 1.3f64).sin())
                })
                .collect();
            let ps = &poses[s0..s0 + m];
            let (pt, _) = triangulate(&s.cal, ps, &obs, sigma, &geo).unwrap();
            let pt = pt + Vector3::new(0.01, -0.02, 0.05);
            let (mut block, mut hp) = (Block::zeros(), SMatrix::<f64, MAX_ROWS, 3>::zeros());
            let rows = residuals(&s.cal, ps, &obs, &pt, &cols, &mut block, &mut hp).unwrap();
            let (out, chi2) = project_out(&mut block, &mut hp, rows, pose(s0), sigma);
            let mut gram = Gram::zeros();
            let mut factor = TrackFactor::default();
            let c2 = factor
                .form(&s.cal, ps, &obs, &pt, &cols, sigma, &geo)
                .unwrap()
                .chi2;
            factor.add_to(&mut gram);
            assert!((c2 - chi2).abs() < 1e-9 * (1.0 + chi2), "χ² {c2} vs {chi2}");
            let a = block.rows(0, out);
            let want = a.transpose() * a;
            for j in 0..N + 1 {
                for i in 0..=j {
                    let scale = (want[(i, i)] * want[(j, j)]).sqrt();
                    assert!(
                        (gram[(i, j)] - want[(i, j)]).abs() <= 1e-9 * scale,
                        "({i}, {j}): {} vs {}",
                        gram[(i, j)],
                        want[(i, j)]
                    );
                }
            }
        }
    }
}

/// Each of [`points`] seen over the four epochs of `s`, with deterministic pseudo-noise of
/// 0.5 px amplitude (`freq` varies it between tests).
fn noisy_tracks(s: &State<RadialCamera>, freq: f64) -> Vec<Vec<[f64; 4]>> {
    let mut k = 0.0;
    points()
        .iter()
        .map(|p| {
            (0..4)
                .map(|j| {
                    k += 1.0;
                    observe(s, p, j).map(|x| x + 0.5 * (k * freq).sin())
                })
                .collect()
        })
        .collect()
}

/// What lets a later Gauss–Newton pass keep each track's point: after a step of the
/// state, the factor's χ² at the point triangulated before the step is the
/// re-triangulated χ² to within a small fraction of what the plain reprojection χ² at
/// that stale point is off by.
#[test]
fn factor_chi2_at_a_stale_point_is_the_retriangulated_one() {
    let (s, poses) = scene();
    let geo = Geometry::default();
    let sigma = 0.5;
    let cols = cols4();
    for obs in noisy_tracks(&s, 2.1) {
        let (stale, _) = triangulate(&s.cal, &poses, &obs, sigma, &geo).unwrap();
        let (mut gaps, mut plain_gaps) = (Vec::new(), Vec::new());
        for h in [1e-3, 2e-3] {
            // a pass's step: every pose and calibration parameter moves
            let mut moved = s.clone();
            moved.retract(&StateVec::from_fn(|i, _| h * ((i as f64) * 0.77).sin()));
            let ps: Vec<Pose> = moved.slots.iter().map(|x| x.pose).collect();
            let (_, want) = triangulate(&moved.cal, &ps, &obs, sigma, &geo).unwrap();
            let mut factor = TrackFactor::default();
            let got = factor
                .form(&moved.cal, &ps, &obs, &stale, &cols, sigma, &geo)
                .unwrap()
                .chi2;
            let (mut block, mut hp) = (Block::zeros(), SMatrix::<f64, MAX_ROWS, 3>::zeros());
            let rows =
                residuals(&moved.cal, &ps, &obs, &stale, &cols, &mut block, &mut hp).unwrap();
            let plain = block.column(N).rows(0, rows).norm_squared() / (sigma * sigma);
            gaps.push((got - want).abs());
            plain_gaps.push(plain - want);
        }
        // steps of 10⁻³ in every parameter (0.06° of stereo rotation: far larger than a
        // later pass takes) move the stale point's plain χ² by 6–90; the factor's stays
        // within a few hundredths of the re-triangulated one, and shrinks at least
        // quadratically with the step
        for (g, plain) in gaps.iter().zip(&plain_gaps) {
            assert!(*g < 0.01 * plain, "{gaps:?} vs plain {plain_gaps:?}");
        }
        assert!(gaps[0] < 0.05, "{gaps:?}");
        assert!(gaps[1] > 3.0 * gaps[0], "{gaps:?}");
    }
}

/// A track linearised away from its point's optimum reports the Gauss–Newton step of
/// the point: the point plus that step is the triangulated optimum, to second order in
/// how far off it was (what lets a pass put the point for the next without
/// triangulating). And taking a factor out of a Gram matrix undoes adding it.
#[test]
fn the_point_step_reaches_the_optimum_and_subtraction_undoes_addition() {
    let (s, poses) = scene();
    let geo = Geometry::default();
    let sigma = 0.5;
    let cols = cols4();
    for obs in noisy_tracks(&s, 1.7) {
        let (best, _) = triangulate(&s.cal, &poses, &obs, sigma, &geo).unwrap();
        let (mut misses, mut offsets) = (Vec::new(), Vec::new());
        for off in [0.05, 0.1] {
            let start = best + Vector3::new(off, -off, 4.0 * off);
            let mut factor = TrackFactor::default();
            let lin = factor
                .form(&s.cal, &poses, &obs, &start, &cols, sigma, &geo)
                .unwrap();
            misses.push((start + lin.point_step - best).norm());
            offsets.push((start - best).norm());
        }
        // 21 and 42 cm off (mostly in depth, the weak direction at 15–25 m): a small
        // fraction of that after one step, and quadratically less for the nearer start
        for (m, o) in misses.iter().zip(&offsets) {
            assert!(*m < 0.15 * o, "{misses:?} from {offsets:?}");
        }
        assert!(misses[1] > 3.0 * misses[0], "{misses:?}");

        let mut factor = TrackFactor::default();
        factor
            .form(&s.cal, &poses, &obs, &best, &cols, sigma, &geo)
            .unwrap();
        let mut gram = Gram::zeros();
        factor.add_to(&mut gram);
        let added = gram;
        factor.add_to(&mut gram);
        factor.subtract_from(&mut gram);
        for j in 0..N + 1 {
            for i in 0..=j {
                let scale = (added[(i, i)] * added[(j, j)]).sqrt();
                assert!(
                    (gram[(i, j)] - added[(i, j)]).abs() <= 1e-12 * scale.max(1e-300),
                    "({i}, {j})"
                );
            }
        }
    }
}

#[test]
fn degenerate_geometry_is_rejected_not_nan() {
    let s = state(3);
    let geo = Geometry::default();
    // a point at infinity along the optical axis: rays parallel
    let z = [319.5, 239.5, 319.5, 239.5];
    assert!(
        sre_rows(
            &s.cal,
            &s.slots[1].pose,
            &s.slots[2].pose,
            &z,
            &z,
            0.5,
            &geo
        )
        .is_err()
    );
    let poses: Vec<Pose> = s.slots.iter().map(|x| x.pose).collect();
    assert!(triangulate(&s.cal, &poses[..2], &[z, z], 0.5, &geo).is_err());
    let nan = [f64::NAN; 4];
    assert!(triangulate(&s.cal, &poses[..2], &[nan, nan], 0.5, &geo).is_err());
    let _ = Vector2::<f64>::zeros();
}
