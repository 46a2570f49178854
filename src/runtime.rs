//! Process-wide runtime settings: the worker thread count and the memory policy.

use crate::{Error, Result};

/// Resolve the thread count: `--threads` if given, else `TWINCHANGE_THREADS`, else all
/// cores. Builds rayon's global pool once; later calls return the pool's size.
pub fn init_threads(requested: Option<usize>) -> Result<usize> {
    let n = match requested {
        Some(n) => n,
        None => match std::env::var("TWINCHANGE_THREADS") {
            Ok(s) if !s.trim().is_empty() => s.trim().parse::<usize>().map_err(|_| {
                Error::invalid(format!(
                    "TWINCHANGE_THREADS must be a positive integer, got {s:?}"
                ))
            })?,
            _ => std::thread::available_parallelism()
                .map(|n| n.get())
                .unwrap_or(1),
        },
    };
    if n == 0 {
        return Err(Error::invalid("thread count must be at least 1"));
    }
    // Choose the GEMM kernel family once (reports a bad TWINCHANGE_KERNEL).
    crate::nn::kernels::init()?;
    // Fails only if the global pool already exists; then report its real size.
    let _ = rayon::ThreadPoolBuilder::new()
        .num_threads(n)
        .build_global();
    Ok(rayon::current_num_threads())
}

static LOW_MEMORY: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);

/// Choose the memory policy (read by every layer call from now on): with `low`, small maps do not
/// use the tiles-as-rows Winograd forms, the only ones that keep transformed weights (1.8-4x
/// the layer's; F(4,3) with weights made per call instead, `im2col_t` on a 7x7 or 8x8
/// map), trading some speed for resident memory (for small boards). `None` reads `TWINCHANGE_LOW_MEMORY`
/// (`1`/`true`/`yes`). Returns the policy in force.
pub fn init_memory_policy(low: Option<bool>) -> Result<bool> {
    let low = match low {
        Some(l) => l,
        None => match std::env::var("TWINCHANGE_LOW_MEMORY") {
            Ok(s) => match s.trim().to_ascii_lowercase().as_str() {
                "" | "0" | "false" | "no" => false,
                "1" | "true" | "yes" => true,
                _ => {
                    return Err(Error::invalid(format!(
                        "TWINCHANGE_LOW_MEMORY must be 0/1 (or true/false), got {s:?}"
                    )));
                }
            },
            Err(_) => false,
        },
    };
    LOW_MEMORY.store(low, std::sync::atomic::Ordering::Relaxed);
    Ok(low)
}

/// Whether the low-memory policy is in force (see [`init_memory_policy`]).
pub fn low_memory() -> bool {
    LOW_MEMORY.load(std::sync::atomic::Ordering::Relaxed)
}

/// Make the C allocator return freed large buffers to the OS (glibc): buffers of 128 KiB
/// and more are always mapped on their own instead of from the heap, whose freed middle
/// glibc keeps. Without it, the transient buffers of loading a model (conversions, the
/// unpacked weights) stay resident after they are freed (12 MB for yolov5s), and a yolov5s
/// pass at 640 peaks 4.7 MB higher (73.6 MB against 68.9). The price is a fresh mapping,
/// faulted in and zeroed, for every such buffer: code that makes and drops the same buffers
/// again and again pays it each time (DMD window fits ran 1.5-3x slower under it, the 216
/// rendered views 1.3x), so the CLI calls this once at start only for the commands that
/// hold a model's long-lived buffers, and [`trim_freed_memory`] after loading a model where
/// it does not. A library user decides for their own process. No-op elsewhere.
pub fn release_freed_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: mallopt only changes allocator parameters; called before other threads run.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, 128 * 1024);
        libc::mallopt(libc::M_TRIM_THRESHOLD, 1 << 20);
    }
}

/// Buffers of at least this many bytes ask for transparent huge pages ([`advise_huge_pages`]).
const HUGE_PAGE_MIN_BYTES: usize = 4 << 20;

/// Ask the kernel to back the whole 2 MiB pages inside `bytes` bytes at `ptr` with
/// transparent huge pages (Linux `madvise(MADV_HUGEPAGE)`), for a large buffer that is about
/// to be written for the first time: the activation arena of a model and the pooled scratch
/// buffers (Winograd's V and M, packed B blocks). Their passes touch 4 KiB pages by the
/// thousand, more than the TLB holds. Only the aligned interior is advised, so no page
/// outside the buffer becomes resident; buffers under 4 MiB, other systems, and kernels
/// with huge pages off (`never`) are left as they are. Under `always` the kernel does this
/// by itself. `TWINCHANGE_HUGE_PAGES=0` turns it off (for measurements).
pub(crate) fn advise_huge_pages(ptr: *mut u8, bytes: usize) {
    #[cfg(target_os = "linux")]
    {
        static ON: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
        let on = *ON
            .get_or_init(|| !matches!(std::env::var("TWINCHANGE_HUGE_PAGES").as_deref(), Ok("0")));
        if !on || bytes < HUGE_PAGE_MIN_BYTES {
            return;
        }
        const HUGE: usize = 2 << 20;
        let start = (ptr as usize).next_multiple_of(HUGE);
        let end = (ptr as usize + bytes) / HUGE * HUGE;
        if end > start {
            // SAFETY: the range lies inside the caller's allocation; MADV_HUGEPAGE changes
            // only how its pages are backed, never their contents. A failure (no THP
            // support) leaves the pages as they were, so its result is not needed.
            unsafe {
                libc::madvise(start as *mut libc::c_void, end - start, libc::MADV_HUGEPAGE);
            }
        }
    }
    #[cfg(not(target_os = "linux"))]
    let _ = (ptr, bytes, HUGE_PAGE_MIN_BYTES);
}

