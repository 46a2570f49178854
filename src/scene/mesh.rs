//! Triangle meshes: OBJ (via `tobj`, with MTL diffuse colours and diffuse texture maps),
//! binary/ASCII STL ([`super::stl`]), PLY ([`super::ply`]), bounds, normalisation and axis
//! conversion.
//!
//! Coordinates are taken as the file stores them, with +Z up (as the PoseFromShape render
//! scripts import ObjectNet3D/Pascal3D models with `axis_forward='-Y', axis_up='Z'`).
//! [`Up::Y`] converts a Y-up file the way Blender's OBJ importer does by default
//! (`axis_forward='-Z', axis_up='Y'`): `(x, y, z)_file -> (x, -z, y)`.
//!
//! Robustness: triangles that reference a non-finite vertex, and zero-area (degenerate)
//! triangles, are skipped (with one warning on stderr giving the counts); a file left with no
//! triangle is an error. A missing MTL or texture file falls back to the diffuse colour (or
//! the default grey) with a warning on stderr. Out-of-range indices are reported by name.

use crate::{Error, Result};
use glam::{Affine3A, Vec2, Vec3};
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// Reflectance used when a file gives no material: Blender's default material
/// (diffuse colour 0.8 times diffuse intensity 0.8).
pub const DEFAULT_ALBEDO: f32 = 0.64;

/// sRGB transfer function (display-encoded `[0, 1]` -> linear).
#[inline]
pub fn srgb_to_linear(c: f32) -> f32 {
    if c <= 0.04045 {
        c / 12.92
    } else {
        ((c + 0.055) / 1.055).powf(2.4)
    }
}

/// Inverse sRGB transfer function (linear -> display-encoded `[0, 1]`).
#[inline]
pub fn linear_to_srgb(c: f32) -> f32 {
    if c <= 0.003_130_8 {
        c * 12.92
    } else {
        1.055 * c.powf(1.0 / 2.4) - 0.055
    }
}

/// An 8-bit sRGB texture, row 0 at the top of the image; sampled in linear light.
#[derive(Clone, Debug)]
pub struct Texture {
    pub width: u32,
    pub height: u32,
    /// `width * height` sRGB texels (RGB + padding), row-major from the top row.
    pub texels: Vec<[u8; 4]>,
    /// sRGB byte -> linear.
    lut: Box<[f32; 256]>,
}

impl Texture {
    /// From an 8-bit sRGB image (the usual PNG/JPEG content).
    pub fn from_rgb8(img: &image::RgbImage) -> Result<Texture> {
        let (w, h) = img.dimensions();
        if w == 0 || h == 0 {
            return Err(Error::invalid("texture has zero size"));
        }
        if (w as u64) * (h as u64) > (1 << 28) {
            return Err(Error::invalid(format!("texture {w}x{h} is too large")));
        }
        let mut lut = Box::new([0f32; 256]);
        for (i, l) in lut.iter_mut().enumerate() {
            *l = srgb_to_linear(i as f32 / 255.0);
        }
        let texels = img.pixels().map(|p| [p[0], p[1], p[2], 255]).collect();
        Ok(Texture {
            width: w,
            height: h,
            texels,
            lut,
        })
    }

    /// Load a PNG/JPEG/BMP/WebP file.
    pub fn load(path: &Path) -> Result<Texture> {
        let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
        let img = crate::yolo::jpeg::decode_image(&bytes, false)
            .map_err(|e| Error::format(path.display(), format!("cannot decode texture: {e}")))?;
        Texture::from_rgb8(&img.to_rgb8())
    }

