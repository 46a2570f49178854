//! YOLOv5 parity with the real ultralytics code (goldens from tools/goldens_yolo.py) and
//! with the reference detections of `yolov5` 7.0.14 on bus.jpg.
//!
//! The real checkpoint `../shared/data/weights/yolov5n.pt` is converted inside the test by
//! running `python3 tools/export_yolov5.py` (Python standard library only).

mod common;

use std::path::{Path, PathBuf};
use std::sync::OnceLock;
use twinchange::nn::rng::SplitMix64;
use twinchange::nn::{Tensor, Weights};
use twinchange::yolo::{self, DetectOptions, Detector, RgbImage, YoloModel};

const ROOT: &str = env!("CARGO_MANIFEST_DIR");

fn data_dir() -> Option<PathBuf> {
    let d = Path::new(ROOT).join("../shared/data");
    if d.is_dir() {
        Some(d)
    } else {
        eprintln!("SKIP: {} is missing (the shared test data)", d.display());
        None
    }
}

/// The converted yolov5n.pt (converted once per test process), or None when the data is
/// absent. Without python3 the test fails in CI and skips with a message elsewhere.
fn converted_yolov5n() -> Option<PathBuf> {
    static OUT: OnceLock<Option<PathBuf>> = OnceLock::new();
    OUT.get_or_init(|| {
        let data = data_dir()?;
        let dir = std::env::temp_dir().join(format!("twinchange-yolo-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let out = dir.join("yolov5n.safetensors");
        let run = std::process::Command::new("python3")
            .arg(Path::new(ROOT).join("tools/export_weights.py"))
            .arg("yolov5")
            .arg(data.join("weights/yolov5n.pt"))
            .arg(&out)
            .output();
        match run {
            Err(e) => {
                let msg = format!("python3 is needed to convert yolov5n.pt ({e})");
                if std::env::var_os("CI").is_some() {
                    panic!("{msg}");
                }
                eprintln!("SKIP: {msg}");
                None
            }
            Ok(o) => {
                assert!(
                    o.status.success(),
                    "tools/export_weights.py yolov5 failed: {}",
                    String::from_utf8_lossy(&o.stderr)
                );
                Some(out)
            }
        }
    })
    .clone()
}

struct Golden {
    bytes: Vec<u8>,
}

impl Golden {
    fn open() -> Golden {
        Golden::open_file("yolo_parity.safetensors")
    }
    fn open_file(name: &str) -> Golden {
        let p = Path::new(ROOT).join("tests/golden").join(name);
        Golden {
            bytes: std::fs::read(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display())),
        }
    }
    fn st(&self) -> safetensors::SafeTensors<'_> {
        safetensors::SafeTensors::deserialize(&self.bytes).unwrap()
    }
    fn meta(&self, key: &str) -> serde_json::Value {
        let (_, m) = safetensors::SafeTensors::read_metadata(&self.bytes).unwrap();
        let s = m.metadata().as_ref().unwrap().get(key).unwrap().clone();
        serde_json::from_str(&s).unwrap()
    }
    fn f32s(&self, name: &str) -> Vec<f32> {
        let st = self.st();
        let t = st.tensor(name).unwrap();
        assert_eq!(t.dtype(), safetensors::Dtype::F32, "{name}");
        t.data()
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .collect()
    }
    fn i32s(&self, name: &str) -> Vec<usize> {
        let st = self.st();
        let t = st.tensor(name).unwrap();
        assert_eq!(t.dtype(), safetensors::Dtype::I32, "{name}");
        t.data()
            .chunks_exact(4)
            .map(|b| i32::from_le_bytes([b[0], b[1], b[2], b[3]]) as usize)
            .collect()
    }
    fn u8s(&self, name: &str) -> Vec<u8> {
        self.st().tensor(name).unwrap().data().to_vec()
    }
    fn i64s(&self, name: &str) -> Vec<i64> {
        let st = self.st();
        let t = st.tensor(name).unwrap();
        t.data()
            .chunks_exact(8)
            .map(|b| i64::from_le_bytes(b.try_into().unwrap()))
            .collect()
    }
}

