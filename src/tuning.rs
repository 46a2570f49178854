//! Tuning constants that measurements override: the size bounds at which the layers switch
//! algorithm. Each is a named [`Knob`] holding its built-in default (the constant documented
//! beside the code that reads it, with the measurement behind it), overridden by the
//! environment variable `TWINCHANGE_<NAME>` (read once, at first use), and settable at run
//! time with [`Knob::set`] so that one process can alternate settings pass by pass
//! (`twinchange bench yolo --alternate NAME=A,B`). That resolves differences of about 1% on a
//! noisy machine, where separate processes differ by 5-10%.
//!
//! These are for measurements, not user settings: an unparsable environment value falls
//! back to the default.

use crate::nn::layers;
use crate::{Error, Result};
use std::sync::atomic::{AtomicUsize, Ordering};

/// Not read yet (no value is this large).
const UNSET: usize = usize::MAX;

/// One tuning constant.
pub struct Knob {
    /// The name without the `TWINCHANGE_` prefix, e.g. `WINOGRAD_S2_MAX_TILES`.
    pub name: &'static str,
    /// The built-in value.
    pub default: usize,
    /// Whether the layers read it on every call (so [`Knob::set`] takes effect at the next
    /// pass), rather than once when a model is built.
    pub per_call: bool,
    /// What it bounds, for `--alternate`'s error messages and listings.
    pub what: &'static str,
    value: AtomicUsize,
}

impl Knob {
    pub const fn new(
        name: &'static str,
        default: usize,
        per_call: bool,
        what: &'static str,
    ) -> Knob {
        Knob {
            name,
            default,
            per_call,
            what,
            value: AtomicUsize::new(UNSET),
        }
    }

    /// The value in force: the last [`Knob::set`], else `TWINCHANGE_<NAME>` where it parses,
    /// else the default. One relaxed atomic load once read.
    #[inline]
    pub fn get(&self) -> usize {
        match self.value.load(Ordering::Relaxed) {
            UNSET => self.init(),
            v => v,
        }
    }

    #[cold]
    fn init(&self) -> usize {
        let v = std::env::var(format!("TWINCHANGE_{}", self.name))
            .ok()
            .and_then(|s| s.trim().parse::<usize>().ok())
            .filter(|&v| v != UNSET)
            .unwrap_or(self.default);
        // A concurrent `set` wins over the environment.
        let _ = self
            .value
            .compare_exchange(UNSET, v, Ordering::Relaxed, Ordering::Relaxed);
        self.value.load(Ordering::Relaxed)
    }

    /// Put `v` in force from the next read on (for in-process A/B runs). Values are sizes, so
    /// `usize::MAX` is taken as `usize::MAX - 1`.
    pub fn set(&self, v: usize) {
        self.value.store(v.min(UNSET - 1), Ordering::Relaxed);
    }
}

