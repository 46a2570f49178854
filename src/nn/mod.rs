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
