//! Bad and odd inputs for the YOLOv5 path: clear errors or correct output, never a panic.

mod common;

use std::collections::BTreeMap;
use std::path::Path;
use twinchange::nn::Weights;
use twinchange::video::FrameSource;
use twinchange::yolo::{self, DetectOptions, Detector, RgbImage};

const ROOT: &str = env!("CARGO_MANIFEST_DIR");

fn small_detector() -> Detector {
    let yaml = yolo::random::named_yaml("n", 80).unwrap();
    let w = yolo::random::random_weights(&yaml, 3).unwrap();
    Detector::from_weights(&w).unwrap()
}

fn opts(sz: usize) -> DetectOptions {
    DetectOptions {
        imgsz: [sz, sz],
        ..Default::default()
    }
}

fn png_bytes(img: image::DynamicImage) -> Vec<u8> {
    let mut v = Vec::new();
    img.write_to(&mut std::io::Cursor::new(&mut v), image::ImageFormat::Png)
        .unwrap();
    v
}

#[test]
fn non_image_and_truncated_files_are_clear_errors() {
    let e = RgbImage::decode("notes.txt", b"this is not an image").unwrap_err();
    assert!(e.to_string().contains("notes.txt"), "{e}");
    let bus = Path::new(ROOT).join("../shared/data/images/bus.jpg");
    if let Ok(bytes) = std::fs::read(&bus) {
        for cut in [100, 5000, bytes.len() / 2, bytes.len() - 10] {
            let e = RgbImage::decode("cut.jpg", &bytes[..cut]).unwrap_err();
            assert!(e.to_string().contains("cut.jpg"), "{e}");
        }
    } else {
        eprintln!("SKIP truncated-JPEG case: {} is missing", bus.display());
    }
    let e = RgbImage::open("/nonexistent/dir/x.jpg").unwrap_err();
    assert!(e.to_string().contains("x.jpg"), "{e}");
}

#[test]
fn tiny_huge_gray_16bit_and_rgba_images_give_detections() {
    let mut det = small_detector();
    // 1x1 RGB.
    let one = RgbImage::new(1, 1, vec![200, 10, 30]).unwrap();
    let d = det.detect(&one, &opts(64)).unwrap();
    for x in &d {
        assert!(x.xyxy.iter().all(|v| (0.0..=1.0).contains(v)), "{x:?}");
    }
    // 16-bit gray PNG and RGBA PNG decode and run.
    let g16 = image::ImageBuffer::<image::Luma<u16>, _>::from_fn(37, 23, |x, y| {
        image::Luma([(x * 1000 + y * 300) as u16])
    });
    let img =
        RgbImage::decode("g16.png", &png_bytes(image::DynamicImage::ImageLuma16(g16))).unwrap();
    assert_eq!((img.width, img.height), (37, 23));
    det.detect(&img, &opts(64)).unwrap();
    let rgba = image::RgbaImage::from_fn(50, 20, |x, _| image::Rgba([x as u8, 2, 3, 0]));
    let img = RgbImage::decode("a.png", &png_bytes(image::DynamicImage::ImageRgba8(rgba))).unwrap();
    assert_eq!(&img.data[..6], &[0, 2, 3, 1, 2, 3]); // alpha dropped, not blended
    // BMP.
    let mut bmp = Vec::new();
    image::DynamicImage::ImageRgb8(image::RgbImage::from_pixel(9, 7, image::Rgb([5, 6, 7])))
        .write_to(&mut std::io::Cursor::new(&mut bmp), image::ImageFormat::Bmp)
        .unwrap();
    let img = RgbImage::decode("x.bmp", &bmp).unwrap();
    assert_eq!(
        (img.width, img.height, &img.data[..3]),
        (9, 7, &[5u8, 6, 7][..])
    );
    // 10000x10000 and a 10000x1 strip.
    let big = RgbImage::new(10_000, 10_000, vec![90; 10_000 * 10_000 * 3]).unwrap();
    let d = det.detect(&big, &opts(64)).unwrap();
    for x in &d {
        assert!(x.xyxy.iter().all(|v| (0.0..=10_000.0).contains(v)), "{x:?}");
    }
    drop(big);
    let strip = RgbImage::new(10_000, 1, vec![90; 10_000 * 3]).unwrap();
    det.detect(&strip, &opts(64)).unwrap();
}

fn tweak_metadata(f: impl Fn(&mut BTreeMap<String, String>)) -> twinchange::Result<Detector> {
    let yaml = yolo::random::named_yaml("n", 80).unwrap();
    let w = yolo::random::random_weights(&yaml, 3).unwrap();
    let mut tensors = Vec::new();
    for n in w.names() {
        let (shape, data) = w.get_any(n).unwrap();
        tensors.push((n.to_string(), shape, data));
    }
    let mut meta = w.metadata().clone();
    f(&mut meta);
    let w2 = Weights::from_tensors("tweaked.safetensors", tensors, meta)?;
    Detector::from_weights(&w2)
}