/// Compare selected rows of our head output with torch's. Tolerance: xywh (input pixels)
/// within `tol_px`, objectness and class scores (sigmoids) within `tol_p`.
fn check_rows(
    what: &str,
    ours: &[f32],
    no: usize,
    idx: &[usize],
    want: &[f32],
    tol_px: f32,
    tol_p: f32,
) {
    assert_eq!(want.len(), idx.len() * no, "{what}: golden size");
    let (mut e_px, mut e_p) = (0f32, 0f32);
    for (r, &i) in idx.iter().enumerate() {
        for k in 0..no {
            let (a, b) = (ours[i * no + k], want[r * no + k]);
            let e = (a - b).abs();
            if k < 4 {
                e_px = e_px.max(e);
            } else {
                e_p = e_p.max(e);
            }
        }
    }
    eprintln!("{what}: max |err| xywh {e_px:.2e} px, scores {e_p:.2e}");
    assert!(e_px <= tol_px, "{what}: xywh error {e_px} > {tol_px}");
    assert!(e_p <= tol_p, "{what}: score error {e_p} > {tol_p}");
}

fn input(seed: u64, shape: [usize; 4]) -> Tensor {
    let n = shape.iter().product();
    Tensor::from_vec(&shape, SplitMix64::new(seed).fill(n, 0.0, 1.0)).unwrap()
}

#[test]
// Column k of the head output against the golden's column sum k: an index reads clearest.
#[allow(clippy::needless_range_loop)]
fn real_checkpoint_head_matches_torch() {
    let Some(w) = converted_yolov5n() else { return };
    let g = Golden::open();
    let meta = g.meta("real");
    let weights = Weights::open(&w).unwrap();
    let mut m = YoloModel::from_weights(&weights).unwrap();
    let x = input(11, [1, 3, 256, 320]);
    let y = m.forward(&x).unwrap().to_vec();
    let no = m.no();
    assert_eq!(no, 85);
    assert_eq!(y.len() / no, meta["rows"].as_u64().unwrap() as usize);
    // Tolerance: 2e-3 px on boxes, 2e-4 on sigmoid scores (fp32, different summation order).
    check_rows(
        "yolov5n every 7th row",
        &y,
        no,
        &g.i32s("real_idx"),
        &g.f32s("real_rows"),
        2e-3,
        2e-4,
    );
    check_rows(
        "yolov5n top-64 obj rows",
        &y,
        no,
        &g.i32s("real_top_idx"),
        &g.f32s("real_top_rows"),
        2e-3,
        2e-4,
    );
    let colsum = g.f32s("real_colsum");
    for k in 0..no {
        let s: f64 = y.iter().skip(k).step_by(no).map(|&v| v as f64).sum();
        // Column sums over 5040 rows: relative 1e-5 (boxes) or absolute 1e-2 (scores).
        let tol = (colsum[k].abs() as f64 * 1e-5).max(1e-2);
        assert!(
            (s - colsum[k] as f64).abs() <= tol,
            "column {k}: {s} vs {}",
            colsum[k]
        );
    }
}

#[test]
fn bus_letterbox_is_bit_exact_with_cv2() {
    let Some(data) = data_dir() else { return };
    let g = Golden::open();
    let img = RgbImage::open(data.join("images/bus.jpg")).unwrap();
    assert_eq!((img.width, img.height), (810, 1080));
    for (name, auto) in [("rect", true), ("square", false)] {
        let (buf, info) = yolo::letterbox::letterbox(&img, [640, 640], auto, 32).unwrap();
        let hw = g.meta(&format!("bus_{name}"))["hw"].clone();
        assert_eq!(
            [info.out_h as u64, info.out_w as u64],
            [hw[0].as_u64().unwrap(), hw[1].as_u64().unwrap()]
        );
        let sub: Vec<u8> = buf.iter().step_by(61).copied().collect();
        assert_eq!(
            sub,
            g.u8s(&format!("bus_{name}_sub")),
            "{name}: pixels differ from cv2"
        );
        let sum: i64 = buf.iter().map(|&v| v as i64).sum();
        assert_eq!(
            sum,
            g.i64s(&format!("bus_{name}_sum"))[0],
            "{name}: pixel sum"
        );
    }
}

