//! PLY (Stanford polygon format) meshes and point clouds: ASCII, binary little- and
//! big-endian (own parser). PoseFromShape's point-cloud shapes are PLY files (its
//! `read_pointcloud` takes every vertex of `compressed.ply`), and so are many scans.
//!
//! Read: the `vertex` element's `x y z` (any numeric type), its normals `nx ny nz` when all
//! three are there, its texture coordinates (`s t`, `u v`, `texture_u texture_v` or
//! `texture_s texture_t`), and the `face` element's `vertex_indices` (or `vertex_index`)
//! list, polygons fanned into triangles as OBJ faces are. Per-corner texture coordinates
//! (`face` `texcoord` lists, as MeshLab writes) split the vertices by corner, keeping the
//! smooth normals of the indexed mesh. `comment TextureFile NAME` (MeshLab, Meshroom) names
//! the texture beside the file. Every other element and property (colours, quality, edges,
//! materials, ...) is read past by its declared type. Vertex colours are not rendered,
//! as Blender's PLY import leaves them out of the material the reference renders with.
//!
//! Counts are checked against the bytes left before anything is allocated; a short file,
//! a count that cannot fit, an index out of range or a malformed header is an error naming
//! the element, record and property.

use super::mesh::{Material, Mesh, Part, Texture, resolve_asset, vertex_normals};
use crate::{Error, Result};
use glam::{Vec2, Vec3};
use std::path::Path;
use std::sync::Arc;

