//! Per-epoch cost of step 1 on the paper preset: `cargo bench --bench epoch`.
//!
//! For each mode (full, paper) and ≈185 / ≈850 correspondences per epoch, REPS runs of
//! the 92-epoch paper preset (one simulated dataset per seed) are timed call by call with
//! `Instant`. Reported: median and p99 of the per-epoch `process` time over all runs
//! (epochs 0 and 1 skipped: the datum and the first motion solve), the median wall time
//! of a whole 92-epoch run, heap allocations per epoch after a WARMUP-epoch warm-up
//! (counting global allocator below), and an analytic flop estimate of the
//! square-root-information algebra per epoch (see `srif_flops`).

use srecal::estimator::{EpochStats, Estimator, Mode};
use srecal::layout::{CALIB, CALIB_DIM, N, NA, WINDOW};
use srecal::offline::{PriorSigmas, config, nominal_calibration};
use srecal::sim::{SimOptions, simulate};
use srecal::srif::{Gram, Information, Srif, StateVec};
use std::alloc::{GlobalAlloc, Layout, System};
use std::hint::black_box;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering::Relaxed};
use std::time::{Duration, Instant};

/// Counts every allocation (any thread; the bench is single-threaded) while ON is set.
struct Counting;
static ON: AtomicBool = AtomicBool::new(false);
static ALLOCS: AtomicUsize = AtomicUsize::new(0);

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if ON.load(Relaxed) {
            ALLOCS.fetch_add(1, Relaxed);
        }
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        if ON.load(Relaxed) {
            ALLOCS.fetch_add(1, Relaxed);
        }
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if ON.load(Relaxed) {
            ALLOCS.fetch_add(1, Relaxed);
        }
        unsafe { System.realloc(ptr, layout, new_size) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

const REPS: u64 = 3;
const WARMUP: usize = 20;
const SKIP: u32 = 2;

/// Analytic flop count (one add or multiply = 1 flop) of the SRIF algebra of one epoch,
/// from its `EpochStats` (χ² bookkeeping, state retraction, copies are not counted, and
/// neither is linearisation: projections, Jacobians, triangulation, SREs, pose solves).
///
/// Per linearisation (`passes` of them, undone backtracking passes included; every pass
/// is assumed to merge what the last accepted one merged, whose stats are reported), the
/// epoch's rows enter as one Gram matrix (`Srif::merge_gram`):
/// * full mode, per accepted track of `k` epochs (`k` taken as the mean
///   `(dof/accepted + 3)/4`): the Gram matrix of each of its `2k` views' two rows over
///   the `c` columns they touch (13 left, 18 right with the stereo parameters, the
///   right-hand side included), `4·c(c+1)/2` each; `H_Pᵀ·[H | e]`, `12·c` per view; the
///   Schur complement of the point, `6·a(a+1)/2` over the track's `a = 6k + 18` columns.
/// * paper mode: the Gram matrix of the two rows of each accepted correspondence over
///   its 30 columns, `4·30·31/2`.
/// * `merge_gram`: the sum with RᵀR (`N(N+1)/2`), Rᵀz (`N(N+1)`), the Cholesky
///   factorisation `N³/3` and its right-hand side `N²`.
/// * `shift` (z = −R·e): `N(N+1)`; back substitution `solve`: `N²`.
///
/// Per epoch: RᵀR of the pre-epoch factor, `N³/3`; once the window is full, the leaving
/// pose pair split by the calibration (`Srif::pose_given_calibration`, P = the pose
/// columns, D = the calibration's): B·C⁻¹ `P·D²`, twelve triangular solves `12·P²`, and
/// the products `2·12·P·D + 12·12·P`.
fn srif_flops(mode: Mode, s: &EpochStats) -> f64 {
    let n = N as f64;
    let acc = s.accepted as f64;
    let gram = match mode {
        Mode::Full if s.accepted > 0 => {
            let k = (s.dof as f64 / acc + 3.0) / 4.0;
            let views =
                k * (2.0 * 13.0 * 14.0 + 2.0 * 12.0 * 13.0 + 2.0 * 18.0 * 19.0 + 12.0 * 31.0);
            let a = 6.0 * k + 18.0;
            acc * (views + 3.0 * a * (a + 1.0))
        }
        Mode::Full => 0.0,
        Mode::Paper => acc * 2.0 * 30.0 * 31.0,
    };
    let merge = 1.5 * n * (n + 1.0) + n * n * n / 3.0 + n * n;
    let per_pass = gram + merge + n * (n + 1.0) + n * n;
    let slide = if s.epoch as usize >= WINDOW {
        let (p, d) = (CALIB as f64, CALIB_DIM as f64);
        p * d * d + 12.0 * p * p + 24.0 * p * d + 144.0 * p
    } else {
        0.0
    };
    s.passes as f64 * per_pass + n * n * n / 3.0 + slide
}

struct Row {
    mode: Mode,
    requested: usize,
    rows_per_epoch: f64,
    accepted: f64,
    merged: f64,
    passes: f64,
    median_ms: f64,
    p99_ms: f64,
    run_s: f64,
    warm_allocs: usize,
    allocs_per_epoch: f64,
    mflop: f64,
}

fn percentile(sorted: &[Duration], p: f64) -> Duration {
    // nearest rank
    let i = ((p * sorted.len() as f64).ceil() as usize).clamp(1, sorted.len()) - 1;
    sorted[i]
}

fn median_f(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn case(mode: Mode, points: usize) -> Row {
    let mut times = Vec::new();
    let mut runs = Vec::new();
    let (mut rows, mut acc, mut merged, mut passes, mut flops, mut n_stats) =
        (0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
    let (mut warm_allocs, mut steady_allocs, mut steady_epochs) = (0, 0, 0);
    for seed in 1..=REPS {
        let ds = simulate(&SimOptions {
            points_per_epoch: points,
            ..SimOptions::paper(seed)
        });
        let mut est = Estimator::new(nominal_calibration(&ds), step1_config(&ds, mode));
        times.reserve(ds.epochs.len());
        let t_run = Instant::now();
        ALLOCS.store(0, Relaxed);
        ON.store(true, Relaxed);
        for (i, e) in ds.epochs.iter().enumerate() {
            if i == WARMUP {
                warm_allocs = warm_allocs.max(ALLOCS.swap(0, Relaxed));
            }
            let r = ds.rows_of(e.index);
            let t0 = Instant::now();
            let rep = est.process(e.index, r);
            let dt = t0.elapsed();
            let rep = black_box(rep);
            if e.index >= SKIP {
                times.push(dt);
                let s = &rep.stats;
                rows += s.rows_in as f64;
                acc += s.accepted as f64;
                merged += s.dof as f64;
                passes += s.passes as f64;
                flops += srif_flops(mode, s);
                n_stats += 1.0;
            }
        }
        ON.store(false, Relaxed);
        runs.push(t_run.elapsed().as_secs_f64());
        steady_allocs += ALLOCS.swap(0, Relaxed);
        steady_epochs += ds.epochs.len().saturating_sub(WARMUP);
    }
    times.sort();
    Row {
        mode,
        requested: points,
        rows_per_epoch: rows / n_stats,
        accepted: acc / n_stats,
        merged: merged / n_stats,
        passes: passes / n_stats,
        median_ms: percentile(&times, 0.5).as_secs_f64() * 1e3,
        p99_ms: percentile(&times, 0.99).as_secs_f64() * 1e3,
        run_s: median_f(&mut runs),
        warm_allocs,
        allocs_per_epoch: steady_allocs as f64 / steady_epochs as f64,
        mflop: flops / n_stats / 1e6,
    }
}

/// Time of `Srif::merge_gram` alone into a dense factor (median of `reps`, in µs): the
/// fixed cost of merging one pass's rows, whatever their number.
fn merge_gram_us(reps: usize) -> f64 {
    let mut f = Srif::from_sigmas(&StateVec::from_element(1.0));
    let mut gram = Box::new(Gram::zeros());
    let mut info = Box::new(Information::zeros());
    let mut x = 0x2545_f491_4f6c_dd1du64;
    let mut times = Vec::with_capacity(reps);
    for _ in 0..reps {
        // a positive semi-definite Gram matrix: the outer product of a few random rows
        gram.fill(0.0);
        for _ in 0..8 {
            let row: [f64; NA] = core::array::from_fn(|_| {
                x ^= x << 13;
                x ^= x >> 7;
                x ^= x << 17;
                (x >> 11) as f64 / (1u64 << 53) as f64 - 0.5
            });
            for j in 0..NA {
                for i in 0..=j {
                    gram[(i, j)] += row[i] * row[j];
                }
            }
        }
        f.information(&mut info);
        let t0 = Instant::now();
        black_box(f.merge_gram(&info, &gram));
        times.push(t0.elapsed().as_secs_f64());
        black_box(&f);
    }
    median_f(&mut times) * 1e6
}

fn machine() -> String {
    let model = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split(':').nth(1))
                .map(|m| m.trim().to_string())
        })
        .unwrap_or_else(|| "unknown CPU".into());
    let nproc = std::thread::available_parallelism().map_or(0, |n| n.get());
    format!("{model}, nproc {nproc}")
}

