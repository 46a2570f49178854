//! Every family this machine supports against `sgemm_reference`, on shapes generated from
//! the family's own tile and block sizes.
//!
//! Tolerance: `|C - C_ref| <= 2e-5 * (S + 1)` with
//! `S = sum_p |A[i,p]| |B[p,j]| + |bias[i]| + |residual[i,j]|`: f32 accumulation in a different order (blocked, FMA) plus the
//! vectorised exp (~2 ulp) of SiLU / sigmoid / tanh.

use super::*;
use crate::nn::rng::SplitMix64;

const TOL: f32 = 2e-5;
/// Sentinel in C's padding columns: must survive every product.
const PAD: f32 = 7777.0;

fn rand_vec(rng: &mut SplitMix64, len: usize) -> Vec<f32> {
    (0..len).map(|_| rng.uniform_range(-1.0, 1.0)).collect()
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Path {
    Plain,
    Packed,
    Source,
    /// B read in place through row offsets ([`RowsB`]), split into output rows.
    Rows,
    /// As `Rows`, A handed over as raw panels on one thread ([`sgemm_panels_rows_serial`]).
    RawPanels,
}

const PATHS: [Path; 5] = [
    Path::Plain,
    Path::Packed,
    Path::Source,
    Path::Rows,
    Path::RawPanels,
];

/// `B` (`k x n` at `ldb`) re-laid out for [`sgemm_packed_rows`]: `n = rows * cols` with
/// `rows` the largest divisor of `n` up to 4, each B row at its own (misaligned) offset and
/// a gap after each output row.
fn rows_layout(
    b: &[f32],
    k: usize,
    n: usize,
    ldb: usize,
) -> (Vec<f32>, Vec<usize>, usize, usize, usize) {
    let rows = (1..=4).rev().find(|&r| n.is_multiple_of(r)).unwrap_or(1);
    let cols = n / rows;
    let rs = cols + 5;
    let offs: Vec<usize> = (0..k).map(|p| p * rows * rs + 5 * rs + p % 5).collect();
    let len = offs.last().map_or(0, |o| o + rows * rs);
    let mut data = vec![f32::NAN; len];
    for p in 0..k {
        for y in 0..rows {
            for x in 0..cols {
                data[offs[p] + y * rs + x] = b[p * ldb + y * cols + x];
            }
        }
    }
    (data, offs, rows, cols, rs)
}

#[derive(Clone, Copy, Debug)]
struct EpCase {
    bias: bool,
    act: Act,
    residual: bool,
    after: bool,
}

const EPS: [EpCase; 9] = [
    EpCase {
        bias: false,
        act: Act::None,
        residual: false,
        after: false,
    },
    EpCase {
        bias: true,
        act: Act::Relu,
        residual: false,
        after: false,
    },
    EpCase {
        bias: true,
        act: Act::Silu,
        residual: false,
        after: false,
    },
    EpCase {
        bias: true,
        act: Act::Relu,
        residual: true,
        after: false,
    },
    EpCase {
        bias: true,
        act: Act::Silu,
        residual: true,
        after: true,
    },
    EpCase {
        bias: false,
        act: Act::LeakyRelu(0.1),
        residual: false,
        after: false,
    },
    EpCase {
        bias: true,
        act: Act::Sigmoid,
        residual: false,
        after: false,
    },
    EpCase {
        bias: false,
        act: Act::Tanh,
        residual: true,
        after: false,
    },
    EpCase {
        bias: true,
        act: Act::Hardswish,
        residual: true,
        after: true,
    },
];

/// One product on `family` through `path`, checked against the reference; returns C.
#[allow(clippy::too_many_arguments)]
fn check(
    family: Family,
    path: Path,
    m: usize,
    n: usize,
    k: usize,
    e: EpCase,
    seed: u64,
) -> Vec<f32> {
    let mut rng = SplitMix64::new(seed);
    let (lda, ldb, ldc, ldr) = (k + 3, n + 5, n + 2, n + 7);
    let a = rand_vec(&mut rng, m * lda);
    let b = rand_vec(&mut rng, k * ldb);
    let bias = rand_vec(&mut rng, m);
    let res = rand_vec(&mut rng, m * ldr);
    let ep = Epilogue {
        bias: e.bias.then_some(&bias[..]),
        col_bias: None,
        act: e.act,
        residual: e.residual.then_some((&res[..], ldr)),
        residual_after_act: e.after,
    };
    let mut want = vec![PAD; m * ldc];
    sgemm_reference(m, n, k, &a, lda, &b, ldb, &mut want, ldc, &ep);
    let mut got = vec![PAD; m * ldc];
    match path {
        Path::Plain => sgemm_with(family, m, n, k, &a, lda, &b, ldb, &mut got, ldc, &ep).unwrap(),
        Path::Packed => {
            let pa = PackedA::new_for(family, m, k, &a, lda).unwrap();
            assert_eq!((pa.m(), pa.k(), pa.family()), (m, k, family));
            sgemm_packed(&pa, n, &b, ldb, &mut got, ldc, &ep);
        }
        Path::Source => {
            let pa = PackedA::new_for(family, m, k, &a, lda).unwrap();
            let src = MatSource { b: &b, k, n, ldb };
            sgemm_packed_src(&pa, &src, &mut got, ldc, &ep);
        }
        Path::Rows | Path::RawPanels => {
            let pa = PackedA::new_for(family, m, k, &a, lda).unwrap();
            // NaN in the gaps: a read outside the rows would poison C.
            let (data, offs, rows, cols, row_stride) = rows_layout(&b, k, n, ldb);
            let rb = RowsB {
                data: &data,
                offs: &offs,
                rows,
                cols,
                row_stride,
            };
            if path == Path::Rows {
                sgemm_packed_rows(&pa, &rb, &mut got, ldc, &ep);
            } else {
                // Exactly the panels, no slack: nothing past them may be read.
                let (mr, _) = family.tile();
                let panels = &pa.data()[..m.div_ceil(mr) * mr * k];
                if seed.is_multiple_of(2) {
                    sgemm_panels_rows(family, panels, m, k, &rb, &mut got, ldc, &ep);
                } else {
                    // SAFETY: `got` holds the m x n product at ldc and is borrowed mutably.
                    unsafe {
                        sgemm_panels_rows_serial(
                            family,
                            panels,
                            m,
                            k,
                            &rb,
                            got.as_mut_ptr(),
                            ldc,
                            &ep,
                        )
                    };
                }
            }
        }
    }
    for i in 0..m {
        for j in 0..ldc {
            let (g, w) = (got[i * ldc + j], want[i * ldc + j]);
            if j >= n {
                assert_eq!(
                    g, PAD,
                    "{family} {path:?} m={m} n={n} k={k}: padding C[{i},{j}] overwritten"
                );
                continue;
            }
            let mut s: f32 = (0..k)
                .map(|p| (a[i * lda + p] * b[p * ldb + j]).abs())
                .sum();
            if e.bias {
                s += bias[i].abs();
            }
            if e.residual {
                s += res[i * ldr + j].abs();
            }
            assert!(
                (g - w).abs() <= TOL * (s + 1.0),
                "{family} {path:?} m={m} n={n} k={k} {e:?}: C[{i},{j}] = {g}, reference {w} (S = {s})"
            );
        }
    }
    got
}

/// An emulated family computes what its real twin computes, bit for bit, where both run:
/// the same tile, blocks, order of products and activation arithmetic (NEON's under qemu in
/// the aarch64 CI, AVX-512's on machines with it). So the whole suite run with the emulated
/// family (`.ci/run`) stands for a run on the real one, less its intrinsics.
#[test]
fn emulated_families_equal_their_twins() {
    for (real, emu) in [
        (Family::Avx512, Family::Emu512),
        (Family::Neon, Family::EmuNeon),
    ] {
        if !(real.is_supported() && emu.is_supported()) {
            eprintln!("kernels: {emu} against {real}: skipped, no {real} here");
            continue;
        }
        let mut seed = 900;
        for &(m, n, k) in &[(1, 1, 1), (9, 50, 7), (17, 97, 300), (70, 33, 520)] {
            for path in PATHS {
                for e in EPS {
                    seed += 1;
                    let r = check(real, path, m, n, k, e, seed);
                    let g = check(emu, path, m, n, k, e, seed);
                    let same = r.iter().zip(&g).all(|(x, y)| x.to_bits() == y.to_bits());
                    assert!(
                        same,
                        "{emu} vs {real} {path:?} m={m} n={n} k={k} {e:?}: differ"
                    );
                }
            }
        }
        eprintln!("kernels: {emu} equals {real} bit for bit");
    }
}

/// `{1, t-1, t, t+1, 3t+1}` without duplicates or zeros.
fn around(t: usize) -> Vec<usize> {
    let mut v = vec![1, t.saturating_sub(1), t, t + 1, 3 * t + 1];
    v.retain(|&x| x > 0);
    v.sort_unstable();
    v.dedup();
    v
}

fn families() -> Vec<Family> {
    let fams = available_families();
    #[cfg(target_arch = "x86_64")]
    {
        // Never skip a family the CPU has.
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
        {
            assert!(fams.contains(&Family::Avx2));
        }
        if std::arch::is_x86_feature_detected!("avx512f") {
            assert!(fams.contains(&Family::Avx512));
        }
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
        {
            assert!(fams.contains(&Family::Emu512) && fams.contains(&Family::EmuNeon));
        }
    }
    #[cfg(target_arch = "aarch64")]
    assert!(
        [Family::Neon, Family::Emu512, Family::EmuNeon]
            .iter()
            .all(|f| fams.contains(f))
    );
    assert!(fams.contains(&Family::Scalar));
    fams
}

fn pool(threads: usize) -> rayon::ThreadPool {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap()
}

#[test]
fn tile_edges_every_family() {
    for f in families() {
        let (mr, nr) = f.tile();
        let mut seed = 1;
        let mut count = 0;
        pool(1).install(|| {
            for &m in &around(mr) {
                for &n in &around(nr) {
                    for &k in &[1, 2, 7, 17] {
                        let e = EPS[(seed as usize) % EPS.len()];
                        let path = PATHS[(seed as usize / 3) % PATHS.len()];
                        check(f, path, m, n, k, e, seed);
                        seed += 1;
                        count += 1;
                    }
                }
            }
        });
        println!("kernels: {f} (tile {mr}x{nr}): {count} tile-edge products passed");
    }
}

/// Every row count of the last A panel (`1 ..= MR`, after one full panel) through every
/// path: the microkernels compute `MR`, 4 or 2 rows by that count (`simd::seq_rows`).
#[test]
fn every_row_count_every_path() {
    for f in families() {
        let (mr, nr) = f.tile();
        pool(1).install(|| {
            for m in 1..=2 * mr {
                for (pi, &path) in PATHS.iter().enumerate() {
                    let seed = (m * PATHS.len() + pi) as u64;
                    let e = EPS[seed as usize % EPS.len()];
                    check(f, path, m, nr + 3, 9, e, 3000 + seed);
                }
            }
        });
    }
}

#[test]
fn every_epilogue_every_path() {
    for f in families() {
        let (mr, nr) = f.tile();
        for (s, &e) in EPS.iter().enumerate() {
            for path in PATHS {
                check(f, path, 2 * mr + 3, 2 * nr + 5, 33, e, 100 + s as u64);
                // Small n: the GEMV-like paths.
                for n in 1..=5 {
                    check(f, path, 3 * mr + 1, n, 29, e, 200 + s as u64);
                }
            }
        }
        println!("kernels: {f}: all epilogues on plain, packed and implicit-B paths passed");
    }
}

/// Sizes above the cache blocks, so every loop runs more than once.
fn large(f: Family) -> (usize, usize, usize) {
    let (kc, mc, nc) = f.blocks();
    // Under qemu (aarch64 CI) keep the products small enough to emulate quickly.
    let quick =
        cfg!(target_arch = "aarch64") || std::env::var_os("TWINCHANGE_QUICK_TESTS").is_some();
    if quick && f == Family::Scalar {
        (mc + 3, 2 * f.tile().1 + 1, kc + 5)
    } else {
        (mc + f.tile().0 + 3, nc + f.tile().1 + 1, kc + 5)
    }
}

/// Columns of one packed B block when `k` fits one K block ([`super::gemm::single_k_nc`]).
fn single_k_cols(f: Family, k: usize) -> usize {
    let (kc, _, nc) = f.blocks();
    assert!(
        k <= kc,
        "single_k_cols: {k} is more than one K block ({kc})"
    );
    super::gemm::single_k_nc(nc, k, f.tile().1)
}

/// Rows of A in one A block of the in-place-B path ([`super::gemm::run_rows`]) for depth `k`.
fn rows_a_block(f: Family, k: usize) -> usize {
    let kc = super::gemm::even_kc(k, f.blocks().0);
    let mr = f.tile().0;
    (crate::tuning::GEMM_ROWS_A_BLOCK_BYTES.get() / (mr * kc.min(k) * 4)).max(1) * mr
}

#[test]
fn even_k_blocks() {
    for kc_max in [1, 7, 256] {
        for k in 1..1200 {
            let kc = super::gemm::even_kc(k, kc_max);
            let blocks = k.div_ceil(kc);
            // As few blocks as blocks of kc_max need, none longer, the last the shortest
            // by less than one per block.
            assert!(
                kc <= kc_max && blocks == k.div_ceil(kc_max),
                "k {k} kc_max {kc_max}"
            );
            assert!(
                k - (blocks - 1) * kc + blocks > kc,
                "k {k} kc_max {kc_max}: uneven"
            );
        }
    }
    assert_eq!(super::gemm::even_kc(288, 256), 144);
    assert_eq!(super::gemm::even_kc(2304, 256), 256);
}

#[test]
fn blocks_and_threads_every_family() {
    for f in families() {
        let (mr, nr) = f.tile();
        let (lm, ln, lk) = large(f);
        let cases = [
            (lm, 3 * nr + 1, lk, 0),         // m and k beyond MC and KC
            (mr + 1, ln, lk, 4),             // n beyond NC, k beyond KC
            (lm, 2 * nr + 3, 2 * lk + 1, 3), // three K blocks, residual before act
            (3 * mr + 1, 4 * nr, 3, 2),      // short K
            (lm, 3, lk, 4),                  // GEMV-like
            // A beyond the A block of the in-place-B path (blocks of panels per K block)
            (rows_a_block(f, lk) + mr + 3, 2 * nr + 3, lk, 1),
            // One K block (a 1x1 conv's): n beyond the narrower B blocks of that case,
            // the last one partial
            (2 * mr + 1, 2 * single_k_cols(f, 200) + nr + 3, 200, 2),
        ];
        for threads in [1, 3] {
            pool(threads).install(|| {
                for (s, &(m, n, k, e)) in cases.iter().enumerate() {
                    for path in PATHS {
                        check(f, path, m, n, k, EPS[e], 1000 + s as u64);
                    }
                }
            });
        }
        println!("kernels: {f}: products beyond KC/MC/NC passed on 1 and 3 threads");
    }
}

#[test]
fn zero_sizes() {
    for f in families() {
        for path in PATHS {
            check(f, path, 5, 7, 0, EPS[4], 7); // k = 0: C = ep(0)
            check(f, path, 0, 7, 3, EPS[1], 7);
            check(f, path, 5, 0, 3, EPS[1], 7);
        }
    }
}

/// A B row offset past the end of B is refused before any kernel reads it, wherever the
/// largest offset sits (first, middle, last), for every family.
#[test]
fn rows_b_offsets_past_b_are_refused() {
    let (m, k, cols) = (3, 5, 7);
    let a = vec![1.0f32; m * k];
    let data = vec![1.0f32; 64];
    for f in families() {
        let pa = PackedA::new_for(f, m, k, &a, k).unwrap();
        // The product with B's rows at `offs`, or the panic's message.
        let product = |offs: &[usize]| {
            let rb = RowsB {
                data: &data,
                offs,
                rows: 1,
                cols,
                row_stride: cols,
            };
            let mut c = vec![0.0f32; m * cols];
            std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                sgemm_packed_rows(&pa, &rb, &mut c, cols, &Epilogue::default())
            }))
            .map(|()| c)
            .map_err(|e| e.downcast_ref::<String>().cloned().unwrap_or_default())
        };
        for far_at in [0, 2, k - 1] {
            let mut offs: Vec<usize> = (0..k).map(|p| p * cols).collect();
            offs[far_at] = data.len() - cols + 1;
            let msg = product(&offs).expect_err("an offset past B must panic");
            assert!(msg.contains("reaches"), "{f:?}, far at {far_at}: {msg}");
            // In range, the same call runs: every row sums to k ones.
            offs[far_at] = data.len() - cols;
            let c = product(&offs).expect("offsets inside B");
            assert!(c.iter().all(|&x| x == k as f32), "{f:?}: {c:?}");
        }
    }
}

