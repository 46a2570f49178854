//! `twinchange pose` end to end on seeded weights (a small-width network in the reference
//! layout), a folder of the 216 renders and a camera frame.

use std::process::Command;
use twinchange::pose::rotation::matrix_from_true_deg;
use twinchange::pose::seeded::{posefromshape_specs_width, write_seeded};
use twinchange::pose::views::{load_views_dir, view_file_name};
use twinchange::pose::{PoseFromShape, PoseWorkspace, ShapeEncoderKind};

/// `twinchange pose --weights W --mesh M --image I --json EXTRA...` (one thread): its JSON
/// line, after asserting that it succeeded.
fn pose_json(
    weights: &std::path::Path,
    mesh: &std::path::Path,
    image: &std::path::Path,
    extra: &[&str],
) -> serde_json::Value {
    let out = Command::new(env!("CARGO_BIN_EXE_twinchange"))
        .args(["--threads", "1", "pose", "--weights"])
        .arg(weights)
        .arg("--mesh")
        .arg(mesh)
        .arg("--image")
        .arg(image)
        .arg("--json")
        .args(extra)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_str(String::from_utf8(out.stdout).unwrap().trim()).unwrap()
}

#[test]
fn pose_json_line() {
    let d = std::env::temp_dir().join(format!("twinchange-pose-cli-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(d.join("views")).unwrap();
    let wpath = d.join("pose.safetensors");
    let specs = posefromshape_specs_width(ShapeEncoderKind::MultiView, 64, 32, 12, 8);
    write_seeded(&wpath, &specs, Default::default()).unwrap();
    for i in 0..216u32 {
        let (e, a) = ((i / 72) * 30, (i % 72) * 5);
        let img = image::RgbaImage::from_fn(40, 40, |x, y| {
            if (x as i32 - 20).abs() < 12 && (y as i32 - 20).abs() < (a as i32 % 17) + 3 {
                image::Rgba([(a % 256) as u8, (e * 5) as u8, 180, 255])
            } else {
                image::Rgba([0, 0, 0, 0])
            }
        });
        img.save(d.join("views").join(view_file_name(e, a)))
            .unwrap();
    }
    let frame = image::RgbImage::from_fn(160, 120, |x, y| {
        image::Rgb([(x * 2) as u8, (y * 2) as u8, ((x * y) % 256) as u8])
    });
    frame.save(d.join("frame.png")).unwrap();

    let out = Command::new(env!("CARGO_BIN_EXE_twinchange"))
        .args(["--threads", "1", "pose", "--weights"])
        .arg(&wpath)
        .arg("--views")
        .arg(d.join("views"))
        .arg("--image")
        .arg(d.join("frame.png"))
        .args(["--bbox", "20.5,10,140,100", "--json", "--cache-dir"])
        .arg(d.join("cache"))
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let line = String::from_utf8(out.stdout).unwrap();
    let v: serde_json::Value = serde_json::from_str(line.trim()).unwrap();
    let (az, el, ip) = (
        v["azimuth"].as_f64().unwrap(),
        v["elevation"].as_f64().unwrap(),
        v["inplane"].as_f64().unwrap(),
    );
    // the library gives the same pose
    let net = PoseFromShape::open(&wpath).unwrap();
    let mut ws = PoseWorkspace::new();
    let views = load_views_dir(&d.join("views")).unwrap();
    let sf = net.shape_features_from_views(&views, &mut ws).unwrap();
    let p = net
        .estimate(&frame, Some([20.5, 10.0, 140.0, 100.0]), &sf, &mut ws, 3)
        .unwrap();
    assert!(
        (p.azimuth - az).abs() < 1e-9
            && (p.elevation - el).abs() < 1e-9
            && (p.inplane - ip).abs() < 1e-9
    );
    // rotation: 3x3 row-major, the reference matrix of the true-range angles (tolerance 1e-9)
    let r = matrix_from_true_deg(az, el, ip);
    let rot = v["rotation"].as_array().unwrap();
    assert_eq!(rot.len(), 3);
    for i in 0..3 {
        for j in 0..3 {
            assert!((rot[i][j].as_f64().unwrap() - r[i][j]).abs() < 1e-9);
        }
    }
    for k in ["azimuth", "elevation", "inplane"] {
        let bins = v["bins"][k].as_array().unwrap();
        assert_eq!(bins.len(), 3);
        let p0 = bins[0]["prob"].as_f64().unwrap();
        assert!(p0 > 0.0 && p0 <= 1.0 && p0 >= bins[1]["prob"].as_f64().unwrap());
    }
    // the shape features were cached on disk
    assert_eq!(std::fs::read_dir(d.join("cache")).unwrap().count(), 1);

    // a MultiView checkpoint without --views: a clear error, exit status 1
    let out = Command::new(env!("CARGO_BIN_EXE_twinchange"))
        .args(["pose", "--weights"])
        .arg(&wpath)
        .arg("--image")
        .arg(d.join("frame.png"))
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr).contains("--views"));

    // --mesh instead of --views: the 12 reference views are rendered by the built-in renderer
    let obj = d.join("box.obj");
    std::fs::write(
        &obj,
        "v -1 -0.5 -0.3\nv 1 -0.5 -0.3\nv 1 0.5 -0.3\nv -1 0.5 -0.3\n\
         v -1 -0.5 0.3\nv 1 -0.5 0.3\nv 1 0.5 0.3\nv -1 0.5 0.3\n\
         f 1 3 2\nf 1 4 3\nf 5 6 7\nf 5 7 8\nf 1 2 6\nf 1 6 5\n\
         f 2 3 7\nf 2 7 6\nf 3 4 8\nf 3 8 7\nf 4 1 5\nf 4 5 8\n",
    )
    .unwrap();
    let v = pose_json(&wpath, &obj, &d.join("frame.png"), &[]);
    let mut mesh = twinchange::scene::mesh::Mesh::load(&obj, &Default::default()).unwrap();
    mesh.normalize();
    let rendered: Vec<image::RgbImage> = twinchange::scene::grid::render_pose_views(
        &mesh,
        &twinchange::scene::grid::GridOptions::default(),
    )
    .unwrap()
    .into_iter()
    .map(|v| v.image)
    .collect();
    assert_eq!(rendered.len(), 12);
    assert!(
        rendered
            .iter()
            .all(|r| r.pixels().any(|p| p.0 != [0, 0, 0])),
        "every view shows the box"
    );
    let sf = net.shape_features_from_views(&rendered, &mut ws).unwrap();
    let p = net.estimate(&frame, None, &sf, &mut ws, 3).unwrap();
    assert!((p.azimuth - v["azimuth"].as_f64().unwrap()).abs() < 1e-9);
    assert!((p.inplane - v["inplane"].as_f64().unwrap()).abs() < 1e-9);
    let _ = std::fs::remove_dir_all(&d);
}

