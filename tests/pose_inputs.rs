//! Pose inputs and outputs against the reference: PIL/torchvision preprocessing (bit-exact),
//! `angles_to_matrix` / `rotation_err` / Acc@30 / median, view picking from a folder, and the
//! shape-feature cache.

use image::RgbImage;
use std::collections::HashMap;
use twinchange::nn::Weights;
use twinchange::pose::cache::hash_views;
use twinchange::pose::metrics::evaluate_network_angles;
use twinchange::pose::preprocess::{crop, image_tensor, resize_bilinear_pil, resize_pad};
use twinchange::pose::rotation::matrix_from_network_deg;
use twinchange::pose::seeded::{posefromshape_specs_width, seeded_weights};
use twinchange::pose::views::{REFERENCE_VIEWS, load_views_dir, view_file_name};
use twinchange::pose::{PoseFromShape, PoseWorkspace, ShapeCache, ShapeEncoderKind};

const GOLDEN: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/golden");

/// All tensors of a safetensors golden as (shape, u8 bytes) plus metadata (U8 tensors are not
/// float weights, so this reads them with the safetensors crate directly).
type RawTensors = HashMap<String, (Vec<usize>, Vec<u8>)>;

fn raw_golden(name: &str) -> (RawTensors, HashMap<String, String>) {
    let bytes = std::fs::read(format!("{GOLDEN}/{name}")).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let mut out = HashMap::new();
    for (n, t) in st.tensors() {
        out.insert(n.to_string(), (t.shape().to_vec(), t.data().to_vec()));
    }
    let (_, meta) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
    (out, meta.metadata().clone().unwrap_or_default())
}

#[test]
fn preprocessing_is_bit_exact_with_pil_and_torchvision() {
    let img = image::open(format!("{GOLDEN}/pose_preprocess_input.png"))
        .unwrap()
        .to_rgb8();
    let (t, meta) = raw_golden("pose_preprocess.safetensors");
    for case in ["inside", "float_outside", "thin", "upscale"] {
        let b: Vec<f64> = meta[case].split(',').map(|v| v.parse().unwrap()).collect();
        let ours = resize_pad(&crop(&img, [b[0], b[1], b[2], b[3]]).unwrap(), 224).unwrap();
        let (shape, want) = &t[case];
        assert_eq!(shape, &vec![224, 224, 3]);
        // tolerance: exact (0 of 255 levels) -- the PIL resampler is ported bit for bit
        let diff = ours
            .as_raw()
            .iter()
            .zip(want)
            .filter(|(a, b)| a != b)
            .count();
        assert_eq!(diff, 0, "{case}: {diff} bytes differ from PIL");
    }
    // normalisation (ToTensor + Normalize, padding included), subsampled every 7th pixel
    let g = Weights::open(format!("{GOLDEN}/pose_preprocess.safetensors")).unwrap();
    let want = g
        .get("float_outside_normalized_sub7", &[3, 32, 32])
        .unwrap();
    let b: Vec<f64> = meta["float_outside"]
        .split(',')
        .map(|v| v.parse().unwrap())
        .collect();
    let x = image_tensor(&img, Some([b[0], b[1], b[2], b[3]])).unwrap();
    assert_eq!(x.shape(), &[1, 3, 224, 224]);
    let mut err = 0.0f32;
    for c in 0..3 {
        for y in 0..32 {
            for xx in 0..32 {
                let o = x.data()[c * 224 * 224 + (y * 7) * 224 + xx * 7];
                err = err.max((o - want[c * 1024 + y * 32 + xx]).abs());
            }
        }
    }
    assert!(
        err <= 1e-6,
        "normalised values differ by {err} (tolerance 1e-6)"
    );
}