    /// Bilinear sample at texture coordinates `uv` (OBJ convention: v = 0 at the bottom row),
    /// repeating outside `[0, 1)`. Texel centres are at `(i + 0.5) / width`.
    #[inline]
    pub fn sample(&self, uv: Vec2) -> Vec3 {
        let w = self.width as i32;
        let h = self.height as i32;
        let x = uv.x * w as f32 - 0.5;
        let y = (1.0 - uv.y) * h as f32 - 0.5;
        if !x.is_finite() || !y.is_finite() {
            return Vec3::ZERO;
        }
        // Fast floor (the baseline x86-64 target has no rounding instruction).
        let ffloor = |v: f32| {
            let i = v as i32;
            if (i as f32) > v { i - 1 } else { i }
        };
        if x.abs() > 1e8 || y.abs() > 1e8 {
            return Vec3::ZERO;
        }
        let xi = ffloor(x);
        let yi = ffloor(y);
        let fx = x - xi as f32;
        let fy = y - yi as f32;
        let wrap = |i: i32, n: i32| {
            if (i as u32) < n as u32 {
                i
            } else {
                i.rem_euclid(n)
            }
        };
        let x0 = wrap(xi, w);
        let y0 = wrap(yi, h);
        let x1 = if x0 + 1 == w { 0 } else { x0 + 1 };
        let y1 = if y0 + 1 == h { 0 } else { y0 + 1 };
        let t = |xx: i32, yy: i32| {
            let p = self.texels[(yy * w + xx) as usize];
            Vec3::new(
                self.lut[p[0] as usize],
                self.lut[p[1] as usize],
                self.lut[p[2] as usize],
            )
        };
        let top = t(x0, y0).lerp(t(x1, y0), fx);
        let bot = t(x0, y1).lerp(t(x1, y1), fx);
        top.lerp(bot, fy)
    }
}

/// Surface appearance: a Lambertian diffuse colour (linear RGB), optionally a texture that
/// replaces it (as Blender's image texture with colour influence 1).
#[derive(Clone, Debug)]
pub struct Material {
    pub name: String,
    /// Linear-light diffuse reflectance.
    pub diffuse: Vec3,
    pub texture: Option<Arc<Texture>>,
}

impl Default for Material {
    fn default() -> Self {
        Material {
            name: "default".into(),
            diffuse: Vec3::splat(DEFAULT_ALBEDO),
            texture: None,
        }
    }
}

/// One object/group of a mesh file: its own vertex arrays and one material.
#[derive(Clone, Debug)]
pub struct Part {
    pub name: String,
    pub positions: Vec<Vec3>,
    /// One unit normal per position (computed, area-weighted, when the file has none).
    pub normals: Vec<Vec3>,
    /// One per position when the file has texture coordinates, else empty.
    pub uvs: Vec<Vec2>,
    /// Triangles, indices into `positions`.
    pub triangles: Vec<[u32; 3]>,
    pub material: Material,
}

/// A triangle mesh made of parts (OBJ objects/groups, or a single STL solid).
#[derive(Clone, Debug, Default)]
pub struct Mesh {
    pub parts: Vec<Part>,
}

/// Axis convention of a mesh file.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Up {
    /// The file is +Z up: coordinates are used as they are.
    #[default]
    Z,
    /// The file is +Y up: converted with `(x, y, z) -> (x, -z, y)`.
    Y,
}

impl std::str::FromStr for Up {
    type Err = Error;
    fn from_str(s: &str) -> Result<Up> {
        match s.to_ascii_lowercase().as_str() {
            "z" | "+z" => Ok(Up::Z),
            "y" | "+y" => Ok(Up::Y),
            _ => Err(Error::invalid(format!(
                "up axis must be 'y' or 'z', got {s:?}"
            ))),
        }
    }
}

/// Axis-aligned bounding box.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Aabb {
    pub min: Vec3,
    pub max: Vec3,
}

impl Aabb {
    pub fn center(&self) -> Vec3 {
        0.5 * (self.min + self.max)
    }
    pub fn size(&self) -> Vec3 {
        self.max - self.min
    }
}

/// Statistics of what a loader skipped.
#[derive(Default)]
struct Skipped {
    non_finite: usize,
    degenerate: usize,
}

