//! Progressive, multi-scan sequential and CMYK / YCCK JPEGs: the pixels cv2.imread
//! (libjpeg-turbo) gives, and PIL's,
//! from the fixtures and goldens of tools/goldens_jpeg.py (tests/golden/jpeg/), and no panic
//! on damaged ones.

mod common;

use std::path::PathBuf;
use twinchange::yolo::{self, RgbImage};

fn dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/golden/jpeg")
}

fn golden() -> serde_json::Map<String, serde_json::Value> {
    let text = std::fs::read_to_string(dir().join("cv2.json")).unwrap();
    serde_json::from_str(&text).unwrap()
}

/// Every fixture decodes to cv2's pixels exactly (FNV-1a of the RGB bytes), through the
/// decoder's own path (`yolo::jpeg::decode` gives `Some`): progressive 4:2:0 / 4:2:2 / 4:4:4 /
/// gray, restarts inside end-of-band runs, deep successive approximation with split bands,
/// spectral selection only, non-interleaved DC scans, sequential files with components in
/// separate scans. The one file libjpeg block-smooths goes to the fallback decoder (`None`)
/// and still decodes at its size.
#[test]
fn multiscan_jpegs_decode_to_cv2_pixels() {
    let g = golden();
    assert!(g.len() >= 17, "{} goldens", g.len());
    let mut exact = 0;
    for (name, want) in &g {
        let bytes = std::fs::read(dir().join(name)).unwrap();
        let (w, h) = (
            want["width"].as_u64().unwrap() as usize,
            want["height"].as_u64().unwrap() as usize,
        );
        let ours = yolo::jpeg::decode(&bytes).unwrap_or_else(|e| panic!("{name}: {e}"));
        if !want["exact"].as_bool().unwrap() {
            assert!(ours.is_none(), "{name}: libjpeg smooths this one");
            let img = RgbImage::decode(name, &bytes).unwrap();
            assert_eq!((img.width, img.height), (w, h), "{name}");
            continue;
        }
        let (gw, gh, rgb) = ours.unwrap_or_else(|| panic!("{name}: left to the fallback"));
        assert_eq!((gw, gh), (w, h), "{name}");
        assert_eq!(
            common::fnv1a64(&rgb),
            want["fnv1a64"].as_str().unwrap(),
            "{name}: pixels differ from cv2.imread"
        );
        let img = RgbImage::decode(name, &bytes).unwrap();
        assert_eq!(
            img.data, rgb,
            "{name}: RgbImage::decode takes the same path"
        );
        // PIL's pixels: the same except for CMYK, which PIL converts its own way; the pose
        // loader's path (`decode_image` exact) gives them.
        let pil = yolo::jpeg::decode_as(&bytes, yolo::jpeg::Cmyk::Pil)
            .unwrap()
            .unwrap();
        assert_eq!(
            common::fnv1a64(&pil.2),
            want["pil_fnv1a64"].as_str().unwrap(),
            "{name}: pixels differ from PIL's convert(\"RGB\")"
        );
        let img = yolo::jpeg::decode_image(&bytes, true).unwrap().to_rgb8();
        assert_eq!(
            img.as_raw(),
            &pil.2,
            "{name}: decode_image (exact) is PIL's"
        );
        exact += 1;
    }
    assert_eq!(exact, g.len() - 1);
}

/// CMYK and YCCK files (Adobe transform 0 / 2, no Adobe marker, 4:4:4 / 4:2:0, progressive):
/// exact with cv2 and with PIL above; here, that the two conversions do differ on them (so
/// the goldens test both) and on nothing else.
#[test]
fn cmyk_jpegs_convert_as_cv2_or_as_pil() {
    let g = golden();
    let cmyk: Vec<&String> = g
        .keys()
        .filter(|n| n.contains("cmyk") || n.contains("ycck"))
        .collect();
    assert_eq!(cmyk.len(), 5, "{cmyk:?}");
    for (name, want) in &g {
        let differ = want["fnv1a64"] != want["pil_fnv1a64"];
        assert_eq!(differ, cmyk.contains(&name), "{name}");
    }
}

/// jpegtran's re-codings keep the DCT coefficients: each decodes to exactly the pixels of
/// the baseline file it came from.
#[test]
fn lossless_recodings_decode_to_their_baseline_pixels() {
    let g = golden();
    let mut n = 0;
    for (name, want) in &g {
        let Some(base) = want["lossless_of"].as_str() else {
            continue;
        };
        if !want["exact"].as_bool().unwrap() {
            continue;
        }
        let a = RgbImage::open(dir().join(name)).unwrap();
        let b = RgbImage::open(dir().join(base)).unwrap();
        assert_eq!(a, b, "{name} vs {base}");
        n += 1;
    }
    assert!(n >= 11, "{n} re-codings");
}

