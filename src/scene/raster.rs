//! The software rasteriser.
//!
//! Pipeline per frame: vertices to camera space (one pass per mesh part), per-triangle
//! backface test, clipping against the near plane and a guard band (only for triangles that
//! need it), projection to 8-bit sub-sample fixed point, and edge-function rasterisation with
//! incremental evaluation and the top-left fill rule (watertight: a pixel on an edge shared by
//! two triangles belongs to exactly one). Fragments pass an inverse-depth z-buffer; shading is
//! Lambert with point lights plus ambient, evaluated per sample in linear light with
//! perspective-correct normals and texture coordinates (bilinear texture sampling).
//!
//! Supersampling renders `ssaa x ssaa` samples per pixel (sample centres evenly inside the
//! pixel) and box-filters them: colour is averaged premultiplied, alpha is the coverage, the
//! instance mask is the id of the nearest sample when at least half the samples are covered,
//! and depth is that sample's camera z.
//!
//! Parallelism: a frame is cut into horizontal strips rendered by rayon tasks, with triangles
//! binned to strips; [`Renderer::sequential`] renders on the calling thread (for callers that
//! parallelise over views). No allocation happens per triangle: all scratch buffers live in
//! the [`Renderer`] and are reused across frames.

use super::camera::Camera;
use super::mesh::{Mesh, Texture, linear_to_srgb, srgb_to_linear};
use crate::{Error, Result};
use glam::{Affine3A, Mat3, Vec2, Vec3};
use rayon::prelude::*;

/// A point light. Intensity reaching a surface at distance `d` is
/// `energy * D / (D + d^2)` with `D = falloff_distance` (Blender Internal's inverse-square
/// lamp), or `energy` when `falloff_distance` is `None`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Light {
    /// World position.
    pub position: Vec3,
    pub energy: f32,
    pub falloff_distance: Option<f32>,
}

/// What uncovered pixels show.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Background {
    /// Alpha 0 (RGB 0); edge pixels keep their straight (unpremultiplied) colour.
    Transparent,
    /// An opaque colour, display-encoded RGB in `[0, 1]`.
    Color(Vec3),
}

/// Backface handling.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Faces {
    /// Triangles whose front (counter-clockwise) side faces away from the camera are not drawn.
    CullBack,
    /// Both sides are drawn; a back side is lit with its normal flipped toward the camera
    /// (as Blender Internal shades double-sided meshes).
    TwoSided,
}

/// Shading and output options.
#[derive(Clone, Debug, PartialEq)]
pub struct RenderOptions {
    pub lights: Vec<Light>,
    /// Ambient light added to the Lambert term (linear, multiplies the albedo).
    pub ambient: f32,
    pub background: Background,
    /// Samples per pixel along each axis (1 = no supersampling), 1..=8.
    pub ssaa: u32,
    pub faces: Faces,
    /// Encode output colours with the sRGB transfer function (as Blender's default colour
    /// management does); otherwise write linear values.
    pub srgb: bool,
    /// Evaluate the lighting at vertices and interpolate it (Gouraud) instead of per
    /// sample with interpolated normals (Phong). Much faster; close for smooth meshes with
    /// distant lights, coarse for large triangles near a light.
    pub per_vertex_lighting: bool,
}

impl Default for RenderOptions {
    fn default() -> Self {
        RenderOptions {
            lights: Vec::new(),
            ambient: 1.0,
            background: Background::Transparent,
            ssaa: 1,
            faces: Faces::TwoSided,
            srgb: true,
            per_vertex_lighting: false,
        }
    }
}

/// A mesh placed in the world.
#[derive(Clone, Copy, Debug)]
pub struct Instance<'a> {
    pub mesh: &'a Mesh,
    /// Model to world.
    pub model: Affine3A,
    /// Instance id written to the mask (1..=65535; 0 is the background).
    pub id: u16,
}

/// A rendered image: RGBA8 (straight alpha), camera depth and instance ids.
#[derive(Clone, Debug, Default)]
pub struct Frame {
    pub width: u32,
    pub height: u32,
    /// Row-major RGBA, 4 bytes per pixel.
    pub rgba: Vec<u8>,
    /// Camera z (distance along the optical axis) of the visible surface; 0 where the
    /// mask is 0.
    pub depth: Vec<f32>,
    /// Instance id per pixel, 0 for background.
    pub mask: Vec<u16>,
}

impl Frame {
    pub fn rgba_image(&self) -> image::RgbaImage {
        image::RgbaImage::from_raw(self.width, self.height, self.rgba.clone())
            .expect("frame buffer size matches")
    }