/// A PointCloud checkpoint takes a PLY point cloud (vertices, no faces), as PoseFromShape
/// reads `compressed.ply`: the CLI gives the pose the library gives from those vertices.
#[test]
fn pose_point_cloud_from_ply() {
    use twinchange::pose::pointcloud::prepare_points;
    let d = std::env::temp_dir().join(format!("twinchange-pose-ply-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    let wpath = d.join("pc.safetensors");
    let specs = posefromshape_specs_width(ShapeEncoderKind::PointCloud, 64, 32, 1, 8);
    write_seeded(&wpath, &specs, Default::default()).unwrap();
    let frame = image::RgbImage::from_fn(96, 80, |x, y| {
        image::Rgb([(x * 3) as u8, (y * 2) as u8, ((x + y) % 256) as u8])
    });
    frame.save(d.join("frame.png")).unwrap();
    let cloud = std::path::PathBuf::from(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/golden/ply/cloud.ply"
    ));
    let v = pose_json(&wpath, &cloud, &d.join("frame.png"), &["--points", "200"]);
    let net = PoseFromShape::open(&wpath).unwrap();
    let mut ws = PoseWorkspace::new();
    let pts: Vec<[f32; 3]> =
        twinchange::scene::mesh::Mesh::load_points(&cloud, &Default::default())
            .unwrap()
            .iter()
            .map(|p| p.to_array())
            .collect();
    assert_eq!(pts.len(), 300);
    let sf = net
        .shape_features_from_points(&prepare_points(&pts, 200, 0).unwrap(), &mut ws)
        .unwrap();
    let p = net.estimate(&frame, None, &sf, &mut ws, 3).unwrap();
    assert!((p.azimuth - v["azimuth"].as_f64().unwrap()).abs() < 1e-9);
    assert!((p.elevation - v["elevation"].as_f64().unwrap()).abs() < 1e-9);
    assert!((p.inplane - v["inplane"].as_f64().unwrap()).abs() < 1e-9);
    // The same cloud as a MultiView checkpoint's mesh: refused, saying it is a point cloud.
    let mv = d.join("mv.safetensors");
    write_seeded(
        &mv,
        &posefromshape_specs_width(ShapeEncoderKind::MultiView, 64, 32, 12, 8),
        Default::default(),
    )
    .unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_twinchange"))
        .args(["--threads", "1", "pose", "--weights"])
        .arg(&mv)
        .arg("--mesh")
        .arg(&cloud)
        .arg("--image")
        .arg(d.join("frame.png"))
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("cloud.ply") && err.contains("point cloud"),
        "{err}"
    );
}
