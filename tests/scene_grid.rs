//! The reference view grid: order, naming, cameras, crop + pad-resize semantics.

use glam::Vec3;
use image::{Rgba, RgbaImage};
use twinchange::scene::grid::{self, GridOptions, POSE_VIEWS, crop_resize_padding, view_file_name};
use twinchange::scene::procedural;

#[test]
fn grid_order_and_names_follow_the_reference() {
    let v = grid::grid_views();
    assert_eq!(v.len(), 216);
    assert_eq!(v[0], (0, 0));
    assert_eq!(v[1], (0, 5));
    assert_eq!(v[71], (0, 355));
    assert_eq!(v[72], (30, 0));
    assert_eq!(v[215], (60, 355));
    assert_eq!(view_file_name(30, 5), "rendering_030_005.png");
    assert_eq!(view_file_name(0, 355), "rendering_000_355.png");
    // Names sort in grid order (the pose network indexes the sorted listing).
    let names: Vec<String> = v.iter().map(|&(e, a)| view_file_name(e, a)).collect();
    let mut sorted = names.clone();
    sorted.sort();
    assert_eq!(names, sorted);
    // The pose views: low tour then mid tour, every 12th azimuth (60 degrees).
    for (k, &(e, a)) in POSE_VIEWS.iter().enumerate() {
        assert_eq!(e, if k < 6 { 0 } else { 30 });
        assert_eq!(a, (k as u32 % 6) * 60);
        assert_eq!(
            names[(if k < 6 { 0 } else { 72 }) + (k % 6) * 12],
            view_file_name(e, a)
        );
    }
}

#[test]
fn grid_cameras_and_lamps() {
    let o = GridOptions::default();
    assert_eq!((o.size, o.crop_size), (512, 224));
    assert!((o.fov_deg - 2.0 * (16.0f32 / 35.0).atan().to_degrees()).abs() < 1e-3);
    // Azimuth 90, elevation 0: camera on +X at distance 1.5.
    let p = o.camera_position(0.0, 90.0);
    assert!((p - Vec3::new(1.5, 0.0, 0.0)).length() < 1e-5);
    let p = o.camera_position(30.0, 0.0);
    assert!((p - Vec3::new(0.0, 1.5 * 30f32.to_radians().cos(), 0.75)).length() < 1e-5);
    // The camera looks at the origin (it projects to the image centre) with +Z up.
    let cam = o.camera(30.0, 40.0).unwrap();
    let (u, v, z) = cam.project(Vec3::ZERO).unwrap();
    assert!((u - 255.5).abs() < 1e-3 && (v - 255.5).abs() < 1e-3 && (z - 1.5).abs() < 1e-5);
    let (_, vup, _) = cam.project(Vec3::new(0.0, 0.0, 0.2)).unwrap();
    assert!(vup < v, "+Z must point up in the image");
    // Lamps at the camera's (x, y, +10) and (x, y, -10).
    let r = o.render_options(30.0, 40.0);
    let c = o.camera_position(30.0, 40.0);
    assert_eq!(r.lights.len(), 2);
    assert!((r.lights[0].position - Vec3::new(c.x, c.y, 10.0)).length() < 1e-5);
    assert!((r.lights[1].position - Vec3::new(c.x, c.y, -10.0)).length() < 1e-5);
    assert_eq!((r.lights[0].energy, r.lights[1].energy), (5.0, 1.0));
}