#[test]
fn default_entry_points_match_reference() {
    let (m, n, k) = (37, 45, 61);
    let mut rng = SplitMix64::new(5);
    let a = rand_vec(&mut rng, m * k);
    let b = rand_vec(&mut rng, k * n);
    let ep = Epilogue::default();
    let mut want = vec![0.0; m * n];
    sgemm_reference(m, n, k, &a, k, &b, n, &mut want, n, &ep);
    let mut got = vec![0.0; m * n];
    sgemm(m, n, k, &a, k, &b, n, &mut got, n, &ep);
    let pa = PackedA::new(m, k, &a, k);
    assert_eq!(pa.family(), family());
    let mut got2 = vec![0.0; m * n];
    sgemm_packed(&pa, n, &b, n, &mut got2, n, &ep);
    for i in 0..m * n {
        assert!((got[i] - want[i]).abs() <= TOL * (k as f32 + 1.0));
        assert!((got2[i] - want[i]).abs() <= TOL * (k as f32 + 1.0));
    }
}

#[test]
fn kernel_env_parsing() {
    assert_eq!(Family::parse("scalar").unwrap(), Family::Scalar);
    assert_eq!(Family::parse(" AVX512 ").unwrap(), Family::Avx512);
    assert_eq!("neon".parse::<Family>().unwrap(), Family::Neon);
    let e = Family::parse("sse9").unwrap_err();
    assert!(matches!(e, Error::InvalidInput(_)), "{e}");
    assert!(
        e.to_string().contains("sse9") && e.to_string().contains("avx512"),
        "{e}"
    );
    let e = select(Some("sse9")).unwrap_err();
    assert!(
        e.to_string().contains("TWINCHANGE_KERNEL") && e.to_string().contains("sse9"),
        "{e}"
    );
    let e = select_as("--family", Some("sse9")).unwrap_err();
    assert!(e.to_string().contains("--family"), "{e}");
    assert_eq!(select(None).unwrap(), best_family());
    assert_eq!(select(Some("  ")).unwrap(), best_family());
    // The emulated families run only when asked for.
    assert!(!best_family().is_emulated());
    assert_eq!(Family::parse("EMU512").unwrap(), Family::Emu512);
    assert_eq!(Family::parse("emuneon").unwrap(), Family::EmuNeon);
    #[cfg(target_arch = "x86_64")]
    assert_eq!(Family::Emu512.tile(), Family::Avx512.tile());
    #[cfg(target_arch = "aarch64")]
    assert_eq!(Family::EmuNeon.tile(), Family::Neon.tile());
    assert_eq!(select(Some("scalar")).unwrap(), Family::Scalar);
    for f in Family::ALL {
        match select(Some(f.name())) {
            Ok(g) => {
                assert_eq!(g, f);
                assert!(f.is_supported());
            }
            Err(e) => {
                assert!(!f.is_supported());
                assert!(matches!(e, Error::Unsupported(_)), "{e}");
                assert!(e.to_string().contains(f.name()), "{e}");
                assert!(
                    sgemm_with(
                        f,
                        1,
                        1,
                        1,
                        &[1.0],
                        1,
                        &[1.0],
                        1,
                        &mut [0.0],
                        1,
                        &Epilogue::default()
                    )
                    .is_err()
                );
                assert!(PackedA::new_for(f, 1, 1, &[1.0], 1).is_err());
            }
        }
    }
    #[cfg(target_arch = "x86_64")]
    assert!(select(Some("neon")).is_err());
    #[cfg(target_arch = "aarch64")]
    assert!(select(Some("avx2")).is_err());
    // The process-wide choice is one of the available families (or an error for a bad env).
    match init() {
        Ok(f) => assert!(available_families().contains(&f)),
        Err(_) => assert!(std::env::var("TWINCHANGE_KERNEL").is_ok()),
    }
}