/// Longest header accepted (comments included).
const MAX_HEADER: usize = 1 << 20;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Encoding {
    Ascii,
    LittleEndian,
    BigEndian,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Scalar {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

impl Scalar {
    fn parse(s: &str) -> Option<Scalar> {
        Some(match s {
            "char" | "int8" => Scalar::I8,
            "uchar" | "uint8" => Scalar::U8,
            "short" | "int16" => Scalar::I16,
            "ushort" | "uint16" => Scalar::U16,
            "int" | "int32" => Scalar::I32,
            "uint" | "uint32" => Scalar::U32,
            "float" | "float32" => Scalar::F32,
            "double" | "float64" => Scalar::F64,
            _ => return None,
        })
    }

    fn size(self) -> usize {
        match self {
            Scalar::I8 | Scalar::U8 => 1,
            Scalar::I16 | Scalar::U16 => 2,
            Scalar::I32 | Scalar::U32 | Scalar::F32 => 4,
            Scalar::F64 => 8,
        }
    }

    fn is_int(self) -> bool {
        !matches!(self, Scalar::F32 | Scalar::F64)
    }
}

#[derive(Clone, Copy, Debug)]
enum Kind {
    Scalar(Scalar),
    /// Count type, item type.
    List(Scalar, Scalar),
}

#[derive(Debug)]
struct Property {
    name: String,
    kind: Kind,
}

#[derive(Debug)]
struct Element {
    name: String,
    count: u64,
    props: Vec<Property>,
}

impl Element {
    /// Bytes of the shortest binary record (lists empty).
    fn min_record_bytes(&self) -> usize {
        self.props
            .iter()
            .map(|p| match p.kind {
                Kind::Scalar(s) | Kind::List(s, _) => s.size(),
            })
            .sum()
    }

    /// The first of `names` that is a property of this element and a list (or not).
    fn prop(&self, names: &[&str], list: bool) -> Option<usize> {
        names
            .iter()
            .find_map(|n| self.props.iter().position(|p| p.name == *n))
            .filter(|&i| matches!(self.props[i].kind, Kind::List(..)) == list)
    }
}

struct Header {
    encoding: Encoding,
    elements: Vec<Element>,
    texture_file: Option<String>,
    /// Offset of the first byte after `end_header`'s line.
    data_start: usize,
}

/// True when `bytes` start like a PLY file (`ply` on the first line).
pub fn looks_like_ply(bytes: &[u8]) -> bool {
    bytes.starts_with(b"ply\n") || bytes.starts_with(b"ply\r\n")
}

fn parse_header(bytes: &[u8], what: &str) -> Result<Header> {
    if !looks_like_ply(bytes) {
        return Err(Error::format(
            what,
            "not a PLY file (it does not start with a 'ply' line)",
        ));
    }
    let mut pos = 0usize;
    let mut encoding = None;
    let mut elements: Vec<Element> = Vec::new();
    let mut texture_file = None;
    let mut lineno = 0usize;
    loop {
        if pos >= bytes.len() || pos > MAX_HEADER {
            return Err(Error::format(
                what,
                if pos > MAX_HEADER {
                    "PLY header longer than 1 MB without 'end_header'"
                } else {
                    "truncated PLY header (no 'end_header')"
                },
            ));
        }
        let end = bytes[pos..]
            .iter()
            .position(|&b| b == b'\n')
            .map_or(bytes.len(), |i| pos + i);
        let raw = &bytes[pos..end];
        pos = end + 1;
        lineno += 1;
        // Lossy: a comment in another encoding (Latin-1 exporters) must not sink the file;
        // the keywords are ASCII.
        let line = String::from_utf8_lossy(raw);
        let line = line.strip_suffix('\r').unwrap_or(&line);
        let err = |msg: String| Error::format(what, format!("PLY header line {lineno}: {msg}"));
        let mut words = line.split_ascii_whitespace();
        let Some(key) = words.next() else {
            continue;
        };
        match key {
            "ply" if lineno == 1 => {}
            "comment" => {
                // MeshLab / Meshroom: `comment TextureFile name.png` (the rest of the line).
                let rest = line.trim_start()["comment".len()..].trim_start();
                if let Some(name) = rest.strip_prefix("TextureFile") {
                    let name = name.trim();
                    if !name.is_empty() && texture_file.is_none() {
                        texture_file = Some(name.to_string());
                    }
                }
            }
            "obj_info" => {}
            "format" => {
                let f = words.next().unwrap_or("");
                encoding = Some(match f {
                    "ascii" => Encoding::Ascii,
                    "binary_little_endian" => Encoding::LittleEndian,
                    "binary_big_endian" => Encoding::BigEndian,
                    _ => {
                        return Err(err(format!(
                            "unknown format {f:?} (ascii, binary_little_endian, binary_big_endian)"
                        )));
                    }
                });
                match words.next() {
                    Some("1.0") | Some("1") => {}
                    v => return Err(err(format!("unsupported PLY version {v:?} (1.0)"))),
                }
            }
            "element" => {
                let (Some(name), Some(count)) = (words.next(), words.next()) else {
                    return Err(err("'element' needs a name and a count".into()));
                };
                let count: u64 = count
                    .parse()
                    .map_err(|_| err(format!("bad element count {count:?}")))?;
                elements.push(Element {
                    name: name.to_string(),
                    count,
                    props: Vec::new(),
                });
            }
            "property" => {
                let el = elements
                    .last_mut()
                    .ok_or_else(|| err("'property' before any 'element'".into()))?;
                let ty = words.next().unwrap_or("");
                let kind = if ty == "list" {
                    let (c, i) = (words.next().unwrap_or(""), words.next().unwrap_or(""));
                    let ct = Scalar::parse(c)
                        .filter(|s| s.is_int())
                        .ok_or_else(|| err(format!("bad list count type {c:?}")))?;
                    let it =
                        Scalar::parse(i).ok_or_else(|| err(format!("bad list item type {i:?}")))?;
                    Kind::List(ct, it)
                } else {
                    Kind::Scalar(
                        Scalar::parse(ty)
                            .ok_or_else(|| err(format!("unknown property type {ty:?}")))?,
                    )
                };
                let name = words
                    .next()
                    .ok_or_else(|| err("property without a name".into()))?;
                el.props.push(Property {
                    name: name.to_string(),
                    kind,
                });
            }
            "end_header" => break,
            other => return Err(err(format!("unexpected keyword {other:?}"))),
        }
    }
    let encoding =
        encoding.ok_or_else(|| Error::format(what, "PLY header has no 'format' line"))?;
    Ok(Header {
        encoding,
        elements,
        texture_file,
        data_start: pos,
    })
}

/// Reads the values of the body, one at a time, in the file's encoding.
enum Body<'a> {
    Binary {
        data: &'a [u8],
        pos: usize,
        big: bool,
    },
    Ascii {
        words: std::str::SplitAsciiWhitespace<'a>,
    },
}

/// Where a read failed: element, record, property.
struct At<'a> {
    el: &'a str,
    rec: u64,
    prop: &'a str,
}