    /// RGB with alpha dropped (PIL's `convert('RGB')`).
    pub fn rgb_image(&self) -> image::RgbImage {
        let rgb: Vec<u8> = self
            .rgba
            .chunks_exact(4)
            .flat_map(|p| [p[0], p[1], p[2]])
            .collect();
        image::RgbImage::from_raw(self.width, self.height, rgb).expect("frame buffer size matches")
    }

    /// Depth as 16-bit: `round(z * scale)` saturated to 65535, 0 where there is no surface.
    /// `scale = 1000` gives millimetres for a scene in metres.
    pub fn depth_u16(&self, scale: f32) -> image::ImageBuffer<image::Luma<u16>, Vec<u16>> {
        let d: Vec<u16> = self
            .depth
            .iter()
            .map(|&z| {
                if z > 0.0 {
                    (z * scale).round().clamp(1.0, 65535.0) as u16
                } else {
                    0
                }
            })
            .collect();
        image::ImageBuffer::from_raw(self.width, self.height, d).expect("size matches")
    }

    /// Instance mask as a 16-bit image (value = instance id).
    pub fn mask_u16(&self) -> image::ImageBuffer<image::Luma<u16>, Vec<u16>> {
        image::ImageBuffer::from_raw(self.width, self.height, self.mask.clone())
            .expect("size matches")
    }

    /// Alpha of pixel `(x, y)`.
    pub fn alpha(&self, x: u32, y: u32) -> u8 {
        self.rgba[((y * self.width + x) * 4 + 3) as usize]
    }

    /// Bounding box `[x0, y0, x1, y1)` (exclusive max) of the pixels with mask `id`.
    pub fn mask_bbox(&self, id: u16) -> Option<[u32; 4]> {
        bbox_where(self.width, self.height, |i| self.mask[i] == id)
    }

    /// Bounding box `[x0, y0, x1, y1)` of the pixels with non-zero alpha.
    pub fn alpha_bbox(&self) -> Option<[u32; 4]> {
        bbox_where(self.width, self.height, |i| self.rgba[i * 4 + 3] != 0)
    }
}

pub(crate) fn bbox_where(w: u32, h: u32, f: impl Fn(usize) -> bool) -> Option<[u32; 4]> {
    let (mut x0, mut y0, mut x1, mut y1) = (u32::MAX, u32::MAX, 0, 0);
    for y in 0..h {
        let row = (y * w) as usize;
        let mut first = None;
        let mut last = 0;
        for x in 0..w {
            if f(row + x as usize) {
                if first.is_none() {
                    first = Some(x);
                }
                last = x;
            }
        }
        if let Some(f) = first {
            x0 = x0.min(f);
            x1 = x1.max(last + 1);
            y0 = y0.min(y);
            y1 = y + 1;
        }
    }
    (x0 != u32::MAX).then_some([x0, y0, x1, y1])
}

const SUB_BITS: u32 = 8;
const SUB: i64 = 1 << SUB_BITS;
/// Guard band around the sample grid, in samples; triangles reaching beyond it are clipped.
const GUARD: f32 = 8192.0;

#[derive(Clone, Copy, Debug, Default)]
struct VOut {
    p: Vec3,
    n: Vec3,
    uv: Vec2,
}

impl VOut {
    #[inline]
    fn lerp(&self, o: &VOut, t: f32) -> VOut {
        VOut {
            p: self.p.lerp(o.p, t),
            n: self.n.lerp(o.n, t),
            uv: self.uv.lerp(o.uv, t),
        }
    }
}

/// A set-up triangle ready for rasterisation.
#[derive(Clone, Copy, Debug)]
struct Tri {
    /// Edge functions at the bbox origin sample (bias for the fill rule included).
    e0: [i64; 3],
    /// Increment per sample step in x and in y.
    a: [i64; 3],
    b: [i64; 3],
    /// Inclusive sample bbox.
    x0: i32,
    y0: i32,
    x1: i32,
    y1: i32,
    inv_area: f32,
    /// Barycentrics of vertices 0 and 1 as affine functions of the sample offset from
    /// the bbox origin: `l_k = lc[k] + lx[k] * dx + ly[k] * dy`.
    lc: [f32; 2],
    lx: [f32; 2],
    ly: [f32; 2],
    iz: [f32; 3],
    n: [Vec3; 3],
    /// Per-vertex light factor (per-vertex lighting only).
    lit: [f32; 3],
    uv: [Vec2; 3],
    mat: u32,
    id: u16,
}