fn check_detections(reference: &str, square: bool) {
    let Some(w) = converted_yolov5n() else { return };
    let data = data_dir().unwrap();
    let r: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(data.join("reference").join(reference)).unwrap(),
    )
    .unwrap();
    let want = r["detections"].as_array().unwrap();
    let mut det = Detector::open(&w).unwrap();
    let img = RgbImage::open(data.join("images/bus.jpg")).unwrap();
    let opt = DetectOptions {
        rect: !square,
        ..Default::default()
    };
    let got = det.detect(&img, &opt).unwrap();
    eprintln!("{reference}: {got:?}");
    assert_eq!(got, det.detect_full_head(&img, &opt).unwrap());
    assert_eq!(got.len(), want.len(), "{reference}: number of detections");
    for (g, w) in got.iter().zip(want) {
        assert_eq!(g.class_id as u64, w["class_id"].as_u64().unwrap());
        assert_eq!(g.class, w["class"].as_str().unwrap());
        // Tolerances of the issue: conf within 0.005, boxes within 1 px.
        assert!(
            (g.conf as f64 - w["conf"].as_f64().unwrap()).abs() <= 0.005,
            "{g:?} vs {w}"
        );
        for k in 0..4 {
            let b = w["xyxy"][k].as_f64().unwrap();
            assert!((g.xyxy[k] as f64 - b).abs() <= 1.0, "{g:?} vs {w}");
        }
    }
}

#[test]
fn bus_detections_match_ultralytics_rect() {
    check_detections("bus_ultralytics.json", false);
}

#[test]
fn bus_detections_match_ultralytics_square() {
    check_detections("bus_ultralytics_640x640.json", true);
}

/// The input shape `[n, c, h, w]` a golden's metadata records.
fn meta_shape(meta: &serde_json::Value) -> [usize; 4] {
    let shape: Vec<usize> = meta["shape"]
        .as_array()
        .unwrap()
        .iter()
        .map(|d| d.as_u64().unwrap() as usize)
        .collect();
    shape.try_into().unwrap()
}

/// The random weights hold the torch model's state dict (minus anchors): `meta["tensors"]`.
fn assert_state_dict_count(w: &Weights, meta: &serde_json::Value, name: &str) {
    assert_eq!(
        w.names()
            .iter()
            .filter(|n| !n.ends_with(".anchors"))
            .count() as u64,
        meta["tensors"].as_u64().unwrap(),
        "{name}: tensor count differs from the torch model's state dict"
    );
}

fn check_random(name: &str) {
    let g = Golden::open();
    let meta = g.meta(&format!("rand_{name}"));
    let yaml = meta["yaml"].clone();
    let w = yolo::random::random_weights(&yaml, meta["seed"].as_u64().unwrap()).unwrap();
    assert_state_dict_count(&w, &meta, name);
    let mut m = YoloModel::from_weights(&w).unwrap();
    drop(w);
    let x = input(meta["input_seed"].as_u64().unwrap(), meta_shape(&meta));
    let y = m.forward(&x).unwrap().to_vec();
    let no = m.no();
    assert_eq!(y.len() / no, meta["rows"].as_u64().unwrap() as usize);
    // Tolerance: 2e-3 px on boxes, 2e-4 on sigmoid scores.
    check_rows(
        &format!("random {name}"),
        &y,
        no,
        &g.i32s(&format!("rand_{name}_idx")),
        &g.f32s(&format!("rand_{name}_rows")),
        2e-3,
        2e-4,
    );
    // The second call reuses the planned buffers and gives the same result.
    let y2 = m.forward(&x).unwrap().to_vec();
    assert_eq!(y, y2);
    // Test-time augmentation (`model(x, augment=True)`): three passes at other sizes,
    // de-scaled, clipped (P3-P5: without the first pass's P5 and the last pass's P3; P6
    // models likewise with P6 and P3) and concatenated, against torch's rows.
    if let Some(rows) = meta.get("rows_aug") {
        let ya = twinchange::yolo::augment::augmented_output(&mut m, &x).unwrap();
        assert_eq!(
            ya.len() / no,
            rows.as_u64().unwrap() as usize,
            "{name}: augmented rows"
        );
        check_rows(
            &format!("random {name} augmented"),
            &ya,
            no,
            &g.i32s(&format!("rand_{name}_aug_idx")),
            &g.f32s(&format!("rand_{name}_aug_rows")),
            2e-3,
            2e-4,
        );
        // The plain pass after them is unchanged (the model re-plans for each size).
        assert_eq!(m.forward(&x).unwrap(), &y[..]);
    }
}

#[test]
fn random_yolov5n_matches_torch() {
    check_random("n");
}

#[test]
fn random_yolov5s_matches_torch() {
    check_random("s");
}