#[test]
fn vector_activations_match_scalar() {
    // Wide argument range through the fused store, incl. saturation of exp.
    let xs: Vec<f32> = (-400..=400).map(|i| i as f32 * 0.25).collect();
    let n = xs.len();
    for f in families() {
        for act in [
            Act::Silu,
            Act::Sigmoid,
            Act::Tanh,
            Act::LeakyRelu(0.2),
            Act::Relu,
            Act::Hardswish,
        ] {
            let ep = Epilogue {
                act,
                ..Default::default()
            };
            let mut got = vec![0.0; n];
            // 1 x n product with A = [1]: C = act(B).
            sgemm_with(f, 1, n, 1, &[1.0], 1, &xs, n, &mut got, n, &ep).unwrap();
            for (x, g) in xs.iter().zip(&got) {
                let w = act.apply(*x);
                assert!(
                    (g - w).abs() <= 2e-6 * (1.0 + w.abs()),
                    "{f} {act:?}({x}) = {g}, want {w}"
                );
            }
            // 24 rows with A = [1; 24] (whole register tiles, whose store takes its own
            // path per activation), with and without a per-row bias: C[i] = act(B + b[i]).
            let m = 24;
            let bias: Vec<f32> = (0..m).map(|i| i as f32 * 0.375 - 4.0).collect();
            for with_bias in [false, true] {
                let ep = Epilogue {
                    act,
                    bias: with_bias.then_some(&bias[..]),
                    ..Default::default()
                };
                let mut got = vec![0.0; m * n];
                sgemm_with(f, m, n, 1, &vec![1.0; m], 1, &xs, n, &mut got, n, &ep).unwrap();
                for (i, row) in got.chunks_exact(n).enumerate() {
                    let b = if with_bias { bias[i] } else { 0.0 };
                    for (x, g) in xs.iter().zip(row) {
                        let w = act.apply(*x + b);
                        assert!(
                            (g - w).abs() <= 2e-6 * (1.0 + w.abs()),
                            "{f} {act:?}({x} + {b}), row {i} = {g}, want {w}"
                        );
                    }
                }
            }
        }
    }
}