impl Skipped {
    fn warn(&self, what: &str) {
        if self.non_finite > 0 || self.degenerate > 0 {
            eprintln!(
                "warning: {what}: skipped {} triangle(s) with non-finite vertices and {} degenerate (zero-area) triangle(s)",
                self.non_finite, self.degenerate
            );
        }
    }
}

impl Part {
    /// Build a part from raw arrays, validating indices, dropping triangles with non-finite
    /// or coincident vertices, and computing normals when `normals` is empty.
    pub fn new(
        name: impl Into<String>,
        positions: Vec<Vec3>,
        normals: Vec<Vec3>,
        uvs: Vec<Vec2>,
        triangles: Vec<[u32; 3]>,
        material: Material,
    ) -> Result<Part> {
        let name = name.into();
        let mut skipped = Skipped::default();
        let part = Part::build(
            &name,
            positions,
            normals,
            uvs,
            triangles,
            material,
            &mut skipped,
        )?;
        skipped.warn(&name);
        Ok(part)
    }

    fn build(
        name: &str,
        positions: Vec<Vec3>,
        normals: Vec<Vec3>,
        uvs: Vec<Vec2>,
        triangles: Vec<[u32; 3]>,
        material: Material,
        skipped: &mut Skipped,
    ) -> Result<Part> {
        let n = positions.len();
        if n > u32::MAX as usize {
            return Err(Error::invalid(format!("{name}: too many vertices ({n})")));
        }
        if !normals.is_empty() && normals.len() != n {
            return Err(Error::shape(format!("{name}: normals"), n, normals.len()));
        }
        if !uvs.is_empty() && uvs.len() != n {
            return Err(Error::shape(
                format!("{name}: texture coordinates"),
                n,
                uvs.len(),
            ));
        }
        let mut kept = Vec::with_capacity(triangles.len());
        for (t, tri) in triangles.iter().enumerate() {
            if let Some(&bad) = tri.iter().find(|&&i| i as usize >= n) {
                return Err(Error::format(
                    name,
                    format!(
                        "triangle {t} references vertex {bad}, but there are only {n} vertices"
                    ),
                ));
            }
            let [a, b, c] = tri.map(|i| positions[i as usize]);
            if !(a.is_finite() && b.is_finite() && c.is_finite()) {
                skipped.non_finite += 1;
                continue;
            }
            let cross = (b - a).cross(c - a);
            let scale = (b - a).length_squared().max((c - a).length_squared());
            // Zero area relative to the triangle's own size (f32 round-off level).
            if !(cross.length_squared() > scale * scale * 1e-14) {
                skipped.degenerate += 1;
                continue;
            }
            kept.push(*tri);
        }
        let normals = if normals.is_empty() || normals.iter().any(|v| !v.is_finite()) {
            vertex_normals(&positions, &kept)
        } else {
            normals
                .into_iter()
                .map(|v| v.try_normalize().unwrap_or(Vec3::Z))
                .collect()
        };
        let uvs = if uvs.iter().any(|v| !v.is_finite()) {
            uvs.into_iter()
                .map(|v| if v.is_finite() { v } else { Vec2::ZERO })
                .collect()
        } else {
            uvs
        };
        Ok(Part {
            name: name.to_string(),
            positions,
            normals,
            uvs,
            triangles: kept,
            material,
        })
    }

    /// Apply an affine transform to positions and normals.
    pub fn transform(&mut self, m: &Affine3A) {
        let nm = glam::Mat3::from(m.matrix3).inverse().transpose();
        for p in &mut self.positions {
            *p = m.transform_point3(*p);
        }
        for n in &mut self.normals {
            *n = (nm * *n).try_normalize().unwrap_or(Vec3::Z);
        }
    }
}

/// `(x, y, z) -> (x, -z, y)`, a +Y-up file's axes as +Z-up ([`Up::Y`]); its columns are the
/// images of the file's x, y, z axes.
fn y_up_to_z_up() -> glam::Mat3 {
    glam::Mat3::from_cols(Vec3::X, Vec3::Z, -Vec3::Y)
}