#[test]
fn random_v5_focus_spp_nc3_matches_torch() {
    check_random("v5");
}

/// A P6 model (yolov5n6's layout): four Detect levels, strides 8 to 64, SPPF at P6.
#[test]
fn random_p6_four_levels_nc4_matches_torch() {
    check_random("n6");
}

/// The model of `w` on golden `key`'s input gives its rows (2e-3 px, 2e-4 on scores).
fn check_hub_rows(g: &Golden, key: &str, meta: &serde_json::Value, w: &Weights) {
    let mut m = YoloModel::from_weights(w).unwrap_or_else(|e| panic!("{key}: {e}"));
    let x = input(meta["input_seed"].as_u64().unwrap(), meta_shape(meta));
    let y = m.forward(&x).unwrap().to_vec();
    assert_eq!(
        y.len() / m.no(),
        meta["rows"].as_u64().unwrap() as usize,
        "{key}: rows"
    );
    let (idx, rows) = (
        g.i32s(&format!("{key}_idx")),
        g.f32s(&format!("{key}_rows")),
    );
    let check = |out: &[f32]| check_rows(key, out, m.no(), &idx, &rows, 2e-3, 2e-4);
    check(&y);
    // Built as written, every layer's output is shown once, in order, of the layer's width
    // (`--visualize`), and the pass gives the same rows.
    let mut plain = YoloModel::from_weights_as_written(w).unwrap();
    let mut seen = Vec::new();
    let z = plain
        .forward_layers(&x, &mut |l| {
            seen.push((l.index, l.shape[0]));
            Ok(())
        })
        .unwrap_or_else(|e| panic!("{key}: {e}"))
        .to_vec();
    let layers = &plain.spec().layers;
    let want: Vec<(usize, usize)> = layers[..layers.len() - 1]
        .iter()
        .map(|l| (l.index, l.c2))
        .collect();
    assert_eq!(seen, want, "{key}: layers shown");
    check(&z);
}

/// The architectures of the `yolov5` package's `models/hub/` (tools/goldens_yolo_hub.py):
/// YOLOv3 (-SPP, -tiny: nn.MaxPool2d and nn.ZeroPad2d), the BiFPN / FPN / PANet heads, P2
/// (stride 4), P3-P4, P6 and P7 (`anchors: 3`), LeakyReLU, Ghost (GhostConv, C3Ghost,
/// depthwise 5x5) and transformer (C3TR) YOLOv5s, and a v3.1-style model (Hardswish,
/// BottleneckCSP), with seeded random weights, against torch.
#[test]
fn hub_architectures_match_torch() {
    let g = Golden::open_file("yolo_hub.safetensors");
    let (_, md) = safetensors::SafeTensors::read_metadata(&g.bytes).unwrap();
    let mut keys: Vec<String> = md
        .metadata()
        .as_ref()
        .unwrap()
        .keys()
        .filter(|k| !k.starts_with("ckpt_"))
        .cloned()
        .collect();
    keys.sort();
    assert_eq!(keys.len(), 14, "{keys:?}");
    for key in &keys {
        let meta = g.meta(key);
        let w = yolo::random::random_weights(&meta["yaml"], meta["seed"].as_u64().unwrap())
            .unwrap_or_else(|e| panic!("{key}: {e}"));
        assert_state_dict_count(&w, &meta, key);
        check_hub_rows(&g, key, &meta, &w);
    }
}