#[test]
fn epilogue_row_every_family() {
    let mut rng = SplitMix64::new(77);
    let (m, ld) = (3, 70);
    let src = rand_vec(&mut rng, 70);
    let bias = rand_vec(&mut rng, m);
    let res = rand_vec(&mut rng, m * ld);
    for f in families() {
        let kern = dispatch::kernels(f).unwrap();
        for (s, e) in EPS.iter().enumerate() {
            let ep = Epilogue {
                bias: e.bias.then_some(&bias[..]),
                col_bias: None,
                act: e.act,
                residual: e.residual.then_some((&res[..], ld)),
                residual_after_act: e.after,
            };
            // Every run length up to a few vectors, at an odd start column.
            for n in 0..=(3 * f.lanes() + 1).min(60) {
                let (i, j0) = (s % m, 7);
                let mut got = vec![PAD; n + 1];
                epilogue_row_kern(kern, &mut got[..n], &src[..n], i, j0, &ep);
                assert_eq!(got[n], PAD, "{f}: wrote past the run");
                for (j, g) in got[..n].iter().enumerate() {
                    let w = ep.apply(i, j0 + j, src[j]);
                    assert!(
                        (g - w).abs() <= 2e-6 * (1.0 + w.abs()),
                        "{f} {e:?} n={n} col {j}: {g} vs {w}"
                    );
                }
            }
        }
    }
}

