//! Mesh loading: the real meshes of ../shared/data/meshes, STL, and bad input.

mod common;

use std::path::{Path, PathBuf};
use twinchange::scene::grid::{self, GridOptions};
use twinchange::scene::stl::{parse_stl, write_binary_stl};
use twinchange::scene::{LoadOptions, Mesh, Up, procedural};

fn data_dir() -> Option<PathBuf> {
    let p = std::env::var_os("TWINCHANGE_SHARED_DATA")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../shared/data")));
    if p.join("meshes").is_dir() {
        Some(p)
    } else {
        eprintln!(
            "SKIPPED: {} is missing (the shared test data; set TWINCHANGE_SHARED_DATA to override)",
            p.display()
        );
        None
    }
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("twinchange_scene_{}_{name}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn load(p: &Path) -> twinchange::Result<Mesh> {
    Mesh::load(p, &LoadOptions::default())
}

/// Full renders (no crop) of the 12 pose views at 128 px.
fn full_views(mesh: &Mesh) -> Vec<grid::View> {
    let opts = GridOptions {
        size: 128,
        crop_size: 0,
        ssaa: 1,
        ..GridOptions::default()
    };
    grid::render_pose_views(mesh, &opts).unwrap()
}

/// Every view is non-empty and its alpha bounding box is centred within 12 % of the size
/// (the mesh is normalised on its bounding-box centre, which projects near the image centre).
fn assert_centred(views: &[grid::View], what: &str) {
    for v in views {
        let (w, h) = v.alpha.dimensions();
        let (mut x0, mut y0, mut x1, mut y1, mut n) = (w, h, 0, 0, 0);
        for (x, y, a) in v.alpha.enumerate_pixels() {
            if a[0] > 0 {
                x0 = x0.min(x);
                y0 = y0.min(y);
                x1 = x1.max(x + 1);
                y1 = y1.max(y + 1);
                n += 1;
            }
        }
        assert!(n > 200, "{what} view {}: only {n} pixels", v.file_name());
        let (cx, cy) = ((x0 + x1) as f32 / 2.0, (y0 + y1) as f32 / 2.0);
        assert!(
            (cx - w as f32 / 2.0).abs() < 0.12 * w as f32
                && (cy - h as f32 / 2.0).abs() < 0.12 * h as f32,
            "{what} view {} not centred: bbox [{x0},{y0},{x1},{y1}]",
            v.file_name()
        );
    }
}

#[test]
fn duck_is_textured_and_renders_centred_coloured_views() {
    let Some(d) = data_dir() else { return };
    let mut duck = load(&d.join("meshes/duck/duck.obj")).unwrap();
    assert_eq!(duck.triangle_count(), 4212);
    assert!(duck.is_textured(), "duckCM.png not attached");
    duck.normalize();
    let b = duck.bounds().unwrap();
    assert!((b.size().max_element() - 1.0).abs() < 1e-5);
    assert!(b.center().length() < 1e-5);
    let views = full_views(&duck);
    assert_centred(&views, "duck");
    // The texture is used: the duck is yellow/orange, so most visible pixels are saturated
    // (a grey diffuse colour would give max - min ~ 0).
    let (mut coloured, mut visible) = (0, 0);
    for v in &views {
        for (p, a) in v.image.pixels().zip(v.alpha.pixels()) {
            if a[0] == 255 {
                visible += 1;
                let mx = p[0].max(p[1]).max(p[2]) as i32;
                let mn = p[0].min(p[1]).min(p[2]) as i32;
                if mx - mn > 60 && p[0] > p[2] {
                    coloured += 1;
                }
            }
        }
    }
    assert!(coloured * 2 > visible, "{coloured} coloured of {visible}");
}

#[test]
fn mug_and_bunny_render_centred_views() {
    let Some(d) = data_dir() else { return };
    for name in ["mug/mug.obj", "bunny/bunny.obj"] {
        let mut m = load(&d.join("meshes").join(name)).unwrap();
        assert!(!m.is_textured());
        m.normalize();
        assert_centred(&full_views(&m), name);
    }
    let bunny = load(&d.join("meshes/bunny/bunny.obj")).unwrap();
    assert_eq!(bunny.triangle_count(), 902);
}

#[test]
fn up_y_converts_axes() {
    let mut m = procedural::cube(1.0);
    m.transform(&glam::Affine3A::from_translation(glam::Vec3::new(
        0.0, 5.0, 0.0,
    )));
    let dir = tmp("upy");
    let p = dir.join("c.stl");
    std::fs::write(&p, write_binary_stl(&m)).unwrap();
    let z = Mesh::load(&p, &LoadOptions { up: Up::Z }).unwrap();
    let y = Mesh::load(&p, &LoadOptions { up: Up::Y }).unwrap();
    assert!((z.bounds().unwrap().center() - glam::Vec3::new(0.0, 5.0, 0.0)).length() < 1e-5);
    // (x, y, z) -> (x, -z, y): the file's +Y becomes +Z.
    assert!((y.bounds().unwrap().center() - glam::Vec3::new(0.0, 0.0, 5.0)).length() < 1e-5);
}

#[test]
fn stl_binary_and_ascii() {
    let cube = procedural::cube(2.0);
    let bin = write_binary_stl(&cube);
    let m = parse_stl(&bin, "cube.stl").unwrap();
    assert_eq!(m.triangle_count(), 12);
    assert_eq!(m.bounds().unwrap().size(), glam::Vec3::splat(2.0));
    // A binary file whose header starts with "solid" is still read as binary.
    let mut solid_bin = bin.clone();
    solid_bin[..5].copy_from_slice(b"solid");
    assert_eq!(parse_stl(&solid_bin, "x").unwrap().triangle_count(), 12);

    let ascii = "solid t\n facet normal 0 0 1\n  outer loop\n   vertex 0 0 0\n   vertex 1 0 0\n   vertex 0 1 0\n  endloop\n endfacet\n\
                 facet normal 0 0 1\n  outer loop\n   vertex 1 0 0\n   vertex 1 1 0\n   vertex 0 1 0\n  endloop\n endfacet\nendsolid t\n";
    let m = parse_stl(ascii.as_bytes(), "a.stl").unwrap();
    assert_eq!(m.triangle_count(), 2);
    // Flat normals follow the winding (+Z).
    assert!((m.parts[0].normals[0] - glam::Vec3::Z).length() < 1e-6);
}

#[test]
fn stl_bad_input_is_a_clear_error() {
    // A 1 KB file claiming 2^31 triangles: an error naming the claim, no allocation.
    let mut b = vec![0u8; 1024];
    b[80..84].copy_from_slice(&(1u32 << 31).to_le_bytes());
    let e = parse_stl(&b, "huge.stl").unwrap_err().to_string();
    assert!(e.contains("2147483648") && e.contains("1024"), "{e}");
    assert!(
        parse_stl(b"", "e.stl")
            .unwrap_err()
            .to_string()
            .contains("empty")
    );
    assert!(parse_stl(b"short", "s.stl").is_err());
    let truncated =
        "solid t\n facet normal 0 0 1\n  outer loop\n   vertex 0 0 0\n   vertex 1 0 0\n";
    assert!(
        parse_stl(truncated.as_bytes(), "t.stl")
            .unwrap_err()
            .to_string()
            .contains("truncated")
    );
    let bad = "solid t\n facet normal 0 0 1\n  outer loop\n   vertex 0 zero 0\n";
    assert!(
        parse_stl(bad.as_bytes(), "b.stl")
            .unwrap_err()
            .to_string()
            .contains("line 4")
    );
    let quad = "solid t\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\nvertex 1 0 0\nvertex 1 1 0\nvertex 0 1 0\nendloop\nendfacet\nendsolid\n";
    assert!(parse_stl(quad.as_bytes(), "q.stl").is_err());
    // Only degenerate facets.
    let deg = "solid t\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\nvertex 0 0 0\nvertex 0 0 0\nendloop\nendfacet\nendsolid\n";
    assert!(parse_stl(deg.as_bytes(), "d.stl").is_err());
}

fn write(dir: &Path, name: &str, content: &[u8]) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, content).unwrap();
    p
}