impl Body<'_> {
    fn value(&mut self, t: Scalar, at: &At, what: &str) -> Result<f64> {
        let err = |msg: &str| {
            Error::format(
                what,
                format!(
                    "element '{}' record {} property '{}': {msg}",
                    at.el, at.rec, at.prop
                ),
            )
        };
        match self {
            Body::Binary { data, pos, big } => {
                let n = t.size();
                let Some(b) = data.get(*pos..*pos + n) else {
                    return Err(err("truncated file"));
                };
                *pos += n;
                let mut a = [0u8; 8];
                a[..n].copy_from_slice(b);
                if *big {
                    a[..n].reverse();
                }
                Ok(match t {
                    Scalar::I8 => a[0] as i8 as f64,
                    Scalar::U8 => a[0] as f64,
                    Scalar::I16 => i16::from_le_bytes([a[0], a[1]]) as f64,
                    Scalar::U16 => u16::from_le_bytes([a[0], a[1]]) as f64,
                    Scalar::I32 => i32::from_le_bytes([a[0], a[1], a[2], a[3]]) as f64,
                    Scalar::U32 => u32::from_le_bytes([a[0], a[1], a[2], a[3]]) as f64,
                    Scalar::F32 => f32::from_le_bytes([a[0], a[1], a[2], a[3]]) as f64,
                    Scalar::F64 => f64::from_le_bytes(a),
                })
            }
            Body::Ascii { words } => {
                let w = words.next().ok_or_else(|| err("truncated file"))?;
                if t.is_int() {
                    w.parse::<i64>()
                        .map(|v| v as f64)
                        .map_err(|_| err(&format!("{w:?} is not an integer")))
                } else {
                    w.parse::<f64>()
                        .map_err(|_| err(&format!("{w:?} is not a number")))
                }
            }
        }
    }
}

/// The geometry of a PLY file, indexed as stored (triangles fanned from its faces).
#[derive(Clone, Debug, Default)]
pub struct PlyData {
    pub positions: Vec<Vec3>,
    /// One per position when the file has all of `nx ny nz`, else empty.
    pub normals: Vec<Vec3>,
    /// One per position when the file has per-vertex texture coordinates, else empty.
    pub uvs: Vec<Vec2>,
    pub triangles: Vec<[u32; 3]>,
    /// Per triangle corner, when the faces carry `texcoord` lists (else empty).
    pub corner_uvs: Vec<[Vec2; 3]>,
    /// Whether the file declares a `face` element at all.
    pub has_faces: bool,
    /// Faces with fewer than three vertices (skipped).
    pub short_faces: u64,
    /// `comment TextureFile NAME`, as written.
    pub texture_file: Option<String>,
}

/// Parse PLY bytes; `what` names the source in errors.
pub fn parse_ply(bytes: &[u8], what: &str) -> Result<PlyData> {
    let h = parse_header(bytes, what)?;
    let rest = &bytes[h.data_start.min(bytes.len())..];
    let mut body = match h.encoding {
        Encoding::Ascii => Body::Ascii {
            words: std::str::from_utf8(rest)
                .map_err(|_| Error::format(what, "ASCII PLY body is not text"))?
                .split_ascii_whitespace(),
        },
        e => Body::Binary {
            data: rest,
            pos: 0,
            big: e == Encoding::BigEndian,
        },
    };
    let mut out = PlyData {
        texture_file: h.texture_file.clone(),
        ..PlyData::default()
    };
    let mut seen_vertex = false;
    for el in &h.elements {
        // Nothing is allocated for more records than the bytes left can hold (binary: the
        // shortest record; ASCII: at least one byte per value).
        let left = match &body {
            Body::Binary { data, pos, .. } => data.len() - *pos,
            Body::Ascii { .. } => rest.len(),
        };
        let min_rec = match h.encoding {
            Encoding::Ascii => el.props.len().max(1),
            _ => el.min_record_bytes(),
        };
        if min_rec > 0 && el.count > (left / min_rec) as u64 + 1 {
            return Err(Error::format(
                what,
                format!(
                    "element '{}' claims {} records, but only {left} bytes are left (truncated file or bad count)",
                    el.name, el.count
                ),
            ));
        }
        let cap = el.count as usize;
        match el.name.as_str() {
            "vertex" if !seen_vertex => {
                seen_vertex = true;
                read_vertices(el, cap, &mut body, &mut out, what)?;
            }
            "face" if !out.has_faces => {
                out.has_faces = true;
                read_faces(el, cap, &mut body, &mut out, what)?;
            }
            _ => skip_element(el, &mut body, what)?,
        }
    }
    if !seen_vertex {
        return Err(Error::format(what, "PLY file without a 'vertex' element"));
    }
    let nv = out.positions.len();
    if let Some((t, &bad)) = out
        .triangles
        .iter()
        .enumerate()
        .find_map(|(t, tri)| tri.iter().find(|&&i| i as usize >= nv).map(|b| (t, b)))
    {
        return Err(Error::format(
            what,
            format!("triangle {t} references vertex {bad}, but there are only {nv} vertices"),
        ));
    }
    Ok(out)
}