#[test]
fn packed_a_unpacks_to_its_source() {
    let mut rng = SplitMix64::new(5);
    for f in families() {
        for &(m, k) in &[(1, 1), (7, 3), (17, 33), (8, 0)] {
            let a = rand_vec(&mut rng, m * k);
            let pa = PackedA::new_for(f, m, k, &a, k.max(1)).unwrap();
            assert_eq!(pa.unpack(), a, "{f} {m}x{k}");
        }
    }
}

#[test]
fn transposed_a_packed_b_every_family() {
    for f in families() {
        let (mr, nr) = f.tile();
        let (kc, _, _) = f.blocks();
        let mut seed = 900;
        for threads in [1, 3] {
            pool(threads).install(|| {
                for &m in &around(mr) {
                    for &n in &around(nr) {
                        for &k in &[1, 5, kc + 3] {
                            seed += 1;
                            let mut rng = SplitMix64::new(seed);
                            let ldat = m + 3;
                            let at = rand_vec(&mut rng, k * ldat);
                            let w = rand_vec(&mut rng, n * (k + 1));
                            // A[i][p] = at[p][i]; B[p][j] = w[j][p].
                            let a: Vec<f32> =
                                (0..m * k).map(|x| at[(x % k) * ldat + x / k]).collect();
                            let b: Vec<f32> =
                                (0..k * n).map(|x| w[(x % n) * (k + 1) + x / n]).collect();
                            let ldc = n + 2;
                            let cb = rand_vec(&mut rng, n);
                            // Plain store, and a column bias with sigmoid through the
                            // gathered / pre-packed A entries.
                            let with_ep = seed % 2 == 0;
                            let ep = if with_ep {
                                Epilogue {
                                    col_bias: Some(&cb),
                                    act: Act::Sigmoid,
                                    ..Default::default()
                                }
                            } else {
                                Epilogue::default()
                            };
                            let mut want = vec![PAD; m * ldc];
                            sgemm_reference(m, n, k, &a, k, &b, n, &mut want, ldc, &ep);
                            let pb = PackedB::from_transposed_for(f, n, k, &w, k + 1);
                            let mut got = vec![PAD; m * ldc];
                            let rows: Vec<usize> = (0..m).collect();
                            let cols: Vec<usize> = (0..k).map(|p| p * ldat).collect();
                            let ga = GatherA {
                                data: &at,
                                row_offs: &rows,
                                col_offs: &cols,
                            };
                            // Pre-packed A (the process's family), A panels written by
                            // their producer (rows past m hold values that must be ignored),
                            // and per-call gathering.
                            match seed % 4 {
                                0 if f == family() => {
                                    let pa = PackedA::from_gather(&ga);
                                    sgemm_packed_a_b(&pa, &pb, &mut got, ldc, &ep);
                                }
                                1 => {
                                    let mr = f.tile().0;
                                    let mut apk = vec![7.0f32; m.div_ceil(mr) * mr * k];
                                    for i in 0..m {
                                        for p in 0..k {
                                            apk[((i / mr) * k + p) * mr + i % mr] = a[i * k + p];
                                        }
                                    }
                                    sgemm_panels_packed_b_serial(&apk, m, &pb, &mut got, ldc, &ep);
                                }
                                2 => {
                                    // One packing for two products (a Detect head's anchors):
                                    // the second must equal the first.
                                    let mut again = vec![PAD; m * ldc];
                                    let mut products = [
                                        GatherProduct {
                                            b: &pb,
                                            c: &mut got,
                                            ldc,
                                            ep: &ep,
                                        },
                                        GatherProduct {
                                            b: &pb,
                                            c: &mut again,
                                            ldc,
                                            ep: &ep,
                                        },
                                    ];
                                    sgemm_gather_a_packed_bs_serial(&ga, &mut products);
                                    assert_eq!(got, again, "{f}: second product differs");
                                }
                                _ => sgemm_gather_a_packed_b(&ga, &pb, &mut got, ldc, &ep),
                            }
                            for i in 0..m {
                                for j in 0..ldc {
                                    let (g, wv) = (got[i * ldc + j], want[i * ldc + j]);
                                    if j >= n {
                                        assert_eq!(g, PAD, "{f}: padding overwritten");
                                        continue;
                                    }
                                    let s: f32 = (0..k)
                                        .map(|p| (a[i * k + p] * b[p * n + j]).abs())
                                        .sum::<f32>()
                                        + cb[j].abs();
                                    assert!(
                                        (g - wv).abs() <= TOL * (s + 1.0),
                                        "{f} m={m} n={n} k={k}: C[{i},{j}] {g} vs {wv}"
                                    );
                                }
                            }
                        }
                    }
                }
            });
        }
        println!("kernels: {f}: transposed-A x packed-B products passed");
    }
}