#[derive(Clone, Copy)]
struct MatRef<'a> {
    diffuse: Vec3,
    texture: Option<&'a Texture>,
}

#[derive(Clone, Copy)]
struct CamLight {
    p: Vec3,
    energy: f32,
    /// 0 for no falloff.
    dist: f32,
}

/// Sample-space projection parameters.
#[derive(Clone, Copy)]
struct Proj {
    fx: f32,
    fy: f32,
    cx: f32,
    cy: f32,
    w: i32,
    h: i32,
    near: f32,
}

/// A reusable renderer (scratch buffers are kept between frames).
#[derive(Default)]
pub struct Renderer {
    parallel: bool,
    verts: Vec<VOut>,
    tris: Vec<Tri>,
    bins: Vec<Vec<u32>>,
    izbuf: Vec<f32>,
    /// Index into `tris` of the visible triangle per sample (`u32::MAX`: none).
    tribuf: Vec<u32>,
    srgb_lut: Vec<u8>,
}

/// Entries of the linear -> sRGB 8-bit table.
const LUT_N: usize = 4096;

impl Renderer {
    /// A renderer that splits each frame over rayon's pool.
    pub fn new() -> Renderer {
        Renderer {
            parallel: true,
            ..Default::default()
        }
    }

    /// A renderer that works on the calling thread only.
    pub fn sequential() -> Renderer {
        Renderer::default()
    }

    /// Render the whole image of `camera`.
    pub fn render(
        &mut self,
        instances: &[Instance],
        camera: &Camera,
        opts: &RenderOptions,
    ) -> Result<Frame> {
        self.render_window(instances, camera, opts, [0, 0, camera.width, camera.height])
    }

    /// Render only the pixels `[x0, x0 + w) x [y0, y0 + h)` of the camera image (identical to
    /// the same pixels of a full render). `window = [x0, y0, w, h]`.
    pub fn render_window(
        &mut self,
        instances: &[Instance],
        camera: &Camera,
        opts: &RenderOptions,
        window: [u32; 4],
    ) -> Result<Frame> {
        let mut frame = Frame::default();
        self.render_into(instances, camera, opts, window, &mut frame)?;
        Ok(frame)
    }

