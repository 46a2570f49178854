//! Scene and animation files: parsing errors, rendering, ground truth vs rendered masks.

use std::path::{Path, PathBuf};
use twinchange::scene::animation::{Animation, GroundTruth, Interval};
use twinchange::scene::scene_file::Scene;
use twinchange::scene::stl::write_binary_stl;
use twinchange::scene::{Renderer, procedural};

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!(
        "twinchange_scenefile_{}_{name}",
        std::process::id()
    ));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn with_cube(dir: &Path) {
    std::fs::write(
        dir.join("cube.stl"),
        write_binary_stl(&procedural::cube(1.0)),
    )
    .unwrap();
}

const CAMERA: &str = r#""camera": {"width": 96, "height": 72, "fx": 90, "fy": 90, "cx": 47.5, "cy": 35.5,
    "look_at": {"eye": [0, -6, 0], "target": [0, 0, 0], "up": [0, 0, 1]}}"#;

fn scene_json(meshes: &str) -> String {
    format!(r#"{{ {CAMERA}, "meshes": [{meshes}], "ambient": 0.3, "background": [0, 0, 0] }}"#)
}

fn load_scene(dir: &Path, text: &str) -> twinchange::Result<Scene> {
    let p = dir.join("scene.json");
    std::fs::write(&p, text).unwrap();
    Scene::load(&p)
}

#[test]
fn scene_renders_meshes_with_poses_masks_and_depth() {
    let dir = tmp("render");
    with_cube(&dir);
    let s = load_scene(
        &dir,
        &scene_json(
            r#"{"path": "cube.stl", "name": "a", "translation": [-1.2, 0, 0]},
               {"path": "cube.stl", "translation": [1.2, 1, 0], "quaternion": [0.9238795, 0, 0, 0.3826834], "scale": 0.8},
               {"path": "cube.stl", "translation": [0, 0, 1.1], "rotation": [[1,0,0],[0,0,-1],[0,1,0]]}"#,
        ),
    )
    .unwrap();
    assert_eq!(s.objects.len(), 3);
    assert_eq!(s.objects[0].name, "a");
    assert_eq!(s.objects[1].name, "mesh1");
    let f = s.render(&mut Renderer::new()).unwrap();
    for id in 1..=3u16 {
        assert!(f.mask_bbox(id).is_some(), "mesh {id} not visible");
    }
    let (b1, b3) = (f.mask_bbox(1).unwrap(), f.mask_bbox(3).unwrap());
    assert!(b1[2] <= 48 && b3[3] <= 36, "{b1:?} {b3:?}");
    // Mesh 1's front face (y = -0.5) is at camera depth 5.5.
    let [x0, y0, x1, y1] = b1;
    let (cx, cy) = ((x0 + x1) / 2, (y0 + y1) / 2);
    assert!((f.depth[(cy * 96 + cx) as usize] - 5.5).abs() < 1e-3);
    // The same scene with world-to-camera R, t instead of look-at renders identically.
    let rt = scene_json(r#"{"path": "cube.stl", "translation": [-1.2, 0, 0]}"#).replace(
        r#""look_at": {"eye": [0, -6, 0], "target": [0, 0, 0], "up": [0, 0, 1]}"#,
        r#""rotation": [[1, 0, 0], [0, 0, -1], [0, 1, 0]], "translation": [0, 0, 6]"#,
    );
    let la = scene_json(r#"{"path": "cube.stl", "translation": [-1.2, 0, 0]}"#);
    let a = load_scene(&dir, &rt)
        .unwrap()
        .render(&mut Renderer::new())
        .unwrap();
    let b = load_scene(&dir, &la)
        .unwrap()
        .render(&mut Renderer::new())
        .unwrap();
    assert_eq!(a.mask, b.mask);
}

#[test]
fn scene_file_errors_name_the_problem() {
    let dir = tmp("errors");
    with_cube(&dir);
    let err = |text: &str| load_scene(&dir, text).unwrap_err().to_string();
    assert!(err("{ not json").contains("scene.json"));
    let e = err(&scene_json(
        r#"{"path": "cube.stl", "translaton": [0, 0, 0]}"#,
    ));
    assert!(e.contains("translaton"), "{e}");
    let e = err(&scene_json(
        r#"{"path": "cube.stl", "quaternion": [1,0,0,0], "rotation": [[1,0,0],[0,1,0],[0,0,1]]}"#,
    ));
    assert!(e.contains("not both"), "{e}");
    let e = err(&scene_json(
        r#"{"path": "cube.stl", "rotation": [[1,0,0],[0,2,0],[0,0,1]]}"#,
    ));
    assert!(e.contains("orthonormal"), "{e}");
    let e = err(&scene_json(
        r#"{"path": "cube.stl", "quaternion": [0,0,0,0]}"#,
    ));
    assert!(e.contains("quaternion"), "{e}");
    let e = err(&scene_json(r#"{"path": "missing.obj"}"#));
    assert!(e.contains("missing.obj"), "{e}");
    let e = err(&scene_json(r#"{"path": "cube.stl", "scale": -2}"#));
    assert!(e.contains("scale"), "{e}");
    let e = err(&scene_json(""));
    assert!(e.contains("no meshes"), "{e}");
    let no_intr = r#"{"camera": {"width": 10, "height": 10, "look_at": {"eye": [0,-1,0], "target": [0,0,0]}}, "meshes": [{"path": "cube.stl"}]}"#;
    assert!(err(no_intr).contains("intrinsics"));
    let no_extr = r#"{"camera": {"width": 10, "height": 10, "fov_deg": 50}, "meshes": [{"path": "cube.stl"}]}"#;
    assert!(err(no_extr).contains("extrinsics"));
    let bad_size = r#"{"camera": {"width": 0, "height": 10, "fov_deg": 50, "look_at": {"eye": [0,-1,0], "target": [0,0,0]}}, "meshes": [{"path": "cube.stl"}]}"#;
    assert!(err(bad_size).contains("size"));
    let bad_bg = scene_json(r#"{"path": "cube.stl"}"#)
        .replace(r#""background": [0, 0, 0]"#, r#""background": "pink""#);
    assert!(err(&bad_bg).contains("background"));
}

fn anim_json(frames: u32) -> String {
    format!(
        r#"{{ {CAMERA}, "frames": {frames}, "fps": 10, "ssaa": 2,
        "objects": [
          {{"path": "cube.stl", "name": "mover", "scale": 0.8,
            "keyframes": [{{"frame": 0, "translation": [-1.5, 0, 0]}},
                          {{"frame": 4}},
                          {{"frame": 9, "translation": [1.5, 0, 0], "quaternion": [0.7071068, 0, 0, 0.7071068]}},
                          {{"frame": 12}},
                          {{"frame": 14, "translation": [1.5, 0, 0.5]}}]}},
          {{"path": "cube.stl", "name": "still", "scale": 0.5,
            "keyframes": [{{"frame": 0, "translation": [0, 2, 1.2]}}]}}
        ]}}"#
    )
}

fn read_mask(p: &Path) -> (u32, u32, Vec<u16>) {
    let img = image::open(p).unwrap().into_luma16();
    (img.width(), img.height(), img.into_raw())
}

#[test]
fn animation_ground_truth_matches_rendered_masks() {
    let dir = tmp("anim");
    with_cube(&dir);
    let p = dir.join("anim.json");
    std::fs::write(&p, anim_json(16)).unwrap();
    let anim = Animation::load(&p).unwrap();
    let out = dir.join("out");
    let gt = anim.render_to_dir(&out, true, Some(1000.0)).unwrap();
    // The written file equals the returned ground truth.
    let text = std::fs::read_to_string(out.join("ground_truth.json")).unwrap();
    let read: GroundTruth = serde_json::from_str(&text).unwrap();
    assert_eq!(read.per_frame.len(), 16);
    assert_eq!(
        read.objects[0].motion_intervals,
        vec![
            Interval { start: 4, end: 9 },
            Interval { start: 12, end: 14 }
        ]
    );
    assert!(read.objects[1].motion_intervals.is_empty());
    assert_eq!(gt.per_frame[0].file, "frame000000.png");
    for ft in &read.per_frame {
        assert!(out.join(&ft.file).exists());
        let (w, h, mask) = read_mask(&out.join(format!("mask{:06}.png", ft.frame)));
        for o in &ft.objects {
            // Box and pixel count from the written mask.
            let mut b = [u32::MAX, u32::MAX, 0, 0];
            let mut n = 0u64;
            for y in 0..h {
                for x in 0..w {
                    if mask[(y * w + x) as usize] == o.id {
                        b = [b[0].min(x), b[1].min(y), b[2].max(x + 1), b[3].max(y + 1)];
                        n += 1;
                    }
                }
            }
            assert_eq!(o.pixels, n, "frame {} object {}", ft.frame, o.name);
            assert_eq!(
                o.bbox,
                (n > 0).then_some(b),
                "frame {} object {}",
                ft.frame,
                o.name
            );
        }
        let mover = &ft.objects[0];
        assert_eq!(
            mover.moving,
            (5..9).contains(&ft.frame) || ft.frame == 13,
            "frame {}",
            ft.frame
        );
    }
    let bx = |f: usize| read.per_frame[f].objects[0].bbox.unwrap();
    // Still between frames 0..4: identical boxes; moving right afterwards.
    assert_eq!(bx(0), bx(4));
    assert!(bx(6)[0] > bx(4)[0] && bx(9)[0] > bx(6)[0]);
    assert_eq!(bx(9), bx(12));
    // Interpolated pose halfway: translation x = 0 at frame 6.5 -> frame 6 is at -1.5 + 3 * 2/5.
    let t6 = read.per_frame[6].objects[0].translation;
    assert!((t6[0] - (-1.5 + 3.0 * 2.0 / 5.0)).abs() < 1e-5);
    // Slerp: at frame 9 the rotation is 90 degrees about Z.
    let q9 = read.per_frame[9].objects[0].quaternion;
    let h = std::f32::consts::FRAC_1_SQRT_2;
    assert!((q9[0] - h).abs() < 1e-5 && (q9[3] - h).abs() < 1e-5);
    // Depth frames exist and are 16-bit.
    let d = image::open(out.join("depth000000.png")).unwrap();
    assert_eq!(d.color(), image::ColorType::L16);
}

#[test]
fn animation_errors() {
    let dir = tmp("animerr");
    with_cube(&dir);
    let p = dir.join("a.json");
    let load = |t: &str| {
        std::fs::write(&p, t).unwrap();
        Animation::load(&p).map(|_| ()).unwrap_err().to_string()
    };
    assert!(load(&anim_json(0)).contains("frames"));
    let unsorted = anim_json(10).replace(r#"{"frame": 4}"#, r#"{"frame": 0}"#);
    assert!(load(&unsorted).contains("increase"));
    let nokeys = anim_json(10).replace(
        r#""keyframes": [{"frame": 0, "translation": [0, 2, 1.2]}]"#,
        r#""keyframes": []"#,
    );
    assert!(load(&nokeys).contains("keyframe"));
}