#[test]
fn obj_bad_input_errors_or_falls_back() {
    let dir = tmp("badobj");
    // Empty file, not an OBJ (text and binary), missing file.
    let e = load(&write(&dir, "empty.obj", b""))
        .unwrap_err()
        .to_string();
    assert!(e.contains("empty"), "{e}");
    let e = load(&write(
        &dir,
        "text.obj",
        b"hello world\nthis is not a mesh\n",
    ))
    .unwrap_err()
    .to_string();
    assert!(e.contains("no usable triangles"), "{e}");
    let e = load(&write(
        &dir,
        "bin.obj",
        &[0x89, b'P', b'N', b'G', 0xff, 0xfe, 0, 1, 2],
    ))
    .unwrap_err()
    .to_string();
    assert!(e.contains("bin.obj"), "{e}");
    assert!(load(&dir.join("nope.obj")).is_err());

    // Index out of range.
    let e = load(&write(
        &dir,
        "oob.obj",
        b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 9\n",
    ))
    .unwrap_err()
    .to_string();
    assert!(e.contains("oob.obj"), "{e}");

    // NaN vertices and degenerate triangles are skipped; the rest is kept.
    let m = load(&write(
        &dir,
        "nan.obj",
        b"v 0 0 0\nv 1 0 0\nv 0 1 0\nv nan 0 0\nv 2 0 0\nf 1 2 3\nf 1 2 4\nf 1 2 5\n",
    ))
    .unwrap();
    assert_eq!(m.triangle_count(), 1);
    assert!(m.bounds().unwrap().max.is_finite());
    // All faces unusable: an error.
    assert!(
        load(&write(
            &dir,
            "allnan.obj",
            b"v nan 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n"
        ))
        .is_err()
    );

    // Missing MTL: geometry loads with the default material.
    let m = load(&write(
        &dir,
        "nomtl.obj",
        b"mtllib missing.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nusemtl red\nf 1 2 3\n",
    ))
    .unwrap();
    assert_eq!(m.triangle_count(), 1);
    assert!(m.parts[0].material.texture.is_none());

    // MTL with a diffuse colour and a missing texture: falls back to the diffuse colour.
    write(
        &dir,
        "m.mtl",
        b"newmtl red\nKd 0.8 0.1 0.1\nmap_Kd missing.png\n",
    );
    let m = load(&write(
        &dir,
        "notex.obj",
        b"mtllib m.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 0 1\nusemtl red\nf 1/1 2/2 3/3\n",
    ))
    .unwrap();
    assert!(m.parts[0].material.texture.is_none());
    assert!((m.parts[0].material.diffuse - glam::Vec3::new(0.8, 0.1, 0.1)).length() < 1e-6);

    // A corrupt texture file: same fallback.
    write(
        &dir,
        "bad.mtl",
        b"newmtl t\nKd 0.2 0.9 0.2\nmap_Kd bad.png\n",
    );
    write(&dir, "bad.png", b"not a png at all");
    let m = load(&write(
        &dir,
        "badtex.obj",
        b"mtllib bad.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nusemtl t\nf 1 2 3\n",
    ))
    .unwrap();
    assert!(m.parts[0].material.texture.is_none());

    // A texture that exists is used.
    image::RgbImage::from_pixel(4, 4, image::Rgb([10, 200, 30]))
        .save(dir.join("ok.png"))
        .unwrap();
    write(&dir, "ok.mtl", b"newmtl t\nKd 1 1 1\nmap_Kd ok.png\n");
    let m = load(&write(
        &dir,
        "tex.obj",
        b"mtllib ok.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 0 1\nusemtl t\nf 1/1 2/2 3/3\n",
    ))
    .unwrap();
    assert!(m.is_textured());
}

