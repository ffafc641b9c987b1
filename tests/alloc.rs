//! The estimator does not touch the heap in its steady state: after a warm-up, every
//! `Estimator::process` call runs with zero allocations (all buffers come from `new`).
//!
//! A counting `#[global_allocator]` wraps `System` and counts, per thread, the
//! allocations made while a window is open. The first allocation of a window that is
//! expected to be empty prints its backtrace once (with the counter switched off while
//! doing so), so a failure names the allocation site.

use srecal::dataset::Dataset;
use srecal::estimator::{Estimator, Mode};
use srecal::offline::{PriorSigmas, config, nominal_calibration};
use srecal::sim::{SimOptions, simulate};
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::hint::black_box;
use std::sync::OnceLock;

struct Counting;

thread_local! {
    /// Counting is on for this thread.
    static ON: Cell<bool> = const { Cell::new(false) };
    /// Print the backtrace of the first allocation counted in the window.
    static TRACE: Cell<bool> = const { Cell::new(false) };
    static ALLOCS: Cell<usize> = const { Cell::new(0) };
    static BYTES: Cell<usize> = const { Cell::new(0) };
    static FREES: Cell<usize> = const { Cell::new(0) };
}

fn counted(bytes: usize) {
    let on = ON.try_with(Cell::get).unwrap_or(false);
    if !on {
        return;
    }
    let n = ALLOCS.with(|c| {
        c.set(c.get() + 1);
        c.get()
    });
    BYTES.with(|c| c.set(c.get() + bytes));
    if n == 1 && TRACE.with(Cell::get) {
        // the backtrace and its printing allocate: not counted, not traced again
        ON.with(|c| c.set(false));
        eprintln!(
            "first allocation in the counted window ({bytes} bytes):\n{}",
            std::backtrace::Backtrace::force_capture()
        );
        ON.with(|c| c.set(true));
    }
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        counted(layout.size());
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        counted(layout.size());
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        counted(new_size);
        unsafe { System.realloc(ptr, layout, new_size) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        if ON.try_with(Cell::get).unwrap_or(false) {
            FREES.with(|c| c.set(c.get() + 1));
        }
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

#[derive(Debug, Clone, Copy)]
struct Counts {
    allocs: usize,
    bytes: usize,
    frees: usize,
}

/// Count the allocations `f` makes on this thread.
fn count<R>(trace: bool, f: impl FnOnce() -> R) -> (R, Counts) {
    ALLOCS.with(|c| c.set(0));
    BYTES.with(|c| c.set(0));
    FREES.with(|c| c.set(0));
    TRACE.with(|c| c.set(trace));
    ON.with(|c| c.set(true));
    let r = f();
    ON.with(|c| c.set(false));
    (
        r,
        Counts {
            allocs: ALLOCS.with(Cell::get),
            bytes: BYTES.with(Cell::get),
            frees: FREES.with(Cell::get),
        },
    )
}

const WARMUP: usize = 20;

/// Optimised: 140 epochs of 300 correspondences. Unoptimised, the estimator is ~100×
/// slower (≈ 5 ms per correspondence and epoch, mostly `sre_rows`, `solve_pose` and
/// `triangulate`), so debug builds use 12 correspondences and 100 counted epochs: the
/// same code paths (gating needs ≥ 10 measurements), a few seconds per test. Either way
/// fewer tracks end an epoch than `hold_up_to`: they are held for a second epoch's passes.
const POINTS: usize = if cfg!(debug_assertions) { 12 } else { 300 };
const COUNTED: usize = if cfg!(debug_assertions) { 100 } else { 120 };

fn dataset() -> &'static Dataset {
    static D: OnceLock<Dataset> = OnceLock::new();
    D.get_or_init(|| {
        simulate(&SimOptions {
            epochs: WARMUP + COUNTED,
            points_per_epoch: POINTS,
            ..SimOptions::paper(7)
        })
    })
}

/// The estimator keeps its track buffers inline (megabytes): run on a big stack so that
/// debug builds, which copy it around, do not overflow the default test-thread stack.
fn on_big_stack<R: Send + 'static>(f: impl FnOnce() -> R + Send + 'static) -> R {
    std::thread::Builder::new()
        .stack_size(256 << 20)
        .spawn(f)
        .expect("spawn")
        .join()
        .expect("test thread")
}

fn steady_state(mode: Mode) {
    let (counted_epochs, c, accepted) = on_big_stack(move || {
        let ds = dataset();
        assert!(ds.epochs.len() >= WARMUP + 100);
        let mut est = Estimator::new(
            nominal_calibration(ds),
            config(ds, mode, &PriorSigmas::default()),
        );
        for e in &ds.epochs[..WARMUP] {
            black_box(est.process(e.index, ds.rows_of(e.index)));
        }
        let steady = &ds.epochs[WARMUP..];
        let (mut accepted, mut held) = (0, 0);
        let ((), c) = count(true, || {
            for e in steady {
                let rep = est.process(e.index, ds.rows_of(e.index));
                accepted += rep.stats.accepted;
                held += rep.stats.held;
                black_box(rep);
            }
        });
        (steady.len(), c, (accepted, held))
    });
    let (accepted, held) = accepted;
    assert!(counted_epochs >= 100);
    assert!(
        accepted > 0,
        "{mode:?}: nothing accepted, the test would be vacuous"
    );
    assert!(
        mode == Mode::Paper || held > 0,
        "no track held: the held path went untested"
    );
    assert_eq!(
        c.allocs, 0,
        "{mode:?}: {} allocations ({} bytes, {} frees) over {counted_epochs} steady-state epochs; backtrace of the first on stderr",
        c.allocs, c.bytes, c.frees
    );
    assert_eq!(
        c.frees, 0,
        "{mode:?}: {} deallocations in the steady state",
        c.frees
    );
}

#[test]
fn full_mode_steady_state_does_not_allocate() {
    steady_state(Mode::Full);
}

#[test]
fn paper_mode_steady_state_does_not_allocate() {
    steady_state(Mode::Paper);
}

/// The counter is live: one `Vec` allocation in a window is seen.
#[test]
fn counter_counts() {
    let (v, c) = count(false, || {
        black_box(Vec::<u64>::with_capacity(black_box(16)))
    });
    drop(v);
    assert!(c.allocs >= 1, "counter saw {c:?}");
    assert!(c.bytes >= 16 * 8);
    let ((), c) = count(false, || black_box(()));
    assert_eq!(c.allocs, 0);
}