    /// [`Renderer::render_window`] into an existing frame (its buffers are reused).
    pub fn render_into(
        &mut self,
        instances: &[Instance],
        camera: &Camera,
        opts: &RenderOptions,
        window: [u32; 4],
        frame: &mut Frame,
    ) -> Result<()> {
        let [wx, wy, ww, wh] = window;
        if ww == 0 || wh == 0 || ww > 16384 || wh > 16384 {
            return Err(Error::invalid(format!(
                "render window {ww}x{wh} is empty or too large"
            )));
        }
        if !(1..=8).contains(&opts.ssaa) {
            return Err(Error::invalid(format!(
                "ssaa must be 1..=8, got {}",
                opts.ssaa
            )));
        }
        if !(camera.near > 0.0 && camera.near.is_finite()) {
            return Err(Error::invalid("camera near distance must be positive"));
        }
        let s = opts.ssaa;
        let sw = (ww * s) as usize;
        let sh = (wh * s) as usize;
        let sf = s as f32;
        let proj = Proj {
            fx: camera.fx * sf,
            fy: camera.fy * sf,
            cx: (camera.cx + 0.5) * sf - 0.5 - (wx * s) as f32,
            cy: (camera.cy + 0.5) * sf - 0.5 - (wy * s) as f32,
            w: sw as i32,
            h: sh as i32,
            near: camera.near,
        };

        // Materials, lights.
        let mut mats: Vec<MatRef> = Vec::new();
        for inst in instances {
            for part in &inst.mesh.parts {
                mats.push(MatRef {
                    diffuse: part.material.diffuse,
                    texture: if part.uvs.is_empty() {
                        None
                    } else {
                        part.material.texture.as_deref()
                    },
                });
            }
        }
        let lights: Vec<CamLight> = opts
            .lights
            .iter()
            .map(|l| CamLight {
                p: camera.world_to_camera.transform_point3(l.position),
                energy: l.energy,
                dist: l.falloff_distance.unwrap_or(0.0).max(0.0),
            })
            .collect();

        // Geometry.
        let vlight = opts
            .per_vertex_lighting
            .then_some((&lights[..], opts.ambient));
        self.tris.clear();
        let mut mat_index = 0u32;
        for inst in instances {
            let mv = camera.world_to_camera * inst.model;
            let nm = Mat3::from(mv.matrix3).inverse().transpose();
            for part in &inst.mesh.parts {
                self.verts.clear();
                let has_uv = !part.uvs.is_empty();
                for (i, p) in part.positions.iter().enumerate() {
                    self.verts.push(VOut {
                        p: mv.transform_point3(*p),
                        n: nm * part.normals[i],
                        uv: if has_uv { part.uvs[i] } else { Vec2::ZERO },
                    });
                }
                for t in &part.triangles {
                    let v = [
                        self.verts[t[0] as usize],
                        self.verts[t[1] as usize],
                        self.verts[t[2] as usize],
                    ];
                    setup_triangle(
                        &mut self.tris,
                        v,
                        opts.faces,
                        &proj,
                        mat_index,
                        inst.id,
                        vlight,
                    );
                }
                mat_index += 1;
            }
        }

        if self.srgb_lut.is_empty() {
            self.srgb_lut = (0..LUT_N)
                .map(|i| {
                    let c = i as f32 / (LUT_N - 1) as f32;
                    (linear_to_srgb(c) * 255.0).round() as u8
                })
                .collect();
        }
        let ctx = Ctx {
            tris: &self.tris,
            mats: &mats,
            lights: &lights,
            ambient: opts.ambient,
            per_vertex: opts.per_vertex_lighting,
            proj,
        };

        // The frame is processed in strips of `ph` output rows (`ph * s` sample rows): each
        // strip is cleared, rasterised (binned triangles) and resolved while its buffers are
        // in cache.
        let threads = rayon::current_num_threads();
        let parallel = self.parallel && threads > 1 && wh >= 16;
        let whu = wh as usize;
        let ph = if parallel {
            (whu / (threads * 4)).clamp(2, 16)
        } else {
            (64 / s as usize).max(1)
        };
        let strips = whu.div_ceil(ph);
        let strip_samples = ph * s as usize * sw;
        if self.bins.len() < strips {
            self.bins.resize_with(strips, Vec::new);
        }
        for b in &mut self.bins[..strips] {
            b.clear();
        }
        let sph = ph * s as usize;
        for (i, t) in self.tris.iter().enumerate() {
            let s0 = t.y0 as usize / sph;
            let s1 = (t.y1 as usize / sph).min(strips - 1);
            for b in &mut self.bins[s0..=s1] {
                b.push(i as u32);
            }
        }
        let bins = &self.bins[..strips];

        frame.width = ww;
        frame.height = wh;
        let np = (ww * wh) as usize;
        frame.rgba.clear();
        frame.rgba.resize(np * 4, 0);
        frame.depth.clear();
        frame.depth.resize(np, 0.0);
        frame.mask.clear();
        frame.mask.resize(np, 0);
        let w = ww as usize;
        let res = Resolve {
            ctx: &ctx,
            sw,
            s: s as usize,
            lut: &self.srgb_lut,
            srgb: opts.srgb,
            background: opts.background,
        };
        let run_strip = |si: usize,
                         iz: &mut [f32],
                         tri: &mut [u32],
                         rgba: &mut [u8],
                         depth: &mut [f32],
                         mask: &mut [u16]| {
            let rows = depth.len() / w; // output rows of this strip
            let n = rows * s as usize * sw;
            let (iz, tri) = (&mut iz[..n], &mut tri[..n]);
            iz.fill(0.0);
            tri.fill(u32::MAX);
            let row0 = (si * sph) as i32;
            let mut st = Strip {
                iz,
                tri,
                row0,
                row1: row0 + (rows * s as usize) as i32 - 1,
                w: sw,
            };
            for &ti in &bins[si] {
                raster_triangle(&ctx.tris[ti as usize], ti, &mut st);
            }
            for r in 0..rows {
                res.row(
                    &st.iz[..],
                    &st.tri[..],
                    r,
                    row0 as usize,
                    &mut rgba[r * w * 4..(r + 1) * w * 4],
                    &mut depth[r * w..(r + 1) * w],
                    &mut mask[r * w..(r + 1) * w],
                );
            }
        };
        if parallel {
            let n = strips * strip_samples;
            if self.izbuf.len() < n {
                self.izbuf.resize(n, 0.0);
                self.tribuf.resize(n, u32::MAX);
            }
            self.izbuf[..n]
                .par_chunks_mut(strip_samples)
                .zip(self.tribuf[..n].par_chunks_mut(strip_samples))
                .zip(frame.rgba.par_chunks_mut(ph * w * 4))
                .zip(frame.depth.par_chunks_mut(ph * w))
                .zip(frame.mask.par_chunks_mut(ph * w))
                .enumerate()
                .for_each(|(si, ((((iz, tri), rgba), depth), mask))| {
                    run_strip(si, iz, tri, rgba, depth, mask)
                });
        } else {
            if self.izbuf.len() < strip_samples {
                self.izbuf.resize(strip_samples, 0.0);
                self.tribuf.resize(strip_samples, u32::MAX);
            }
            for (si, ((rgba, depth), mask)) in frame
                .rgba
                .chunks_mut(ph * w * 4)
                .zip(frame.depth.chunks_mut(ph * w))
                .zip(frame.mask.chunks_mut(ph * w))
                .enumerate()
            {
                run_strip(si, &mut self.izbuf, &mut self.tribuf, rgba, depth, mask);
            }
        }
        Ok(())
    }
}