/// `len` zeros in a new vector whose pages may be huge ([`advise_huge_pages`]): advised
/// before the zeros are written, so the first touch already faults in huge pages.
pub(crate) fn zeroed_vec<T: Copy + Default>(len: usize) -> Vec<T> {
    let mut v = Vec::with_capacity(len);
    advise_huge_pages(v.as_mut_ptr() as *mut u8, len * std::mem::size_of::<T>());
    v.resize(len, T::default());
    v
}

/// Return the C allocator's free memory to the OS now (glibc's `malloc_trim(0)`: the free top
/// of every arena and the whole free pages inside them), e.g. the transient buffers of loading
/// a model, under glibc's default policy (see [`release_freed_memory`]). No-op elsewhere.
pub fn trim_freed_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: malloc_trim only hands free pages back; it takes the arenas' locks itself.
    unsafe {
        libc::malloc_trim(0);
    }
}

/// Let a closed standard output end the process quietly, as it ends C tools
/// (`twinchange detect ... | head`): the default action for SIGPIPE, which Rust programs
/// start with ignored (every later `println!` would then panic on the broken pipe). The CLI
/// calls this once at start; a library never should. No-op off Unix.
pub fn default_sigpipe() {
    #[cfg(unix)]
    // SAFETY: setting a signal's disposition to its default; called before other threads run.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
}

/// How long a [`hot`] section's spinner waits without finding work before it returns.
const SPIN_IDLE_MAX: std::time::Duration = std::time::Duration::from_millis(1);

thread_local! {
    /// Inside a [`hot`] section on this thread (nested sections run directly).
    static HOT: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
}

/// Run `f` (a forward pass: many short parallel regions) on a worker of the pool while the
/// other workers stay awake for its whole duration, taking its parallel work as it comes
/// instead of going to sleep between regions.
///
/// Rayon's idle workers sleep after some 30 us without work, and waking one costs about as
/// much again: a 2 x 20 us `join` after a 50 us pause takes 46 us instead of 21.6
/// (`cargo bench --bench runtime`, 2 threads), and a YOLOv5 forward pass has a few hundred
/// such regions. Here every other
/// worker runs a spinner that executes pending pool work (`rayon::yield_now`) until `f`
/// returns; `f` itself runs inside the pool, so its regions are pushed to a local deque
/// rather than injected from outside. With one thread, or inside a section already, `f` runs
/// directly. The spinners burn CPU only while `f` runs. The section returns once every other
/// worker has picked up its spinner (which returns at once if `f` is done): a pool shared with
/// long unrelated jobs would hold the section until those workers are free.
pub fn hot<R: Send>(f: impl FnOnce() -> R + Send) -> R {
    use std::sync::atomic::{AtomicBool, Ordering};
    if rayon::current_num_threads() <= 1 || HOT.with(|h| h.get()) {
        return f();
    }
    /// Marks the section finished even if `f` panics (the spinners must stop).
    struct Done<'a>(&'a AtomicBool);
    impl Drop for Done<'_> {
        fn drop(&mut self) {
            self.0.store(true, Ordering::Release);
        }
    }
    let done = AtomicBool::new(false);
    let mut out = None;
    rayon::scope(|s| {
        let me = rayon::current_thread_index();
        let done = &done;
        // One broadcast job per worker: every worker but this one spins. (A spinner in this
        // worker's own deque could be popped by `f`'s joins and never return.)
        s.spawn_broadcast(move |_, ctx| {
            if Some(ctx.index()) == me {
                return;
            }
            let prev = HOT.with(|h| h.replace(true));
            // A worker can pick its spinner up while it waits inside a job it stole from
            // `f` (a nested join): `f` then waits for that job and the spinner for `f`. So a
            // spinner that has found no work for SPIN_IDLE_MAX returns, and its worker goes on
            // (and sleeps the usual way): such a stall is bounded, and a normal pass, whose
            // gaps between parallel regions are far shorter, keeps its spinners.
            let mut idle_since: Option<std::time::Instant> = None;
            while !done.load(Ordering::Acquire) {
                match rayon::yield_now() {
                    Some(rayon::Yield::Executed) => idle_since = None,
                    _ => {
                        let t0 = *idle_since.get_or_insert_with(std::time::Instant::now);
                        if t0.elapsed() >= SPIN_IDLE_MAX {
                            break;
                        }
                        std::hint::spin_loop();
                    }
                }
            }
            HOT.with(|h| h.set(prev));
        });
        let _done = Done(done);
        HOT.with(|h| h.set(true));
        out = Some(f());
        HOT.with(|h| h.set(false));
    });
    out.expect("the section ran")
}

