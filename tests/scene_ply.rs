//! PLY meshes and point clouds: files written by `plyfile` (tests/golden/ply, made by
//! `tools/goldens_ply.py`) read as plyfile reads them, the shared bunny through PLY, and
//! bad input.

mod common;

use std::path::{Path, PathBuf};
use twinchange::scene::ply::{looks_like_ply, parse_ply};
use twinchange::scene::{LoadOptions, Mesh, Up};

fn golden_dir() -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/tests/golden/ply"))
}

fn golden() -> serde_json::Value {
    let text = std::fs::read_to_string(golden_dir().join("golden.json")).unwrap();
    serde_json::from_str(&text).unwrap()
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("twinchange_ply_{}_{name}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn load(p: &Path) -> twinchange::Result<Mesh> {
    Mesh::load(p, &LoadOptions::default())
}

fn fan(faces: &[serde_json::Value]) -> Vec<[u32; 3]> {
    let mut t = Vec::new();
    for f in faces {
        let q: Vec<u32> = f
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_u64().unwrap() as u32)
            .collect();
        for j in 1..q.len() - 1 {
            t.push([q[0], q[j], q[j + 1]]);
        }
    }
    t
}

fn positions(g: &serde_json::Value) -> Vec<[f32; 3]> {
    g["positions"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| {
            let p = p.as_array().unwrap();
            [0, 1, 2].map(|k| p[k].as_f64().unwrap() as f32)
        })
        .collect()
}

/// Every golden file parses to what plyfile read from it: the same vertices (bit for bit
/// as f32), the faces fanned into triangles, per-corner texture coordinates.
#[test]
fn plyfile_goldens_read_the_same() {
    let gold = golden();
    let files = gold.as_object().unwrap();
    assert_eq!(files.len(), 6);
    for (name, g) in files {
        let bytes = std::fs::read(golden_dir().join(name)).unwrap();
        assert!(looks_like_ply(&bytes), "{name}");
        let d = parse_ply(&bytes, name).unwrap_or_else(|e| panic!("{name}: {e}"));
        let want = positions(g);
        assert_eq!(d.positions.len(), want.len(), "{name}");
        for (i, (p, w)) in d.positions.iter().zip(&want).enumerate() {
            assert_eq!(p.to_array(), *w, "{name}: vertex {i}");
        }
        assert_eq!(d.has_faces, g["has_faces"].as_bool().unwrap(), "{name}");
        if let Some(faces) = g.get("faces") {
            assert_eq!(d.triangles, fan(faces.as_array().unwrap()), "{name}");
        } else {
            assert!(d.triangles.is_empty(), "{name}");
        }
        if let Some(tc) = g.get("texcoord") {
            let mut want = Vec::new();
            for q in tc.as_array().unwrap() {
                let q: Vec<f32> = q
                    .as_array()
                    .unwrap()
                    .iter()
                    .map(|v| v.as_f64().unwrap() as f32)
                    .collect();
                let c = |k: usize| [q[2 * k], q[2 * k + 1]];
                for j in 1..q.len() / 2 - 1 {
                    want.push([c(0), c(j), c(j + 1)]);
                }
            }
            let got: Vec<[[f32; 2]; 3]> = d
                .corner_uvs
                .iter()
                .map(|t| t.map(|v| v.to_array()))
                .collect();
            assert_eq!(got, want, "{name}: per-corner uvs");
        } else {
            assert!(d.corner_uvs.is_empty(), "{name}");
        }
    }
}