/// Declares each knob as a `pub static` named as its variable (without `TWINCHANGE_`) and
/// lists them all in [`knobs`]: `NAME = (default, per_call, "what it bounds")`.
macro_rules! knobs {
    ($($(#[$doc:meta])* $name:ident = ($default:expr, $per_call:expr, $what:expr);)+) => {
        $(
            $(#[$doc])*
            pub static $name: Knob = Knob::new(stringify!($name), $default, $per_call, $what);
        )+
        static ALL: &[&Knob] = &[$(&$name),+];
        /// Every knob, for lookup by name.
        pub fn knobs() -> &'static [&'static Knob] {
            ALL
        }
    };
}

knobs! {
    /// F(4,3) layers whose `U` takes at most this many bytes make it whole per call
    /// ([`layers::WINOGRAD_WHOLE_MAX_BYTES`]).
    WINOGRAD_WHOLE_MAX = (layers::WINOGRAD_WHOLE_MAX_BYTES, true,
        "bytes of F(4,3) U made whole per call");
    /// [`layers::WINOGRAD_MIN_CHANNELS`] (read when a layer is built).
    WINOGRAD_MIN_CHANNELS = (layers::WINOGRAD_MIN_CHANNELS, false,
        "fewest channels each side for F(4,3)");
    /// [`layers::WINOGRAD_S2_MIN_CHANNELS`] (read when a layer is built).
    WINOGRAD_S2_MIN_CHANNELS = (layers::WINOGRAD_S2_MIN_CHANNELS, false,
        "fewest input channels for the stride-2 Winograd");
    /// [`layers::WINOGRAD_S2_MIN_TILES`].
    WINOGRAD_S2_MIN_TILES = (layers::WINOGRAD_S2_MIN_TILES, true,
        "fewest 4x4 tiles for the stride-2 Winograd");
    /// [`layers::WINOGRAD_S2_MAX_TILES`].
    WINOGRAD_S2_MAX_TILES = (layers::WINOGRAD_S2_MAX_TILES, true,
        "most 4x4 tiles for the stride-2 Winograd");
    /// [`layers::WINOGRAD_T_MAX_TILES`].
    WINOGRAD_T_MAX_TILES = (layers::WINOGRAD_T_MAX_TILES, true,
        "most 4x4 tiles for F(4,3) with the tiles as rows (kept weights)");
    // Cache-sized blocks (each constant's doc has its measurements; most were sized for a
    // 512 KB L2).
    /// `nn::kernels::gemm::SINGLE_K_B_BYTES`.
    GEMM_SINGLE_K_B_BYTES = (crate::nn::kernels::gemm::SINGLE_K_B_BYTES, true,
        "bytes of a packed B block when K fits one block (the 1x1 convolutions)");
    /// `nn::kernels::gemm::IR_OUTER_B_BYTES`.
    GEMM_IR_OUTER_B_BYTES = (crate::nn::kernels::gemm::IR_OUTER_B_BYTES, true,
        "largest packed B block each A micro-panel sweeps in turn");
    /// `nn::kernels::gemm::ROWS_A_BLOCK_BYTES`.
    GEMM_ROWS_A_BLOCK_BYTES = (crate::nn::kernels::gemm::ROWS_A_BLOCK_BYTES, true,
        "bytes of A the in-place-B products keep in cache over their tiles");
    /// `nn::conv::winograd_f43::STREAM_BLOCK_FLOATS`.
    WINOGRAD_STREAM_BLOCK_FLOATS = (crate::nn::conv::winograd_f43::STREAM_BLOCK_FLOATS, true,
        "floats of streamed F(4,3) U per block of output channels");
    /// `nn::conv::winograd_s2::BLOCK_M_FLOATS`.
    WINOGRAD_S2_BLOCK_M_FLOATS = (crate::nn::conv::winograd_s2::BLOCK_M_FLOATS, true,
        "floats of the stride-2 Winograd's M per block of output channels");
    /// `nn::conv::direct_nchw::BAND_FLOATS`.
    DIRECT_BAND_FLOATS = (crate::nn::conv::direct_nchw::BAND_FLOATS, true,
        "scratch floats per band of the direct convolution");
    /// `nn::conv::direct_nchw::BAND_FLOATS_BIG_A`.
    DIRECT_BAND_FLOATS_BIG_A = (crate::nn::conv::direct_nchw::BAND_FLOATS_BIG_A, true,
        "scratch floats per band of the direct convolution with large weights");
    /// `yolo::model::HEAD_BLOCK_BYTES`.
    YOLO_HEAD_BLOCK_BYTES = (crate::yolo::model::HEAD_BLOCK_BYTES, true,
        "bytes of gathered input per block of the Detect head");
}

/// The knob called `name` (with or without the `TWINCHANGE_` prefix, any case).
pub fn find(name: &str) -> Result<&'static Knob> {
    let upper = name.trim().to_ascii_uppercase();
    let bare = upper.strip_prefix("TWINCHANGE_").unwrap_or(&upper);
    knobs()
        .iter()
        .copied()
        .find(|k| k.name == bare)
        .ok_or_else(|| {
            let names: Vec<&str> = knobs().iter().map(|k| k.name).collect();
            Error::invalid(format!(
                "unknown tuning constant {name:?}; known: {}",
                names.join(", ")
            ))
        })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The environment, then `set`, then lookup by any spelling; a private knob so that
    /// nothing else in the test binary sees the changes.
    #[test]
    fn knobs_read_the_environment_once_then_take_set_values() {
        static K: Knob = Knob::new("ZZ_TUNING_TEST_KNOB", 7, true, "a test");
        // SAFETY: this test is the only reader of this variable.
        unsafe { std::env::set_var("TWINCHANGE_ZZ_TUNING_TEST_KNOB", " 42 ") };
        assert_eq!(K.get(), 42);
        unsafe { std::env::set_var("TWINCHANGE_ZZ_TUNING_TEST_KNOB", "9") };
        assert_eq!(K.get(), 42, "read once");
        K.set(3);
        assert_eq!(K.get(), 3);
        K.set(usize::MAX);
        assert_eq!(K.get(), usize::MAX - 1);

        static D: Knob = Knob::new("ZZ_TUNING_TEST_UNPARSED", 5, true, "a test");
        unsafe { std::env::set_var("TWINCHANGE_ZZ_TUNING_TEST_UNPARSED", "lots") };
        assert_eq!(D.get(), 5, "an unparsable value falls back to the default");

        for name in [
            "WINOGRAD_S2_MAX_TILES",
            "winograd_s2_max_tiles",
            "TWINCHANGE_WINOGRAD_S2_MAX_TILES",
        ] {
            assert_eq!(find(name).unwrap().name, "WINOGRAD_S2_MAX_TILES");
        }
        let e = match find("S2_MAX") {
            Err(e) => e.to_string(),
            Ok(k) => panic!("found {}", k.name),
        };
        assert!(
            e.contains("unknown tuning constant") && e.contains("WINOGRAD_T_MAX_TILES"),
            "{e}"
        );
        let mut names: Vec<&str> = knobs().iter().map(|k| k.name).collect();
        names.sort_unstable();
        names.dedup();
        assert_eq!(names.len(), knobs().len(), "knob names are unique");
        assert!(find("WINOGRAD_T_MAX_TILES").unwrap().per_call);
        assert!(!find("WINOGRAD_MIN_CHANNELS").unwrap().per_call);
    }
}