#[test]
fn full_grid_renders_216_non_empty_views() {
    let mut torus = procedural::torus(0.35, 0.12, 24, 12);
    torus.normalize();
    let opts = GridOptions {
        size: 48,
        crop_size: 32,
        ssaa: 1,
        ..GridOptions::default()
    };
    let views = grid::render_view_grid(&torus, &opts).unwrap();
    assert_eq!(views.len(), 216);
    for (v, (e, a)) in views.iter().zip(grid::grid_views()) {
        assert_eq!((v.elevation, v.azimuth), (e, a));
        assert_eq!(v.image.dimensions(), (32, 32));
        // Cropped to the object, the larger side fills the square.
        let rows: Vec<u32> = (0..32)
            .filter(|&y| (0..32).any(|x| v.alpha.get_pixel(x, y)[0] > 0))
            .collect();
        let cols: Vec<u32> = (0..32)
            .filter(|&x| (0..32).any(|y| v.alpha.get_pixel(x, y)[0] > 0))
            .collect();
        assert!(
            rows.len() >= 30 || cols.len() >= 30,
            "view {} not filling: {} x {}",
            v.file_name(),
            cols.len(),
            rows.len()
        );
    }
    // The 12 pose views are the same images as those grid entries.
    let pose = grid::render_pose_views(&torus, &opts).unwrap();
    for p in &pose {
        let g = views
            .iter()
            .find(|v| (v.elevation, v.azimuth) == (p.elevation, p.azimuth))
            .unwrap();
        assert_eq!(g.image, p.image);
    }
}

#[test]
fn windowed_render_equals_full_render_crop() {
    // render_view renders only the mesh's window; the crop must equal cropping a full render.
    let mut m = procedural::torus(0.35, 0.12, 24, 12);
    m.normalize();
    let full = GridOptions {
        size: 96,
        crop_size: 0,
        ssaa: 2,
        ..GridOptions::default()
    };
    let crop = GridOptions {
        crop_size: 64,
        ..full.clone()
    };
    let f = grid::render_view(&m, &full, 30, 45).unwrap();
    let c = grid::render_view(&m, &crop, 30, 45).unwrap();
    assert_eq!(crop_resize_padding(&f.rgba(), 64), c.rgba());
}

#[test]
fn crop_and_pad_resize_semantics() {
    // A 40 x 20 opaque rectangle at (10, 5) in a 100 x 50 transparent image.
    let mut img = RgbaImage::new(100, 50);
    for y in 5..25 {
        for x in 10..50 {
            img.put_pixel(x, y, Rgba([200, 100, 50, 255]));
        }
    }
    let out = crop_resize_padding(&img, 224);
    assert_eq!(out.dimensions(), (224, 224));
    // ratio 224 / 40: new size 224 x int(20 * 5.6) = 112, pasted at (0, (224 - 112) / 2 = 56).
    for x in [0u32, 100, 223] {
        assert_eq!(out.get_pixel(x, 55)[3], 0);
        assert_eq!(out.get_pixel(x, 168)[3], 0);
        assert!(out.get_pixel(x, 56)[3] > 0 && out.get_pixel(x, 167)[3] > 0);
    }
    // The interior keeps the colour (straight alpha; Lanczos on premultiplied colour).
    assert_eq!(*out.get_pixel(112, 112), Rgba([200, 100, 50, 255]));

    // Truncation: 30 x 7 -> int(7 * 224 / 30) = 52 rows at y = (224 - 52) / 2 = 86.
    let mut img = RgbaImage::new(64, 64);
    for y in 20..27 {
        for x in 3..33 {
            img.put_pixel(x, y, Rgba([9, 9, 9, 255]));
        }
    }
    let out = crop_resize_padding(&img, 224);
    let rows: Vec<u32> = (0..224).filter(|&y| out.get_pixel(112, y)[3] > 0).collect();
    assert_eq!((rows[0], *rows.last().unwrap()), (86, 86 + 51));
    // An empty image is resized whole (PIL crop(None)) and stays transparent.
    let out = crop_resize_padding(&RgbaImage::new(10, 20), 224);
    assert!(out.pixels().all(|p| p[3] == 0));
}

#[test]
fn bad_grid_options_are_errors() {
    let m = procedural::cube(1.0);
    let o = GridOptions {
        distance: -1.0,
        ..GridOptions::default()
    };
    assert!(grid::render_pose_views(&m, &o).is_err());
    let o = GridOptions {
        size: 0,
        ..GridOptions::default()
    };
    assert!(grid::render_pose_views(&m, &o).is_err());
    let o = GridOptions {
        ssaa: 0,
        size: 32,
        ..GridOptions::default()
    };
    assert!(grid::render_pose_views(&m, &o).is_err());
    assert!(
        grid::render_pose_views(&twinchange::scene::Mesh::default(), &GridOptions::default())
            .is_err()
    );
}
