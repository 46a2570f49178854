//! Choosing the kernel family: once per process from the CPU's features, overridable with
//! `TWINCHANGE_KERNEL=scalar|avx2|avx512|neon|emu512|emuneon`.

use super::simd::{Deint4Fn, DotFn, EpilogueFn, GemvFn, Int4Fn, MicroFn, MicroRowsFn};
use crate::{Error, Result};
use std::sync::OnceLock;

/// A microkernel family (instruction set).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Family {
    /// Portable scalar code; every target.
    Scalar,
    /// x86-64 AVX2 + FMA.
    Avx2,
    /// x86-64 AVX-512F.
    Avx512,
    /// aarch64 NEON (Advanced SIMD with FMA).
    Neon,
    /// AVX-512's shapes in portable Rust (see `kernels/emulated.rs`): a test family, to run
    /// on any machine the code AVX-512 machines run; never chosen by itself.
    Emu512,
    /// NEON's shapes in portable Rust, likewise: the Raspberry Pi's code paths on any machine.
    EmuNeon,
}

impl Family {
    /// Every family: the native ones in order of preference from worst to best, then the
    /// emulated ones.
    pub const ALL: [Family; 6] = [
        Family::Scalar,
        Family::Avx2,
        Family::Avx512,
        Family::Neon,
        Family::Emu512,
        Family::EmuNeon,
    ];

    /// The name used by `TWINCHANGE_KERNEL`.
    pub fn name(self) -> &'static str {
        match self {
            Family::Scalar => "scalar",
            Family::Avx2 => "avx2",
            Family::Avx512 => "avx512",
            Family::Neon => "neon",
            Family::Emu512 => "emu512",
            Family::EmuNeon => "emuneon",
        }
    }

    /// Whether this is a test family that emulates another's shapes (never picked by
    /// [`best_family`]).
    pub fn is_emulated(self) -> bool {
        matches!(self, Family::Emu512 | Family::EmuNeon)
    }

    /// Parse a family name (case-insensitive, surrounding spaces ignored).
    pub fn parse(s: &str) -> Result<Family> {
        let t = s.trim().to_ascii_lowercase();
        Family::ALL
            .into_iter()
            .find(|f| f.name() == t)
            .ok_or_else(|| {
                Error::invalid(format!(
                    "{s:?} is not a kernel family; expected one of scalar, avx2, avx512, neon, \
                     emu512, emuneon"
                ))
            })
    }

    /// Whether this build and this CPU can run the family.
    pub fn is_supported(self) -> bool {
        kernels(self).is_some()
    }

    /// The microkernel's register tile `(MR, NR)`: rows of A and columns of B per call.
    pub fn tile(self) -> (usize, usize) {
        match self {
            Family::Scalar => (super::scalar::MR, super::scalar::NR),
            #[cfg(target_arch = "x86_64")]
            Family::Avx2 => (super::x86_64::avx2::MR, super::x86_64::avx2::NR),
            #[cfg(target_arch = "x86_64")]
            Family::Avx512 => (super::x86_64::avx512::MR, super::x86_64::avx512::NR),
            #[cfg(target_arch = "aarch64")]
            Family::Neon => (super::aarch64::neon::MR, super::aarch64::neon::NR),
            Family::Emu512 => (super::emulated::emu512::MR, super::emulated::emu512::NR),
            Family::EmuNeon => (super::emulated::emuneon::MR, super::emulated::emuneon::NR),
            #[allow(unreachable_patterns)]
            _ => (super::scalar::MR, super::scalar::NR),
        }
    }

    /// Floats per vector register (1 for a family this build or CPU cannot run).
    pub fn lanes(self) -> usize {
        kernels(self).map_or(1, |k| k.w)
    }

    /// Cache block sizes `(KC, MC, NC)` of the five-loop GEMM for this family.
    pub fn blocks(self) -> (usize, usize, usize) {
        kernels(self).map(|k| k.blocks()).unwrap_or((256, 64, 1024))
    }

    /// Why the family cannot run here (for error messages).
    fn missing(self) -> &'static str {
        match self {
            Family::Scalar => "",
            Family::Avx2 => "an x86-64 CPU with AVX2 and FMA",
            Family::Avx512 => "an x86-64 CPU with AVX-512F (and AVX2, FMA)",
            Family::Neon => "an aarch64 CPU (NEON)",
            Family::Emu512 | Family::EmuNeon => {
                "AVX2 and FMA on x86-64 (to run its arrays of lanes at speed)"
            }
        }
    }
}

