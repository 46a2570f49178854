//! STL meshes, binary and ASCII (own parser).
//!
//! Binary: 80-byte header, `u32` little-endian triangle count, then 50 bytes per triangle
//! (normal, three vertices, `u16` attribute). The count is checked against the file length
//! before anything is allocated. ASCII: `solid ... facet normal ... outer loop vertex x y z
//! (x3) endloop endfacet ... endsolid`. A file that starts with `solid` but has exactly the
//! binary size for its count is read as binary (some exporters write such headers).
//!
//! STL facets share no vertices: every triangle gets its own three vertices, with its
//! geometric (flat) normal; the stored normal is ignored (it is often zero or stale).

use super::mesh::{Material, Mesh, Part};
use crate::{Error, Result};
use glam::Vec3;
use std::path::Path;

/// True when `bytes` look like an STL file (ASCII `solid` or a consistent binary size).
pub fn looks_like_stl(bytes: &[u8]) -> bool {
    looks_like_stl_head(bytes, bytes.len() as u64)
}

/// [`looks_like_stl`] from the first bytes of a file (`head`, at least its first 84 for the
/// binary test) and the file's length.
pub fn looks_like_stl_head(head: &[u8], len: u64) -> bool {
    binary_count_is(head, len) || head.trim_ascii_start().starts_with(b"solid")
}

fn binary_count_matches(bytes: &[u8]) -> bool {
    binary_count_is(bytes, bytes.len() as u64)
}

/// Whether a binary STL's triangle count (bytes 80..84 of `head`) gives a file of `len` bytes.
fn binary_count_is(head: &[u8], len: u64) -> bool {
    if head.len() < 84 {
        return false;
    }
    let n = u32::from_le_bytes([head[80], head[81], head[82], head[83]]) as u64;
    84 + 50 * n == len
}

/// Load an STL file from disk.
pub fn load_stl(path: &Path) -> Result<Mesh> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    parse_stl(&bytes, &path.display().to_string())
}

/// Parse STL bytes; `what` names the source in errors.
pub fn parse_stl(bytes: &[u8], what: &str) -> Result<Mesh> {
    if bytes.is_empty() {
        return Err(Error::format(what, "empty file"));
    }
    let tris = if binary_count_matches(bytes) {
        parse_binary(bytes, what)?
    } else if bytes.trim_ascii_start().starts_with(b"solid") {
        parse_ascii(bytes, what)?
    } else {
        if bytes.len() < 84 {
            return Err(Error::format(
                what,
                format!(
                    "not an STL file: {} bytes is shorter than a binary STL header (84) and it does not start with 'solid'",
                    bytes.len()
                ),
            ));
        }
        let n = u32::from_le_bytes([bytes[80], bytes[81], bytes[82], bytes[83]]) as u64;
        return Err(Error::format(
            what,
            format!(
                "binary STL claims {n} triangles, which needs {} bytes, but the file has {} bytes",
                84 + 50 * n,
                bytes.len()
            ),
        ));
    };
    build_mesh(tris, what)
}

fn parse_binary(bytes: &[u8], what: &str) -> Result<Vec<[Vec3; 3]>> {
    let n = u32::from_le_bytes([bytes[80], bytes[81], bytes[82], bytes[83]]) as usize;
    if n == 0 {
        return Err(Error::format(what, "binary STL with zero triangles"));
    }
    let f = |o: usize| f32::from_le_bytes([bytes[o], bytes[o + 1], bytes[o + 2], bytes[o + 3]]);
    let mut tris = Vec::with_capacity(n);
    for t in 0..n {
        let base = 84 + 50 * t + 12; // skip the stored normal
        let v = |k: usize| {
            let o = base + 12 * k;
            Vec3::new(f(o), f(o + 4), f(o + 8))
        };
        tris.push([v(0), v(1), v(2)]);
    }
    Ok(tris)
}

