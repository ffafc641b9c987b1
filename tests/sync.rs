//! The synchroniser's parts against known clocks: offsets, drifts, jitter, late
//! messages, jumps, lost marks, unpaired frames and GPS/INS gaps.

use rand::{Rng, SeedableRng, rngs::StdRng};
use srecal::dataset::GpsIns;
use srecal::gnss::{Record, TimeRef};
use srecal::sync::{
    Assembler, ClockConfig, ClockModel, LEAP_SECONDS, MarkMatch, Marks, NavGap, NavWindow, Pairer,
    Side, StampCheck, Timeline, Update,
};

/// A host clock against GPS: gps(host) = gps0 + (host − host0)·(1 + drift).
struct TrueClock {
    host0_ns: u64,
    gps0: f64,
    drift: f64,
}

impl TrueClock {
    fn gps(&self, host_ns: u64) -> f64 {
        self.gps0 + (host_ns - self.host0_ns) as f64 * 1e-9 * (1.0 + self.drift)
    }
}

/// Feeds 10 Hz messages with latency 1..3 ms; `late(k)` adds extra latency (s).
fn feed(
    m: &mut ClockModel,
    c: &TrueClock,
    n: usize,
    seed: u64,
    late: impl Fn(usize) -> f64,
) -> Vec<Update> {
    let mut rng = StdRng::seed_from_u64(seed);
    (0..n)
        .map(|k| {
            let exact_ns = c.host0_ns + k as u64 * 100_000_000;
            let latency = rng.gen_range(0.001..0.003) + late(k);
            let arrival = exact_ns + (latency * 1e9) as u64;
            m.update(arrival, c.gps(exact_ns))
        })
        .collect()
}

#[test]
fn clock_model_recovers_offset_and_drift_under_jitter() {
    for (drift, seed) in [(0.0, 1), (50e-6, 2), (-120e-6, 3)] {
        let c = TrueClock {
            host0_ns: 5_000_000_000_000,
            gps0: 1_400_000_000.25,
            drift,
        };
        let mut m = ClockModel::new(ClockConfig::default());
        assert!(m.to_gps(c.host0_ns).is_none(), "no model before samples");
        let ups = feed(&mut m, &c, 200, seed, |_| 0.0);
        assert!(ups.iter().all(|u| *u == Update::Accepted), "{ups:?}");
        // an exposure between the last messages: error within the 1 ms latency floor
        let h = c.host0_ns + 199 * 100_000_000 + 37_000_000;
        let err = m.to_gps(h).unwrap() - c.gps(h);
        assert!(
            (-0.0012..0.0002).contains(&err),
            "drift {drift}: error {err} s (the model must sit at the least-delayed messages)"
        );
        assert!(
            (m.drift_ppm() - drift * 1e6).abs() < 30.0,
            "drift {} ppm, true {}",
            m.drift_ppm(),
            drift * 1e6
        );
        assert_eq!(m.counters().jumps, 0);
    }
}

#[test]
fn late_messages_are_held_and_do_not_move_the_model() {
    let c = TrueClock {
        host0_ns: 1_000_000_000,
        gps0: 1000.0,
        drift: 20e-6,
    };
    let mut clean = ClockModel::new(ClockConfig::default());
    feed(&mut clean, &c, 100, 7, |_| 0.0);
    let mut m = ClockModel::new(ClockConfig::default());
    // every 10th message 20 ms late (inside the jump threshold), two 300 ms late
    let ups = feed(&mut m, &c, 100, 7, |k| match k {
        40 | 77 => 0.3,
        k if k % 10 == 5 => 0.02,
        _ => 0.0,
    });
    assert_eq!(ups[40], Update::Held);
    assert_eq!(ups[77], Update::Held);
    assert_eq!(m.counters().jumps, 0);
    assert!(m.counters().late >= 2);
    let h = c.host0_ns + 99 * 100_000_000;
    let (a, b) = (m.to_gps(h).unwrap(), clean.to_gps(h).unwrap());
    assert!(
        (a - b).abs() < 0.0005,
        "late messages moved the model by {} s",
        a - b
    );
}

#[test]
fn a_clock_jump_is_detected_and_the_model_follows_it() {
    let mut c = TrueClock {
        host0_ns: 1_000_000_000,
        gps0: 1000.0,
        drift: 0.0,
    };
    let mut m = ClockModel::new(ClockConfig::default());
    feed(&mut m, &c, 50, 3, |_| 0.0);
    // GPS time steps 2 s against the host (e.g. the host clock was stepped back)
    c.gps0 += 2.0;
    c.host0_ns += 50 * 100_000_000;
    let ups = feed(&mut m, &c, 20, 4, |_| 0.0);
    assert_eq!(&ups[..3], &[Update::Held, Update::Held, Update::Jump]);
    assert_eq!(m.counters().jumps, 1);
    let h = c.host0_ns + 19 * 100_000_000;
    assert!((m.to_gps(h).unwrap() - c.gps(h)).abs() < 0.004);
}

