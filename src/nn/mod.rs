//! The inference engine: tensors, ops (what conv/pool/linear mean, with shape checks) and
//! `kernels` (packed GEMM and SIMD microkernels, chosen once at start-up).

pub mod conv;
pub mod kernels;
pub mod layers;
pub mod ops;
pub mod profile;
pub mod rng;
pub mod tensor;
pub mod weights;

pub use kernels::{Act, Epilogue};
pub use layers::{Conv2d, ConvAlgo, Linear};
pub use tensor::Tensor;
pub use weights::{Dtype, Scope, Weights};

/// A raw output pointer shared by parallel tasks that write disjoint parts of one buffer
/// (GEMM tiles, bands of output rows). Each use states which parts each task owns.
#[derive(Clone, Copy)]
pub(crate) struct SendPtr(pub(crate) *mut f32);
// SAFETY: only a pointer; every user guarantees the tasks' writes are disjoint.
unsafe impl Send for SendPtr {}
unsafe impl Sync for SendPtr {}

impl SendPtr {
    #[inline(always)]
    pub(crate) fn ptr(self) -> *mut f32 {
        self.0
    }
}