#[test]
fn class_count_disagreements_are_clear_errors() {
    // Metadata nc disagrees with the yaml.
    let e = tweak_metadata(|m| {
        m.insert("nc".into(), "3".into());
    })
    .err()
    .unwrap();
    assert!(e.to_string().contains("nc"), "{e}");
    // Yaml says 3 classes but the Detect weights were trained for 80.
    let e = tweak_metadata(|m| {
        let mut y: serde_json::Value = serde_json::from_str(&m["yaml"]).unwrap();
        y["nc"] = 3.into();
        m.insert("yaml".into(), y.to_string());
        m.insert("nc".into(), "3".into());
        m.insert("names".into(), r#"["a","b","c"]"#.into());
    })
    .err()
    .unwrap();
    assert!(
        e.to_string().contains("nc = 80") || e.to_string().contains("nc"),
        "{e}"
    );
    // Wrong number of names.
    let e = tweak_metadata(|m| {
        m.insert("names".into(), r#"["a","b"]"#.into());
    })
    .err()
    .unwrap();
    assert!(e.to_string().contains("class names"), "{e}");
    // Not a YOLOv5 file / unsupported module.
    let e = tweak_metadata(|m| {
        m.remove("format");
    })
    .err()
    .unwrap();
    assert!(e.to_string().contains("export_weights.py yolov5"), "{e}");
    let e = tweak_metadata(|m| {
        let mut y: serde_json::Value = serde_json::from_str(&m["yaml"]).unwrap();
        y["backbone"][2][2] = "RepConv".into();
        m.insert("yaml".into(), y.to_string());
    })
    .err()
    .unwrap();
    assert!(e.to_string().contains("RepConv"), "{e}");
    // A supported module whose weights are not in the file: the missing tensor is named.
    let e = tweak_metadata(|m| {
        let mut y: serde_json::Value = serde_json::from_str(&m["yaml"]).unwrap();
        y["backbone"][2][2] = "C3TR".into();
        m.insert("yaml".into(), y.to_string());
    })
    .err()
    .unwrap();
    assert!(
        e.to_string().contains("missing tensor 'model.2.m.tr.0"),
        "{e}"
    );
}

/// `python3 -c script args...`, which must succeed; `false` (after a SKIP line) where python3
/// is missing, outside CI.
fn python(script: &str, args: &[&Path]) -> bool {
    let st = std::process::Command::new("python3")
        .arg("-c")
        .arg(script)
        .args(args)
        .status();
    let Ok(st) = st else {
        assert!(std::env::var_os("CI").is_none(), "python3 is needed");
        eprintln!("SKIP: python3 is missing");
        return false;
    };
    assert!(st.success(), "python3 -c failed: {script}");
    true
}

#[test]
fn converter_refuses_non_yolov5_checkpoints() {
    let dir = std::env::temp_dir().join(format!("twinchange-yolo-conv-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    // A torch-style zip whose pickle is a plain dict of no model, written with the stdlib.
    let script = r#"
import pickle, sys, zipfile
with zipfile.ZipFile(sys.argv[1], "w") as z:
    z.writestr("archive/data.pkl", pickle.dumps({"epoch": 3, "optimizer": None}, protocol=2))
"#;
    let fake = dir.join("fake.pt");
    if !python(script, &[&fake]) {
        return;
    }
    for (input, needle) in [
        (fake.as_path(), "not a YOLOv5 checkpoint"),
        (
            Path::new(&format!("{ROOT}/Cargo.toml")),
            "not a PyTorch checkpoint",
        ),
    ] {
        let o = std::process::Command::new("python3")
            .arg(format!("{ROOT}/tools/export_weights.py"))
            .arg("yolov5")
            .arg(input)
            .arg(dir.join("out.safetensors"))
            .output()
            .unwrap();
        assert_eq!(o.status.code(), Some(2));
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(err.contains(needle), "{err}");
    }
}

/// A checkpoint trained with the `yolov5` PyPI package pickles its classes under that
/// package (`yolov5.models.yolo.DetectionModel`, `yolov5.models.common.C3`): the real yolov5n.pt
/// with its pickle's class references so prefixed (rewritten with the standard library)
/// converts to the same tensors and metadata as the original.
#[test]
fn converter_takes_checkpoints_of_the_yolov5_package() {
    let pt = Path::new(ROOT).join("../shared/data/weights/yolov5n.pt");
    if !pt.is_file() {
        eprintln!("SKIP: {} is missing (the shared test data)", pt.display());
        return;
    }
    let dir = std::env::temp_dir().join(format!("twinchange-yolo-pkg-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let script = r#"
import sys, zipfile
src, dst = sys.argv[1], sys.argv[2]
with zipfile.ZipFile(src) as zi, zipfile.ZipFile(dst, "w") as zo:
    for info in zi.infolist():
        data = zi.read(info.filename)
        if info.filename.endswith("/data.pkl"):
            n = data.count(b"cmodels.")
            assert n > 0, "no GLOBAL models.* in the pickle"
            data = data.replace(b"cmodels.", b"cyolov5.models.")
        zo.writestr(info, data)
"#;
    let prefixed = dir.join("prefixed.pt");
    if !python(script, &[&pt, &prefixed]) {
        return;
    }
    let convert = |input: &Path, out: &Path| {
        let o = std::process::Command::new("python3")
            .arg(format!("{ROOT}/tools/export_weights.py"))
            .arg("yolov5")
            .arg(input)
            .arg(out)
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        std::fs::read(out).unwrap()
    };
    let a = convert(&pt, &dir.join("a.safetensors"));
    let b = convert(&prefixed, &dir.join("b.safetensors"));
    let (sa, sb) = (
        safetensors::SafeTensors::deserialize(&a).unwrap(),
        safetensors::SafeTensors::deserialize(&b).unwrap(),
    );
    let mut names = sa.names();
    names.sort();
    let mut names_b = sb.names();
    names_b.sort();
    assert_eq!(names, names_b);
    for n in names {
        let (ta, tb) = (sa.tensor(n).unwrap(), sb.tensor(n).unwrap());
        assert_eq!((ta.shape(), ta.data()), (tb.shape(), tb.data()), "{n}");
    }
    let meta = |bytes: &[u8]| {
        let (_, m) = safetensors::SafeTensors::read_metadata(bytes).unwrap();
        let mut m = m.metadata().clone().unwrap();
        m.remove("source");
        m.into_iter().collect::<BTreeMap<_, _>>()
    };
    assert_eq!(meta(&a), meta(&b));
    std::fs::remove_dir_all(&dir).ok();
}

/// Seeded mutations of a JPEG (`common::Mutator`: bytes overwritten, bits flipped, bytes
/// inserted, cuts, half of them in the headers) through the decoder: every one decodes or
/// returns an error that names the file, none panics. The decoder's own baseline path
/// (`yolo::jpeg`) sees the generated image (chroma subsampled, as the `image` crate encodes
/// it); bus.jpg adds a real camera file where it is present.
#[test]
fn mutated_jpegs_decode_or_fail_clearly() {
    let rgb = image::RgbImage::from_fn(97, 61, |x, y| {
        let n = (x * 7919 + y * 104_729) % 61;
        image::Rgb([(x * 2) as u8, (y * 4) as u8, (n * 4) as u8])
    });
    let mut generated = Vec::new();
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut generated, 85)
        .encode_image(&rgb)
        .unwrap();
    assert!(
        matches!(yolo::jpeg::decode(&generated), Ok(Some(_))),
        "the generated JPEG takes the decoder's own path"
    );
    let mut sources = vec![("generated", generated, 600)];
    let bus = Path::new(ROOT).join("../shared/data/images/bus.jpg");
    match std::fs::read(&bus) {
        Ok(b) => sources.push(("bus.jpg", b, 150)),
        Err(_) => eprintln!("SKIP bus.jpg mutations: {} is missing", bus.display()),
    }
    for (name, bytes, rounds) in sources {
        RgbImage::decode(name, &bytes).expect("the unmutated JPEG decodes");
        common::for_mutants(name, &bytes, 700, rounds, common::decodes_or_names);
    }
}

/// A JPEG without Huffman tables (a Motion JPEG frame saved as it came from a webcam) decodes
/// with the standard ones, as libjpeg-turbo (cv2.imread) supplies them: the same pixels as
/// the file with its tables (the `image` encoder codes with the standard tables).
#[test]
fn jpegs_without_huffman_tables_decode_as_cv2_does() {
    let rgb = image::RgbImage::from_fn(50, 37, |x, y| {
        image::Rgb([(x * 5) as u8, (y * 6) as u8, 77])
    });
    let mut jpeg = Vec::new();
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut jpeg, 90)
        .encode_image(&rgb)
        .unwrap();
    let bare = common::strip_dht(&jpeg);
    assert!(bare.len() < jpeg.len());
    let want = RgbImage::decode("with.jpg", &jpeg).unwrap();
    let got = RgbImage::decode("bare.jpg", &bare).unwrap();
    assert_eq!((got.width, got.height), (want.width, want.height));
    assert_eq!(got.data, want.data);
}

/// `twinchange detect` on seeded yolov5n weights written to a file in `dir` (once), at
/// size 64 with a low confidence threshold, one thread.
fn detect_cmd(dir: &Path) -> std::process::Command {
    let wpath = dir.join("w.safetensors");
    if !wpath.exists() {
        let yaml = yolo::random::named_yaml("n", 80).unwrap();
        let w = yolo::random::random_weights(&yaml, 3).unwrap();
        std::fs::write(&wpath, w.to_safetensors()).unwrap();
    }
    let mut cmd = std::process::Command::new(env!("CARGO_BIN_EXE_twinchange"));
    cmd.args([
        "--threads",
        "1",
        "detect",
        "--imgsz",
        "64",
        "--conf",
        "0.01",
        "--weights",
    ])
    .arg(&wpath);
    cmd
}

/// [`detect_cmd`] with `args` and `--json`, run in `dir` (relative paths from there) to its
/// end.
fn detect_json_in(dir: &Path, args: &[&str]) -> std::process::Output {
    detect_cmd(dir)
        .current_dir(dir)
        .args(args)
        .arg("--json")
        .output()
        .unwrap()
}

/// [`detect_cmd`] with `args`, run to its end.
fn detect_cli(dir: &Path, args: &[&std::ffi::OsStr]) -> std::process::Output {
    detect_cmd(dir).args(args).output().unwrap()
}

fn fresh_dir(tag: &str) -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!("twinchange-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn json_images(out: &std::process::Output) -> Vec<String> {
    String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(|l| {
            let v: serde_json::Value = serde_json::from_str(l).unwrap();
            v["image"].as_str().unwrap().to_string()
        })
        .collect()
}

#[test]
fn detect_takes_folders_in_name_order_and_skips_other_files() {
    let d = fresh_dir("detect-folder");
    let imgs = d.join("imgs");
    std::fs::create_dir_all(imgs.join("sub.png")).unwrap();
    let pic = |s: u8| {
        image::RgbImage::from_fn(40, 30, move |x, y| image::Rgb([x as u8 * s, y as u8, 90]))
    };
    pic(3).save(imgs.join("b.PNG")).unwrap();
    pic(5).save(imgs.join("a.jpg")).unwrap();
    pic(7).save(imgs.join("c.bmp")).unwrap();
    std::fs::write(imgs.join("notes.txt"), "not an image").unwrap();
    let out = detect_cli(&d, &[imgs.as_os_str(), "--json".as_ref()]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let names: Vec<String> = json_images(&out)
        .iter()
        .map(|p| {
            Path::new(p)
                .file_name()
                .unwrap()
                .to_string_lossy()
                .into_owned()
        })
        .collect();
    assert_eq!(names, ["a.jpg", "b.PNG", "c.bmp"]);
    // A folder with no images is named in the error.
    let empty = d.join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    std::fs::write(empty.join("readme.md"), "x").unwrap();
    let out = detect_cli(&d, &[empty.as_os_str()]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("empty") && err.contains("no images"), "{err}");
    // A bad --imgsz is one error before any image, not one per image.
    let out = detect_cli(&d, &[imgs.as_os_str(), "--imgsz".as_ref(), "0".as_ref()]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(err.matches("error").count(), 1, "{err}");
    assert!(err.contains("image size 0"), "{err}");
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn detect_takes_detect_py_option_names() {
    let d = fresh_dir("detect-py-names");
    detect_cmd(&d).output().unwrap(); // writes the weights
    let img = d.join("a.jpg");
    image::RgbImage::from_fn(96, 80, |x, y| image::Rgb([x as u8 * 2, y as u8 * 3, 90]))
        .save(&img)
        .unwrap();
    let im = img.to_string_lossy().into_owned();
    let run = |args: &[&str]| {
        std::process::Command::new(env!("CARGO_BIN_EXE_twinchange"))
            .args(["--threads", "1", "detect", "--weights"])
            .arg(d.join("w.safetensors"))
            .args(args)
            .output()
            .unwrap()
    };
    // The same options in our spellings and in detect.py's; --source adds inputs after the
    // others.
    let spelled = |[img, conf, iou, agnostic]: [&str; 4], inputs: &[&str]| {
        let mut args = vec![img, "64", conf, "0.001", iou, "0.3", agnostic, "--json"];
        args.extend_from_slice(inputs);
        let out = run(&args);
        common::assert_ok(&out);
        out.stdout
    };
    let ours = spelled(["--imgsz", "--conf", "--iou", "--agnostic"], &[&im]);
    let v: serde_json::Value = serde_json::from_str(String::from_utf8_lossy(&ours).trim()).unwrap();
    assert!(!v["detections"].as_array().unwrap().is_empty());
    let py = ["--img", "--conf-thres", "--iou-thres", "--agnostic-nms"];
    assert_eq!(spelled(py, &["--source", &im]), ours);
    // detect.py's --device: the CPU in its spellings, a GPU refused naming --device cpu.
    assert_eq!(spelled(py, &["--source", &im, "--device", "CPU"]), ours);
    let gpu = run(&[&im, "--device", "cuda:0"]);
    let err = String::from_utf8_lossy(&gpu.stderr);
    assert!(
        !gpu.status.success()
            && err.contains("--device 0: twinchange runs on the CPU only")
            && err.contains("--device cpu"),
        "{err}"
    );
    let both = spelled(
        ["--img-size", "--conf", "--iou", "--agnostic"],
        &[&im, "--source", &im],
    );
    assert_eq!(both, [&ours[..], &ours[..]].concat());
    // No input at all is one clear error.
    let none = run(&[]);
    assert!(!none.status.success());
    let err = String::from_utf8_lossy(&none.stderr);
    assert!(
        err.contains("no input") && err.contains("--source"),
        "{err}"
    );
    // The copies' drawing options: hidden confidences, hidden labels and thinner lines
    // paint fewer pixels (one box, so that they are not all painted anyway).
    let painted = |extra: &[&str]| {
        let out = d.join(format!("copies{}", extra.len()));
        let o = out.to_string_lossy().into_owned();
        let mut args = vec![
            im.as_str(),
            "--imgsz",
            "64",
            "--conf",
            "0.001",
            "--max-det",
            "1",
            "--save-dir",
            &o,
        ];
        args.extend_from_slice(extra);
        let r = run(&args);
        assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
        let a = image::open(&img).unwrap().to_rgb8();
        let b = image::open(out.join("a.jpg")).unwrap().to_rgb8();
        a.pixels()
            .zip(b.pixels())
            .filter(|(p, q)| p.0.iter().zip(q.0).any(|(x, y)| x.abs_diff(y) > 40))
            .count()
    };
    let default = painted(&[]);
    let no_conf = painted(&["--hide-conf"]);
    let bare = painted(&["--hide-labels", "--line-thickness", "1"]);
    assert!(
        default > no_conf && no_conf > bare && bare > 0,
        "{default} {no_conf} {bare}"
    );
    // The drawing options need copies to draw on.
    assert!(!run(&[&im, "--hide-labels"]).status.success());
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn save_dir_never_overwrites_inputs_or_earlier_copies() {
    let d = fresh_dir("detect-save");
    let (x, y) = (d.join("x"), d.join("y"));
    std::fs::create_dir_all(&x).unwrap();
    std::fs::create_dir_all(&y).unwrap();
    let pic = |s: u8| {
        image::RgbImage::from_fn(48, 32, move |i, j| image::Rgb([i as u8 * s, j as u8, 40]))
    };
    pic(2).save(x.join("bus.png")).unwrap();
    pic(4).save(y.join("bus.png")).unwrap();
    pic(6).save(y.join("bus.bmp")).unwrap();
    let originals: Vec<Vec<u8>> = [x.join("bus.png"), y.join("bus.png"), y.join("bus.bmp")]
        .iter()
        .map(|p| std::fs::read(p).unwrap())
        .collect();
    // The save dir is one of the inputs' own folders.
    let out = detect_cli(
        &d,
        &[
            x.join("bus.png").as_os_str(),
            y.as_os_str(),
            "--save-dir".as_ref(),
            x.as_os_str(),
        ],
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let now: Vec<Vec<u8>> = [x.join("bus.png"), y.join("bus.png"), y.join("bus.bmp")]
        .iter()
        .map(|p| std::fs::read(p).unwrap())
        .collect();
    assert!(now == originals, "an input image was overwritten");
    // Three copies, none lost: bus.png is an input, so they are bus_2, bus_3, bus_4.
    for k in 2..=4 {
        let p = x.join(format!("bus_{k}.png"));
        let img = image::open(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
        assert_eq!((img.width(), img.height()), (48, 32));
    }
    assert!(!x.join("bus_5.png").exists());
    let _ = std::fs::remove_dir_all(&d);
}

/// detect.py's save layout and source forms: `--name` / `--project` make runs/detect/exp,
/// then exp2 (or exp again with `--exist-ok`), `--nosave` keeps only the labels; a quoted
/// pattern and a `.txt` list expand as its LoadImages does (images before videos); a video
/// detect.py reads through OpenCV and this engine does not fails on its own, naming the
/// ffmpeg pipe, while the rest is detected.
#[test]
fn detect_saves_and_takes_sources_as_detect_py() {
    let d = fresh_dir("detect-py-layout");
    detect_cmd(&d).output().unwrap(); // writes the weights
    let pic = |s: u8| {
        image::RgbImage::from_fn(64, 48, move |x, y| {
            image::Rgb([x as u8 * s, y as u8 * 5, 60])
        })
    };
    pic(3).save(d.join("b.png")).unwrap();
    pic(4).save(d.join("a.png")).unwrap();
    pic(5).save(d.join("c.jpg")).unwrap();
    // An MP4's first box (ftyp), which the video opener recognises.
    std::fs::write(d.join("clip.mp4"), b"\0\0\0\x18ftypmp42\0\0\0\0mp42isom").unwrap();
    let run = |args: &[&str]| detect_json_in(&d, args);
    let stderr = |o: &std::process::Output| String::from_utf8_lossy(&o.stderr).into_owned();
    let o = run(&["a.png", "--name", "exp"]);
    common::assert_ok(&o);
    assert!(
        stderr(&o).contains("results saved to runs/detect/exp\n"),
        "{}",
        stderr(&o)
    );
    let o = run(&["a.png", "--name", "exp", "--save-txt"]);
    common::assert_ok(&o);
    assert!(stderr(&o).contains("runs/detect/exp2"), "{}", stderr(&o));
    assert!(d.join("runs/detect/exp2/a.png").is_file());
    let o = run(&["c.jpg", "--name", "exp", "--exist-ok"]);
    common::assert_ok(&o);
    assert!(d.join("runs/detect/exp/c.jpg").is_file() && !d.join("runs/detect/exp3").exists());
    let o = run(&[
        "c.jpg",
        "--project",
        "p",
        "--name",
        "n",
        "--nosave",
        "--save-txt",
    ]);
    common::assert_ok(&o);
    assert!(d.join("p/n/labels/c.txt").is_file() && !d.join("p/n/c.jpg").exists());
    // A label file is named after the copy's whole stem (detect.py's `p.stem`), dots and all.
    std::fs::create_dir_all(d.join("sub")).unwrap();
    pic(6).save(d.join("sub/my.photo.png")).unwrap();
    let o = run(&["sub/my.photo.png", "--save-dir", "dots", "--save-txt"]);
    common::assert_ok(&o);
    assert!(d.join("dots/my.photo.png").is_file() && d.join("dots/labels/my.photo.txt").is_file());
    let o = run(&["a.png", "--save-dir", "x", "--name", "n"]);
    assert!(!o.status.success() && stderr(&o).contains("cannot be used with"));
    // detect.py's --nosave alone (its way to print results only) saves nothing, as without it.
    let o = run(&["a.png", "--nosave"]);
    common::assert_ok(&o);
    assert_eq!(json_images(&o), ["a.png"]);
    // detect.py's options that do not apply: refused by name, or (--data) a note.
    for (flag, says) in [
        ("--view-img", "opens no window"),
        ("--half", "FP32"),
        ("--dnn", "export_weights.py"),
    ] {
        let o = run(&["a.png", flag]);
        assert!(
            !o.status.success() && stderr(&o).contains(says),
            "{flag}: {}",
            stderr(&o)
        );
    }
    let o = run(&["a.png", "--data", "data/coco128.yaml"]);
    common::assert_ok(&o);
    assert!(stderr(&o).contains("--data data/coco128.yaml: not read"));
    // detect.py's camera and stream sources fail one by one, naming the pipe to use.
    let o = run(&["0", "rtsp://cam.local/live", "a.png"]);
    assert!(!o.status.success());
    assert_eq!(json_images(&o), ["a.png"]);
    let err = stderr(&o);
    assert!(
        err.contains("0: detect.py's webcam 0") && err.contains("ffmpeg -i rtsp://cam.local/live"),
        "{err}"
    );
    // A pattern (quoted: the shell leaves it) and a list, relative to the working folder.
    let o = run(&["*.png", "--source", "*.jpg"]);
    common::assert_ok(&o);
    assert_eq!(json_images(&o), ["a.png", "b.png", "c.jpg"]);
    std::fs::write(d.join("list.txt"), "clip.mp4\nc.jpg  b.png\n").unwrap();
    let o = run(&["list.txt"]);
    assert!(!o.status.success());
    assert_eq!(json_images(&o), ["b.png", "c.jpg"]);
    let err = stderr(&o);
    assert!(
        err.contains("clip.mp4: a .mp4 video is not decoded here")
            && err.contains("ffmpeg -i clip.mp4 -f yuv4mpegpipe - | twinchange detect")
            && err.contains("1 of 3 inputs could not be processed"),
        "{err}"
    );
    let _ = std::fs::remove_dir_all(&d);
}

/// WebP (lossy at two qualities, lossless, with alpha, 1x1 and 2x3) decodes to cv2.imread's
/// pixels and, through the pose loader's path, to PIL's (the goldens of
/// tools/goldens_webp.py); damaged files fail naming the file, and a folder of them is a
/// detect source.
#[test]
fn webp_decodes_as_cv2_and_pil() {
    let dir = Path::new(ROOT).join("tests/golden/webp");
    let text = std::fs::read_to_string(dir.join("cv2.json")).unwrap();
    let g: serde_json::Map<String, serde_json::Value> = serde_json::from_str(&text).unwrap();
    assert_eq!(g.len(), 6);
    for (name, want) in &g {
        let bytes = std::fs::read(dir.join(name)).unwrap();
        let img = RgbImage::decode(name, &bytes).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(
            (img.width as u64, img.height as u64),
            (
                want["width"].as_u64().unwrap(),
                want["height"].as_u64().unwrap()
            ),
            "{name}"
        );
        assert_eq!(
            common::fnv1a64(&img.data),
            want["fnv1a64"].as_str().unwrap(),
            "{name}: cv2"
        );
        let pil = yolo::jpeg::decode_image(&bytes, true).unwrap().to_rgb8();
        assert_eq!(
            common::fnv1a64(pil.as_raw()),
            want["pil_fnv1a64"].as_str().unwrap(),
            "{name}: PIL"
        );
    }
    for name in ["lossy_q80.webp", "alpha.webp", "lossless.webp"] {
        let bytes = std::fs::read(dir.join(name)).unwrap();
        common::for_mutants(name, &bytes, 64, 300, common::decodes_or_names);
        // Every cut is refused, as libwebp refuses it (image-webp alone would decode a lossy
        // file missing its last bytes), also where the pose loader and video folders read.
        for cut in 0..bytes.len() {
            let e = RgbImage::decode("cut.webp", &bytes[..cut]).unwrap_err();
            assert!(e.to_string().contains("cut.webp"), "{e}");
            assert!(
                yolo::jpeg::decode_image(&bytes[..cut], true).is_err(),
                "{name} cut {cut}"
            );
        }
    }
    let d = fresh_dir("detect-webp");
    let out = detect_cli(&d, &[dir.as_os_str(), "--json".as_ref()]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(json_images(&out).len(), 6);
    let _ = std::fs::remove_dir_all(&d);
}

/// TIFF as cv2.imread reads it (tests/golden/tiff, from `tools/goldens_tiff.py`): 8/16-bit
/// gray and RGB(A), bilevel, palettes, CMYK, planar, multi-page, WhiteIsZero, every lossless
/// compression; JPEG-compressed, float and 2/4-bit gray files refused with the reason.
#[test]
fn tiff_decodes_as_cv2() {
    let dir = Path::new(ROOT).join("tests/golden/tiff");
    let text = std::fs::read_to_string(dir.join("cv2.json")).unwrap();
    let g: serde_json::Map<String, serde_json::Value> = serde_json::from_str(&text).unwrap();
    assert_eq!(g.len(), 34);
    let (mut bad, mut pil_read) = (Vec::new(), 0);
    for (name, want) in &g {
        let bytes = std::fs::read(dir.join(name)).unwrap();
        let got = RgbImage::decode(name, &bytes);
        if let Some(why) = want.get("refused") {
            let e = got.expect_err(name).to_string();
            assert!(
                e.starts_with(name.as_str()) && e.contains("not supported"),
                "{name}: {e} ({why})"
            );
            continue;
        }
        let img = got.unwrap_or_else(|e| panic!("{e}"));
        let dims = (img.width as u64, img.height as u64);
        let wdims = (
            want["width"].as_u64().unwrap(),
            want["height"].as_u64().unwrap(),
        );
        if dims != wdims || common::fnv1a64(&img.data) != want["fnv1a64"].as_str().unwrap() {
            bad.push(name.clone());
        }
        // Video folders and textures read the same pixels; the PIL-following pose loader
        // refuses TIFF with the reason.
        let d = yolo::jpeg::decode_image(&bytes, false).unwrap().to_rgb8();
        assert_eq!(d.as_raw(), &img.data, "{name}");
        // The pose loader (PIL's pixels) takes the kinds where PIL and cv2 agree, and
        // refuses the others with the reason.
        let pil = want["pil_fnv1a64"].as_str();
        match yolo::jpeg::decode_image(&bytes, true) {
            Ok(p) => {
                assert_eq!(
                    Some(common::fnv1a64(p.to_rgb8().as_raw()).as_str()),
                    pil,
                    "{name}: PIL"
                );
                pil_read += 1;
            }
            Err(e) => {
                assert!(e.contains("PIL"), "{e}");
                assert_ne!(
                    pil,
                    want["fnv1a64"].as_str(),
                    "{name}: PIL would agree ({e})"
                );
            }
        }
    }
    assert!(bad.is_empty(), "differ from cv2: {bad:?}");
    assert_eq!(pil_read, 18);
    // `detect` takes .tif files from a folder.
    let dir2 = fresh_dir("tiff-folder");
    for name in ["pil_rgb_tiff_lzw.tif", "cv_gray16.tif"] {
        std::fs::copy(dir.join(name), dir2.join(name.replace(".tif", ".TIFF"))).unwrap();
    }
    // ... and .mpo (multi-picture JPEG: two JPEGs back to back; the first is the image).
    let jpg = std::fs::read(Path::new(ROOT).join("tests/golden/jpeg/prog420.jpg")).unwrap();
    std::fs::write(dir2.join("pair.mpo"), [&jpg[..], &jpg[..]].concat()).unwrap();
    let out = detect_cli(&dir2, &["--json".as_ref(), dir2.as_os_str()]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(json_images(&out).len(), 3);
    assert_eq!(
        RgbImage::decode("pair.mpo", &[&jpg[..], &jpg[..]].concat()).unwrap(),
        RgbImage::decode("one.jpg", &jpg).unwrap()
    );
    for name in [
        "pil_rgb_tiff_lzw.tif",
        "own_palette4.tif",
        "cv_rgb16.tif",
        "pil_bilevel.tif",
    ] {
        let bytes = std::fs::read(dir.join(name)).unwrap();
        common::for_mutants(name, &bytes, 256, 1000, common::decodes_or_names);
    }
}

/// A TIFF header claiming a huge image in a small file is refused before any allocation.
#[test]
fn tiff_claiming_more_pixels_than_it_codes_is_refused() {
    let mut b = std::fs::read(Path::new(ROOT).join("tests/golden/tiff/own_orient2.tif")).unwrap();
    // own_orient2.tif is write_tiff's layout: ImageWidth and ImageLength are the first two
    // IFD entries (LONG values at bytes 18 and 30).
    b[18..22].copy_from_slice(&20000u32.to_le_bytes());
    b[30..34].copy_from_slice(&20000u32.to_le_bytes());
    let e = RgbImage::decode("big.tif", &b).unwrap_err().to_string();
    // Uncompressed, the `tiff` crate sees the strip sizes disagree.
    assert!(
        e.contains("big.tif") && e.contains("inconsistent sizes"),
        "{e}"
    );
    // LZW-compressed (Compression, the fourth entry: SHORT value at byte 54) in one strip
    // (RowsPerStrip, the ninth: LONG at byte 114), any strip size could hold it: the
    // pixel-count check refuses it.
    b[54..56].copy_from_slice(&5u16.to_le_bytes());
    b[114..118].copy_from_slice(&20000u32.to_le_bytes());
    let e = RgbImage::decode("big.tif", &b).unwrap_err().to_string();
    assert!(
        e.contains("big.tif") && e.contains("claims 20000x20000 pixels"),
        "{e}"
    );
}

/// Videos as detect.py takes them: every frame of an MJPEG stream (file, or stdin), a
/// Motion JPEG AVI or a y4m, numbered from 1; each JPEG frame gives what the same JPEG gives
/// as an image, its label file is named `STEM_N` as detect.py names a video's labels, and
/// the annotated copy is one video, `STEM.avi` (with `--save-frames`, an image per frame,
/// `STEM_N.jpg`); a stream cut short leaves a complete copy of the frames before the cut.
/// A folder's videos are among its inputs. Output cut short by a closed pipe ends the run
/// without a panic.
/// The frames of an AVI file (as `detect` reads them) and its frame rate; the file must
/// be complete: every frame in its `idx1` index, ended by it.
fn read_avi(p: &Path) -> (Vec<RgbImage>, f64) {
    let bytes = std::fs::read(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
    let mut r =
        twinchange::video::AviReader::new(std::io::Cursor::new(bytes.clone()), "a", 1.0).unwrap();
    let mut frames = Vec::new();
    while let Some(f) = r.next_frame().unwrap() {
        frames.push(f.video_rgb().unwrap());
    }
    // A finished file: its RIFF sized, closed by the first RIFF's idx1 of every frame.
    let riff = u32::from_le_bytes(bytes[4..8].try_into().unwrap()) as usize;
    assert_eq!(riff + 8, bytes.len(), "{}", p.display());
    let idx1 = bytes.windows(4).rposition(|w| w == b"idx1").unwrap();
    let n = u32::from_le_bytes(bytes[idx1 + 4..idx1 + 8].try_into().unwrap()) as usize;
    assert_eq!((idx1 + 8 + n, n / 16), (bytes.len(), frames.len()));
    (frames, FrameSource::fps(&r).unwrap())
}

#[test]
fn detect_reads_videos_frame_by_frame() {
    let d = fresh_dir("detect-video");
    let jpegs: Vec<Vec<u8>> = (0..3u8)
        .map(|k| {
            let img = image::RgbImage::from_fn(64, 48, |x, y| {
                image::Rgb([(x * 4) as u8 ^ (k * 60), (y * 5) as u8, 255 - (x + y) as u8])
            });
            let mut out = Vec::new();
            image::codecs::jpeg::JpegEncoder::new_with_quality(&mut out, 90)
                .encode(img.as_raw(), 64, 48, image::ExtendedColorType::Rgb8)
                .unwrap();
            out
        })
        .collect();
    let clip = d.join("clip.mjpeg");
    std::fs::write(&clip, jpegs.concat()).unwrap();
    // Each frame as cv2.VideoCapture shows it (ffmpeg's decoding: not cv2.imread's pixels
    // of the same JPEG), as a PNG: what detect.py detects on in the video.
    for (k, j) in jpegs.iter().enumerate() {
        let frame = twinchange::video::MjpegReader::new(std::io::Cursor::new(j.clone()), "f", 25.0)
            .next_frame()
            .unwrap()
            .unwrap();
        let shown = frame.video_rgb().unwrap();
        assert_ne!(shown.data, frame.to_rgb().unwrap().data);
        image::RgbImage::from_raw(64, 48, shown.data)
            .unwrap()
            .save(d.join(format!("f{k}.png")))
            .unwrap();
    }
    let lines = |out: &std::process::Output| -> Vec<serde_json::Value> {
        common::assert_ok(out);
        String::from_utf8_lossy(&out.stdout)
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect()
    };
    let save = d.join("out");
    let video = lines(&detect_cli(
        &d,
        &[
            clip.as_os_str(),
            "--json".as_ref(),
            "--save-dir".as_ref(),
            save.as_os_str(),
            "--save-txt".as_ref(),
        ],
    ));
    assert_eq!(video.len(), 3);
    for (k, v) in video.iter().enumerate() {
        assert_eq!(v["image"], clip.display().to_string());
        assert_eq!(v["frame"], k + 1);
        let still = lines(&detect_cli(
            &d,
            &[d.join(format!("f{k}.png")).as_os_str(), "--json".as_ref()],
        ));
        assert!(still[0].get("frame").is_none());
        assert_eq!(v["detections"], still[0]["detections"], "frame {}", k + 1);
        assert!(!save.join(format!("clip_{}.jpg", k + 1)).exists());
        let has = !v["detections"].as_array().unwrap().is_empty();
        assert_eq!(
            save.join(format!("labels/clip_{}.txt", k + 1)).is_file(),
            has
        );
    }
    // The copy: one Motion JPEG AVI of the three annotated frames, at the 30 fps of a
    // stream without a rate.
    let copy = read_avi(&save.join("clip.avi"));
    assert_eq!((copy.0.len(), copy.1), (3, 30.0));
    // Cut inside its last frame: the first two frames' copy is complete, the run fails.
    let cut = d.join("cut.mjpeg");
    let all = jpegs.concat();
    std::fs::write(&cut, &all[..all.len() - 100]).unwrap();
    let save_cut = d.join("out_cut");
    let out = detect_cli(
        &d,
        &[cut.as_os_str(), "--save-dir".as_ref(), save_cut.as_os_str()],
    );
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("cut.mjpeg"));
    assert_eq!(read_avi(&save_cut.join("cut.avi")).0.len(), 2);
    // A stream whose frames change size stops there (the sources refuse the frame); its
    // copy holds the frames before it.
    let small = {
        let img =
            image::RgbImage::from_fn(32, 16, |x, y| image::Rgb([x as u8 * 8, y as u8 * 9, 7]));
        let mut out = Vec::new();
        image::codecs::jpeg::JpegEncoder::new_with_quality(&mut out, 90)
            .encode(img.as_raw(), 32, 16, image::ExtendedColorType::Rgb8)
            .unwrap();
        out
    };
    let mixed_sizes = d.join("sizes.mjpeg");
    std::fs::write(&mixed_sizes, [&jpegs[0][..], &jpegs[1], &small].concat()).unwrap();
    let save_sizes = d.join("out_sizes");
    let out = detect_cli(
        &d,
        &[
            mixed_sizes.as_os_str(),
            "--save-dir".as_ref(),
            save_sizes.as_os_str(),
        ],
    );
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("frame 2: frame is 32x16"));
    assert_eq!(read_avi(&save_sizes.join("sizes.avi")).0.len(), 2);
    // --vid-stride 2: frame 2 only (of three), numbered 1 as detect.py numbers it.
    let save2 = d.join("out2");
    let strided = lines(&detect_cli(
        &d,
        &[
            clip.as_os_str(),
            "--json".as_ref(),
            "--vid-stride".as_ref(),
            "2".as_ref(),
            "--save-dir".as_ref(),
            save2.as_os_str(),
        ],
    ));
    assert_eq!(strided.len(), 1);
    assert_eq!(strided[0]["frame"], 1);
    assert_eq!(strided[0]["detections"], video[1]["detections"]);
    // Its copy plays in real time: one frame where the source had two.
    assert_eq!(read_avi(&save2.join("clip.avi")).0.len(), 1);
    assert_eq!(read_avi(&save2.join("clip.avi")).1, 15.0);
    let out = detect_cli(
        &d,
        &[clip.as_os_str(), "--vid-stride".as_ref(), "0".as_ref()],
    );
    assert!(!out.status.success());
    // The same stream on stdin, and in an AVI inside a folder (beside an image).
    let mut child = detect_cmd(&d)
        .args(["--json", "-"])
        .stdin(std::process::Stdio::piped())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    {
        use std::io::Write;
        child
            .stdin
            .take()
            .unwrap()
            .write_all(&jpegs.concat())
            .unwrap();
    }
    let piped = lines(&child.wait_with_output().unwrap());
    assert_eq!(piped.len(), 3);
    assert!(piped.iter().all(|v| v["image"] == "stdin"));
    assert_eq!(piped[2]["detections"], video[2]["detections"]);
    // A y4m's frames are in colour (4:2:0 planes), numbered likewise.
    let mut y4m = b"YUV4MPEG2 W32 H16 F25:1 C420jpeg\n".to_vec();
    for k in 0..2u8 {
        y4m.extend_from_slice(b"FRAME\n");
        y4m.extend((0..32 * 16).map(|i| (i as u8).wrapping_mul(3) ^ k));
        y4m.extend(std::iter::repeat_n(90u8, 16 * 8));
        y4m.extend(std::iter::repeat_n(200u8, 16 * 8));
    }
    let folder = d.join("mixed");
    std::fs::create_dir_all(&folder).unwrap();
    std::fs::write(folder.join("a.y4m"), &y4m).unwrap();
    std::fs::write(folder.join("b.jpg"), &jpegs[0]).unwrap();
    let mixed = lines(&detect_cli(&d, &[folder.as_os_str(), "--json".as_ref()]));
    let got: Vec<(String, Option<u64>, u64)> = mixed
        .iter()
        .map(|v| {
            let name = Path::new(v["image"].as_str().unwrap()).file_name().unwrap();
            (
                name.to_string_lossy().into_owned(),
                v["frame"].as_u64(),
                v["width"].as_u64().unwrap(),
            )
        })
        .collect();
    assert_eq!(
        got,
        [
            // Images before videos, as detect.py's LoadImages orders a folder.
            ("b.jpg".to_string(), None, 64),
            ("a.y4m".to_string(), Some(1), 32),
            ("a.y4m".to_string(), Some(2), 32),
        ]
    );
    // The y4m's copy, at its 25 fps, frame for frame what --save-frames writes as
    // (lossless) PNGs.
    let (avi_dir, frames_dir) = (d.join("y4m_avi"), d.join("y4m_frames"));
    for (dir, more) in [(&avi_dir, None), (&frames_dir, Some("--save-frames"))] {
        let y = folder.join("a.y4m");
        let mut a = vec![y.as_os_str(), "--save-dir".as_ref(), dir.as_os_str()];
        a.extend(more.map(std::ffi::OsStr::new));
        common::assert_ok(&detect_cli(&d, &a));
    }
    assert!(!frames_dir.join("a.avi").exists());
    let (copy, fps) = read_avi(&avi_dir.join("a.avi"));
    assert_eq!((copy.len(), fps), (2, 25.0));
    for (k, f) in copy.iter().enumerate() {
        let png = RgbImage::open(frames_dir.join(format!("a_{}.png", k + 1))).unwrap();
        assert_eq!((f.width, f.height), (png.width, png.height));
        // The AVI holds it as a JPEG of quality 95.
        let diff = f
            .data
            .iter()
            .zip(&png.data)
            .map(|(a, b)| f64::from(a.abs_diff(*b)));
        let mean = diff.sum::<f64>() / f.data.len() as f64;
        assert!(mean < 3.0, "frame {}: mean difference {mean}", k + 1);
    }
    // `detect ... | head -1`: the closed pipe ends the process by SIGPIPE, not a panic.
    let mut child = detect_cmd(&d)
        .args(std::iter::repeat_n(clip.as_os_str(), 50))
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    drop(child.stdout.take());
    let out = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!err.contains("panicked"), "{err}");
    assert!(!out.status.success());
    let _ = std::fs::remove_dir_all(&d);
}

/// `bench yolo --image` adds cases for the whole detection of that image (named after it,
/// at its letterboxed size; with the candidate head and with the full head) beside the
/// forward case; an unreadable image is a clear error.
#[test]
fn bench_yolo_times_the_detection_of_an_image() {
    let bench = |image: &Path| {
        std::process::Command::new(env!("CARGO_BIN_EXE_twinchange"))
            .args([
                "--threads",
                "1",
                "bench",
                "yolo",
                "--config",
                "n",
                "--imgsz",
                "64",
            ])
            .args(["--iters", "1", "--min-seconds", "0", "--json", "--image"])
            .arg(image)
            .output()
            .unwrap()
    };
    let grace = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/golden/yolo_grace_hopper.jpg");
    let out = bench(&grace);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let cases: Vec<String> = String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(|l| {
            let v: serde_json::Value = serde_json::from_str(l).unwrap();
            assert!(v["median_ms"].as_f64().unwrap() > 0.0, "{l}");
            v["case"].as_str().unwrap().to_string()
        })
        .collect();
    assert_eq!(
        cases,
        [
            "yolov5n_64x64",
            "yolov5n_detect_yolo_grace_hopper_64x64",
            "yolov5n_detect_fullhead_yolo_grace_hopper_64x64"
        ]
    );
    let out = bench(&Path::new(env!("CARGO_MANIFEST_DIR")).join("Cargo.toml"));
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("Cargo.toml") && err.contains("not a recognised image"),
        "{err}"
    );
}

/// `bench yolo --alternate NAME=A,B` times the passes under each value in turn: one case
/// per value plus A again as the control, each with its paired ratio to A (1 for A itself);
/// a constant read only when layers are built, an unknown name, a single value and
/// `--image` are refused by name.
#[test]
fn bench_yolo_alternates_a_tuning_constant() {
    let bench = |extra: &[&str]| {
        std::process::Command::new(env!("CARGO_BIN_EXE_twinchange"))
            .args(["--threads", "1", "bench", "yolo", "--config", "n"])
            .args([
                "--imgsz",
                "96",
                "--iters",
                "3",
                "--min-seconds",
                "0",
                "--json",
            ])
            .args(extra)
            .output()
            .unwrap()
    };
    let out = bench(&["--alternate", "winograd_s2_max_tiles=128,0"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let rows: Vec<(String, f64)> = String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(|l| {
            let v: serde_json::Value = serde_json::from_str(l).unwrap();
            assert!(v["median_ms"].as_f64().unwrap() > 0.0, "{l}");
            let paired = v["paired"].as_f64().unwrap();
            assert!(paired > 0.0 && paired.is_finite(), "{l}");
            (v["case"].as_str().unwrap().to_string(), paired)
        })
        .collect();
    let cases: Vec<&str> = rows.iter().map(|(c, _)| c.as_str()).collect();
    assert_eq!(
        cases,
        [
            "yolov5n_96x96@WINOGRAD_S2_MAX_TILES=128",
            "yolov5n_96x96@WINOGRAD_S2_MAX_TILES=0",
            "yolov5n_96x96@WINOGRAD_S2_MAX_TILES=128(control)"
        ]
    );
    assert_eq!(rows[0].1, 1.0);
    for (args, want) in [
        (
            &["--alternate", "WINOGRAD_MIN_CHANNELS=16,32"][..],
            "is read when a layer is built",
        ),
        (
            &["--alternate", "S2_TILES=1,2"][..],
            "unknown tuning constant \"S2_TILES\"",
        ),
        (
            &["--alternate", "WINOGRAD_T_MAX_TILES=16"][..],
            "expected NAME=A,B",
        ),
        (
            &["--alternate", "WINOGRAD_T_MAX_TILES=16,-1"][..],
            "expected NAME=A,B",
        ),
        (
            &[
                "--alternate",
                "WINOGRAD_T_MAX_TILES=0,16",
                "--image",
                "x.jpg",
            ][..],
            "drop --image and --profile",
        ),
    ] {
        let out = bench(args);
        assert!(!out.status.success(), "{args:?}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            err.contains(want) && !err.contains("panicked"),
            "{args:?}: {err}"
        );
    }
}

/// `--visualize`, as detect.py's: per image a folder named after it (then `STEM2`, ... as
/// its `increment_path` numbers them, one per video frame), per layer but Detect the
/// `.npy` of the whole output and a `.png` grid; it needs a save folder; the detections are
/// those without it.
#[test]
fn detect_visualize_saves_every_layers_features() {
    let d = fresh_dir("detect-visualize");
    image::RgbImage::from_fn(64, 48, |x, y| image::Rgb([x as u8 * 3, y as u8 * 5, 60]))
        .save(d.join("a.png"))
        .unwrap();
    let run = |args: &[&str]| detect_json_in(&d, args);
    let plain = run(&["a.png"]);
    common::assert_ok(&plain);
    let o = run(&["a.png", "--save-dir", "out", "--visualize", "--nosave"]);
    common::assert_ok(&o);
    // The same detections, up to the rounding of the rewritten graph's sums.
    let dets = |o: &std::process::Output| -> Vec<(u64, f64, Vec<f64>)> {
        let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
        v["detections"]
            .as_array()
            .unwrap()
            .iter()
            .map(|d| {
                let xyxy = d["xyxy"].as_array().unwrap();
                (
                    d["class_id"].as_u64().unwrap(),
                    d["conf"].as_f64().unwrap(),
                    xyxy.iter().map(|x| x.as_f64().unwrap()).collect(),
                )
            })
            .collect()
    };
    let (a, b) = (dets(&o), dets(&plain));
    assert!(
        !a.is_empty() && a.len() == b.len(),
        "{} vs {} boxes",
        a.len(),
        b.len()
    );
    let by_class = |v: &[(u64, f64, Vec<f64>)]| {
        let mut k: Vec<u64> = v.iter().map(|d| d.0).collect();
        k.sort_unstable();
        k
    };
    assert_eq!(by_class(&a), by_class(&b));
    let max_conf = |v: &[(u64, f64, Vec<f64>)]| v.iter().fold(0f64, |m, d| m.max(d.1));
    assert!((max_conf(&a) - max_conf(&b)).abs() < 1e-5);
    let mut files: Vec<String> = std::fs::read_dir(d.join("out/a"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    files.sort();
    // yolov5n's 24 layers before Detect, all at least 2x2 at 64x64.
    assert_eq!(files.len(), 48, "{files:?}");
    assert!(files.contains(&"stage9_SPPF_features.npy".to_string()));
    assert!(files.contains(&"stage11_Upsample_features.png".to_string()));
    let npy = std::fs::read(d.join("out/a/stage0_Conv_features.npy")).unwrap();
    let hl = u16::from_le_bytes([npy[8], npy[9]]) as usize;
    let header = std::str::from_utf8(&npy[10..10 + hl]).unwrap();
    assert!(header.contains("'shape': (16, 32, 32)"), "{header}");
    assert_eq!(npy.len(), 10 + hl + 4 * 16 * 32 * 32);
    let png = image::open(d.join("out/a/stage0_Conv_features.png")).unwrap();
    assert_eq!(png.width(), 8 * 128 + 7 * 4);
    // Again: a2, as detect.py numbers a second run's folder for the same image.
    common::assert_ok(&run(&[
        "a.png",
        "--save-dir",
        "out",
        "--visualize",
        "--nosave",
    ]));
    assert!(d.join("out/a2/stage23_C3_features.npy").is_file());
    // A video: a folder per frame.
    let mut jpeg = Vec::new();
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut jpeg, 90)
        .encode(
            &vec![120u8; 64 * 48 * 3],
            64,
            48,
            image::ExtendedColorType::Rgb8,
        )
        .unwrap();
    std::fs::write(d.join("clip.mjpeg"), [&jpeg[..], &jpeg].concat()).unwrap();
    common::assert_ok(&run(&["clip.mjpeg", "--save-dir", "vid", "--visualize"]));
    assert!(d.join("vid/clip/stage0_Conv_features.png").is_file());
    assert!(d.join("vid/clip2/stage0_Conv_features.png").is_file());
    assert!(d.join("vid/clip.avi").is_file());
    let o = run(&["a.png", "--visualize"]);
    assert!(!o.status.success());
    let _ = std::fs::remove_dir_all(&d);
}