#[test]
fn obj_objects_groups_and_computed_normals() {
    let dir = tmp("groups");
    let obj =
        b"v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 0 0 1\no first\nf 1 2 3 4\ng second\nf 1 2 5\n";
    let m = load(&write(&dir, "g.obj", obj)).unwrap();
    assert_eq!(m.parts.len(), 2);
    assert_eq!(m.triangle_count(), 3); // the quad is triangulated
    // Computed normals of the z = 0 quad point along +Z (counter-clockwise from above).
    let p = &m.parts[0];
    for n in &p.normals {
        assert!((*n - glam::Vec3::Z).length() < 1e-5, "{n:?}");
    }
    // Reference normalisation: largest dimension 1, no recentring.
    let mut s = m.clone();
    let scale = s.scale_to_unit();
    assert_eq!(scale, 1.0);
    let mut big = m.clone();
    big.transform(&glam::Affine3A::from_scale(glam::Vec3::splat(250.0)));
    big.scale_to_unit();
    let b = big.bounds().unwrap();
    assert!((b.size().max_element() - 1.0).abs() < 1e-5 && b.min.length() < 1e-5);
}

#[test]
fn random_garbage_never_panics() {
    use twinchange::nn::rng::SplitMix64;
    let mut rng = SplitMix64::new(7);
    let dir = tmp("garbage");
    let tokens = [
        "v",
        "vt",
        "vn",
        "f",
        "o",
        "g",
        "usemtl",
        "mtllib",
        "s",
        "1",
        "-1",
        "0",
        "2/3",
        "1//2",
        "nan",
        "inf",
        "1e39",
        "-7",
        "x",
        "#",
        "3/1/2",
        "99999999999",
    ];
    for case in 0..300 {
        let n = (rng.next_u64() % 400) as usize;
        // Raw bytes as STL (sometimes with a plausible header/count).
        let mut b: Vec<u8> = (0..n).map(|_| rng.next_u64() as u8).collect();
        if case % 3 == 0 && b.len() >= 84 {
            let count = ((b.len() - 84) / 50) as u32 + (case % 2) as u32;
            b[80..84].copy_from_slice(&count.to_le_bytes());
        }
        let _ = parse_stl(&b, "garbage.stl");
        // Token soup as OBJ.
        let mut text = String::new();
        for _ in 0..n / 4 {
            let t = tokens[(rng.next_u64() % tokens.len() as u64) as usize];
            text.push_str(t);
            text.push(if rng.next_u64().is_multiple_of(4) {
                '\n'
            } else {
                ' '
            });
        }
        let p = write(&dir, "soup.obj", text.as_bytes());
        if let Ok(m) = load(&p) {
            assert!(m.triangle_count() > 0);
            assert!(m.bounds().unwrap().min.is_finite());
        }
    }
}