/// Pickled checkpoints of hub architectures (YOLOv3-tiny, the Ghost and the transformer
/// YOLOv5s) and of the v3.1-style model (BottleneckCSP's own LeakyReLU: metadata `csp_act`;
/// fp16 model
/// objects as train.py saves them, tests/golden/yolo_hub_ckpt/) through
/// `tools/export_weights.py yolov5`: the converted weights give torch's output.
#[test]
fn hub_checkpoints_convert_and_match_torch() {
    let g = Golden::open_file("yolo_hub.safetensors");
    let dir = std::env::temp_dir().join(format!("twinchange-yolo-hub-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    for key in [
        "ckpt_yolov3_tiny",
        "ckpt_yolov5s_ghost",
        "ckpt_yolov5s_transformer",
        "ckpt_v3_csp",
    ] {
        let meta = g.meta(key);
        let pt = Path::new(ROOT)
            .join("tests/golden")
            .join(meta["checkpoint"].as_str().unwrap());
        let out = dir.join(format!("{key}.safetensors"));
        let run = std::process::Command::new("python3")
            .arg(Path::new(ROOT).join("tools/export_weights.py"))
            .arg("yolov5")
            .arg(&pt)
            .arg(&out)
            .output();
        let Ok(o) = run else {
            assert!(std::env::var_os("CI").is_none(), "python3 is needed");
            eprintln!("SKIP: python3 is missing");
            return;
        };
        assert!(
            o.status.success(),
            "{key}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
        let w = Weights::open(&out).unwrap();
        assert_eq!(
            w.metadata().get("names").map(String::as_str),
            Some(r#"["red", "green", "blue"]"#)
        );
        if key == "ckpt_v3_csp" {
            let md = w.metadata();
            assert_eq!(md.get("act").map(String::as_str), Some("Hardswish"));
            assert_eq!(
                md.get("csp_act").map(String::as_str),
                Some("LeakyReLU(0.1)")
            );
        }
        check_hub_rows(&g, key, &meta, &w);
    }
    std::fs::remove_dir_all(&dir).ok();
}

/// `forward_candidates(conf)` against the full output of the same pass: its rows are full
/// rows, bit for bit and in order, and they include every full row with `obj > conf`
/// (what NMS keeps past its pre-filter), so NMS gives the same detections on both.
fn check_candidates(name: &str, m: &mut YoloModel, x: &Tensor, confs: &[f32]) {
    let full = m.forward(x).unwrap().to_vec();
    let no = m.no();
    let rows: Vec<&[f32]> = full.chunks_exact(no).collect();
    let same = |a: &[f32], b: &[f32]| a.iter().zip(b).all(|(p, q)| p.to_bits() == q.to_bits());
    // What NMS's pre-filter keeps: `obj > conf` (false for a NaN on either side).
    let passes =
        |r: &[f32], conf: f32| r[4].partial_cmp(&conf) == Some(std::cmp::Ordering::Greater);
    for &conf in confs {
        let cand = m.forward_candidates(x, conf).unwrap().to_vec();
        assert_eq!(cand.len() % no, 0, "{name} conf {conf}");
        let mut next = 0;
        for (i, r) in cand.chunks_exact(no).enumerate() {
            while next < rows.len() && !same(rows[next], r) {
                assert!(
                    !passes(rows[next], conf),
                    "{name} conf {conf}: full row {next} (obj {}) is not among the candidates",
                    rows[next][4]
                );
                next += 1;
            }
            assert!(
                next < rows.len(),
                "{name} conf {conf}: candidate row {i} is no full row"
            );
            next += 1;
        }
        for (j, r) in rows.iter().enumerate().skip(next) {
            assert!(!passes(r, conf), "{name} conf {conf}: full row {j} missing");
        }
        let opt = yolo::nms::NmsOptions {
            conf,
            ..Default::default()
        };
        assert_eq!(
            yolo::nms::non_max_suppression(&cand, no, &opt),
            yolo::nms::non_max_suppression(&full, no, &opt),
            "{name} conf {conf}: detections"
        );
        let kept = full.chunks_exact(no).filter(|r| passes(r, conf)).count();
        eprintln!(
            "{name} conf {conf}: {} candidate rows of {}, {kept} past obj > conf",
            cand.len() / no,
            rows.len()
        );
    }
}

const CONFS: [f32; 9] = [0.25, 0.001, 0.0, -1.0, 0.5, 0.9, 0.999_999, 1.0, f32::NAN];

#[test]
fn candidate_rows_are_the_full_rows_nms_keeps_real_checkpoint() {
    let Some(w) = converted_yolov5n() else { return };
    let data = data_dir().unwrap();
    let mut det = Detector::open(&w).unwrap();
    let bus = data.join("images/bus.jpg");
    let grace = Path::new(ROOT).join("tests/golden/yolo_grace_hopper.jpg");
    for (path, rect) in [(&bus, true), (&bus, false), (&grace, true)] {
        let img = RgbImage::open(path).unwrap();
        let image = path.file_name().unwrap().to_string_lossy();
        let opt = DetectOptions {
            rect,
            ..Default::default()
        };
        det.preprocess(&img, &opt).unwrap();
        let x = det.input().clone();
        check_candidates(&format!("{image} rect {rect}"), det.model(), &x, &CONFS);
    }
}

#[test]
fn candidate_rows_are_the_full_rows_nms_keeps_random_weights() {
    let g = Golden::open();
    for name in ["n", "v5", "n6"] {
        let meta = g.meta(&format!("rand_{name}"));
        let w =
            yolo::random::random_weights(&meta["yaml"], meta["seed"].as_u64().unwrap()).unwrap();
        let mut m = YoloModel::from_weights(&w).unwrap();
        let x = input(7, meta_shape(&meta));
        check_candidates(&format!("random {name}"), &mut m, &x, &CONFS);
    }
}

/// `detect --save-txt --save-conf` writes the label file detect.py writes for bus.jpg
/// (tests/golden/yolo_bus_labels.txt, from the `yolov5` package's own `detect.run`):
/// the same lines in the same order (lowest confidence first), the box numbers as printed
/// by Python's `%g`, the confidence within the issue's 0.005. Images without detections
/// get no file; without --save-conf the lines end after the height.
#[test]
fn save_txt_writes_detect_py_labels() {
    let Some(w) = converted_yolov5n() else { return };
    let data = data_dir().unwrap();
    let dir = std::env::temp_dir().join(format!("twinchange-labels-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    // A gray image with nothing in it, beside bus.jpg.
    let blank = dir.join("blank.png");
    image::RgbImage::from_pixel(64, 48, image::Rgb([114, 114, 114]))
        .save(&blank)
        .unwrap();
    let run = |extra: &[&str]| {
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_twinchange"))
            .args(["detect", "--weights"])
            .arg(&w)
            .arg(data.join("images/bus.jpg"))
            .arg(&blank)
            .arg("--save-dir")
            .arg(dir.join("out"))
            .arg("--save-txt")
            .args(extra)
            .output()
            .unwrap();
        common::assert_ok(&out);
    };
    run(&["--save-conf"]);
    let got = std::fs::read_to_string(dir.join("out/labels/bus.txt")).unwrap();
    let want =
        std::fs::read_to_string(Path::new(ROOT).join("tests/golden/yolo_bus_labels.txt")).unwrap();
    assert!(!dir.join("out/labels/blank.txt").exists());
    assert_labels_match(&got, &want);
    let wl: Vec<&str> = want.lines().collect();
    run(&[]);
    let plain = std::fs::read_to_string(dir.join("out/labels/bus.txt")).unwrap();
    for (p, w) in plain.lines().zip(&wl) {
        let w: Vec<&str> = w.split(' ').collect();
        assert_eq!(p, w[..5].join(" "));
    }
}

/// Label lines `class x y w h conf` of detect.py (`want`) and ours (`got`): the same lines in
/// the same order, the box numbers as Python's `%g` prints them, the confidence within the
/// issue's 0.005.
fn assert_labels_match(got: &str, want: &str) {
    let (gl, wl): (Vec<&str>, Vec<&str>) = (got.lines().collect(), want.lines().collect());
    assert_eq!(gl.len(), wl.len(), "{got}\nvs\n{want}");
    for (g, w) in gl.iter().zip(&wl) {
        let (g, w): (Vec<&str>, Vec<&str>) = (g.split(' ').collect(), w.split(' ').collect());
        assert_eq!(g.len(), 6);
        assert_eq!(g[..5], w[..5], "{got}\nvs\n{want}");
        let (gc, wc): (f64, f64) = (g[5].parse().unwrap(), w[5].parse().unwrap());
        assert!((gc - wc).abs() <= 0.005, "{gc} vs {wc}");
    }
}

/// A second real photograph, portrait where bus.jpg is landscape: grace_hopper.jpg (512x600,
/// letterboxed to 640x576), two people and a tie, against detect.py's own label file
/// (tests/golden/yolo_grace_hopper_labels.txt, tools/goldens_yolo_labels.py).
#[test]
fn grace_hopper_labels_match_detect_py() {
    let Some(w) = converted_yolov5n() else { return };
    let dir = std::env::temp_dir().join(format!("twinchange-labels-gh-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let golden = Path::new(ROOT).join("tests/golden");
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_twinchange"))
        .args(["detect", "--weights"])
        .arg(&w)
        .arg(golden.join("yolo_grace_hopper.jpg"))
        .arg("--save-dir")
        .arg(&dir)
        .args(["--save-txt", "--save-conf", "--json"])
        .output()
        .unwrap();
    common::assert_ok(&out);
    let json: serde_json::Value =
        serde_json::from_str(String::from_utf8(out.stdout).unwrap().trim()).unwrap();
    assert_eq!(
        (json["width"].as_u64(), json["height"].as_u64()),
        (Some(512), Some(600))
    );
    let got = std::fs::read_to_string(dir.join("labels/yolo_grace_hopper.txt")).unwrap();
    let want = std::fs::read_to_string(golden.join("yolo_grace_hopper_labels.txt")).unwrap();
    assert_labels_match(&got, &want);
    let _ = std::fs::remove_dir_all(&dir);
}

/// `twinchange detect --weights W ARGS... --save-dir DIR` run to its end, successfully, into a
/// fresh temporary `DIR` named after `tag` (returned).
fn detect_into(tag: &str, w: &Path, args: &[&std::ffi::OsStr]) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("twinchange-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_twinchange"))
        .args(["detect", "--weights"])
        .arg(w)
        .args(args)
        .arg("--save-dir")
        .arg(&dir)
        .output()
        .unwrap();
    common::assert_ok(&out);
    dir
}

/// `detect --augment` (test-time augmentation: scales 1, 0.83 flipped, 0.67) on bus.jpg and
/// grace_hopper.jpg against detect.py's own `--augment` label files
/// (tests/golden/yolo_*_augment_labels.txt, tools/goldens_yolo_labels.py): the same lines,
/// which differ from the plain run's (bus.jpg: six boxes instead of five).
#[test]
fn augmented_labels_match_detect_py() {
    let (Some(data), Some(w)) = (data_dir(), converted_yolov5n()) else {
        return;
    };
    let golden = Path::new(ROOT).join("tests/golden");
    let dir = detect_into(
        "labels-aug",
        &w,
        &[
            data.join("images/bus.jpg").as_os_str(),
            golden.join("yolo_grace_hopper.jpg").as_os_str(),
            "--augment".as_ref(),
            "--save-txt".as_ref(),
            "--save-conf".as_ref(),
        ],
    );
    for (stem, golden_name, plain) in [
        ("bus", "yolo_bus_augment_labels.txt", "yolo_bus_labels.txt"),
        (
            "yolo_grace_hopper",
            "yolo_grace_hopper_augment_labels.txt",
            "yolo_grace_hopper_labels.txt",
        ),
    ] {
        let got = std::fs::read_to_string(dir.join(format!("labels/{stem}.txt"))).unwrap();
        let want = std::fs::read_to_string(golden.join(golden_name)).unwrap();
        assert_labels_match(&got, &want);
        let plain = std::fs::read_to_string(golden.join(plain)).unwrap();
        assert_ne!(
            want, plain,
            "{golden_name}: augmentation changes nothing here"
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// `detect --save-crop` on bus.jpg writes the crops detect.py writes
/// (tests/golden/yolo_bus_crops.txt, tools/goldens_yolo_labels.py): the same files
/// (`crops/CLASS/bus.jpg`, `bus2.jpg`, ... lowest confidence first), the same sizes, mean
/// colours within a level (both are JPEG at quality 95, from different encoders).
#[test]
fn save_crop_writes_detect_py_crops() {
    let (Some(data), Some(w)) = (data_dir(), converted_yolov5n()) else {
        return;
    };
    let dir = detect_into(
        "crops",
        &w,
        &[
            data.join("images/bus.jpg").as_os_str(),
            "--save-crop".as_ref(),
        ],
    );
    let want =
        std::fs::read_to_string(Path::new(ROOT).join("tests/golden/yolo_bus_crops.txt")).unwrap();
    let mut n = 0;
    for line in want.lines() {
        let v: Vec<&str> = line.split(' ').collect();
        let img = image::open(dir.join(v[0])).unwrap().to_rgb8();
        let size: [u32; 2] = [v[1].parse().unwrap(), v[2].parse().unwrap()];
        assert_eq!([img.width(), img.height()], size, "{}", v[0]);
        for c in 0..3 {
            let mean = img.pixels().map(|p| p[c] as f64).sum::<f64>() / img.pixels().len() as f64;
            let want: f64 = v[3 + c].parse().unwrap();
            assert!(
                (mean - want).abs() <= 1.0,
                "{} channel {c}: {mean} vs {want}",
                v[0]
            );
        }
        n += 1;
    }
    // No other crop was written.
    let written = walk_files(&dir.join("crops"));
    assert_eq!(written, n, "{written} crops written, detect.py wrote {n}");
    let _ = std::fs::remove_dir_all(&dir);
}

fn walk_files(d: &Path) -> usize {
    std::fs::read_dir(d)
        .unwrap()
        .map(|e| {
            let p = e.unwrap().path();
            if p.is_dir() { walk_files(&p) } else { 1 }
        })
        .sum()
}

/// `motion --detect`, the pipeline's first two stages on a real picture: a clip of bus.jpg
/// (halved) where a block slides in and stops; the kept end-of-motion frame is the input's
/// own JPEG, and the detections in its motion_end event are what `detect` finds in that file
/// (the bus and the people on it).
#[test]
fn motion_detect_reports_the_kept_frames_detections() {
    let (Some(data), Some(w)) = (data_dir(), converted_yolov5n()) else {
        return;
    };
    let d = std::env::temp_dir().join(format!("twinchange-motion-detect-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    let clip = d.join("clip");
    std::fs::create_dir_all(&clip).unwrap();
    let bus = image::open(data.join("images/bus.jpg")).unwrap().to_rgb8();
    let bus = image::imageops::resize(&bus, 405, 540, image::imageops::FilterType::Triangle);
    for t in 0..70u32 {
        let mut f = bus.clone();
        if t >= 20 {
            let x0 = 10 + 8 * (t - 20).min(15);
            for y in 20..60 {
                for x in x0..x0 + 40 {
                    f.put_pixel(x, y, image::Rgb([200, 40, 40]));
                }
            }
        }
        f.save(clip.join(format!("f{t:04}.jpg"))).unwrap();
    }
    let events = d.join("events");
    let run = |args: &[&std::ffi::OsStr]| {
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_twinchange"))
            .args(["--threads", "2"])
            .args(args)
            .output()
            .unwrap();
        common::assert_ok(&out);
        let text = String::from_utf8(out.stdout).unwrap();
        text.lines()
            .map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap())
            .collect::<Vec<_>>()
    };
    let lines = run(&[
        "motion".as_ref(),
        clip.as_os_str(),
        "--detect".as_ref(),
        w.as_os_str(),
        "--save-events".as_ref(),
        events.as_os_str(),
        "--json".as_ref(),
        "-q".as_ref(),
    ]);
    let ends: Vec<_> = lines
        .iter()
        .filter(|v| v["event"] == "motion_end")
        .collect();
    assert_eq!(ends.len(), 1, "{lines:?}");
    let kept = std::path::PathBuf::from(ends[0]["saved"].as_str().unwrap());
    let name = ends[0]["frame_name"].as_str().unwrap();
    assert_eq!(
        std::fs::read(&kept).unwrap(),
        std::fs::read(clip.join(format!("{name}.jpg"))).unwrap()
    );
    let found = run(&[
        "detect".as_ref(),
        "--weights".as_ref(),
        w.as_os_str(),
        kept.as_os_str(),
        "--json".as_ref(),
    ]);
    assert_eq!(ends[0]["detections"], found[0]["detections"]);
    let classes: Vec<&str> = found[0]["detections"]
        .as_array()
        .unwrap()
        .iter()
        .map(|d| d["class"].as_str().unwrap())
        .collect();
    assert!(
        classes.contains(&"bus") && classes.contains(&"person"),
        "{classes:?}"
    );
    // With --augment on both, the same again (and not the plain run's detections).
    let _ = std::fs::remove_dir_all(&events);
    let lines = run(&[
        "motion".as_ref(),
        clip.as_os_str(),
        "--detect".as_ref(),
        w.as_os_str(),
        "--augment".as_ref(),
        "--save-events".as_ref(),
        events.as_os_str(),
        "--json".as_ref(),
        "-q".as_ref(),
    ]);
    let end = lines.iter().find(|v| v["event"] == "motion_end").unwrap();
    let found_aug = run(&[
        "detect".as_ref(),
        "--weights".as_ref(),
        w.as_os_str(),
        kept.as_os_str(),
        "--augment".as_ref(),
        "--json".as_ref(),
    ]);
    assert_eq!(end["detections"], found_aug[0]["detections"]);
    assert_ne!(found_aug[0]["detections"], found[0]["detections"]);
    let _ = std::fs::remove_dir_all(&d);
}