/// Area-weighted vertex normals; vertices used by no triangle get +Z.
pub fn vertex_normals(positions: &[Vec3], triangles: &[[u32; 3]]) -> Vec<Vec3> {
    let mut acc = vec![Vec3::ZERO; positions.len()];
    for t in triangles {
        let [a, b, c] = t.map(|i| positions[i as usize]);
        let n = (b - a).cross(c - a); // length = twice the area
        for &i in t {
            acc[i as usize] += n;
        }
    }
    acc.into_iter()
        .map(|n| n.try_normalize().unwrap_or(Vec3::Z))
        .collect()
}

/// The file formats [`Mesh::load`] reads.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum MeshFormat {
    Obj,
    Stl,
    Ply,
}

impl MeshFormat {
    /// By extension, else by content.
    fn of(path: &Path) -> Result<MeshFormat> {
        let ext = path
            .extension()
            .and_then(|e| e.to_str())
            .map(|e| e.to_ascii_lowercase());
        Ok(match ext.as_deref() {
            Some("stl") => MeshFormat::Stl,
            Some("obj") => MeshFormat::Obj,
            Some("ply") => MeshFormat::Ply,
            _ => {
                // The first 4 KB (past any blank lines before an ASCII STL's `solid`) and
                // the length tell the formats apart; the loader reads the file itself.
                use std::io::Read;
                let io = |e| Error::io(path, e);
                let f = std::fs::File::open(path).map_err(io)?;
                let len = f.metadata().map_err(io)?.len();
                let mut head = Vec::with_capacity(4096);
                f.take(4096).read_to_end(&mut head).map_err(io)?;
                if super::ply::looks_like_ply(&head) {
                    MeshFormat::Ply
                } else if super::stl::looks_like_stl_head(&head, len) {
                    MeshFormat::Stl
                } else {
                    MeshFormat::Obj
                }
            }
        })
    }
}

/// Options for [`Mesh::load`].
#[derive(Clone, Copy, Debug, Default)]
pub struct LoadOptions {
    pub up: Up,
}

impl Mesh {
    /// Load an OBJ, STL or PLY file (chosen by extension; files without a known extension
    /// are sniffed: PLY when the first line is `ply`, STL when they start with `solid` or
    /// have the exact binary STL size, else OBJ).
    pub fn load(path: impl AsRef<Path>, opts: &LoadOptions) -> Result<Mesh> {
        let path = path.as_ref();
        let mut mesh = match MeshFormat::of(path)? {
            MeshFormat::Stl => super::stl::load_stl(path)?,
            MeshFormat::Ply => super::ply::load_ply(path)?,
            MeshFormat::Obj => load_obj(path)?,
        };
        if opts.up == Up::Y {
            mesh.convert_y_up();
        }
        Ok(mesh)
    }

    /// The vertices of a mesh file as points (a PointCloud pose checkpoint's input), as
    /// PoseFromShape's `read_pointcloud` takes them (`pymesh.load_mesh(path).vertices`):
    /// every vertex a PLY or OBJ file lists, in file order, faces or not (an OBJ's `v`
    /// lines, not the per-corner copies a textured OBJ's faces make); an STL's triangle
    /// corners. `opts.up` applied.
    pub fn load_points(path: impl AsRef<Path>, opts: &LoadOptions) -> Result<Vec<Vec3>> {
        let path = path.as_ref();
        let mut pts = match MeshFormat::of(path)? {
            MeshFormat::Ply => super::ply::load_ply_points(path)?,
            MeshFormat::Obj => obj_vertices(path)?,
            MeshFormat::Stl => {
                let mesh = Mesh::load(path, &LoadOptions::default())?;
                mesh.parts.into_iter().flat_map(|p| p.positions).collect()
            }
        };
        if opts.up == Up::Y {
            let m = y_up_to_z_up();
            for p in &mut pts {
                *p = m * *p;
            }
        }
        Ok(pts)
    }