struct Ctx<'a> {
    // (Shared by the raster strips and the resolve rows.)
    tris: &'a [Tri],
    mats: &'a [MatRef<'a>],
    lights: &'a [CamLight],
    ambient: f32,
    per_vertex: bool,
    proj: Proj,
}

struct Strip<'a> {
    iz: &'a mut [f32],
    tri: &'a mut [u32],
    row0: i32,
    row1: i32,
    w: usize,
}

/// A convex polygon of at most 8 vertices (a triangle clipped by 5 planes).
#[derive(Clone, Copy)]
struct Poly {
    v: [VOut; 8],
    n: usize,
}

/// Clip a convex polygon against the plane `dot(plane.0, p) + plane.1 >= 0`.
fn clip_poly(src: &Poly, plane: (Vec3, f32)) -> Poly {
    let mut dst = Poly {
        v: [VOut::default(); 8],
        n: 0,
    };
    let d = |v: &VOut| plane.0.dot(v.p) + plane.1;
    for i in 0..src.n {
        let a = &src.v[i];
        let b = &src.v[(i + 1) % src.n];
        let da = d(a);
        let db = d(b);
        if da >= 0.0 && dst.n < 8 {
            dst.v[dst.n] = *a;
            dst.n += 1;
        }
        if (da >= 0.0) != (db >= 0.0) && dst.n < 8 {
            let t = da / (da - db);
            dst.v[dst.n] = a.lerp(b, t);
            dst.n += 1;
        }
    }
    dst
}

type VertexLighting<'a> = Option<(&'a [CamLight], f32)>;

fn setup_triangle(
    out: &mut Vec<Tri>,
    v: [VOut; 3],
    faces: Faces,
    pr: &Proj,
    mat: u32,
    id: u16,
    vl: VertexLighting,
) {
    // Facing in camera space: the front side's normal points toward the camera.
    let fnrm = (v[1].p - v[0].p).cross(v[2].p - v[0].p);
    let facing = fnrm.dot(v[0].p);
    if !facing.is_finite() || facing == 0.0 {
        return;
    }
    let back = facing > 0.0;
    if back && faces == Faces::CullBack {
        return;
    }
    let mut v = v;
    if back {
        for x in &mut v {
            x.n = -x.n;
        }
    }
    let inside = |p: Vec3| {
        if p.z < pr.near {
            return false;
        }
        let u = pr.fx * p.x / p.z + pr.cx;
        let w = pr.fy * p.y / p.z + pr.cy;
        u > -GUARD && u < pr.w as f32 + GUARD && w > -GUARD && w < pr.h as f32 + GUARD
    };
    if v.iter().all(|x| inside(x.p)) {
        emit(out, &v, pr, mat, id, vl);
        return;
    }
    if v.iter().all(|x| x.p.z < pr.near) {
        return;
    }
    // Clip against the near plane and the guard band (planes through the camera centre).
    let planes = [
        (Vec3::Z, -pr.near),
        (Vec3::new(pr.fx, 0.0, pr.cx + GUARD * 0.5), 0.0),
        (
            Vec3::new(-pr.fx, 0.0, pr.w as f32 + GUARD * 0.5 - pr.cx),
            0.0,
        ),
        (Vec3::new(0.0, pr.fy, pr.cy + GUARD * 0.5), 0.0),
        (
            Vec3::new(0.0, -pr.fy, pr.h as f32 + GUARD * 0.5 - pr.cy),
            0.0,
        ),
    ];
    let mut a = Poly {
        v: [VOut::default(); 8],
        n: 3,
    };
    a.v[..3].copy_from_slice(&v);
    for pl in planes {
        a = clip_poly(&a, pl);
        if a.n < 3 {
            return;
        }
    }
    for i in 1..a.n - 1 {
        emit(out, &[a.v[0], a.v[i], a.v[i + 1]], pr, mat, id, vl);
    }
}

