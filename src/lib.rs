//! twinchange: a pure-Rust inference engine and pipeline for geometric change detection
//! in digital twins.
//!
//! Pipeline: [`dmd`] finds motion in the video stream ([`video`] sources frames); when
//! motion ends its last frame goes to the [`yolo`] detector; each detected object's crop and
//! the rendered views of its CAD model ([`scene`]) go to the [`pose`] network; only the change
//! in pose is stored.
//!
//! [`nn`] is the inference engine all models are built from: tensors, ops with shape checks,
//! and `nn::kernels`, the only place with SIMD intrinsics.

pub mod bench;
pub mod dmd;
pub mod error;
pub mod nn;
pub mod pose;
pub mod runtime;
pub mod scene;
pub mod tuning;
pub mod video;
pub mod yolo;

pub use error::{Error, Result};