/// PIL's bilinear resize alone, bit for bit (tools/goldens_pose.py `RESIZES`): Pillow 13
/// runs the vertical pass first when the height shrinks by more than twice as many pixels as
/// the width (both orders occur here, on each side of the boundary, and each case differs
/// between the two orders), else the horizontal one; one-axis resizes; both axes upscaled.
#[test]
fn resize_passes_in_pillows_order() {
    let wide = image::open(format!("{GOLDEN}/pose_preprocess_input.png"))
        .unwrap()
        .to_rgb8();
    let wide = image::imageops::crop_imm(&wide, 40, 20, 81, 49).to_image();
    let tall = image::RgbImage::from_fn(49, 81, |x, y| *wide.get_pixel(y, x));
    let (t, meta) = raw_golden("pose_resize.safetensors");
    assert_eq!(t.len(), 12);
    for (name, (shape, want)) in &t {
        let m: Vec<&str> = meta[name].split(',').collect();
        let (w, h): (usize, usize) = (m[1].parse().unwrap(), m[2].parse().unwrap());
        let src = if m[0] == "wide" { &wide } else { &tall };
        let ours = resize_bilinear_pil(src, w, h).unwrap();
        assert_eq!(shape, &vec![h, w, 3], "{name}");
        assert!(
            ours.as_raw() == want,
            "{name} ({}): differs from PIL",
            meta[name]
        );
    }
}

#[test]
fn rotation_and_metrics_match_reference() {
    let g = Weights::open(format!("{GOLDEN}/pose_rotation.safetensors")).unwrap();
    let (sa, a) = g.get_any("a").unwrap();
    let n = sa[0];
    let (_, b) = g.get_any("b").unwrap();
    let (_, mats) = g.get_any("matrix_a").unwrap();
    let (_, errs) = g.get_any("err").unwrap();
    // golden values are float64 read back as f32: tolerance 1e-5 on matrix entries (unit scale)
    let tri = |v: &[f32], i: usize| [v[3 * i] as f64, v[3 * i + 1] as f64, v[3 * i + 2] as f64];
    let mut pa = Vec::new();
    let mut pb = Vec::new();
    for i in 0..n {
        let r = tri(&a, i);
        let m = matrix_from_network_deg(r[0], r[1], r[2]);
        for k in 0..9 {
            assert!(
                (m[k / 3][k % 3] - mats[9 * i + k] as f64).abs() < 1e-5,
                "sample {i} element {k}"
            );
        }
        pa.push(r);
        pb.push(tri(&b, i));
    }
    let (ours, m) = evaluate_network_angles(&pa, &pb).unwrap();
    for i in 0..n {
        // angles rounded to f32 (1e-5 deg) move the error by far less than 1e-2 degrees
        assert!(
            (ours[i] - errs[i] as f64).abs() < 1e-2,
            "error {i}: {} vs {}",
            ours[i],
            errs[i]
        );
    }
    let acc = g.get("acc30", &[1]).unwrap()[0] as f64;
    let med = g.get("median", &[1]).unwrap()[0] as f64;
    assert!((m.acc30 - acc).abs() < 1e-9, "{} vs {acc}", m.acc30);
    assert!((m.median_deg - med).abs() < 1e-2);
}

fn write_views(dir: &std::path::Path, all: bool, size: u32) {
    std::fs::create_dir_all(dir).unwrap();
    let names: Vec<(u32, u32)> = if all {
        (0..216).map(|i| ((i / 72) * 30, (i % 72) * 5)).collect()
    } else {
        REFERENCE_VIEWS.to_vec()
    };
    for (e, a) in names {
        // RGBA like the reference renders: transparent black background, a coloured square
        let img = image::RgbaImage::from_fn(size, size, |x, y| {
            if x > size / 4 && x < 3 * size / 4 && y > size / 3 {
                image::Rgba([(a % 256) as u8, (e * 4) as u8, ((x + y) % 256) as u8, 255])
            } else {
                image::Rgba([0, 0, 0, 0])
            }
        });
        img.save(dir.join(view_file_name(e, a))).unwrap();
    }
}