#[inline]
fn emit(out: &mut Vec<Tri>, v: &[VOut; 3], pr: &Proj, mat: u32, id: u16, vl: VertexLighting) {
    let mut xs = [0i64; 3];
    let mut ys = [0i64; 3];
    let mut iz = [0f32; 3];
    for k in 0..3 {
        let p = v[k].p;
        let inv = 1.0 / p.z;
        iz[k] = inv;
        xs[k] = ((pr.fx * p.x * inv + pr.cx) * SUB as f32).round() as i64;
        ys[k] = ((pr.fy * p.y * inv + pr.cy) * SUB as f32).round() as i64;
    }
    let mut area = (xs[1] - xs[0]) * (ys[2] - ys[0]) - (ys[1] - ys[0]) * (xs[2] - xs[0]);
    if area == 0 {
        return;
    }
    let mut order = [0usize, 1, 2];
    if area < 0 {
        order = [0, 2, 1];
        area = -area;
    }
    let xs = order.map(|k| xs[k]);
    let ys = order.map(|k| ys[k]);
    // Inclusive sample bbox (samples at integer positions * SUB).
    let floor_div = |a: i64| a >> SUB_BITS;
    let ceil_div = |a: i64| -((-a) >> SUB_BITS);
    let bx0 = ceil_div(*xs.iter().min().unwrap()).max(0);
    let by0 = ceil_div(*ys.iter().min().unwrap()).max(0);
    let bx1 = floor_div(*xs.iter().max().unwrap()).min(pr.w as i64 - 1);
    let by1 = floor_div(*ys.iter().max().unwrap()).min(pr.h as i64 - 1);
    if bx0 > bx1 || by0 > by1 {
        return;
    }
    let mut e0 = [0i64; 3];
    let mut a = [0i64; 3];
    let mut b = [0i64; 3];
    let px = bx0 * SUB;
    let py = by0 * SUB;
    for k in 0..3 {
        // Edge opposite vertex k, from vertex k+1 to k+2.
        let (ia, ib) = ((k + 1) % 3, (k + 2) % 3);
        let dx = xs[ib] - xs[ia];
        let dy = ys[ib] - ys[ia];
        let e = dx * (py - ys[ia]) - dy * (px - xs[ia]);
        // Fill rule: a sample exactly on an edge belongs to the triangle for which the
        // edge runs in this direction class; the neighbour sees the reverse direction.
        let include = dy > 0 || (dy == 0 && dx < 0);
        e0[k] = if include { e } else { e - 1 };
        a[k] = -dy * SUB;
        b[k] = dx * SUB;
    }
    let iz = order.map(|k| iz[k]);
    let lit = match vl {
        Some((lights, ambient)) => {
            order.map(|k| lambert(lights, ambient, v[k].p, v[k].n.normalize_or_zero()))
        }
        None => [0.0; 3],
    };
    let inv = 1.0 / area as f64;
    let lc = [(e0[0] as f64 * inv) as f32, (e0[1] as f64 * inv) as f32];
    let lx = [(a[0] as f64 * inv) as f32, (a[1] as f64 * inv) as f32];
    let ly = [(b[0] as f64 * inv) as f32, (b[1] as f64 * inv) as f32];
    out.push(Tri {
        lc,
        lx,
        ly,
        e0,
        a,
        b,
        x0: bx0 as i32,
        y0: by0 as i32,
        x1: bx1 as i32,
        y1: by1 as i32,
        inv_area: 1.0 / area as f32,
        iz: [iz[0], iz[1], iz[2]],
        n: order.map(|k| v[k].n),
        lit,
        uv: order.map(|k| v[k].uv),
        mat,
        id,
    });
}

