//! Per-epoch cost of step 1 on the paper preset: `cargo bench --bench epoch`.
//!
//! For each mode (full, paper) and ≈185 / ≈850 correspondences per epoch, REPS runs of
//! the 92-epoch paper preset (one simulated dataset per seed) are timed call by call with
//! `Instant`. Reported: median and p99 of the per-epoch `process` time over all runs
//! (epochs 0 and 1 skipped: the datum and the first motion solve), the median wall time
//! of a whole 92-epoch run, heap allocations per epoch after a WARMUP-epoch warm-up
//! (counting global allocator below), and an analytic flop estimate of the
//! square-root-information algebra per epoch (see `srif_flops`).

use nalgebra::SMatrix;
use srecal::estimator::{EpochStats, Estimator, Mode};
use srecal::layout::{N, NA, WINDOW, pose};
use srecal::offline::{PriorSigmas, config, nominal_calibration};
use srecal::sim::{SimOptions, simulate};
use srecal::srif::{Srif, StateVec};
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

/// Rows per triangularisation block: mirrors the private `BATCH` of src/estimator.rs
/// (the `Accumulator` flushes when the next measurement would not fit).
const BATCH: usize = 128;
const REPS: u64 = 3;
const WARMUP: usize = 20;
const SKIP: u32 = 2;

/// Analytic flop count (one add or multiply = 1 flop) of the SRIF algebra of one epoch,
/// from its `EpochStats` (χ² bookkeeping, state retraction, copies are not counted, and
/// neither is linearisation: projections, Jacobians, triangulation, SREs, pose solves).
///
/// Per linearisation (`passes` of them, undone backtracking passes included; every pass
/// is assumed to merge as many rows as the last accepted one, whose stats are reported):
/// * merged rows `m = dof` (full: Σ of the 4k−3 rows of each accepted k-view track after
///   the point is projected out; paper: 2 per accepted correspondence), in
///   `B = ⌈m / BATCH⌉` blocks of `m_b ≤ BATCH` rows.
/// * Householder merge of an `m_b`-row block whose first non-zero column is `f` into
///   the `N = 65` column factor `[R | z]` (`K = N − f` columns to eliminate; column
///   `j = f + t` has `K − t` columns to its right, including z): per column `2·m_b`
///   for the norm and `4·m_b + 4` for each column to its right (dot product, then
///   update of the block and of R's row), i.e.
///   `merge ≈ (4·m + 4·B)·K(K+1)/2 + 2·m·K`.
///   Paper mode: `f = pose(n−2)` (the rows touch the last two poses and the
///   calibration; `K = 29` with a full window of n = 8). Full mode: `f` is the first
///   column of the oldest pose in the block, taken as 0 (`K = N`, an upper bound; a
///   block of up to BATCH rows mixes many tracks, the oldest usually starting in slot 0).
///   `merge` skips a column of R whose update would be exactly zero; R is treated as
///   dense, another upper bound.
/// * full mode also projects each track's point out: three Householder reflections on
///   its `r = out + 3` rows over at most `NA` columns, `≤ 12·(m + 3·accepted)·NA`.
/// * `shift` (z = −R·e): `N(N+1)`; back substitution `solve`: `N²`.
///
/// Per epoch, once the window is full: marginal covariance of the leaving pose by six
/// triangular solves, `6·N²`.
fn srif_flops(mode: Mode, s: &EpochStats) -> f64 {
    let (n, na) = (N as f64, NA as f64);
    let m = s.dof as f64;
    let blocks = (s.dof as f64 / BATCH as f64).ceil();
    let slots = (s.epoch as usize + 1).min(WINDOW);
    let k = match mode {
        Mode::Full => n,
        Mode::Paper => (N - pose(slots.saturating_sub(2))) as f64,
    };
    let merge = merge_flops(m, blocks, k);
    let project = match mode {
        Mode::Full => 12.0 * (m + 3.0 * s.accepted as f64) * na,
        Mode::Paper => 0.0,
    };
    let per_pass = merge + project + n * (n + 1.0) + n * n;
    let slide = if s.epoch as usize >= WINDOW {
        6.0 * n * n
    } else {
        0.0
    };
    s.passes as f64 * per_pass + slide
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
        let mut est = Estimator::new(
            nominal_calibration(&ds),
            config(&ds, mode, &PriorSigmas::default()),
        );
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

/// Householder merge flops of `m` rows over `k` columns (the formula of `srif_flops`).
fn merge_flops(m: f64, blocks: f64, k: f64) -> f64 {
    (4.0 * m + 4.0 * blocks) * k * (k + 1.0) / 2.0 + 2.0 * m * k
}

/// Rate of `Srif::merge` alone on dense BATCH-row blocks into a dense factor, starting at
/// column `first`: calibrates the flop model (median of `reps` merges, in GF/s).
fn merge_rate(first: usize, reps: usize) -> f64 {
    let mut f = Srif::from_sigmas(&StateVec::from_element(1.0));
    let mut block = Box::new(SMatrix::<f64, BATCH, NA>::zeros());
    let mut x = 0x2545_f491_4f6c_dd1du64;
    let mut times = Vec::with_capacity(reps);
    for _ in 0..reps + 1 {
        for i in 0..BATCH {
            for l in first..NA {
                x ^= x << 13;
                x ^= x >> 7;
                x ^= x << 17;
                block[(i, l)] = (x >> 11) as f64 / (1u64 << 53) as f64 - 0.5;
            }
        }
        let t0 = Instant::now();
        f.merge(&mut block, BATCH, first);
        times.push(t0.elapsed().as_secs_f64());
        black_box(&f);
    }
    times.remove(0); // the first merge fills R in
    let t = median_f(&mut times);
    merge_flops(BATCH as f64, 1.0, (N - first) as f64) / t / 1e9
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

fn main() {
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
            let rates = (merge_rate(0, 200), merge_rate(pose(WINDOW - 2), 200));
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
        "SRIF Mflop: analytic count of merge + point projection + shift + solve per epoch (linearisation not counted; see srif_flops)."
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
    println!(
        "Srif::merge alone, dense {BATCH}-row blocks into a dense factor (same flop formula): {:.2} GF/s from column 0 (K = {N}), {:.2} GF/s from column {} (K = {}).",
        rates.0,
        rates.1,
        pose(WINDOW - 2),
        N - pose(WINDOW - 2)
    );
    println!("bench wall time {:.1} s", t.elapsed().as_secs_f64());
}
