//! `twinchange bench gemm --m M --n N --k K [--family F] [--packed] [--json]`: SGEMM
//! `C = A * B` timed by the `twinchange::bench` convention (threads from `--threads`).

use twinchange::bench::measure;
use twinchange::nn::kernels::{self, Epilogue, Family, PackedA};
use twinchange::nn::rng::SplitMix64;
use twinchange::{Error, Result};

#[derive(clap::Args)]
pub struct BenchGemmArgs {
    /// Rows of A and C.
    #[arg(long, default_value_t = 1024)]
    pub m: usize,
    /// Columns of B and C.
    #[arg(long, default_value_t = 1024)]
    pub n: usize,
    /// Columns of A, rows of B.
    #[arg(long, default_value_t = 1024)]
    pub k: usize,
    /// Kernel family (scalar, avx2, avx512, neon, or emu512 / emuneon: AVX-512's or NEON's
    /// shapes emulated, for tests; default: the process's choice). `all` runs every family
    /// this CPU supports.
    #[arg(long)]
    pub family: Option<String>,
    /// Pack A once outside the timed loop (as the nn layers do with weights).
    #[arg(long)]
    pub packed: bool,
    /// Case name (default `sgemm_MxNxK`).
    #[arg(long)]
    pub name: Option<String>,
    /// Minimum seconds of timed runs.
    #[arg(long, default_value_t = 1.0)]
    pub seconds: f64,
    /// One JSON line per case.
    #[arg(long)]
    pub json: bool,
}

pub fn bench_gemm(args: BenchGemmArgs, threads: usize) -> Result<()> {
    let (m, n, k) = (args.m, args.n, args.k);
    if m == 0 || n == 0 || k == 0 {
        return Err(Error::invalid(
            "bench gemm: --m, --n and --k must be at least 1",
        ));
    }
    let elems = |r: usize, c: usize| {
        r.checked_mul(c)
            .filter(|&e| e <= 1 << 30)
            .ok_or_else(|| Error::invalid(format!("bench gemm: {r} x {c} matrix is too large")))
    };
    let (na, nb, nc) = (elems(m, k)?, elems(k, n)?, elems(m, n)?);
    let families: Vec<Family> = match args.family.as_deref() {
        None => vec![kernels::family()],
        Some("all") => kernels::available_families(),
        Some(s) => vec![kernels::select_as("--family", Some(s))?],
    };
    let mut rng = SplitMix64::new(42);
    let a: Vec<f32> = (0..na).map(|_| rng.uniform_range(-1.0, 1.0)).collect();
    let b: Vec<f32> = (0..nb).map(|_| rng.uniform_range(-1.0, 1.0)).collect();
    let mut c = vec![0.0f32; nc];
    let flops = 2.0 * m as f64 * n as f64 * k as f64;
    let ep = Epilogue::default();
    let base = args
        .name
        .clone()
        .unwrap_or_else(|| format!("sgemm_{m}x{n}x{k}"));
    for f in families {
        let case = if args.family.is_some() {
            format!("{base}/{f}")
        } else {
            base.clone()
        };
        let r = if args.packed {
            let pa = PackedA::new_for(f, m, k, &a, k)?;
            measure(&case, threads, flops, 2, 5, args.seconds, || {
                kernels::sgemm_packed(&pa, n, &b, n, &mut c, n, &ep)
            })
        } else {
            kernels::sgemm_with(f, m, n, k, &a, k, &b, n, &mut c, n, &ep)?;
            measure(&case, threads, flops, 2, 5, args.seconds, || {
                let _ = kernels::sgemm_with(f, m, n, k, &a, k, &b, n, &mut c, n, &ep);
            })
        };
        r.print(args.json);
    }
    Ok(())
}