#[test]
fn interleave4_every_family() {
    let mut rng = SplitMix64::new(92);
    let src: Vec<Vec<f32>> = (0..4).map(|_| rand_vec(&mut rng, 71)).collect();
    for f in families() {
        let kern = dispatch::kernels(f).unwrap();
        // Every group count up to several vector steps (tails included), into a row with
        // a guard float after it; then back through the family's de-interleave.
        for n in 0..=70 {
            let mut row = vec![PAD; 4 * n + 1];
            let s = [
                src[0].as_ptr(),
                src[1].as_ptr(),
                src[2].as_ptr(),
                src[3].as_ptr(),
            ];
            // SAFETY: each source holds 71 >= n floats, the row 4n + 1.
            unsafe { (kern.interleave4)(s, row.as_mut_ptr(), n) };
            assert_eq!(row[4 * n], PAD, "{f}: wrote past group {n}");
            for e in 0..n {
                for (k, sk) in src.iter().enumerate() {
                    assert_eq!(row[4 * e + k], sk[e], "{f} n={n} phase {k} group {e}");
                }
            }
            let mut back = vec![0.0f32; 4 * n];
            let (b0, rest) = back.split_at_mut(n);
            let (b1, rest) = rest.split_at_mut(n);
            let (b2, b3) = rest.split_at_mut(n);
            // SAFETY: the row holds 4n floats, each destination n.
            unsafe {
                (kern.deinterleave4)(
                    row.as_ptr(),
                    [
                        b0.as_mut_ptr(),
                        b1.as_mut_ptr(),
                        b2.as_mut_ptr(),
                        b3.as_mut_ptr(),
                    ],
                    n,
                )
            };
            for (k, bk) in [&*b0, &*b1, &*b2, &*b3].iter().enumerate() {
                assert_eq!(&bk[..], &src[k][..n], "{f} n={n} round trip, phase {k}");
            }
        }
    }
}

