//! Opt-in per-layer timing for `twinchange bench yolo|pose --profile`: layers wrap their
//! work in [`span`], which costs one relaxed atomic load while profiling is off.
//! Spans are aggregated by label (layers of the same shape share a row), per pass: the
//! report gives each row's median over the passes (shared machines are noisy; a mean is
//! dominated by the slow passes), comparable with `tools/ort_profile.py`'s per-node medians.

use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

static ON: AtomicBool = AtomicBool::new(false);
/// Passes closed by [`end_pass`] since recording was switched on.
static PASSES: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);

/// Per label: seconds in the current pass, calls, and the totals of finished passes.
static ROWS: Mutex<Vec<Row>> = Mutex::new(Vec::new());
/// Per algorithm: the multiply-adds its products (GEMMs) ran while recording ([`products`]).
static PRODUCTS: Mutex<Vec<(&'static str, u64)>> = Mutex::new(Vec::new());

struct Row {
    label: String,
    pass: f64,
    calls: u64,
    passes: Vec<f64>,
}

/// Switch recording on or off (and clear what was recorded).
pub fn set_enabled(on: bool) {
    ROWS.lock().unwrap_or_else(|e| e.into_inner()).clear();
    PRODUCTS.lock().unwrap_or_else(|e| e.into_inner()).clear();
    PASSES.store(0, Ordering::Relaxed);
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
        match rows.iter_mut().find(|r| r.label == self.label) {
            Some(r) => {
                r.pass += dt;
                r.calls += 1;
            }
            None => rows.push(Row {
                label: std::mem::take(&mut self.label),
                pass: dt,
                calls: 1,
                // Zero for the passes closed before this label first ran.
                passes: vec![0.0; PASSES.load(Ordering::Relaxed)],
            }),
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

/// Count `macs()` multiply-adds run by the products (GEMMs) of algorithm `algo` when
/// profiling is on: a Winograd algorithm's in its transformed domain (one per point, tile,
/// input and output channel), so the report says what the kernels execute, not what a
/// direct convolution would.
#[inline]
pub fn products(algo: &'static str, macs: impl FnOnce() -> u64) {
    if enabled() {
        let m = macs();
        let mut p = PRODUCTS.lock().unwrap_or_else(|e| e.into_inner());
        match p.iter_mut().find(|(a, _)| *a == algo) {
            Some((_, t)) => *t += m,
            None => p.push((algo, m)),
        }
    }
}

/// Multiply-adds per pass by algorithm (see [`products`]), most first, over the passes
/// closed so far.
pub fn products_per_pass() -> Vec<(&'static str, f64)> {
    let passes = PASSES.load(Ordering::Relaxed).max(1) as f64;
    let mut out: Vec<(&'static str, f64)> = PRODUCTS
        .lock()
        .unwrap_or_else(|e| e.into_inner())
        .iter()
        .map(|&(a, m)| (a, m as f64 / passes))
        .collect();
    out.sort_by(|a, b| b.1.total_cmp(&a.1));
    out
}

/// Close the current pass: every row's time in it becomes one sample (rows that did not
/// run in it get a zero).
pub fn end_pass() {
    let mut rows = ROWS.lock().unwrap_or_else(|e| e.into_inner());
    for r in rows.iter_mut() {
        r.passes.push(std::mem::take(&mut r.pass));
    }
    PASSES.fetch_add(1, Ordering::Relaxed);
}

fn median(v: &mut [f64]) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

/// The rows recorded so far, `(label, median seconds per pass, calls)`, slowest first
/// (closing the current pass if spans ran since the last [`end_pass`]).
pub fn take() -> Vec<(String, f64, u64)> {
    let open = ROWS
        .lock()
        .unwrap_or_else(|e| e.into_inner())
        .iter()
        .any(|r| r.pass > 0.0);
    if open {
        end_pass();
    }
    let rows = std::mem::take(&mut *ROWS.lock().unwrap_or_else(|e| e.into_inner()));
    let mut out: Vec<(String, f64, u64)> = rows
        .into_iter()
        .map(|mut r| {
            let passes = r.passes.len().max(1) as u64;
            (r.label, median(&mut r.passes), r.calls / passes)
        })
        .collect();
    out.sort_by(|a, b| b.1.total_cmp(&a.1));
    out
}

/// Print the recorded rows to stderr: each row's median time per pass, its share of the
/// sum of medians, and its calls per pass; then the multiply-adds of the products per pass,
/// by algorithm.
pub fn print() {
    let rows = take();
    let products = products_per_pass();
    let total: f64 = rows.iter().map(|r| r.1).sum();
    eprintln!(
        "  per-layer time (median ms per pass, share of the sum of medians, calls per pass):"
    );
    for (label, t, calls) in rows {
        eprintln!(
            "  {:>8.3} ms {:>5.1}%  x{:<3} {label}",
            1e3 * t,
            100.0 * t / total.max(1e-12),
            calls
        );
    }
    eprintln!("  {:>8.3} ms sum of medians", 1e3 * total);
    if !products.is_empty() {
        let sum: f64 = products.iter().map(|p| p.1).sum();
        let each: Vec<String> = products
            .iter()
            .map(|(a, m)| format!("{a} {:.0} M", m / 1e6))
            .collect();
        eprintln!(
            "  products per pass (multiply-adds the kernels run; Winograd's in its domain): {}; total {:.0} M ({:.0} MFLOP)",
            each.join(", "),
            sum / 1e6,
            2.0 * sum / 1e6
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Rows report the median of their per-pass totals (a slow pass does not move it),
    /// calls per pass, and a row missing from a pass counts zero for it.
    #[test]
    fn rows_report_per_pass_medians() {
        set_enabled(true);
        let add = |label: &str, secs: f64| {
            let mut rows = ROWS.lock().unwrap();
            match rows.iter_mut().find(|r| r.label == label) {
                Some(r) => {
                    r.pass += secs;
                    r.calls += 1;
                }
                None => rows.push(Row {
                    label: label.to_string(),
                    pass: secs,
                    calls: 1,
                    passes: vec![0.0; PASSES.load(Ordering::Relaxed)],
                }),
            }
        };
        for (a, b) in [(1.0, 0.5), (1.2, 0.5), (9.0, 0.5)] {
            add("a", a / 2.0);
            add("a", a / 2.0);
            add("b", b);
            end_pass();
        }
        // "c" runs in the fourth and fifth passes only (take() closes the fifth).
        add("a", 1.1);
        add("c", 3.0);
        products("test products", || 4);
        end_pass();
        add("c", 3.0);
        products("test products", || 6);
        let rows = take();
        // Ten multiply-adds over the five passes (take() closed the fifth).
        let per = products_per_pass();
        set_enabled(false);
        assert!(per.contains(&("test products", 2.0)), "{per:?}");
        products("test products", || {
            unreachable!("not called while profiling is off")
        });
        let get = |l: &str| rows.iter().find(|r| r.0 == l).cloned().unwrap();
        // a: 1.0, 1.2, 9.0, 1.1, 0 -> 1.1; b: 0.5 x 3, 0, 0 -> 0.5; c: 0, 0, 0, 3, 3 -> 0.
        assert!((get("a").1 - 1.1).abs() < 1e-12, "{rows:?}");
        assert!((get("b").1 - 0.5).abs() < 1e-12, "{rows:?}");
        assert_eq!(get("c").1, 0.0, "{rows:?}");
        // Slowest first (other tests may record spans meanwhile: compare positions).
        let pos = |l: &str| rows.iter().position(|r| r.0 == l).unwrap();
        assert!(pos("a") < pos("b") && pos("b") < pos("c"), "{rows:?}");
        assert!(span(|| "off".into()).is_none());
    }

    #[test]
    fn medians_of_even_and_empty_samples() {
        assert_eq!(median(&mut []), 0.0);
        assert_eq!(median(&mut [4.0, 1.0, 3.0, 2.0]), 2.5);
        assert_eq!(median(&mut [5.0]), 5.0);
    }
}