impl std::fmt::Display for Family {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for Family {
    type Err = Error;
    fn from_str(s: &str) -> Result<Family> {
        Family::parse(s)
    }
}

/// Everything the loops in `gemm.rs` need from a family.
pub(crate) struct Kernels {
    pub family: Family,
    /// Rows per packed A panel (microkernel tile height).
    pub mr: usize,
    /// Widest packed B panel (microkernel tile width), a multiple of `w`.
    pub nr: usize,
    /// Vector lanes.
    pub w: usize,
    kc: usize,
    mc: usize,
    nc: usize,
    pub micro: MicroFn,
    pub micro_rows: MicroRowsFn,
    pub epilogue: EpilogueFn,
    pub gemv: GemvFn,
    pub dot: DotFn,
    pub deinterleave4: Deint4Fn,
    pub interleave4: Int4Fn,
}

impl Kernels {
    /// `(KC, MC, NC)`; `TWINCHANGE_GEMM_BLOCKS=kc,mc,nc` overrides them (for tuning runs;
    /// rounded to multiples of MR / NR).
    pub fn blocks(&self) -> (usize, usize, usize) {
        static OVERRIDE: OnceLock<Option<(usize, usize, usize)>> = OnceLock::new();
        let o = OVERRIDE.get_or_init(|| {
            let s = std::env::var("TWINCHANGE_GEMM_BLOCKS").ok()?;
            let v: Vec<usize> = s.split(',').filter_map(|x| x.trim().parse().ok()).collect();
            (v.len() == 3 && v.iter().all(|&x| x > 0)).then(|| (v[0], v[1], v[2]))
        });
        let (kc, mc, nc) = o.unwrap_or((self.kc, self.mc, self.nc));
        (
            kc,
            mc.div_ceil(self.mr) * self.mr,
            nc.div_ceil(self.nr) * self.nr,
        )
    }
}

/// A family's [`Kernels`]: the entry points of module `$m` (which `simd::family_entries!`
/// defines), `$w` lanes and cache blocks `(KC, MC, NC)`.
macro_rules! kernels_of {
    ($family:expr, [$($m:ident)::+], $w:expr, $blocks:expr) => {
        Kernels {
            family: $family,
            mr: $($m)::+::MR,
            nr: $($m)::+::NR,
            w: $w,
            kc: $blocks.0,
            mc: $blocks.1,
            nc: $blocks.2,
            micro: $($m)::+::micro,
            micro_rows: $($m)::+::micro_rows,
            epilogue: $($m)::+::epilogue,
            gemv: $($m)::+::gemv,
            dot: $($m)::+::dot,
            deinterleave4: $($m)::+::deinterleave4,
            interleave4: $($m)::+::interleave4,
        }
    };
}

static SCALAR: Kernels = kernels_of!(Family::Scalar, [super::scalar], 1, (256, 64, 1024));

#[cfg(target_arch = "x86_64")]
static AVX2: Kernels = kernels_of!(Family::Avx2, [super::x86_64::avx2], 8, (256, 144, 3072));

/// AVX-512's `(KC, MC, NC)`, which [`Family::Emu512`] shares. NC: a 1 MB B block per task
/// (was 3072 columns, 3 MB): the same speed for YOLOv5's 1x1 layers and the 1024^3 SGEMM
/// (`TWINCHANGE_GEMM_BLOCKS=256,128,N twinchange bench conv|gemm`, minima equal within 2%),
/// 2 MB less resident for YOLOv5s on 2 threads.
const AVX512_BLOCKS: (usize, usize, usize) = (256, 128, 1024);

#[cfg(target_arch = "x86_64")]
static AVX512: Kernels = kernels_of!(Family::Avx512, [super::x86_64::avx512], 16, AVX512_BLOCKS);

static EMU512: Kernels = kernels_of!(Family::Emu512, [super::emulated::emu512], 16, AVX512_BLOCKS);

/// NEON's `(KC, MC, NC)`, which [`Family::EmuNeon`] shares.
const NEON_BLOCKS: (usize, usize, usize) = (256, 128, 2048);

#[cfg(target_arch = "aarch64")]
static NEON: Kernels = kernels_of!(Family::Neon, [super::aarch64::neon], 4, NEON_BLOCKS);

static EMUNEON: Kernels = kernels_of!(Family::EmuNeon, [super::emulated::emuneon], 4, NEON_BLOCKS);

/// The family's kernels if this build and CPU support it.
pub(crate) fn kernels(f: Family) -> Option<&'static Kernels> {
    match f {
        Family::Scalar => Some(&SCALAR),
        #[cfg(target_arch = "x86_64")]
        Family::Avx2 => (std::arch::is_x86_feature_detected!("avx2")
            && std::arch::is_x86_feature_detected!("fma"))
        .then_some(&AVX2),
        #[cfg(target_arch = "x86_64")]
        Family::Avx512 => (std::arch::is_x86_feature_detected!("avx512f")
            && std::arch::is_x86_feature_detected!("avx2")
            && std::arch::is_x86_feature_detected!("fma"))
        .then_some(&AVX512),
        #[cfg(target_arch = "aarch64")]
        Family::Neon => Some(&NEON),
        Family::Emu512 => emulated_ok().then_some(&EMU512),
        Family::EmuNeon => emulated_ok().then_some(&EMUNEON),
        #[allow(unreachable_patterns)]
        _ => None,
    }
}

