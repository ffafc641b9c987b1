//! Per-frame cost of the image front end on one 640×480 stereo frame:
//! `cargo bench --bench frontend`.
//!
//! The scene is the front-end tests' textured plane 10 m ahead (≈ 45 px disparity),
//! rendered through the paper's true, distorted rig at three poses of a forward motion
//! with a turn; frames cycle 1, 2, 1, 2, … with the true relative motion so that every
//! frame both continues ~860 tracks and starts new ones. Reported: medians over FRAMES
//! frames after WARMUP of the whole `process` (detect + stereo + temporal) and of its
//! stages (the front end's own stage timers), the matched counts, and heap allocations
//! per frame after the warm-up (counting global allocator below). One thread, so one
//! core; on a shared machine the thread's CPU time is the figure that load inflates
//! least (stage times are wall times): compare builds by alternating runs.

use nalgebra::Vector3;
use srecal::calib::{Nominal, paper_truth};
use srecal::capture::FrameBuf;
use srecal::frontend::synthetic::{PlaneScene, Texture};
use srecal::frontend::{Config, FrameStats, FrontEnd, Geometry, RelativeMotion};
use srecal::pose::Pose;
use srecal::so3;
use std::alloc::{GlobalAlloc, Layout, System};
use std::hint::black_box;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering::Relaxed};
use std::time::Instant;

struct Counting;
static ON: AtomicBool = AtomicBool::new(false);
static ALLOCS: AtomicUsize = AtomicUsize::new(0);

fn counted() {
    if ON.load(Relaxed) {
        ALLOCS.fetch_add(1, Relaxed);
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

const W: u32 = 640;
const H: u32 = 480;
const WARMUP: usize = 5;
const FRAMES: usize = 60;

/// CPU time of this thread (s): unlike wall time it does not count the time other
/// processes hold the core (the bench machine is shared).
fn thread_cpu() -> f64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: clock_gettime writes one timespec into the valid pointer it is given
    unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    ts.tv_sec as f64 + ts.tv_nsec as f64 * 1e-9
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() {
    let cal = paper_truth(Nominal {
        f0: 686.2,
        cx0: 319.5,
        cy0: 239.5,
    });
    let scene = PlaneScene {
        texture: Texture {
            seed: 11,
            cell: 0.06,
        },
        depth: 10.0,
    };
    let poses: [Pose; 3] = std::array::from_fn(|k| Pose {
        rot: so3::from_rotvec_deg([0.3 * k as f64, 1.5 * k as f64, 0.2 * k as f64]),
        pos: Vector3::new(0.1 * k as f64, -0.05 * k as f64, 0.8 * k as f64),
    });
    let frames: Vec<(FrameBuf, FrameBuf)> = poses
        .iter()
        .map(|p| {
            let (mut l, mut r) = (FrameBuf::new(W, H), FrameBuf::new(W, H));
            scene.render_stereo(&cal, p, &mut l, &mut r);
            (l, r)
        })
        .collect();
    // 1 → 2 and 2 → 1 are the same motion forwards and backwards
    let fwd = RelativeMotion::from_poses(&poses[1], &poses[2]);
    let back = RelativeMotion::from_poses(&poses[2], &poses[1]);
    // FE_BENCH_CFG=edge/temporal_edge/per_cell overrides the defaults (measurements)
    let mut cfg = Config::default();
    if let Ok(v) = std::env::var("FE_BENCH_CFG") {
        let p: Vec<i32> = v.split('/').map(|x| x.parse().unwrap()).collect();
        cfg.edge_offset_px = p[0];
        cfg.temporal_edge_offset_px = p[1];
        cfg.harris.per_cell = p[2] as usize;
    }
    let mut fe = FrontEnd::new(W, H, cfg);
    // FE_BENCH_ROWS=1 prints every frame's rows: diff them between two builds
    let dump = std::env::var("FE_BENCH_ROWS").is_ok();
    let geo = |m| Geometry {
        calib: &cal,
        epipolar_sigma_px: 0.3,
        motion: m,
    };
    fe.process(0, &frames[0].0, &frames[0].1, &geo(None))
        .unwrap();
    let mut total = Vec::with_capacity(FRAMES);
    let mut cpu = Vec::with_capacity(FRAMES);
    let mut stages: [Vec<f64>; 3] = std::array::from_fn(|_| Vec::with_capacity(FRAMES));
    let mut stats: Vec<FrameStats> = Vec::with_capacity(FRAMES);
    let mut allocs = 0;
    for k in 1..=(WARMUP + FRAMES) as u32 {
        let i = 1 + (k as usize + 1) % 2;
        let m = if i == 2 { &fwd } else { &back };
        let (l, r) = &frames[i];
        let counted = k as usize > WARMUP;
        ALLOCS.store(0, Relaxed);
        ON.store(counted, Relaxed);
        let (t0, c0) = (Instant::now(), thread_cpu());
        let s = black_box(fe.process(k, l, r, &geo(Some(m))).unwrap());
        let dt = t0.elapsed().as_secs_f64() * 1e3;
        let dc = (thread_cpu() - c0) * 1e3;
        ON.store(false, Relaxed);
        if dump {
            for r in fe.rows() {
                println!("{k} {:?} {:?} {:?}", r.track, r.cur, r.prev);
            }
        }
        if counted {
            allocs += ALLOCS.load(Relaxed);
            total.push(dt);
            cpu.push(dc);
            stages[0].push(s.micros_detect as f64 / 1e3);
            stages[1].push(s.micros_track as f64 / 1e3);
            stages[2].push(s.micros_start as f64 / 1e3);
            stats.push(s);
        }
    }
    let mean = |f: fn(&FrameStats) -> usize| {
        stats.iter().map(f).sum::<usize>() as f64 / stats.len() as f64
    };
    println!("front end, one 640×480 stereo frame, {FRAMES} frames after {WARMUP} warm-up");
    println!();
    println!("| stage | median ms |");
    println!("|---|---:|");
    println!(
        "| Harris detect + bucketing (left) | {:.2} |",
        median(&mut stages[0])
    );
    println!(
        "| continue tracks: temporal + stereo + gate | {:.2} |",
        median(&mut stages[1])
    );
    println!(
        "| start tracks: stereo of new corners | {:.2} |",
        median(&mut stages[2])
    );
    println!(
        "| **whole process, wall** | **{:.2}** |",
        median(&mut total)
    );
    println!(
        "| **whole process, thread CPU time** | **{:.2}** |",
        median(&mut cpu)
    );
    println!();
    println!("| per frame (mean) | value |");
    println!("|---|---:|");
    println!("| corners detected | {:.0} |", mean(|s| s.corners));
    println!("| tracks offered | {:.0} |", mean(|s| s.offered));
    println!("| rows out (4-view) | {:.0} |", mean(|s| s.rows));
    println!("| new tracks | {:.0} |", mean(|s| s.new_tracks));
    println!(
        "| new corners refused by stereo | {:.0} |",
        mean(|s| s.new_rejected)
    );
    println!(
        "| heap allocations per frame after warm-up | {} |",
        allocs / FRAMES
    );
}