    /// Number of triangles over all parts.
    pub fn triangle_count(&self) -> usize {
        self.parts.iter().map(|p| p.triangles.len()).sum()
    }

    /// Number of vertices over all parts.
    pub fn vertex_count(&self) -> usize {
        self.parts.iter().map(|p| p.positions.len()).sum()
    }

    /// Bounds of the vertices used by triangles (`None` for an empty mesh).
    pub fn bounds(&self) -> Option<Aabb> {
        let mut min = Vec3::splat(f32::INFINITY);
        let mut max = Vec3::splat(f32::NEG_INFINITY);
        let mut any = false;
        for p in &self.parts {
            for t in &p.triangles {
                for &i in t {
                    let v = p.positions[i as usize];
                    min = min.min(v);
                    max = max.max(v);
                    any = true;
                }
            }
        }
        any.then_some(Aabb { min, max })
    }

    /// Apply an affine transform to every part.
    pub fn transform(&mut self, m: &Affine3A) {
        for p in &mut self.parts {
            p.transform(m);
        }
    }

    /// Convert a +Y-up mesh to +Z-up: `(x, y, z) -> (x, -z, y)`.
    pub fn convert_y_up(&mut self) {
        self.transform(&Affine3A::from_mat3(y_up_to_z_up()));
    }

    /// The reference normalisation: scale uniformly about the origin so that the largest
    /// bounding-box dimension is 1; no recentring. Returns the scale applied.
    pub fn scale_to_unit(&mut self) -> f32 {
        let Some(b) = self.bounds() else { return 1.0 };
        let d = b.size().max_element();
        if !(d > 0.0) || !d.is_finite() {
            return 1.0;
        }
        let s = 1.0 / d;
        self.transform(&Affine3A::from_scale(Vec3::splat(s)));
        s
    }

    /// Centre on the bounding-box centre, then scale the largest dimension to 1 (for CAD
    /// models in arbitrary units and origins). Returns the transform applied.
    pub fn normalize(&mut self) -> Affine3A {
        let Some(b) = self.bounds() else {
            return Affine3A::IDENTITY;
        };
        let d = b.size().max_element();
        let s = if d > 0.0 && d.is_finite() {
            1.0 / d
        } else {
            1.0
        };
        let m = Affine3A::from_scale(Vec3::splat(s)) * Affine3A::from_translation(-b.center());
        self.transform(&m);
        m
    }

    /// True when some part has a texture and texture coordinates.
    pub fn is_textured(&self) -> bool {
        self.parts
            .iter()
            .any(|p| p.material.texture.is_some() && !p.uvs.is_empty())
    }
}

fn tobj_error(path: &Path, e: tobj::LoadError) -> Error {
    match e {
        tobj::LoadError::ReadError => Error::format(
            path.display(),
            "not a text OBJ file (read error or invalid UTF-8)",
        ),
        other => Error::format(path.display(), format!("invalid OBJ: {other}")),
    }
}