/// ASCII, little- and big-endian encodings of one sphere load to one mesh, with the file's
/// normals and texture coordinates; faces declared before the vertices work too.
#[test]
fn encodings_load_to_one_mesh() {
    let dir = golden_dir();
    let a = load(&dir.join("sphere_ascii.ply")).unwrap();
    for other in ["sphere_le.ply", "sphere_be.ply"] {
        let b = load(&dir.join(other)).unwrap();
        assert_eq!(b.parts.len(), 1);
        let (pa, pb) = (&a.parts[0], &b.parts[0]);
        assert_eq!(pa.triangles, pb.triangles, "{other}");
        // ASCII holds the floats' shortest round-trip form: the same f32 values.
        assert_eq!(pa.positions, pb.positions, "{other}");
        assert_eq!(pa.normals, pb.normals, "{other}");
        assert_eq!(pa.uvs, pb.uvs, "{other}");
    }
    let p = &a.parts[0];
    assert_eq!(p.positions.len(), 62);
    // 10 + 10 cap triangles and 5 rings of 10 quads.
    assert_eq!(p.triangles.len(), 20 + 5 * 10 * 2);
    assert_eq!(p.uvs.len(), 62);
    // The file's normals, not recomputed ones: the sphere's exact radial directions.
    let c = glam::Vec3::new(0.1, -0.2, 0.3);
    for (q, n) in p.positions.iter().zip(&p.normals) {
        assert!((((*q - c) / 0.75) - *n).length() < 1e-5);
    }
    assert!(!a.is_textured());
    let f64_file = load(&dir.join("sphere_f64_u32.ply")).unwrap();
    assert_eq!(f64_file.parts[0].triangles, p.triangles);
    for (x, y) in f64_file.parts[0].positions.iter().zip(&p.positions) {
        assert!((*x - *y).abs().max_element() < 1e-6);
    }
}

/// MeshLab's textured export: per-corner UVs split the vertices by corner, the texture
/// comes from `comment TextureFile`, and the normals stay smooth (from the indexed mesh).
#[test]
fn meshlab_texcoord_and_texture_file() {
    let m = load(&golden_dir().join("meshlab_texcoord.ply")).unwrap();
    assert!(m.is_textured());
    let p = &m.parts[0];
    assert_eq!(p.triangles.len(), 20);
    assert_eq!(p.positions.len(), 60);
    assert_eq!(p.uvs.len(), 60);
    let tex = p.material.texture.as_ref().unwrap();
    assert_eq!((tex.width, tex.height), (4, 4));
    // The two corners at the north pole are the same vertex with one normal, not the two
    // triangles' own face normals.
    let pole: Vec<usize> = (0..60)
        .filter(|&i| (p.positions[i] - glam::Vec3::new(0.1, -0.2, 1.05)).length() < 1e-6)
        .collect();
    assert_eq!(pole.len(), 10);
    for &i in &pole {
        assert!((p.normals[i] - p.normals[pole[0]]).length() < 1e-6);
        assert!(p.normals[i].z > 0.99);
    }
    // The uvs are the file's corners: inside [0.25, 0.75] as written.
    assert!(
        p.uvs
            .iter()
            .all(|v| v.x >= 0.25 && v.x <= 0.75 && v.y >= 0.25 && v.y <= 0.75)
    );
    // Without the texture file it still loads, with the default material.
    let dir = tmp("notex");
    let bytes = std::fs::read(golden_dir().join("meshlab_texcoord.ply")).unwrap();
    std::fs::write(dir.join("m.ply"), &bytes).unwrap();
    let m = load(&dir.join("m.ply")).unwrap();
    assert!(!m.is_textured());
    assert_eq!(m.triangle_count(), 20);
}

/// A point cloud (vertices, no faces: PoseFromShape's `compressed.ply`) is refused as a
/// mesh with a message saying what it is, and read whole as points, with `--up y` applied.
#[test]
fn point_cloud_is_points_not_a_mesh() {
    let path = golden_dir().join("cloud.ply");
    let e = load(&path).unwrap_err().to_string();
    assert!(e.contains("cloud.ply") && e.contains("point cloud"), "{e}");
    let want = positions(&golden()["cloud.ply"]);
    let pts = Mesh::load_points(&path, &LoadOptions::default()).unwrap();
    assert_eq!(pts.len(), 300);
    for (p, w) in pts.iter().zip(&want) {
        assert_eq!(p.to_array(), *w);
    }
    let y = Mesh::load_points(&path, &LoadOptions { up: Up::Y }).unwrap();
    for (p, w) in y.iter().zip(&want) {
        assert_eq!(p.to_array(), [w[0], -w[2], w[1]]);
    }
    // A mesh file's points are its vertices.
    let sphere = Mesh::load_points(golden_dir().join("sphere_le.ply"), &LoadOptions::default());
    assert_eq!(sphere.unwrap().len(), 62);
}

