//! Meshes (OBJ/MTL/texture, STL, PLY), a software rasteriser, the PoseFromShape view grid, and
//! scene/animation files.
//!
//! - [`mesh`]: [`Mesh`] loading (OBJ via tobj, STL, PLY), bounds, normalisation, axes.
//! - [`camera`]: pinhole [`Camera`] (OpenCV conventions), look-at.
//! - [`raster`]: [`Renderer`]: z-buffer, Lambert + point lights, textures, SSAA, masks, depth.
//! - [`grid`]: the reference 216-view grid and the 12 pose-network views, crop + pad-resize.
//! - [`scene_file`], [`animation`]: JSON scene and animation descriptions.
//! - [`procedural`]: spheres, cubes, tori, quads (tests and benchmarks).

// `!(x > 0.0)` is used on purpose: it also rejects NaN.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

pub mod animation;
pub mod camera;
pub mod grid;
pub mod mesh;
pub mod ply;
pub mod procedural;
pub mod raster;
pub mod scene_file;
pub mod stl;

pub use camera::Camera;
pub use mesh::{Aabb, LoadOptions, Material, Mesh, Part, Texture, Up};
pub use raster::{Background, Faces, Frame, Instance, Light, RenderOptions, Renderer};