/// MTL files are parsed by tobj, which panics on a colour line with fewer than three values
/// (tobj 4.0.5): such a file is refused before tobj sees it, so the mesh loads with the
/// default material and a warning. Then seeded mutations of a textured OBJ + MTL pair
/// (`common::Mutator`): each OBJ mutant loads or is refused naming the file, each MTL
/// mutant leaves the geometry loadable; none panics.
#[test]
fn mtl_short_colour_lines_and_mutants_never_panic() {
    let dir = tmp("mtlfuzz");
    image::RgbImage::from_pixel(4, 4, image::Rgb([10, 200, 30]))
        .save(dir.join("t.png"))
        .unwrap();
    let obj = b"mtllib t.mtl\no quad\nv 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 1 1\n\
        vt 0 1\nvn 0 0 1\nusemtl a\nf 1/1/1 2/2/1 3/3/1 4/4/1\ng rest\nusemtl b\nf 1 3 4\n";
    let obj_path = write(&dir, "t.obj", obj);
    for short in ["Kd 0.5 0.5", "Ka", "Ks 1", "Ke 0 0"] {
        write(
            &dir,
            "t.mtl",
            format!("newmtl a\n{short}\nmap_Kd t.png\n").as_bytes(),
        );
        let m = load(&obj_path).unwrap();
        assert_eq!(m.triangle_count(), 3, "{short}");
        assert!(
            !m.is_textured(),
            "{short}: the refused MTL's texture is not used"
        );
    }
    let mtl = b"newmtl a\nKa 0.1 0.1 0.1\nKd 0.8 0.2 0.2\nKs 0.5 0.5 0.5\nNs 10\nd 1\nillum 2\n\
        map_Kd t.png\nnewmtl b\nKd 0.1 0.9 0.1\nKe 0 0 0\n";
    write(&dir, "t.mtl", mtl);
    assert!(load(&obj_path).unwrap().is_textured());
    common::for_mutants("t.mtl", mtl, 200, 400, |label, b| {
        write(&dir, "t.mtl", b);
        let m = load(&obj_path).unwrap_or_else(|e| panic!("{label}: geometry lost: {e}"));
        assert_eq!(m.triangle_count(), 3, "{label}");
        true
    });
    write(&dir, "t.mtl", mtl);
    common::for_mutants("t.obj", obj, 200, 400, |label, b| {
        match load(&write(&dir, "m.obj", b)) {
            Ok(m) => {
                assert!(m.triangle_count() > 0, "{label}");
                true
            }
            Err(e) => {
                assert!(e.to_string().contains("m.obj"), "{label}: {e}");
                false
            }
        }
    });
}