/// Binary little-endian PLY of a mesh (positions, normals, triangles).
fn write_ply(m: &Mesh) -> Vec<u8> {
    let p = &m.parts[0];
    let mut out = format!(
        "ply\r\nformat binary_little_endian 1.0\r\ncomment from the shared bunny\r\nelement vertex {}\r\n\
         property float x\r\nproperty float y\r\nproperty float z\r\nproperty float nx\r\n\
         property float ny\r\nproperty float nz\r\nelement face {}\r\n\
         property list uchar uint vertex_indices\r\nend_header\r\n",
        p.positions.len(),
        p.triangles.len()
    )
    .into_bytes();
    for (q, n) in p.positions.iter().zip(&p.normals) {
        for v in q.to_array().into_iter().chain(n.to_array()) {
            out.extend_from_slice(&v.to_le_bytes());
        }
    }
    for t in &p.triangles {
        out.push(3);
        for i in t {
            out.extend_from_slice(&i.to_le_bytes());
        }
    }
    out
}

/// The shared bunny written as PLY (CRLF header) loads to the same mesh as its OBJ, and a
/// file named without the extension is recognised by its first line.
#[test]
fn bunny_through_ply_is_the_obj() {
    let data = PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../shared/data"));
    let obj = data.join("meshes/bunny/bunny.obj");
    if !obj.is_file() {
        eprintln!("SKIPPED: {} is missing", obj.display());
        return;
    }
    let a = load(&obj).unwrap();
    assert_eq!(a.parts.len(), 1);
    let dir = tmp("bunny");
    let bytes = write_ply(&a);
    for name in ["bunny.ply", "bunny.mesh"] {
        std::fs::write(dir.join(name), &bytes).unwrap();
        let b = load(&dir.join(name)).unwrap();
        let (pa, pb) = (&a.parts[0], &b.parts[0]);
        assert_eq!(pa.positions, pb.positions, "{name}");
        assert_eq!(pa.triangles, pb.triangles, "{name}");
        for (x, y) in pa.normals.iter().zip(&pb.normals) {
            assert!((*x - *y).length() < 1e-6, "{name}");
        }
    }
}

fn ascii(header_body: &str) -> Vec<u8> {
    header_body.as_bytes().to_vec()
}

const TRI_HEAD: &str = "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n";

/// Bad files give an error that names the file and what is wrong, never a panic.
#[test]
fn bad_files_are_named() {
    let ok = format!("{TRI_HEAD}0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n");
    let d = parse_ply(&ascii(&ok), "t.ply").unwrap();
    assert_eq!(d.triangles, vec![[0, 1, 2]]);
    // A comment in Latin-1 (not UTF-8) is only a comment.
    let latin = [
        b"ply\nformat ascii 1.0\ncomment cr\xe9\xe9 par un scanner\n" as &[u8],
        &ok.as_bytes()["ply\nformat ascii 1.0\n".len()..],
    ]
    .concat();
    assert_eq!(
        parse_ply(&latin, "l.ply").unwrap().triangles,
        vec![[0, 1, 2]]
    );
    let cases: Vec<(String, &str)> = vec![
        ("plyx\nformat ascii 1.0\nend_header\n".into(), "not a PLY file"),
        ("ply\nformat ascii 1.0\nelement vertex 3\n".into(), "no 'end_header'"),
        ("ply\nformat utf8 1.0\nend_header\n".into(), "unknown format"),
        ("ply\nformat ascii 2.0\nend_header\n".into(), "version"),
        ("ply\nend_header\n".into(), "no 'format'"),
        ("ply\nformat ascii 1.0\nproperty float x\nend_header\n".into(), "before any 'element'"),
        ("ply\nformat ascii 1.0\nelement vertex 1\nproperty quad x\nend_header\n".into(), "unknown property type"),
        ("ply\nformat ascii 1.0\nelement vertex x\nend_header\n".into(), "bad element count"),
        ("ply\nformat ascii 1.0\nelement face 0\nproperty list uchar int vertex_indices\nend_header\n".into(), "without a 'vertex' element"),
        ("ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nend_header\n0 0\n".into(), "x, y and z"),
        (format!("{TRI_HEAD}0 0 0\n1 0 0\n0 1 0\n3 0 1 3\n"), "references vertex 3"),
        (format!("{TRI_HEAD}0 0 0\n1 0 0\n0 1 0\n3 0 1 -2\n"), "bad vertex index"),
        (format!("{TRI_HEAD}0 0 0\n1 0 0\n0 1 0\n3 0 1\n"), "face' record 0 property 'vertex_indices': truncated"),
        (format!("{TRI_HEAD}0 0 0\n1 zero 0\n"), "\"zero\" is not a number"),
        (format!("{TRI_HEAD}0 0 0\n1 0 0\n0 1 0\nthree 0 1 2\n"), "not an integer"),
        (TRI_HEAD.replace("vertex 3", "vertex 3000000000"), "claims 3000000000 records"),
        ("ply\nformat ascii 1.0\nend_header\n".into(), "without a 'vertex' element"),
    ];
    for (text, want) in &cases {
        let e = parse_ply(text.as_bytes(), "t.ply").unwrap_err().to_string();
        assert!(
            e.starts_with("t.ply: ") && e.contains(want),
            "{text:?}: {e}"
        );
    }
    // Binary: a negative list count, and a count needing more bytes than are left.
    let mut b = b"ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nelement face 1\nproperty list int int vertex_indices\nend_header\n".to_vec();
    b.extend(std::iter::repeat_n(0u8, 36));
    let mut neg = b.clone();
    neg.extend_from_slice(&(-1i32).to_le_bytes());
    let e = parse_ply(&neg, "n.ply").unwrap_err().to_string();
    assert!(e.contains("negative list length"), "{e}");
    let mut big = b.clone();
    big.extend_from_slice(&(1i32 << 30).to_le_bytes());
    let e = parse_ply(&big, "n.ply").unwrap_err().to_string();
    assert!(e.contains("truncated"), "{e}");
    // An element with no properties reads no bytes, whatever its count.
    let empty = format!(
        "ply\nformat binary_little_endian 1.0\nelement junk 18446744073709551615\n{}",
        &TRI_HEAD["ply\nformat ascii 1.0\n".len()..]
    );
    let mut e2 = empty.into_bytes();
    for v in [0f32, 0., 0., 1., 0., 0., 0., 1., 0.] {
        e2.extend_from_slice(&v.to_le_bytes());
    }
    e2.push(3);
    for i in [0i32, 1, 2] {
        e2.extend_from_slice(&i.to_le_bytes());
    }
    assert_eq!(parse_ply(&e2, "e.ply").unwrap().triangles, vec![[0, 1, 2]]);
    // A face of two corners is skipped; a mesh of only such faces is refused as a mesh.
    let dir = tmp("bad");
    let p = dir.join("two.ply");
    std::fs::write(&p, format!("{TRI_HEAD}0 0 0\n1 0 0\n0 1 0\n2 0 1\n")).unwrap();
    let e = load(&p).unwrap_err().to_string();
    assert!(e.contains("two.ply") && e.contains("no faces"), "{e}");
}