/// What a record walk does with each value of an element ([`walk`]).
trait Visit {
    /// Whether list property `k`'s items are wanted (else a binary list is skipped whole).
    fn wants_list(&self, _k: usize) -> bool {
        false
    }
    /// Scalar property `k` of the current record.
    fn scalar(&mut self, _k: usize, _v: f64) {}
    /// One item of wanted list property `k` of record `rec`.
    fn item(&mut self, _k: usize, _rec: u64, _v: f64) -> Result<()> {
        Ok(())
    }
    /// Record `rec` is complete.
    fn record(&mut self, _rec: u64) -> Result<()> {
        Ok(())
    }
}

/// Read every record of `el` from `body`, handing its values to `v`.
fn walk(el: &Element, body: &mut Body, what: &str, v: &mut impl Visit) -> Result<()> {
    if el.props.is_empty() {
        // No bytes per record, whatever the count claims.
        return Ok(());
    }
    for rec in 0..el.count {
        for (k, p) in el.props.iter().enumerate() {
            let at = At {
                el: &el.name,
                rec,
                prop: &p.name,
            };
            match p.kind {
                Kind::Scalar(t) => {
                    let x = body.value(t, &at, what)?;
                    v.scalar(k, x);
                }
                Kind::List(ct, it) => {
                    let n = list_len(body, ct, &at, what)?;
                    let wanted = v.wants_list(k);
                    if let (false, Body::Binary { data, pos, .. }) = (wanted, &mut *body) {
                        // Skipped whole (no per-item decode).
                        let end = n.checked_mul(it.size()).and_then(|b| pos.checked_add(b));
                        match end.filter(|&e| e <= data.len()) {
                            Some(e) => *pos = e,
                            None => {
                                return Err(Error::format(
                                    what,
                                    format!(
                                        "element '{}' record {rec} property '{}': truncated file",
                                        el.name, p.name
                                    ),
                                ));
                            }
                        }
                    } else {
                        for _ in 0..n {
                            let x = body.value(it, &at, what)?;
                            if wanted {
                                v.item(k, rec, x)?;
                            }
                        }
                    }
                }
            }
        }
        v.record(rec)?;
    }
    Ok(())
}

/// An element read past.
struct Skip;

impl Visit for Skip {}

fn skip_element(el: &Element, body: &mut Body, what: &str) -> Result<()> {
    walk(el, body, what, &mut Skip)
}

fn list_len(body: &mut Body, ct: Scalar, at: &At, what: &str) -> Result<usize> {
    let n = body.value(ct, at, what)?;
    if n < 0.0 {
        return Err(Error::format(
            what,
            format!(
                "element '{}' record {} property '{}': negative list length {n}",
                at.el, at.rec, at.prop
            ),
        ));
    }
    Ok(n as usize)
}

/// The vertex element's positions, normals and texture coordinates.
struct Vertices<'a> {
    out: &'a mut PlyData,
    vals: Vec<f64>,
    xyz: [usize; 3],
    normal: Option<[usize; 3]>,
    uv: Option<[usize; 2]>,
}