#[test]
fn stale_first_messages_do_not_make_a_jump() {
    let c = TrueClock {
        host0_ns: 1_000_000_000,
        gps0: 1000.0,
        drift: 0.0,
    };
    let mut m = ClockModel::new(ClockConfig::default());
    // two messages that waited 80 ms in the port's buffer before it was opened
    assert_eq!(
        m.update(c.host0_ns + 80_000_000, c.gps(c.host0_ns)),
        Update::Accepted
    );
    assert_eq!(
        m.update(c.host0_ns + 81_000_000, c.gps(c.host0_ns + 1_000_000)),
        Update::Accepted
    );
    let later = TrueClock {
        host0_ns: c.host0_ns + 100_000_000,
        gps0: c.gps(c.host0_ns + 100_000_000),
        ..c
    };
    let ups = feed(&mut m, &later, 30, 5, |_| 0.0);
    assert!(ups.iter().all(|u| *u == Update::Accepted), "{ups:?}");
    assert_eq!(m.counters().jumps, 0);
    let h = c.host0_ns + 2_000_000_000;
    assert!((m.to_gps(h).unwrap() - c.gps(h)).abs() < 0.0015);
}

#[test]
fn invalid_samples_are_ignored() {
    let mut m = ClockModel::new(ClockConfig::default());
    assert_eq!(m.update(10, f64::NAN), Update::Invalid);
    assert_eq!(m.update(10, 1.0), Update::Accepted);
    assert_eq!(
        m.update(10, 1.1),
        Update::Invalid,
        "host time not increasing"
    );
    assert_eq!(m.counters().invalid, 2);
}

#[test]
fn stamp_check_sees_steps_not_drops() {
    let mut s = StampCheck::default();
    let p = 100_000_000u64;
    let mut jumps = vec![];
    for k in 0..20u32 {
        let mut t = 1_000_000_000 + k as u64 * p + (k as u64 % 3) * 1_000_000;
        if k >= 12 {
            t += 500_000_000; // a clock step at frame 12
        }
        if k == 7 {
            continue; // a dropped frame: a sequence gap, not a step
        }
        jumps.push(s.check(k, t));
    }
    assert_eq!(jumps.iter().filter(|j| **j).count(), 1);
    assert!(jumps[11], "the step at frame 12 (index 11 after the drop)");
}

/// A free-running camera halving its frame rate (auto-exposure at dusk): one step, then
/// the new period is learnt; it stepped on every later frame before (299 of 300).
#[test]
fn stamp_check_learns_a_new_frame_rate_after_one_step() {
    let mut s = StampCheck::default();
    let mut t = 1_000_000_000u64;
    let mut steps = 0;
    for k in 0..400u32 {
        t += if k < 100 { 33_333_333 } else { 66_666_667 } + (k as u64 % 3) * 500_000;
        steps += s.check(k, t) as u32;
    }
    assert_eq!(steps, 1);
    assert_eq!(s.steps, 1);
}

#[test]
fn marks_lock_by_time_then_follow_the_sequence() {
    let mut marks = Marks::new(0.03);
    let exposure = |seq: u32| 2000.0 + seq as f64 * 0.1 + 0.0001 * (seq % 3) as f64;
    // frames start at sequence 100; the first mark seen is for frame 102
    for seq in 102..110 {
        marks.push(exposure(seq));
    }
    let predicted = |seq: u32| Some(exposure(seq) + 0.004); // clock model error 4 ms
    assert_eq!(
        marks.lookup(101, predicted(101)),
        MarkMatch::Missing,
        "before any mark"
    );
    assert_eq!(
        marks.lookup(103, predicted(103)),
        MarkMatch::Found(exposure(103))
    );
    // locked: the sequence picks the mark even without a prediction
    assert_eq!(marks.lookup(106, None), MarkMatch::Found(exposure(106)));
    assert_eq!(
        marks.lookup(111, predicted(111)),
        MarkMatch::Pending,
        "not arrived yet"
    );
    // the mark of 110 is lost on the line; 111.. arrive: the count shifts, the
    // prediction catches it and the lock is found again
    for seq in 111..115 {
        marks.push(exposure(seq));
    }
    assert_eq!(
        marks.lookup(112, predicted(112)),
        MarkMatch::Found(exposure(112))
    );
    assert_eq!(marks.lookup(110, predicted(110)), MarkMatch::Missing);
    assert!(marks.counters().locks >= 2);
}