/// Whether the emulated families can run: their entry points are compiled for AVX2 + FMA on
/// x86-64.
fn emulated_ok() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        true
    }
}

/// The families this build can run on this CPU (scalar first, the best native one before
/// the emulated ones).
pub fn available_families() -> Vec<Family> {
    Family::ALL
        .into_iter()
        .filter(|f| f.is_supported())
        .collect()
}

/// The fastest family this CPU supports (never an emulated one).
pub fn best_family() -> Family {
    available_families()
        .into_iter()
        .rfind(|f| !f.is_emulated())
        .unwrap_or(Family::Scalar)
}

/// Resolve a `TWINCHANGE_KERNEL` value (`None` or empty: the best family).
pub fn select(requested: Option<&str>) -> Result<Family> {
    select_as("TWINCHANGE_KERNEL", requested)
}

/// [`select`] for a value given by `origin` (an environment variable or a CLI option),
/// which the error messages name.
pub fn select_as(origin: &str, requested: Option<&str>) -> Result<Family> {
    match requested {
        None => Ok(best_family()),
        Some(s) if s.trim().is_empty() => Ok(best_family()),
        Some(s) => {
            let f = Family::parse(s).map_err(|e| match e {
                Error::InvalidInput(m) => Error::InvalidInput(format!("{origin}: {m}")),
                e => e,
            })?;
            if f.is_supported() {
                Ok(f)
            } else {
                let avail: Vec<&str> = available_families().iter().map(|f| f.name()).collect();
                Err(Error::Unsupported(format!(
                    "{origin}={}: the {} kernels need {}; this machine supports {}",
                    s.trim(),
                    f.name(),
                    f.missing(),
                    avail.join(", ")
                )))
            }
        }
    }
}

enum Chosen {
    Ok(Family),
    Invalid(String),
    Unsupported(String),
}

fn chosen() -> &'static Chosen {
    static CHOSEN: OnceLock<Chosen> = OnceLock::new();
    CHOSEN.get_or_init(|| {
        let env = std::env::var("TWINCHANGE_KERNEL").ok();
        match select(env.as_deref()) {
            Ok(f) => Chosen::Ok(f),
            Err(Error::Unsupported(m)) => Chosen::Unsupported(m),
            Err(e) => Chosen::Invalid(match e {
                Error::InvalidInput(m) => m,
                other => other.to_string(),
            }),
        }
    })
}

/// Choose the kernel family once for the process (from `TWINCHANGE_KERNEL`, else the CPU's
/// best) and return it; an unknown or unsupported `TWINCHANGE_KERNEL` is an error.
/// Called by `twinchange::runtime::init_threads`.
pub fn init() -> Result<Family> {
    match chosen() {
        Chosen::Ok(f) => Ok(*f),
        Chosen::Invalid(m) => Err(Error::InvalidInput(m.clone())),
        Chosen::Unsupported(m) => Err(Error::Unsupported(m.clone())),
    }
}

/// The family `sgemm`/`PackedA::new` use: the one [`init`] chose, or the CPU's best if
/// `TWINCHANGE_KERNEL` was invalid (which `init` reports).
pub fn family() -> Family {
    init().unwrap_or_else(|_| best_family())
}