/// Damaged progressive and multi-scan files (seeded mutations: bytes overwritten, bits
/// flipped, bytes inserted, cuts; half in the headers) and every cut of one: each decodes
/// or fails with an error naming the file, none panics.
#[test]
fn damaged_multiscan_jpegs_fail_clearly() {
    for name in [
        "prog420.jpg",
        "deep_sa.jpg",
        "prog420_rst2b.jpg",
        "seq3_rst5b.jpg",
        "cmyk_prog.jpg",
        "ycck444.jpg",
    ] {
        let bytes = std::fs::read(dir().join(name)).unwrap();
        common::for_mutants(name, &bytes, 700, 400, common::decodes_or_names);
    }
    // Every cut of a file: an error, or (cut between scans, where libjpeg outputs what the
    // scans coded) the image at its size; the file without only its EOI marker decodes to
    // the whole file's pixels, as libjpeg's does (a progressive, a baseline and a sequential
    // multi-scan file).
    for name in ["deep_sa.jpg", "base420.jpg", "seq3_rst5b.jpg"] {
        let bytes = std::fs::read(dir().join(name)).unwrap();
        let whole = yolo::jpeg::decode(&bytes).unwrap().unwrap();
        let mut images = 0;
        for cut in 0..bytes.len() - 2 {
            if let Ok(Some((w, h, _))) = yolo::jpeg::decode(&bytes[..cut]) {
                assert_eq!((w, h), (whole.0, whole.1), "{name}: cut at {cut}");
                images += 1;
            }
        }
        eprintln!("{name}: {images} of {} cuts gave an image", bytes.len() - 2);
        assert!(images < 40, "{name}: {images} cuts gave an image");
        let no_eoi = yolo::jpeg::decode(&bytes[..bytes.len() - 2])
            .unwrap()
            .unwrap();
        assert_eq!(no_eoi, whole, "{name} without its EOI");
    }
}

/// The video sources' frames of multi-scan JPEGs (an image folder, an MJPEG stream) are the
/// luma of the decoder's exact pixels: the `image` crate's own decoder, which the baseline
/// frames keep for speed, turns a sequential file with one scan per component into stripes.
#[test]
fn video_frames_of_multiscan_jpegs_are_decoded_exactly() {
    use twinchange::video::{ImageFolder, MjpegReader, frames};
    let names = ["seq3.jpg", "seq12.jpg", "prog420.jpg", "deep_sa.jpg"];
    let want: Vec<Vec<u8>> = names
        .iter()
        .map(|n| {
            let bytes = std::fs::read(dir().join(n)).unwrap();
            assert!(yolo::jpeg::is_multiscan(&bytes), "{n}");
            let (w, h, rgb) = yolo::jpeg::decode(&bytes).unwrap().unwrap();
            image::DynamicImage::ImageRgb8(
                image::RgbImage::from_raw(w as u32, h as u32, rgb).unwrap(),
            )
            .to_luma8()
            .into_raw()
        })
        .collect();
    let base = std::fs::read(dir().join("base420.jpg")).unwrap();
    assert!(!yolo::jpeg::is_multiscan(&base));
    // All four are re-codings of base420.jpg: one picture.
    assert!(want.windows(2).all(|w| w[0] == w[1]));

    let d = std::env::temp_dir().join(format!("twinchange-multiscan-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    let mut stream = Vec::new();
    for (i, n) in names.iter().enumerate() {
        let bytes = std::fs::read(dir().join(n)).unwrap();
        std::fs::write(d.join(format!("in{i:03}.jpg")), &bytes).unwrap();
        stream.extend_from_slice(&bytes);
    }
    let got: Vec<_> = frames(ImageFolder::open(&d, 25.0).unwrap())
        .map(|f| f.unwrap().data)
        .collect();
    assert_eq!(got, want, "image folder");
    let got: Vec<_> = frames(MjpegReader::new(
        std::io::Cursor::new(stream),
        "ms.mjpeg",
        10.0,
    ))
    .map(|f| f.unwrap().data)
    .collect();
    assert_eq!(got, want, "MJPEG stream");
    std::fs::remove_dir_all(&d).ok();
}

/// A frame header claiming more pixels than the file's bytes can code (every block costs a
/// bit) is refused before the decoder allocates for it, on every path: stills, the pose
/// loader's exact path and the video sources' multi-scan path.
#[test]
fn headers_claiming_huge_images_are_refused_before_allocating() {
    for name in ["base420.jpg", "prog420.jpg", "seq3.jpg"] {
        let mut b = std::fs::read(dir().join(name)).unwrap();
        let sof = (2..b.len() - 1)
            .find(|&i| b[i] == 0xFF && matches!(b[i + 1], 0xC0..=0xC2))
            .unwrap();
        // Height and width: 60000 x 60000 (3.6 G pixels) and 9000 x 9000 (81 M pixels, more
        // than a 4 KB file can hold).
        for (h, w) in [(60000u16, 60000u16), (9000, 9000)] {
            b[sof + 5..sof + 7].copy_from_slice(&h.to_be_bytes());
            b[sof + 7..sof + 9].copy_from_slice(&w.to_be_bytes());
            let e = yolo::jpeg::decode(&b).unwrap_err();
            assert!(e.contains(&format!("{w}x{h}")), "{name}: {e}");
            let e = yolo::jpeg::decode_image(&b, true).unwrap_err();
            assert!(e.contains("JPEG"), "{name}: {e}");
            assert!(RgbImage::decode(name, &b).is_err());
        }
    }
}