#[inline]
fn raster_triangle(t: &Tri, ti: u32, st: &mut Strip) {
    let y_start = t.y0.max(st.row0);
    let y_end = t.y1.min(st.row1);
    if y_start > y_end {
        return;
    }
    let dy = (y_start - t.y0) as i64;
    let mut r = [
        t.e0[0] + t.b[0] * dy,
        t.e0[1] + t.b[1] * dy,
        t.e0[2] + t.b[2] * dy,
    ];
    let width = (t.x1 - t.x0) as i64;
    // Inverse depth is affine in the sample position: iz = iz_c + iz_x * x + iz_y * y.
    let k1 = t.inv_area * (t.iz[0] - t.iz[2]);
    let k2 = t.inv_area * (t.iz[1] - t.iz[2]);
    for y in y_start..=y_end {
        // Span of samples inside all three edges: for edge k, w(x) = r + a*x >= 0.
        let mut lo = 0i64;
        let mut hi = width;
        for (&rk, &ak) in r.iter().zip(&t.a) {
            if ak == 0 {
                if rk < 0 {
                    hi = -1;
                }
            } else if ak > 0 {
                if rk < 0 {
                    lo = lo.max((-rk + ak - 1) / ak);
                }
            } else if rk < 0 {
                hi = -1;
            } else {
                hi = hi.min(rk / -ak);
            }
        }
        if lo <= hi {
            let row = (y - st.row0) as usize * st.w + t.x0 as usize;
            // iz at the span start and its step per sample, in f32 from exact integers.
            let w0 = (r[0] + t.a[0] * lo) as f32;
            let w1 = (r[1] + t.a[1] * lo) as f32;
            let mut iz = t.iz[2] + k1 * w0 + k2 * w1;
            let step = k1 * t.a[0] as f32 + k2 * t.a[1] as f32;
            let izs = &mut st.iz[row + lo as usize..=row + hi as usize];
            let trs = &mut st.tri[row + lo as usize..=row + hi as usize];
            for (zb, tb) in izs.iter_mut().zip(trs.iter_mut()) {
                if iz > *zb {
                    *zb = iz;
                    *tb = ti;
                }
                iz += step;
            }
        }
        r[0] += t.b[0];
        r[1] += t.b[1];
        r[2] += t.b[2];
    }
}

/// Shade triangle `t` at sample-space position `(x, y)`.
#[inline]
fn shade(ctx: &Ctx, t: &Tri, x: f32, y: f32) -> Vec3 {
    let dx = x - t.x0 as f32;
    let dy = y - t.y0 as f32;
    let l0 = t.lc[0] + t.lx[0] * dx + t.ly[0] * dy;
    let l1 = t.lc[1] + t.lx[1] * dx + t.ly[1] * dy;
    let l2 = 1.0 - l0 - l1;
    let iz = (l0 * t.iz[0] + l1 * t.iz[1] + l2 * t.iz[2]).max(1e-30);
    let z = 1.0 / iz;
    let p0 = (l0 * t.iz[0] * z).clamp(0.0, 1.0);
    let p1 = (l1 * t.iz[1] * z).clamp(0.0, 1.0);
    let p2 = (1.0 - p0 - p1).max(0.0);
    let mat = &ctx.mats[t.mat as usize];
    let albedo = match mat.texture {
        Some(tex) => tex.sample(t.uv[0] * p0 + t.uv[1] * p1 + t.uv[2] * p2),
        None => mat.diffuse,
    };
    if ctx.lights.is_empty() {
        return albedo * ctx.ambient;
    }
    if ctx.per_vertex {
        return albedo * (t.lit[0] * p0 + t.lit[1] * p1 + t.lit[2] * p2);
    }
    let n = (t.n[0] * p0 + t.n[1] * p1 + t.n[2] * p2).normalize_or_zero();
    let pr = &ctx.proj;
    let pos = Vec3::new((x - pr.cx) * z / pr.fx, (y - pr.cy) * z / pr.fy, z);
    albedo * lambert(ctx.lights, ctx.ambient, pos, n)
}

/// Ambient plus the Lambert term of each light at camera-space `pos` with unit normal `n`.
#[inline]
fn lambert(lights: &[CamLight], ambient: f32, pos: Vec3, n: Vec3) -> f32 {
    let mut light = ambient;
    for l in lights {
        let d = l.p - pos;
        let d2 = d.length_squared();
        let ndl = n.dot(d);
        if ndl > 0.0 && d2 > 0.0 {
            let att = if l.dist > 0.0 {
                l.dist / (l.dist + d2)
            } else {
                1.0
            };
            light += l.energy * att * ndl / d2.sqrt();
        }
    }
    light
}

struct Resolve<'a> {
    ctx: &'a Ctx<'a>,
    sw: usize,
    s: usize,
    lut: &'a [u8],
    srgb: bool,
    background: Background,
}