/// Textures and MTL files named the way other machines' exporters write them: Windows
/// separators, names with spaces, MTL options before the name, another case than on disk,
/// and an absolute path from the exporting machine whose file now lies beside the OBJ.
#[test]
fn exported_asset_paths_resolve() {
    let dir = tmp("exported_paths");
    std::fs::create_dir_all(dir.join("Textures")).unwrap();
    std::fs::create_dir_all(dir.join("mats")).unwrap();
    let png = |p: std::path::PathBuf| {
        image::RgbImage::from_pixel(4, 4, image::Rgb([200, 20, 30]))
            .save(p)
            .unwrap()
    };
    png(dir.join("Textures").join("Duck Skin.PNG"));
    png(dir.join("beside.png"));
    let tri = "v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 0 1\nusemtl t\nf 1/1 2/2 3/3\n";
    for (case, map) in [
        (
            "options_spaces_backslash_case",
            "-bm 1 -o 0 0 textures\\duck skin.png",
        ),
        (
            "options_s_two_values",
            "-s 1 1 -clamp on Textures/Duck Skin.PNG",
        ),
        (
            "windows_absolute",
            "C:\\Users\\artist\\Desktop\\assets\\BESIDE.png",
        ),
        ("unix_absolute_elsewhere", "/home/artist/assets/beside.png"),
    ] {
        write(
            &dir,
            "mats/m.mtl",
            format!("newmtl t\nKd 1 1 1\nmap_Kd {map}\n").as_bytes(),
        );
        let obj = format!("mtllib mats\\M.mtl\n{tri}");
        let m = load(&write(&dir, &format!("{case}.obj"), obj.as_bytes())).unwrap();
        assert!(m.is_textured(), "{case}: map_Kd {map}");
    }
    // A name that matches nothing still falls back to the diffuse colour.
    write(
        &dir,
        "mats/m.mtl",
        b"newmtl t\nKd 0.5 0.5 0.5\nmap_Kd -bm 1 nowhere\\none.png\n",
    );
    let obj = format!("mtllib mats/m.mtl\n{tri}");
    let m = load(&write(&dir, "missing.obj", obj.as_bytes())).unwrap();
    assert!(!m.is_textured());
}

/// An OBJ's points (a PointCloud pose checkpoint's input) are its `v` lines in order, as
/// pymesh reads them, not the per-corner copies tobj makes for a textured mesh's seams; an
/// OBJ of vertices only is a point cloud.
#[test]
fn obj_points_are_its_v_lines() {
    let dir = tmp("objpoints");
    let p = dir.join("cloud.obj");
    std::fs::write(
        &p,
        "# points\nv 1 2 3\nv 4.5 -5 6 1.0\r\nvn 0 0 1\nv 7 8 9 0.5 0.5 0.5\n",
    )
    .unwrap();
    let pts = Mesh::load_points(&p, &LoadOptions::default()).unwrap();
    assert_eq!(
        pts.iter().map(|v| v.to_array()).collect::<Vec<_>>(),
        vec![[1.0, 2.0, 3.0], [4.5, -5.0, 6.0], [7.0, 8.0, 9.0]]
    );
    assert!(load(&p).is_err());
    std::fs::write(&p, "v 1 2\n").unwrap();
    let e = Mesh::load_points(&p, &LoadOptions::default())
        .unwrap_err()
        .to_string();
    assert!(e.contains("cloud.obj") && e.contains("line 1"), "{e}");
    let Some(data) = data_dir() else { return };
    let duck = data.join("meshes/duck/duck.obj");
    let text = std::fs::read_to_string(&duck).unwrap();
    let v_lines = text.lines().filter(|l| l.starts_with("v ")).count();
    let pts = Mesh::load_points(&duck, &LoadOptions::default()).unwrap();
    assert_eq!(pts.len(), v_lines);
    let mesh = load(&duck).unwrap();
    // The textured duck's faces split vertices along its UV seams.
    assert!(
        mesh.vertex_count() > v_lines,
        "{} vs {v_lines}",
        mesh.vertex_count()
    );
}

/// Files without a known extension are told apart by their first bytes (and an STL's
/// length): PLY, ASCII STL (blank lines before `solid` too), binary STL, else OBJ.
#[test]
fn meshes_without_an_extension_are_sniffed() {
    let d = tmp("sniff");
    let obj = "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 2 3\nf 1 2 4\nf 1 3 4\nf 2 3 4\n";
    let ascii_stl = "\n\n  solid t\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\nvertex 1 0 0\n\
                     vertex 0 1 0\nendloop\nendfacet\nendsolid t\n";
    let ply = "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n\
               property float z\nelement face 1\nproperty list uchar int vertex_indices\n\
               end_header\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n";
    let tet = Mesh::load(
        {
            let p = d.join("t.obj");
            std::fs::write(&p, obj).unwrap();
            p
        },
        &LoadOptions::default(),
    )
    .unwrap();
    let cases: [(&str, Vec<u8>, usize); 4] = [
        ("obj_file", obj.as_bytes().to_vec(), 4),
        ("ascii_stl", ascii_stl.as_bytes().to_vec(), 1),
        ("ply_file", ply.as_bytes().to_vec(), 1),
        ("binary_stl.mesh", write_binary_stl(&tet), 4),
    ];
    for (name, bytes, tris) in cases {
        let p = d.join(name);
        std::fs::write(&p, bytes).unwrap();
        let m = Mesh::load(&p, &LoadOptions::default()).unwrap_or_else(|e| panic!("{name}: {e}"));
        assert_eq!(m.triangle_count(), tris, "{name}");
    }
    let _ = std::fs::remove_dir_all(&d);
}