/// The file an MTL `map_Kd` (or OBJ `mtllib`) line names, found the way files exported on
/// other machines need: MTL options (`-bm 1`, `-o u v w`, ...) skipped, a name with spaces
/// kept whole, `\` taken as a separator (Windows exporters), and where the path does not exist
/// as written, its components matched without regard to case, then the bare file name beside
/// the OBJ (an absolute path from the exporting machine, or a moved texture folder). Returns
/// the path as written (joined to `dir`) when nothing matches, for the error message.
pub fn resolve_asset(dir: &Path, spec: &str) -> PathBuf {
    // Options of the MTL spec and how many values each takes (-o, -s, -t: up to three).
    let mut words = spec.split_whitespace().peekable();
    while let Some(&w) = words.peek() {
        let n = match w {
            "-blendu" | "-blendv" | "-bm" | "-boost" | "-cc" | "-clamp" | "-imfchan"
            | "-texres" | "-type" => 1,
            "-mm" => 2,
            "-o" | "-s" | "-t" => 3,
            _ => break,
        };
        words.next();
        for _ in 0..n {
            let numeric = words.peek().is_some_and(|v| v.parse::<f64>().is_ok());
            if n == 3 && !numeric {
                break;
            }
            words.next();
        }
    }
    let name = words.collect::<Vec<_>>().join(" ").replace('\\', "/");
    let written = dir.join(&name);
    if written.is_file() {
        return written;
    }
    // Component by component, each matched exactly or else without regard to case.
    let find_in = |d: &Path, part: &str| -> Option<PathBuf> {
        let exact = d.join(part);
        if exact.exists() {
            return Some(exact);
        }
        std::fs::read_dir(d).ok()?.flatten().find_map(|e| {
            let f = e.file_name();
            f.to_str()
                .is_some_and(|f| f.eq_ignore_ascii_case(part))
                .then(|| e.path())
        })
    };
    let parts: Vec<&str> = name
        .split('/')
        .filter(|p| !p.is_empty() && *p != ".")
        .collect();
    let mut at = Some(if name.starts_with('/') {
        PathBuf::from("/")
    } else {
        dir.to_path_buf()
    });
    for part in &parts {
        at = at.and_then(|d| {
            if *part == ".." {
                Some(d.join(".."))
            } else {
                find_in(&d, part)
            }
        });
    }
    if let Some(p) = at.filter(|p| p.is_file()) {
        return p;
    }
    // The bare file name beside the OBJ.
    parts
        .last()
        .and_then(|f| find_in(dir, f))
        .filter(|p| p.is_file())
        .unwrap_or(written)
}

/// An MTL file through tobj, refusing first the colour lines (`Ka`, `Kd`, `Ks`, `Ke`) with
/// fewer than three values, which tobj 4.0 panics on instead of reporting.
fn load_mtl_checked(path: &Path) -> tobj::MTLLoadResult {
    let bytes = std::fs::read(path).map_err(|_| tobj::LoadError::OpenFileFailed)?;
    let text = std::str::from_utf8(&bytes).map_err(|_| tobj::LoadError::ReadError)?;
    for line in text.lines() {
        let mut words = line.split_whitespace();
        if matches!(words.next(), Some("Ka" | "Kd" | "Ks" | "Ke")) && words.count() < 3 {
            return Err(tobj::LoadError::MaterialParseError);
        }
    }
    tobj::load_mtl_buf(&mut std::io::BufReader::new(text.as_bytes()))
}

/// The `v x y z` lines of an OBJ file, in order (a trailing `w` or colour ignored).
fn obj_vertices(path: &Path) -> Result<Vec<Vec3>> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    let text = String::from_utf8_lossy(&bytes);
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let mut w = line.split_whitespace();
        if w.next() != Some("v") {
            continue;
        }
        let mut xyz = [0f32; 3];
        for c in &mut xyz {
            let t = w.next().ok_or_else(|| {
                Error::format(
                    path.display(),
                    format!("line {}: a vertex needs x y z", i + 1),
                )
            })?;
            *c = t.parse().map_err(|_| {
                Error::format(
                    path.display(),
                    format!("line {}: bad coordinate {t:?}", i + 1),
                )
            })?;
        }
        out.push(Vec3::from_array(xyz));
    }
    if out.is_empty() {
        return Err(Error::format(path.display(), "no vertices ('v' lines)"));
    }
    Ok(out)
}