impl Visit for Vertices<'_> {
    fn scalar(&mut self, k: usize, v: f64) {
        self.vals[k] = v;
    }

    fn record(&mut self, _rec: u64) -> Result<()> {
        let vals = &self.vals;
        let v3 = |[a, b, c]: [usize; 3]| Vec3::new(vals[a] as f32, vals[b] as f32, vals[c] as f32);
        self.out.positions.push(v3(self.xyz));
        if let Some(n) = self.normal {
            self.out.normals.push(v3(n));
        }
        if let Some([a, b]) = self.uv {
            self.out.uvs.push(Vec2::new(vals[a] as f32, vals[b] as f32));
        }
        Ok(())
    }
}

fn read_vertices(
    el: &Element,
    cap: usize,
    body: &mut Body,
    out: &mut PlyData,
    what: &str,
) -> Result<()> {
    let scalar = |names: &[&str]| el.prop(names, false);
    let (Some(x), Some(y), Some(z)) = (scalar(&["x"]), scalar(&["y"]), scalar(&["z"])) else {
        return Err(Error::format(
            what,
            "PLY 'vertex' element without scalar x, y and z properties",
        ));
    };
    let normal = match (scalar(&["nx"]), scalar(&["ny"]), scalar(&["nz"])) {
        (Some(a), Some(b), Some(c)) => Some([a, b, c]),
        _ => None,
    };
    let uv = [
        ("s", "t"),
        ("u", "v"),
        ("texture_u", "texture_v"),
        ("texture_s", "texture_t"),
    ]
    .iter()
    .find_map(|&(a, b)| Some([scalar(&[a])?, scalar(&[b])?]));
    if el.count > u32::MAX as u64 {
        return Err(Error::format(
            what,
            format!("{} vertices (at most {})", el.count, u32::MAX),
        ));
    }
    out.positions.reserve(cap);
    if normal.is_some() {
        out.normals.reserve(cap);
    }
    if uv.is_some() {
        out.uvs.reserve(cap);
    }
    let mut v = Vertices {
        out,
        vals: vec![0f64; el.props.len()],
        xyz: [x, y, z],
        normal,
        uv,
    };
    walk(el, body, what, &mut v)
}

/// The face element's polygons (fanned into triangles) and per-corner texture coordinates.
struct Faces<'a> {
    out: &'a mut PlyData,
    idx: usize,
    tc: Option<usize>,
    poly: Vec<u32>,
    uvs: Vec<f64>,
    what: &'a str,
}

impl Visit for Faces<'_> {
    fn wants_list(&self, k: usize) -> bool {
        k == self.idx || Some(k) == self.tc
    }

    fn item(&mut self, k: usize, rec: u64, v: f64) -> Result<()> {
        if k == self.idx {
            // Checked against the vertex count once every element is read (the file may
            // declare its faces first).
            if !(v >= 0.0 && v <= u32::MAX as f64) || v.fract() != 0.0 {
                return Err(Error::format(
                    self.what,
                    format!("face {rec} has a bad vertex index {v}"),
                ));
            }
            self.poly.push(v as u32);
        } else {
            self.uvs.push(v);
        }
        Ok(())
    }

    fn record(&mut self, _rec: u64) -> Result<()> {
        let (poly, uvs) = (&self.poly, &self.uvs);
        if poly.len() < 3 {
            self.out.short_faces += 1;
        } else {
            let corner_uvs = self.tc.is_some() && uvs.len() == 2 * poly.len();
            for j in 1..poly.len() - 1 {
                self.out.triangles.push([poly[0], poly[j], poly[j + 1]]);
                if corner_uvs {
                    let uv = |c: usize| Vec2::new(uvs[2 * c] as f32, uvs[2 * c + 1] as f32);
                    self.out.corner_uvs.push([uv(0), uv(j), uv(j + 1)]);
                }
            }
        }
        self.poly.clear();
        self.uvs.clear();
        Ok(())
    }
}

