//! Opt-in per-layer timing for `twinchange bench yolo|pose --profile`: layers wrap their
//! work in [`span`], which costs one relaxed atomic load while profiling is off.
//! Spans are aggregated by label (layers of the same shape share a row).

use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

static ON: AtomicBool = AtomicBool::new(false);
static ROWS: Mutex<Vec<(String, f64, u64)>> = Mutex::new(Vec::new());

/// Switch recording on or off (and clear what was recorded).
pub fn set_enabled(on: bool) {
    ROWS.lock().unwrap_or_else(|e| e.into_inner()).clear();
    ON.store(on, Ordering::Relaxed);
}

#[inline]
pub fn enabled() -> bool {
    ON.load(Ordering::Relaxed)
}

/// A running span; its time is added to its label's row when dropped.
pub struct Span {
    label: String,
    t0: Instant,
}

impl Drop for Span {
    fn drop(&mut self) {
        let dt = self.t0.elapsed().as_secs_f64();
        let mut rows = ROWS.lock().unwrap_or_else(|e| e.into_inner());
        match rows.iter_mut().find(|r| r.0 == self.label) {
            Some(r) => {
                r.1 += dt;
                r.2 += 1;
            }
            None => rows.push((std::mem::take(&mut self.label), dt, 1)),
        }
    }
}

/// Time the enclosing scope under `label()` when profiling is on.
#[inline]
pub fn span(label: impl FnOnce() -> String) -> Option<Span> {
    if enabled() {
        Some(Span {
            label: label(),
            t0: Instant::now(),
        })
    } else {
        None
    }
}

/// The rows recorded so far, `(label, total seconds, calls)`, slowest first.
pub fn take() -> Vec<(String, f64, u64)> {
    let mut rows = std::mem::take(&mut *ROWS.lock().unwrap_or_else(|e| e.into_inner()));
    rows.sort_by(|a, b| b.1.total_cmp(&a.1));
    rows
}

/// Print the recorded rows to stderr as time per pass (`passes` forward passes were run).
pub fn print(passes: usize) {
    let rows = take();
    let total: f64 = rows.iter().map(|r| r.1).sum();
    let p = passes.max(1) as f64;
    eprintln!("  per-layer time over {passes} passes (ms per pass, share):");
    for (label, t, calls) in rows {
        eprintln!(
            "  {:>8.3} ms {:>5.1}%  x{:<3} {label}",
            1e3 * t / p,
            100.0 * t / total.max(1e-12),
            calls / passes.max(1) as u64
        );
    }
    eprintln!("  {:>8.3} ms total", 1e3 * total / p);
}