/// Load a Wavefront OBJ with its MTL materials and diffuse textures.
pub fn load_obj(path: &Path) -> Result<Mesh> {
    let meta = std::fs::metadata(path).map_err(|e| Error::io(path, e))?;
    if meta.len() == 0 {
        return Err(Error::format(path.display(), "empty file"));
    }
    let opts = tobj::LoadOptions {
        triangulate: true,
        single_index: true,
        ignore_points: true,
        ignore_lines: true,
    };
    let file = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
    let mut reader = std::io::BufReader::new(file);
    let dir = path.parent().unwrap_or(Path::new("."));
    let (models, materials) = tobj::load_obj_buf(&mut reader, &opts, |mtl| {
        load_mtl_checked(&resolve_asset(dir, &mtl.to_string_lossy()))
    })
    .map_err(|e| tobj_error(path, e))?;
    let materials = match materials {
        Ok(m) => m,
        Err(e) => {
            // A missing/broken MTL is only an error for the materials; the geometry is kept.
            let declares_mtl = std::fs::read_to_string(path)
                .map(|s| s.lines().any(|l| l.trim_start().starts_with("mtllib")))
                .unwrap_or(false);
            if declares_mtl {
                eprintln!(
                    "warning: {}: cannot load its MTL file ({e}); using the default material",
                    path.display()
                );
            }
            Vec::new()
        }
    };
    let mut textures: Vec<Option<Arc<Texture>>> = Vec::with_capacity(materials.len());
    let mut mats: Vec<Material> = Vec::with_capacity(materials.len());
    for m in &materials {
        let texture = match m.diffuse_texture.as_deref().map(str::trim) {
            Some(name) if !name.is_empty() => {
                let tpath = resolve_asset(dir, name);
                match Texture::load(&tpath) {
                    Ok(t) => Some(Arc::new(t)),
                    Err(e) => {
                        eprintln!(
                            "warning: material {:?}: texture unusable ({e}); using its diffuse colour",
                            m.name
                        );
                        None
                    }
                }
            }
            _ => None,
        };
        textures.push(texture.clone());
        let diffuse = m
            .diffuse
            .map(|d| Vec3::new(d[0], d[1], d[2]))
            .filter(|d| d.is_finite())
            .map(|d| d.clamp(Vec3::ZERO, Vec3::ONE))
            .unwrap_or(Vec3::splat(DEFAULT_ALBEDO));
        mats.push(Material {
            name: m.name.clone(),
            // Blender's OBJ importer stores Kd as a (scene-linear) material colour.
            diffuse,
            texture,
        });
    }

    let mut mesh = Mesh::default();
    let mut skipped = Skipped::default();
    for model in models {
        let m = model.mesh;
        if m.indices.is_empty() {
            continue;
        }
        let nv = m.positions.len() / 3;
        let positions: Vec<Vec3> = m
            .positions
            .chunks_exact(3)
            .map(|c| Vec3::new(c[0], c[1], c[2]))
            .collect();
        let normals: Vec<Vec3> = if m.normals.len() == nv * 3 {
            m.normals
                .chunks_exact(3)
                .map(|c| Vec3::new(c[0], c[1], c[2]))
                .collect()
        } else {
            Vec::new()
        };
        let uvs: Vec<Vec2> = if m.texcoords.len() == nv * 2 {
            m.texcoords
                .chunks_exact(2)
                .map(|c| Vec2::new(c[0], c[1]))
                .collect()
        } else {
            Vec::new()
        };
        let triangles: Vec<[u32; 3]> = m
            .indices
            .chunks_exact(3)
            .map(|c| [c[0], c[1], c[2]])
            .collect();
        let material = match m.material_id {
            Some(id) if id < mats.len() => mats[id].clone(),
            _ => Material::default(),
        };
        let part = Part::build(
            &model.name,
            positions,
            normals,
            uvs,
            triangles,
            material,
            &mut skipped,
        )
        .map_err(|e| match e {
            Error::Format { msg, .. } => {
                Error::format(path.display(), format!("object {:?}: {msg}", model.name))
            }
            e => e,
        })?;
        if !part.triangles.is_empty() {
            mesh.parts.push(part);
        }
    }
    skipped.warn(&path.display().to_string());
    if mesh.parts.is_empty() {
        return Err(Error::format(
            path.display(),
            "no usable triangles (not an OBJ file, or only degenerate/non-finite faces)",
        ));
    }
    Ok(mesh)
}