fn tmpdir(name: &str) -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!("twinchange-pose-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

#[test]
fn views_folder_picks_the_reference_twelve() {
    let root = tmpdir("views");
    write_views(&root.join("crop"), true, 24);
    let v = load_views_dir(&root).unwrap(); // finds crop/
    assert_eq!(v.len(), 12);
    // view 7 is elevation 30, azimuth 60: red channel 60, green 120 inside the square
    assert_eq!(v[7].get_pixel(12, 20).0[..2], [60, 120]);
    assert_eq!(v[7].get_pixel(0, 0).0, [0, 0, 0]);
    std::fs::remove_file(root.join("crop").join(view_file_name(30, 300))).unwrap();
    std::fs::remove_file(root.join("crop").join(view_file_name(0, 120))).unwrap();
    let e = load_views_dir(&root).unwrap_err().to_string();
    assert!(
        e.contains("rendering_030_300.png") && e.contains("rendering_000_120.png"),
        "{e}"
    );
    let _ = std::fs::remove_dir_all(&root);
}

#[test]
fn shape_features_are_cached_per_views_and_weights() {
    let w = seeded_weights(
        "tiny",
        &posefromshape_specs_width(ShapeEncoderKind::MultiView, 32, 16, 12, 4),
    )
    .unwrap();
    let net = PoseFromShape::load(&w).unwrap();
    let root = tmpdir("cache");
    write_views(&root.join("v"), false, 32);
    let views = load_views_dir(&root.join("v")).unwrap();
    let mut ws = PoseWorkspace::new();
    let direct = net.shape_features_from_views(&views, &mut ws).unwrap();
    let mut cache = ShapeCache::with_dir(root.join("cache")).unwrap();
    let a = cache.get_or_compute(&net, &views, &mut ws).unwrap().clone();
    assert_eq!(a, direct);
    let _ = cache.get_or_compute(&net, &views, &mut ws).unwrap();
    assert_eq!(cache.stats(), (1, 1));
    // a fresh cache on the same folder reads the stored entry
    let mut c2 = ShapeCache::with_dir(root.join("cache")).unwrap();
    let b = c2.get_or_compute(&net, &views, &mut ws).unwrap().clone();
    assert_eq!(c2.stats(), (1, 0));
    assert_eq!(b, direct);
    // changed views: a new key and new features
    let mut v2 = views.clone();
    v2[3].put_pixel(5, 5, image::Rgb([255, 255, 255]));
    assert_ne!(hash_views(&v2), hash_views(&views));
    let c = c2.get_or_compute(&net, &v2, &mut ws).unwrap().clone();
    assert_eq!(c2.stats(), (1, 1));
    assert_ne!(c.data, direct.data);
    // a pose query with the cached features
    let frame = RgbImage::from_fn(80, 60, |x, y| image::Rgb([x as u8 * 3, y as u8 * 4, 100]));
    let p = net
        .estimate(&frame, Some([10.0, 5.0, 70.0, 50.0]), &b, &mut ws, 3)
        .unwrap();
    assert!((0.0..360.0).contains(&p.azimuth) && (-90.0..=90.0).contains(&p.elevation));
    assert!((-180.0..180.0).contains(&p.inplane));
    assert_eq!(p.azi.top.len(), 3);
    let _ = std::fs::remove_dir_all(&root);
}

#[test]
fn real_photo_crop_matches_pil() {
    let data = concat!(env!("CARGO_MANIFEST_DIR"), "/../shared/data");
    let bus = format!("{data}/images/bus.jpg");
    if !std::path::Path::new(&bus).is_file() {
        eprintln!("skipping real_photo_crop_matches_pil: {bus} is missing (needs ../shared/data)");
        return;
    }
    let img = twinchange::pose::views::load_rgb(std::path::Path::new(&bus)).unwrap();
    let (t, meta) = raw_golden("pose_preprocess_bus.safetensors");
    let b: Vec<f64> = meta["bbox"]
        .split(',')
        .map(|v| v.parse().unwrap())
        .collect();
    let ours = resize_pad(&crop(&img, [b[0], b[1], b[2], b[3]]).unwrap(), 224).unwrap();
    let want = &t["bus"].1;
    let diffs: Vec<i32> = ours
        .as_raw()
        .iter()
        .zip(want)
        .map(|(a, b)| (*a as i32 - *b as i32).abs())
        .collect();
    let max = diffs.iter().copied().max().unwrap();
    let mean = diffs.iter().sum::<i32>() as f64 / diffs.len() as f64;
    eprintln!("bus crop vs PIL: max {max}, mean {mean:.4} levels");
    // Exact: the JPEG is decoded as PIL's libjpeg-turbo decodes it (twinchange's decoder,
    // not the `image` crate's, which was off by up to 3 levels) and the 156x491 crop is
    // resized vertical pass first, as Pillow 13 does.
    assert!(max == 0, "max {max} mean {mean}");
}