#[test]
fn deinterleave4_every_family() {
    let mut rng = SplitMix64::new(91);
    let src = rand_vec(&mut rng, 4 * 70 + 3);
    for f in families() {
        let kern = dispatch::kernels(f).unwrap();
        // Every group count up to several vector steps (tails included).
        for n in 0..=70 {
            let mut d = vec![PAD; 4 * (n + 1)];
            let (d0, rest) = d.split_at_mut(n + 1);
            let (d1, rest) = rest.split_at_mut(n + 1);
            let (d2, d3) = rest.split_at_mut(n + 1);
            // SAFETY: each destination holds n + 1 floats, the source 4n + 3.
            unsafe {
                (kern.deinterleave4)(
                    src.as_ptr(),
                    [
                        d0.as_mut_ptr(),
                        d1.as_mut_ptr(),
                        d2.as_mut_ptr(),
                        d3.as_mut_ptr(),
                    ],
                    n,
                )
            };
            for (k, dk) in [&*d0, &*d1, &*d2, &*d3].iter().enumerate() {
                assert_eq!(dk[n], PAD, "{f}: wrote past group {n}");
                for e in 0..n {
                    assert_eq!(dk[e], src[4 * e + k], "{f} n={n} phase {k} group {e}");
                }
            }
        }
    }
}