#[cfg(test)]
mod hot_tests {
    use super::hot;
    use rayon::prelude::*;

    fn pool(n: usize) -> rayon::ThreadPool {
        rayon::ThreadPoolBuilder::new()
            .num_threads(n)
            .build()
            .unwrap()
    }

    /// Results come back; parallel work inside runs (and is correct); sections nest; a
    /// panic inside propagates instead of leaving the spinners running.
    #[test]
    fn hot_sections_run_nest_and_propagate_panics() {
        for n in [1, 2, 3] {
            pool(n).install(|| {
                let v: Vec<u64> = (0..10_000u64).collect();
                let s = hot(|| {
                    let a: u64 = v.par_iter().sum();
                    let b = hot(|| v.par_iter().map(|x| x * 2).sum::<u64>());
                    a + b
                });
                assert_eq!(s, 3 * 9_999 * 10_000 / 2);
                let r = std::panic::catch_unwind(|| hot(|| -> u32 { panic!("inside") }));
                assert!(r.is_err());
                // The pool still works after the panic.
                assert_eq!(hot(|| (0..100u32).into_par_iter().sum::<u32>()), 4950);
            });
        }
    }

    /// Many short sections of nested parallel work (joins inside stolen jobs, where a
    /// worker may pick its spinner up): every one finishes with the right result. A smoke
    /// test: the pick-up that once hung a section for good (a `bench pose` run, seen once
    /// in some ten thousand passes; the stacks showed the spinner on top of a job stolen
    /// from the section) is too rare to force here; `SPIN_IDLE_MAX` bounds it.
    #[test]
    fn hot_sections_with_nested_joins_finish() {
        let p = pool(2);
        // Entered from outside the pool each time, as the CLI does (either worker may run
        // the section, the other may still be awake from the last one).
        for i in 0..3000u64 {
            p.install(|| {
                let s = hot(|| {
                    (0..64u64)
                        .into_par_iter()
                        .map(|j| {
                            let (a, b) = rayon::join(
                                || (0..(i % 7) * 50 + j).sum::<u64>(),
                                || (0..j).into_par_iter().sum::<u64>(),
                            );
                            a + b
                        })
                        .sum::<u64>()
                });
                let want: u64 = (0..64u64)
                    .map(|j| (0..(i % 7) * 50 + j).sum::<u64>() + (0..j).sum::<u64>())
                    .sum();
                assert_eq!(s, want);
            });
        }
    }
}

#[cfg(test)]
mod memory_tests {
    use super::zeroed_vec;

    #[test]
    fn zeroed_vecs_are_zeros_of_their_length() {
        for len in [0usize, 1, 1000, (4 << 20) / 4 + 3, (9 << 20) / 4] {
            let v: Vec<f32> = zeroed_vec(len);
            assert_eq!(v.len(), len);
            assert!(
                v.iter().all(|&x| x.to_bits() == 0),
                "len {len}: not all zeros"
            );
        }
    }

    /// The advice itself, as the kernel records it: the mapping holding a large buffer's
    /// aligned middle carries `hg` (MADV_HUGEPAGE) in its `VmFlags`, whether or not huge
    /// pages could be found for it just then. (Not the converse for small buffers: one may
    /// reuse heap memory that an earlier large buffer advised.)
    #[cfg(target_os = "linux")]
    #[test]
    fn large_buffers_ask_for_huge_pages() {
        let mode = std::fs::read_to_string("/sys/kernel/mm/transparent_hugepage/enabled")
            .unwrap_or_default();
        if mode.is_empty() || std::env::var("TWINCHANGE_HUGE_PAGES").as_deref() == Ok("0") {
            eprintln!("runtime: no transparent huge pages here ({mode:?}), skipped");
            return;
        }
        // The VmFlags of the mapping that holds address `a`.
        let flags_at = |a: usize| -> String {
            let smaps = std::fs::read_to_string("/proc/self/smaps").expect("/proc/self/smaps");
            let mut inside = false;
            for line in smaps.lines() {
                if let Some((range, _)) = line.split_once(' ')
                    && let Some((lo, hi)) = range.split_once('-')
                    && let (Ok(lo), Ok(hi)) =
                        (usize::from_str_radix(lo, 16), usize::from_str_radix(hi, 16))
                {
                    inside = (lo..hi).contains(&a);
                } else if inside && let Some(f) = line.strip_prefix("VmFlags:") {
                    return f.to_string();
                }
            }
            panic!("no mapping holds {a:#x}")
        };
        let big: Vec<f32> = zeroed_vec((16 << 20) / 4);
        let mid = (big.as_ptr() as usize + (8 << 20)) / (2 << 20) * (2 << 20);
        let f = flags_at(mid);
        assert!(
            f.split_whitespace().any(|x| x == "hg"),
            "16 MiB buffer: VmFlags{f}"
        );
    }
}