/// A mark dated far ahead: after a few refused, the marks follow the real time line again.
#[test]
fn marks_follow_the_time_line_past_a_misdated_mark() {
    let mut marks = Marks::new(0.03);
    let exposure = |seq: u32| 2000.0 + seq as f64 * 0.1;
    for seq in 0..5 {
        marks.push(exposure(seq));
    }
    marks.push(exposure(0) + 86_400.0);
    for seq in 5..20 {
        marks.push(exposure(seq));
    }
    assert_eq!(
        marks.lookup(18, Some(exposure(18) + 0.004)),
        MarkMatch::Found(exposure(18))
    );
    assert_eq!(marks.counters().invalid, 5);
}

#[test]
fn pairs_within_tolerance_and_gives_up_on_lonely_frames() {
    let tol = 2_000_000; // 2 ms
    let mut p: Pairer<u32> = Pairer::new(tol);
    let mut lonely = vec![];
    let mut pairs = vec![];
    let period = 100_000_000u64;
    for k in 0..10u64 {
        let t = 1_000_000_000 + k * period;
        if let Some(x) = p.push(Side::Left, t, k as u32, |s, x| lonely.push((s, x))) {
            pairs.push(x);
        }
        if k == 4 {
            continue; // the right frame of 4 is lost
        }
        // right 1.5 ms later; frame 6 is 5 ms off (outside the tolerance)
        let dt = if k == 6 { 5_000_000 } else { 1_500_000 };
        if let Some(x) = p.push(Side::Right, t + dt, 100 + k as u32, |s, x| {
            lonely.push((s, x))
        }) {
            pairs.push(x);
        }
    }
    let want: Vec<(u32, u32)> = (0..10)
        .filter(|k| *k != 4 && *k != 6)
        .map(|k| (k, 100 + k))
        .collect();
    assert_eq!(pairs, want);
    assert!(lonely.contains(&(Side::Left, 4)));
    assert!(lonely.contains(&(Side::Left, 6)) && lonely.contains(&(Side::Right, 106)));
    assert_eq!(p.counters().pairs, 8);
}

fn gi(t: f64, heading: f64) -> GpsIns {
    GpsIns {
        t,
        lat_deg: 45.0 + t * 1e-5,
        lon_deg: 7.0,
        h_m: 100.0 + t,
        roll_deg: 1.0,
        pitch_deg: 2.0,
        heading_deg: heading,
        sd: None,
    }
}

#[test]
fn nav_window_interpolates_and_reports_gaps() {
    let mut w = NavWindow::new(0.5);
    for k in 0..10 {
        w.push(gi(k as f64 * 0.1, 359.0 + k as f64 * 0.2));
    }
    // heading wraps through north
    let g = w.at(0.75).unwrap();
    assert!((g.h_m - 100.75).abs() < 1e-9);
    assert!(
        (g.heading_deg - (359.0 + 1.5 - 360.0)).abs() < 1e-9,
        "{}",
        g.heading_deg
    );
    assert_eq!(w.at(0.95), Err(NavGap::NotYet));
    assert!(
        matches!(w.at(1.6), Err(NavGap::Gap { .. })),
        "0.7 s after the last"
    );
    w.push(gi(2.0, 0.0)); // a 1.1 s gap
    assert!(matches!(w.at(1.5), Err(NavGap::Gap { gap_s }) if (gap_s - 1.1).abs() < 1e-9));
    assert_eq!(w.at(-1.0), Err(NavGap::TooOld));
}

/// One solution dated a day ahead, or the receiver's time stepping back: the window
/// follows the good solutions after a few (it refused every later one before).
#[test]
fn nav_window_follows_the_time_line_past_a_misdated_solution() {
    let mut w = NavWindow::new(0.5);
    for k in 0..10 {
        w.push(gi(k as f64 * 0.1, 0.0));
    }
    w.push(gi(86_400.9, 0.0));
    for k in 10..20 {
        w.push(gi(k as f64 * 0.1, 0.0));
    }
    assert!(w.at(1.85).is_ok(), "{:?}", w.at(1.85));
    assert_eq!(w.out_of_order, 5);
    for k in 0..10 {
        w.push(gi(50.0 + k as f64 * 0.1, 0.0)); // a step forward: simply later
    }
    for k in 0..10 {
        w.push(gi(1.0 + k as f64 * 0.1, 0.0)); // and back, from 50.9 to 1.0
    }
    assert!(w.at(1.85).is_ok(), "{:?}", w.at(1.85));
    assert!(w.at(50.5).is_err());
}

fn rec(source: &'static str) -> Record {
    Record {
        source,
        ..Record::default()
    }
}

