//! Subcommand implementations, one file per area (each owned by its module's developers).

pub mod bench;
pub mod conv;
pub mod gemm;
pub mod inspect;
pub mod motion;
pub mod pose;
pub mod render;
pub mod sources;
pub mod yolo;