fn parse_ascii(bytes: &[u8], what: &str) -> Result<Vec<[Vec3; 3]>> {
    let text = std::str::from_utf8(bytes).map_err(|_| {
        Error::format(
            what,
            "ASCII STL is not valid text (and its size does not fit a binary STL)",
        )
    })?;
    let mut tris = Vec::new();
    let mut cur: Vec<Vec3> = Vec::with_capacity(3);
    let mut in_loop = false;
    for (lineno, line) in text.lines().enumerate() {
        let mut words = line.split_whitespace();
        let Some(key) = words.next() else { continue };
        let err = |msg: &str| Error::format(what, format!("line {}: {msg}", lineno + 1));
        match key {
            "solid" | "endsolid" | "facet" | "endfacet" => {}
            "outer" => {
                if in_loop {
                    return Err(err("'outer loop' inside a loop"));
                }
                in_loop = true;
                cur.clear();
            }
            "vertex" => {
                if !in_loop {
                    return Err(err("'vertex' outside 'outer loop'"));
                }
                let mut xyz = [0f32; 3];
                for c in &mut xyz {
                    let w = words
                        .next()
                        .ok_or_else(|| err("vertex needs 3 coordinates"))?;
                    *c = w
                        .parse()
                        .map_err(|_| err(&format!("bad coordinate {w:?}")))?;
                }
                if cur.len() == 3 {
                    return Err(err(
                        "more than 3 vertices in a facet (only triangles are valid STL)",
                    ));
                }
                cur.push(Vec3::from_array(xyz));
            }
            "endloop" => {
                if cur.len() != 3 {
                    return Err(err(&format!(
                        "facet with {} vertices, expected 3",
                        cur.len()
                    )));
                }
                tris.push([cur[0], cur[1], cur[2]]);
                in_loop = false;
            }
            other => return Err(err(&format!("unexpected keyword {other:?}"))),
        }
    }
    if in_loop {
        return Err(Error::format(
            what,
            "truncated ASCII STL (unterminated facet)",
        ));
    }
    if tris.is_empty() {
        return Err(Error::format(what, "STL without facets"));
    }
    Ok(tris)
}

fn build_mesh(tris: Vec<[Vec3; 3]>, what: &str) -> Result<Mesh> {
    let mut positions = Vec::with_capacity(tris.len() * 3);
    let mut normals = Vec::with_capacity(tris.len() * 3);
    let mut triangles = Vec::with_capacity(tris.len());
    for [a, b, c] in tris {
        let n = (b - a).cross(c - a).try_normalize().unwrap_or(Vec3::Z);
        let n = if n.is_finite() { n } else { Vec3::Z };
        let i = positions.len() as u32;
        positions.extend_from_slice(&[a, b, c]);
        normals.extend_from_slice(&[n, n, n]);
        triangles.push([i, i + 1, i + 2]);
    }
    let part = Part::new(
        what,
        positions,
        normals,
        Vec::new(),
        triangles,
        Material::default(),
    )?;
    if part.triangles.is_empty() {
        return Err(Error::format(
            what,
            "no usable triangles (all degenerate or non-finite)",
        ));
    }
    Ok(Mesh { parts: vec![part] })
}

/// Write a mesh as binary STL (used by tests and tools).
pub fn write_binary_stl(mesh: &Mesh) -> Vec<u8> {
    let n = mesh.triangle_count();
    let mut out = Vec::with_capacity(84 + 50 * n);
    out.extend_from_slice(&[0u8; 80]);
    out.extend_from_slice(&(n as u32).to_le_bytes());
    for p in &mesh.parts {
        for t in &p.triangles {
            let [a, b, c] = t.map(|i| p.positions[i as usize]);
            let nrm = (b - a).cross(c - a).normalize_or_zero();
            for v in [nrm, a, b, c] {
                for x in v.to_array() {
                    out.extend_from_slice(&x.to_le_bytes());
                }
            }
            out.extend_from_slice(&[0, 0]);
        }
    }
    out
}