/// The vectorised activations on every family against f64, over the whole f32 range the
/// exponentials meet: saturation (|x| up to 1e30), both sides of the f32 exp range, tiny
/// arguments and the lanes of a partial vector. Relative error within 1e-6, or absolute 1e-30
/// near zero (1e-8 for the saturated |x| > 1e3; tanh 2e-7, see below).
#[test]
fn activations_over_the_f32_range_every_family() {
    let mut xs: Vec<f32> = vec![0.0, -0.0, 1e-30, -1e-30, 1e-7, -1e-7, 1e30, -1e30];
    for &m in &[
        0.5f32, 1.0, 2.0, 10.0, 20.0, 43.0, 44.0, 80.0, 87.0, 88.0, 89.0, 100.0, 200.0,
    ] {
        xs.extend([m, -m, m * 1.013, -m * 0.987]);
    }
    let mut rng = SplitMix64::new(5);
    xs.extend((0..200).map(|_| rng.uniform_range(-30.0, 30.0)));
    xs.push(3.0); // 245 values: a partial last vector for every width
    let reference = |act: Act, x: f64| -> f64 {
        match act {
            Act::Silu => x / (1.0 + (-x).exp()),
            Act::Sigmoid => 1.0 / (1.0 + (-x).exp()),
            Act::Tanh => x.tanh(),
            _ => unreachable!(),
        }
    };
    for f in families() {
        let k = super::dispatch::kernels(f).expect("available family");
        for act in [Act::Silu, Act::Sigmoid, Act::Tanh] {
            let ep = Epilogue {
                act,
                ..Default::default()
            };
            let mut got = vec![f32::NAN; xs.len()];
            // SAFETY: both buffers hold xs.len() floats.
            unsafe { (k.epilogue)(got.as_mut_ptr(), xs.as_ptr(), xs.len(), 0, 0, &ep) };
            for (&x, &g) in xs.iter().zip(&got) {
                let want = reference(act, x as f64);
                let err = (g as f64 - want).abs();
                // The generic exp clamps its argument to e^88 (not infinity): SiLU of -1e30
                // comes out as -6e-9, not -0.
                // tanh as 1 - 2 / (1 + e^2x) cancels near 0: absolute f32 rounding there.
                let sat = match act {
                    Act::Tanh => 2e-7,
                    _ if x.abs() > 1e3 => 1e-8,
                    _ => 1e-30,
                };
                assert!(
                    err <= 1e-6 * want.abs() || err <= sat,
                    "{f} {act:?}({x:e}) = {g:e}, want {want:e}"
                );
            }
        }
    }
}