/// Seeded mutants of binary and ASCII files: an error naming the file or a mesh, never a
/// panic; every cut of the binary sphere is refused as truncated.
#[test]
fn mutants_and_cuts_never_panic() {
    let dir = tmp("mut");
    for name in [
        "sphere_le.ply",
        "sphere_ascii.ply",
        "meshlab_texcoord.ply",
        "cloud.ply",
    ] {
        let bytes = std::fs::read(golden_dir().join(name)).unwrap();
        let head = bytes
            .windows(11)
            .position(|w| w == b"end_header\n")
            .unwrap()
            + 11;
        common::for_mutants(name, &bytes, head, 1500, |label, b| {
            match parse_ply(b, label) {
                Ok(d) => {
                    let n = d.positions.len();
                    assert!(
                        d.triangles.iter().flatten().all(|&i| (i as usize) < n),
                        "{label}"
                    );
                    true
                }
                Err(e) => {
                    assert!(e.to_string().starts_with(label), "{label}: {e}");
                    false
                }
            }
        });
        // Through the loader as well (mesh building after the parse).
        common::for_mutants(name, &bytes, head, 200, |label, b| {
            let p = dir.join("m.ply");
            std::fs::write(&p, b).unwrap();
            match load(&p) {
                Ok(m) => m.triangle_count() > 0,
                Err(e) => {
                    assert!(e.to_string().contains("m.ply"), "{label}: {e}");
                    false
                }
            }
        });
    }
    let bytes = std::fs::read(golden_dir().join("sphere_le.ply")).unwrap();
    let head = bytes
        .windows(11)
        .position(|w| w == b"end_header\n")
        .unwrap()
        + 11;
    for cut in head..bytes.len() {
        let e = parse_ply(&bytes[..cut], "cut.ply").unwrap_err().to_string();
        assert!(
            e.contains("truncated") || e.contains("claims"),
            "cut at {cut}: {e}"
        );
    }
}