/// The estimator's configuration, with HOLD_UP_TO=n for its `hold_up_to` (the time of
/// holding every track at 850 points: `HOLD_UP_TO=2048 cargo bench --bench epoch`).
fn step1_config(ds: &srecal::dataset::Dataset, mode: Mode) -> srecal::estimator::Config {
    let mut c = config(ds, mode, &PriorSigmas::default());
    if let Some(n) = std::env::var("HOLD_UP_TO")
        .ok()
        .and_then(|s| s.parse().ok())
    {
        c.hold_up_to = n;
    }
    c
}

/// One epoch, never inlined: the function callgrind counts in (see [`profile`]).
#[inline(never)]
fn step(
    est: &mut Estimator<srecal::camera::RadialCamera>,
    epoch: u32,
    rows: &[srecal::dataset::Row],
) -> srecal::estimator::EpochReport {
    est.process(epoch, rows)
}

/// `cargo bench --bench epoch -- profile full|paper POINTS [RUNS]`: ten runs (or RUNS) over one seed-1
/// dataset and nothing else, for `perf record -e cpu-clock --call-graph dwarf` (the
/// estimator's samples dominate) or `valgrind --tool=callgrind
/// --toggle-collect='epoch::step'`; prints the epochs processed.
fn profile(args: &[String]) {
    let mode = if args.first().is_some_and(|m| m == "paper") {
        Mode::Paper
    } else {
        Mode::Full
    };
    let points = args.get(1).and_then(|p| p.parse().ok()).unwrap_or(850);
    let ds = simulate(&SimOptions {
        points_per_epoch: points,
        ..SimOptions::paper(1)
    });
    let runs: usize = args.get(2).and_then(|r| r.parse().ok()).unwrap_or(10);
    // ten runs of the one dataset, so that the samples are the estimator's
    for _ in 0..runs {
        let mut est = Estimator::new(nominal_calibration(&ds), step1_config(&ds, mode));
        for e in &ds.epochs {
            black_box(step(&mut est, e.index, ds.rows_of(e.index)));
        }
    }
    println!("{mode:?} {points}: {runs} × {} epochs", ds.epochs.len());
}