impl Resolve<'_> {
    #[inline]
    fn encode(&self, c: f32) -> u8 {
        let c = c.clamp(0.0, 1.0);
        if self.srgb {
            self.lut[(c * (LUT_N - 1) as f32 + 0.5) as usize]
        } else {
            (c * 255.0 + 0.5) as u8
        }
    }

    /// One output row: for each pixel, every distinct visible triangle among its samples is
    /// shaded once, at the mean position of its samples, and weighted by its sample count.
    /// Output row `y` of a strip whose sample buffers are `izb`, `trib`.
    /// `ys0` is the strip's first sample row in the frame.
    #[allow(clippy::too_many_arguments)]
    fn row(
        &self,
        izb: &[f32],
        trib: &[u32],
        y: usize,
        ys0: usize,
        rgba: &mut [u8],
        depth: &mut [f32],
        mask: &mut [u16],
    ) {
        let s = self.s;
        let total = (s * s) as f32;
        let bg_lin = match self.background {
            Background::Color(c) => Some(if self.srgb {
                Vec3::new(
                    srgb_to_linear(c.x),
                    srgb_to_linear(c.y),
                    srgb_to_linear(c.z),
                )
            } else {
                c
            }),
            Background::Transparent => None,
        };
        // Distinct triangles of a pixel: (tri, count, sum x, sum y).
        let mut groups: [(u32, u32, f32, f32); 64] = [(0, 0, 0.0, 0.0); 64];
        for x in 0..depth.len() {
            let mut ng = 0usize;
            let mut cov = 0usize;
            let mut best_iz = 0f32;
            let mut best_tri = u32::MAX;
            let first = trib[y * s * self.sw + x * s];
            // Fast path: all samples of the pixel show the same triangle.
            let mut uniform = first != u32::MAX;
            if uniform && s > 1 {
                'check: for sy in 0..s {
                    let base = (y * s + sy) * self.sw + x * s;
                    for &t in &trib[base..base + s] {
                        if t != first {
                            uniform = false;
                            break 'check;
                        }
                    }
                }
            }
            if uniform {
                cov = s * s;
                best_tri = first;
                for sy in 0..s {
                    let base = (y * s + sy) * self.sw + x * s;
                    for &iz in &izb[base..base + s] {
                        best_iz = best_iz.max(iz);
                    }
                }
            } else {
                for sy in 0..s {
                    let base = (y * s + sy) * self.sw + x * s;
                    for sx in 0..s {
                        let i = base + sx;
                        let t = trib[i];
                        if t == u32::MAX {
                            continue;
                        }
                        cov += 1;
                        let iz = izb[i];
                        if iz > best_iz {
                            best_iz = iz;
                            best_tri = t;
                        }
                        let (fx, fy) = ((x * s + sx) as f32, (ys0 + y * s + sy) as f32);
                        match groups[..ng].iter_mut().find(|g| g.0 == t) {
                            Some(g) => {
                                g.1 += 1;
                                g.2 += fx;
                                g.3 += fy;
                            }
                            None => {
                                if ng < groups.len() {
                                    groups[ng] = (t, 1, fx, fy);
                                    ng += 1;
                                } else {
                                    groups[0].1 += 1;
                                    groups[0].2 += fx;
                                    groups[0].3 += fy;
                                }
                            }
                        }
                    }
                }
            }
            let px = &mut rgba[x * 4..x * 4 + 4];
            if cov == 0 {
                if let Some(bg) = bg_lin {
                    px.copy_from_slice(&[
                        self.encode(bg.x),
                        self.encode(bg.y),
                        self.encode(bg.z),
                        255,
                    ]);
                }
                continue;
            }
            let mut sum = Vec3::ZERO;
            if uniform {
                let c = (s - 1) as f32 * 0.5;
                let t = &self.ctx.tris[first as usize];
                let (px, py) = ((x * s) as f32 + c, (ys0 + y * s) as f32 + c);
                sum = shade(self.ctx, t, px, py) * total;
            } else {
                for g in &groups[..ng] {
                    let c = g.1 as f32;
                    let t = &self.ctx.tris[g.0 as usize];
                    sum += shade(self.ctx, t, g.2 / c, g.3 / c) * c;
                }
            }
            let a = cov as f32 / total;
            if 2 * cov >= s * s {
                mask[x] = self.ctx.tris[best_tri as usize].id;
                depth[x] = 1.0 / best_iz;
            }
            match bg_lin {
                Some(bg) => {
                    let c = sum / total + bg * (1.0 - a);
                    px.copy_from_slice(&[
                        self.encode(c.x),
                        self.encode(c.y),
                        self.encode(c.z),
                        255,
                    ]);
                }
                None => {
                    let c = sum / cov as f32;
                    px.copy_from_slice(&[
                        self.encode(c.x),
                        self.encode(c.y),
                        self.encode(c.z),
                        (a * 255.0 + 0.5) as u8,
                    ]);
                }
            }
        }
    }
}
