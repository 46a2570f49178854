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

/// Choose the memory policy for layers built from now on: with `low`, convolutions keep
/// one packed copy of their weights and no transformed forms (no Winograd), trading speed
/// for resident memory (for small boards). `None` reads `TWINCHANGE_LOW_MEMORY`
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
/// unpacked weights) stay resident after they are freed (12 MB for yolov5s). The CLI calls
/// this once at start; a library user decides for their own process. No-op elsewhere.
pub fn release_freed_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: mallopt only changes allocator parameters; called before other threads run.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, 128 * 1024);
        libc::mallopt(libc::M_TRIM_THRESHOLD, 1 << 20);
    }
}