fn read_faces(
    el: &Element,
    cap: usize,
    body: &mut Body,
    out: &mut PlyData,
    what: &str,
) -> Result<()> {
    let list = |names: &[&str]| el.prop(names, true);
    let idx = list(&["vertex_indices", "vertex_index"])
        .ok_or_else(|| Error::format(what, "PLY 'face' element without a 'vertex_indices' list"))?;
    let tc = list(&["texcoord"]);
    out.triangles.reserve(cap);
    let mut f = Faces {
        out,
        idx,
        tc,
        poly: Vec::new(),
        uvs: Vec::new(),
        what,
    };
    walk(el, body, what, &mut f)?;
    // Per-corner UVs only when every face had them (else they cannot line up).
    if f.out.corner_uvs.len() != f.out.triangles.len() {
        f.out.corner_uvs.clear();
    }
    Ok(())
}

/// Load a PLY file as a mesh (it must have faces); its texture from `comment TextureFile`.
pub fn load_ply(path: &Path) -> Result<Mesh> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    let what = path.display().to_string();
    let data = parse_ply(&bytes, &what)?;
    let has_uvs = !data.uvs.is_empty() || !data.corner_uvs.is_empty();
    let texture = data.texture_file.as_deref().filter(|_| has_uvs).and_then(|name| {
        let dir = path.parent().unwrap_or(Path::new("."));
        match Texture::load(&resolve_asset(dir, name)) {
            Ok(t) => Some(Arc::new(t)),
            Err(e) => {
                eprintln!(
                    "warning: {what}: texture {name:?} unusable ({e}); using the default material"
                );
                None
            }
        }
    });
    let name = path
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| what.clone());
    build_mesh(data, &name, texture, &what)
}

/// A mesh from parsed PLY data (`what` names the source in errors); `texture` is used
/// where the data has texture coordinates.
fn build_mesh(
    data: PlyData,
    name: &str,
    texture: Option<Arc<Texture>>,
    what: &str,
) -> Result<Mesh> {
    if data.short_faces > 0 {
        eprintln!(
            "warning: {what}: skipped {} face(s) with fewer than 3 vertices",
            data.short_faces
        );
    }
    if data.triangles.is_empty() {
        return Err(Error::format(
            what,
            format!(
                "PLY file with {} vertices and no faces: a point cloud, not a mesh (PointCloud pose checkpoints take it as --mesh)",
                data.positions.len()
            ),
        ));
    }
    let mut material = Material::default();
    let textured = texture.is_some() && (!data.uvs.is_empty() || !data.corner_uvs.is_empty());
    if textured {
        material.name = "texture".into();
        material.texture = texture;
    }
    let part = if !data.corner_uvs.is_empty() {
        // One vertex per corner, with the indexed mesh's smooth normals.
        let normals = if data.normals.is_empty() || data.normals.iter().any(|n| !n.is_finite()) {
            vertex_normals(&data.positions, &data.triangles)
        } else {
            data.normals
        };
        let n = data.triangles.len() * 3;
        let (mut p, mut nr, mut uv) = (
            Vec::with_capacity(n),
            Vec::with_capacity(n),
            Vec::with_capacity(n),
        );
        let mut tris = Vec::with_capacity(data.triangles.len());
        for (t, c) in data.triangles.iter().zip(&data.corner_uvs) {
            let i = p.len() as u32;
            for k in 0..3 {
                p.push(data.positions[t[k] as usize]);
                nr.push(normals[t[k] as usize]);
                uv.push(c[k]);
            }
            tris.push([i, i + 1, i + 2]);
        }
        Part::new(name, p, nr, uv, tris, material)?
    } else {
        Part::new(
            name,
            data.positions,
            data.normals,
            data.uvs,
            data.triangles,
            material,
        )?
    };
    if part.triangles.is_empty() {
        return Err(Error::format(
            what,
            "no usable triangles (all degenerate or non-finite)",
        ));
    }
    Ok(Mesh { parts: vec![part] })
}

/// Every vertex of a PLY file, faces or not (a point cloud, as PoseFromShape reads one).
pub fn load_ply_points(path: &Path) -> Result<Vec<Vec3>> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    let what = path.display().to_string();
    let data = parse_ply(&bytes, &what)?;
    if data.positions.is_empty() {
        return Err(Error::format(what, "PLY file with no vertices"));
    }
    Ok(data.positions)
}