#[test]
fn timeline_and_assembler_join_nmea_position_and_pashr_attitude() {
    let mut tl = Timeline::default();
    // 2026-12-14T03:00:00Z
    let unix = 1_797_217_200.0;
    let gga = Record {
        t: Some(unix),
        time_ref: Some(TimeRef::UtcUnix),
        lat_deg: Some(45.0),
        lon_deg: Some(7.0),
        h_m: Some(300.0),
        ..rec("GGA")
    };
    let g = tl.gps_time(&gga).unwrap();
    assert_eq!(g, unix - 315_964_800.0 + LEAP_SECONDS);
    // the same instant from NovAtel: week and seconds of week
    let week = (g / 604_800.0).floor();
    let nov = Record {
        t: Some(g - week * 604_800.0),
        time_ref: Some(TimeRef::GpsSow),
        week: Some(week as u16),
        ..rec("INSPVAA")
    };
    assert!((tl.gps_time(&nov).unwrap() - g).abs() < 1e-6);
    // an undated PASHR (seconds of day) lands on the known day
    let pashr = Record {
        t: Some(3.0 * 3600.0),
        time_ref: Some(TimeRef::UtcSod),
        roll_deg: Some(0.5),
        pitch_deg: Some(-0.2),
        heading_deg: Some(90.0),
        ..rec("PASHR")
    };
    let gp = tl.gps_time(&pashr).unwrap();
    assert!((gp - g).abs() < 1e-6);
    let mut a = Assembler::default();
    assert!(a.push(&gga, g).is_none(), "position alone");
    let s = a
        .push(&pashr, gp)
        .expect("position + attitude of one instant");
    assert_eq!((s.lat_deg, s.h_m, s.heading_deg), (45.0, 300.0, 90.0));
    assert!(a.push(&pashr, gp).is_none(), "one solution per instant");
    assert!(
        Timeline::default().gps_time(&pashr).is_none(),
        "undated, no day known"
    );
    // 23:59:59.95 arriving after a dated 00:00:00.00 belongs to the day before
    let midnight = 1_797_206_400.0; // 2026-12-14T00:00:00Z
    let mut tl = Timeline::default();
    let dated = Record {
        t: Some(midnight),
        ..gga
    };
    let g0 = tl.gps_time(&dated).unwrap();
    let late = Record {
        t: Some(86_399.95),
        ..pashr
    };
    assert!((tl.gps_time(&late).unwrap() - (g0 - 0.05)).abs() < 1e-6);
}

/// Marks against a clock model that runs early by its messages' latency L (it learns
/// from arrival times). Nearest-mark pairing then takes the previous frame's mark once L
/// nears half the frame period: at 20 Hz with L = 30 ms every frame did, silently
/// (reviewer's case). Now such pairing holds a verdict of ambiguity (TIME_SYNC in the
/// pipeline) with the offset to configure, and with `[sync] mark_offset_ms` set to it
/// every frame gets its own mark.
#[test]
fn marks_far_from_the_prediction_are_ambiguous_until_the_offset_is_set() {
    // (fps, latency ms, offset configured ms): wrong frames expected?, ambiguous?
    let cases = [
        (10.0, 25.0, 0.0, false, false),
        (20.0, 30.0, 0.0, true, true),
        (30.0, 20.0, 0.0, true, true),
        (20.0, 30.0, 30.0, false, false),
        (30.0, 20.0, 18.0, false, false),
    ];
    for (fps, lat_ms, offset_ms, wrong_expected, ambiguous_expected) in cases {
        let mut clock = ClockModel::new(ClockConfig::default());
        let mut marks = Marks::new(0.03).with_offset(offset_ms * 1e-3);
        let gps0 = 2400.0 * 604_800.0 + 300_000.0;
        let host0: u64 = 1_000_000_000_000;
        let gps_of = |h: u64| gps0 + (h - host0) as f64 * 1e-9;
        for k in 0..500u64 {
            let t_host = host0 + k * 10_000_000;
            clock.update(t_host + (lat_ms * 1e6) as u64, gps_of(t_host));
        }
        let period = (1e9 / fps) as u64;
        // the trigger ran before the first frame was delivered
        for k in (1..=5u64).rev() {
            marks.push(gps_of(host0 + 5_000_000_000 - k * period));
        }
        let mut wrong = 0;
        for s in 0..40u32 {
            let h = host0 + 5_000_000_000 + u64::from(s) * period;
            marks.push(gps_of(h));
            if let MarkMatch::Found(t) = marks.lookup(s, clock.to_gps(h)) {
                wrong += usize::from((t - gps_of(h)).abs() > 1e-6);
            }
        }
        let (median, ambiguous) = marks.ambiguous().expect("enough matches");
        let what = format!(
            "{fps} Hz, latency {lat_ms} ms, offset {offset_ms} ms: {wrong} wrong, median {:.1} ms",
            1e3 * median
        );
        assert_eq!(
            (wrong > 0, ambiguous),
            (wrong_expected, ambiguous_expected),
            "{what}"
        );
        if wrong_expected {
            assert_eq!(wrong, 40, "{what}");
        }
    }
}
