//! The `twinchange bench ...` convention shared by every benchmark subcommand:
//! warm up, time `iters` runs, report median/min/max in ms and GFLOP/s; with `--json`
//! one line per case:
//! `{"case": ..., "threads": ..., "median_ms": ..., "min_ms": ..., "max_ms": ..., "gflops": ...}`
//! (plus `"peak_rss_mb"` where a case reports memory).

use serde::Serialize;
use std::time::Instant;

/// One benchmark case's result.
#[derive(Clone, Debug, Serialize)]
pub struct BenchResult {
    pub case: String,
    pub threads: usize,
    pub median_ms: f64,
    pub min_ms: f64,
    pub max_ms: f64,
    /// Billions of floating-point operations per second at the median time (0 when the
    /// case has no meaningful FLOP count).
    pub gflops: f64,
    /// Peak resident memory of the process so far, in MB (cases that report memory).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub peak_rss_mb: Option<f64>,
    /// For the settings of an alternating run ([`alternate`]): the median over rounds of
    /// this setting's time over the first setting's in the same round.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub paired: Option<f64>,
}

impl BenchResult {
    /// Print as one JSON line (`json == true`) or one human-readable line.
    pub fn print(&self, json: bool) {
        if json {
            println!(
                "{}",
                serde_json::to_string(self).expect("BenchResult serialises")
            );
        } else {
            let paired = self
                .paired
                .map(|p| format!("  paired {p:.4}"))
                .unwrap_or_default();
            println!(
                "{:<32} threads={:<2} median {:>9.3} ms  min {:>9.3} ms  max {:>9.3} ms  {:>8.2} GFLOP/s{paired}",
                self.case, self.threads, self.median_ms, self.min_ms, self.max_ms, self.gflops
            );
        }
    }
}

/// Time `f`: `warmup` untimed runs, then runs until both `min_iters` runs and
/// `min_seconds` have passed (capped at 10,000 runs). `flops` is the work of one run.
pub fn measure(
    case: &str,
    threads: usize,
    flops: f64,
    warmup: usize,
    min_iters: usize,
    min_seconds: f64,
    f: impl FnMut(),
) -> BenchResult {
    let times = run_times(warmup, min_iters, min_seconds, f);
    BenchResult::from_times(case, threads, flops, &times)
}

/// The timed runs of [`measure`], in ms, in the order they ran (at least one).
pub fn run_times(
    warmup: usize,
    min_iters: usize,
    min_seconds: f64,
    mut f: impl FnMut(),
) -> Vec<f64> {
    for _ in 0..warmup {
        f();
    }
    let mut times = Vec::new();
    let start = Instant::now();
    while times.len() < min_iters.max(1)
        || (start.elapsed().as_secs_f64() < min_seconds && times.len() < 10_000)
    {
        let t = Instant::now();
        f();
        times.push(t.elapsed().as_secs_f64() * 1e3);
    }
    times
}

impl BenchResult {
    /// The statistics of the run times `times_ms` (for cases that pool the runs of several
    /// rounds); all NaN for no runs.
    pub fn from_times(case: &str, threads: usize, flops: f64, times_ms: &[f64]) -> BenchResult {
        let mut times = times_ms.to_vec();
        let median_ms = median(&mut times);
        BenchResult {
            case: case.to_string(),
            threads,
            median_ms,
            min_ms: times.first().copied().unwrap_or(f64::NAN),
            max_ms: times.last().copied().unwrap_or(f64::NAN),
            gflops: if median_ms > 0.0 {
                flops / (median_ms * 1e-3) / 1e9
            } else {
                0.0
            },
            peak_rss_mb: None,
            paired: None,
        }
    }
}

/// The median of `v` (NaN for none), which it sorts.
pub fn median(v: &mut [f64]) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    let n = v.len();
    match n {
        0 => f64::NAN,
        _ if n % 2 == 1 => v[n / 2],
        _ => 0.5 * (v[n / 2 - 1] + v[n / 2]),
    }
}