fn main() {
    let args: Vec<String> = std::env::args()
        .skip(1)
        .filter(|a| !a.starts_with("--"))
        .collect();
    if args.first().is_some_and(|a| a == "profile") {
        let rest = args[1..].to_vec();
        std::thread::Builder::new()
            .stack_size(256 << 20)
            .spawn(move || profile(&rest))
            .expect("spawn")
            .join()
            .expect("profile thread");
        return;
    }
    // the estimator keeps megabytes of track buffers inline: give it a roomy stack
    let t = Instant::now();
    let (rows, rates) = std::thread::Builder::new()
        .stack_size(256 << 20)
        .spawn(|| {
            // one untimed run first (page faults, frequency ramp-up)
            let ds = simulate(&SimOptions {
                points_per_epoch: 185,
                ..SimOptions::paper(99)
            });
            let mut est = Estimator::new(
                nominal_calibration(&ds),
                config(&ds, Mode::Full, &PriorSigmas::default()),
            );
            for e in &ds.epochs {
                black_box(est.process(e.index, ds.rows_of(e.index)));
            }
            let rates = merge_gram_us(200);
            let mut out = Vec::new();
            for points in [185, 850] {
                for mode in [Mode::Full, Mode::Paper] {
                    out.push(case(mode, points));
                }
            }
            (out, rates)
        })
        .expect("spawn")
        .join()
        .expect("bench thread");

    println!(
        "srecal step 1, paper preset (SimOptions::paper(seed), 92 epochs, seeds 1..={REPS}), one thread"
    );
    println!("machine: {}", machine());
    println!(
        "times: per-epoch Estimator::process over {REPS} runs (epochs 0..{SKIP} skipped); median/p99 of the pooled calls, run = median of {REPS} whole runs;"
    );
    println!(
        "shared machine, expect noise. allocs: heap allocations per epoch after a {WARMUP}-epoch warm-up (warm-up total in brackets, worst run)."
    );
    println!(
        "SRIF Mflop: analytic count of Gram matrices + point Schur complements + merge + shift + solve per epoch (linearisation not counted; see srif_flops)."
    );
    println!();
    let header = [
        "mode",
        "pts",
        "rows/ep",
        "accepted",
        "merged/pass",
        "passes",
        "median ms",
        "p99 ms",
        "run s",
        "allocs/ep",
        "(warm-up)",
        "SRIF Mflop/ep",
        "GF/s",
    ];
    let cells: Vec<[String; 13]> = rows
        .iter()
        .map(|r| {
            [
                format!("{:?}", r.mode),
                r.requested.to_string(),
                format!("{:.0}", r.rows_per_epoch),
                format!("{:.0}", r.accepted),
                format!("{:.0}", r.merged),
                format!("{:.2}", r.passes),
                format!("{:.2}", r.median_ms),
                format!("{:.2}", r.p99_ms),
                format!("{:.3}", r.run_s),
                format!("{}", r.allocs_per_epoch),
                format!("({})", r.warm_allocs),
                format!("{:.2}", r.mflop),
                format!("{:.2}", r.mflop / r.median_ms),
            ]
        })
        .collect();
    let width: Vec<usize> = (0..header.len())
        .map(|c| {
            cells
                .iter()
                .map(|r| r[c].len())
                .chain([header[c].len()])
                .max()
                .unwrap_or(0)
        })
        .collect();
    let line = |v: &[&str]| {
        let s: Vec<String> = v
            .iter()
            .enumerate()
            .map(|(c, x)| {
                if c == 0 {
                    format!("{x:<w$}", w = width[c])
                } else {
                    format!("{x:>w$}", w = width[c])
                }
            })
            .collect();
        println!("{}", s.join("  ").trim_end());
    };
    line(&header);
    line(
        &width
            .iter()
            .map(|&w| "-".repeat(w))
            .collect::<Vec<_>>()
            .iter()
            .map(String::as_str)
            .collect::<Vec<_>>(),
    );
    for r in &cells {
        line(&r.iter().map(String::as_str).collect::<Vec<_>>());
    }
    println!();
    println!(
        "GF/s = mean SRIF Mflop per epoch / median ms: an effective rate (the time also covers the uncounted linearisation)."
    );
    println!("Srif::merge_gram alone (one per pass, any number of rows): {rates:.1} µs.");
    println!("bench wall time {:.1} s", t.elapsed().as_secs_f64());
}