/// Time `f` under several settings taking turns, for A/B comparisons on a noisy machine:
/// `settings` of them, setting `i` put in force by `apply(i)` before each run. Each setting
/// first runs twice untimed; then rounds run every setting once, in order and reversed
/// every other round (so neither side always runs first), until both `min_rounds` rounds
/// and `min_seconds` per setting have passed (capped at 10,000 rounds). Returns each
/// setting's times in ms, round by round.
pub fn alternate(
    settings: usize,
    min_rounds: usize,
    min_seconds: f64,
    mut apply: impl FnMut(usize),
    mut f: impl FnMut(),
) -> Vec<Vec<f64>> {
    let mut times = vec![Vec::new(); settings];
    if settings == 0 {
        return times;
    }
    for i in 0..settings {
        apply(i);
        f();
        f();
    }
    let start = Instant::now();
    let mut round = 0;
    while round < min_rounds.max(1)
        || (start.elapsed().as_secs_f64() < min_seconds * settings as f64 && round < 10_000)
    {
        for j in 0..settings {
            let i = if round % 2 == 0 { j } else { settings - 1 - j };
            apply(i);
            let t = Instant::now();
            f();
            times[i].push(t.elapsed().as_secs_f64() * 1e3);
        }
        round += 1;
    }
    times
}

/// For each setting of an [`alternate`] run, the median over rounds of its time over the
/// first setting's in the same round (1 for the first).
pub fn paired_medians(times: &[Vec<f64>]) -> Vec<f64> {
    let Some(base) = times.first() else {
        return Vec::new();
    };
    times
        .iter()
        .map(|t| {
            let mut r: Vec<f64> = t.iter().zip(base).map(|(a, b)| a / b).collect();
            median(&mut r)
        })
        .collect()
}

/// This process's current and peak resident set size in bytes (`VmRSS`, `VmHWM` of
/// `/proc/self/status`); `None` where that file does not exist (non-Linux).
pub fn rss_bytes() -> Option<(u64, u64)> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    let field = |name: &str| -> Option<u64> {
        let line = s.lines().find(|l| l.starts_with(name))?;
        let kb: u64 = line[name.len()..]
            .trim()
            .trim_end_matches("kB")
            .trim()
            .parse()
            .ok()?;
        Some(kb * 1024)
    };
    Some((field("VmRSS:")?, field("VmHWM:")?))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn measure_reports_ordered_stats_and_flops() {
        let mut runs = 0;
        let r = measure("spin", 1, 2e6, 1, 5, 0.0, || {
            runs += 1;
            std::hint::black_box((0..1000).sum::<u64>());
        });
        assert_eq!(runs, 6);
        assert!(r.min_ms <= r.median_ms && r.median_ms <= r.max_ms);
        assert!(r.gflops > 0.0);
        let line = serde_json::to_string(&r).unwrap();
        for key in ["case", "threads", "median_ms", "min_ms", "max_ms", "gflops"] {
            assert!(line.contains(key), "{line}");
        }
        assert!(!line.contains("paired"), "{line}");
    }

    /// Every setting runs once a round, the order reversing every other round; the paired
    /// ratios compare each setting with the first in the same round.
    #[test]
    fn alternate_takes_turns_and_pairs_by_round() {
        let mut order = Vec::new();
        let current = std::cell::Cell::new(usize::MAX);
        let times = alternate(3, 4, 0.0, |i| current.set(i), || order.push(current.get()));
        // Two warm-up runs each, then rounds 0 1 2 | 2 1 0 | 0 1 2 | 2 1 0.
        assert_eq!(&order[..6], &[0, 0, 1, 1, 2, 2]);
        assert_eq!(&order[6..], &[0, 1, 2, 2, 1, 0, 0, 1, 2, 2, 1, 0]);
        assert!(times.iter().all(|t| t.len() == 4));
        // Pairs by round: setting 1 takes twice the first's time in every round however
        // the rounds' times move; setting 2 is slower in one round of three.
        let t = vec![
            vec![10.0, 20.0, 15.0],
            vec![20.0, 40.0, 30.0],
            vec![10.0, 20.0, 30.0],
        ];
        assert_eq!(paired_medians(&t), vec![1.0, 2.0, 1.0]);
        assert!(paired_medians(&[]).is_empty());
        assert!(alternate(0, 3, 0.0, |_| {}, || {}).is_empty());
    }
}
