//! Frame sources: folders, y4m, raw, MJPEG, AVI; bad input gives errors, never panics.

mod common;

use std::io::Cursor;
use twinchange::video::{
    AviReader, AviWriter, FrameSource, ImageFolder, MjpegReader, RawFormat, RawReader, Y4mReader,
    frames,
};

fn tmpdir(name: &str) -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!("twinchange-video-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn gray(w: u32, h: u32, v: u8) -> image::GrayImage {
    image::GrayImage::from_fn(w, h, |x, y| {
        image::Luma([v.wrapping_add((x + 3 * y) as u8)])
    })
}

#[test]
fn folder_sorted_by_name_and_mixed_sizes_error() {
    let d = tmpdir("folder");
    gray(8, 6, 10).save(d.join("in000002.png")).unwrap();
    gray(8, 6, 20).save(d.join("in000001.png")).unwrap();
    gray(8, 6, 30).save(d.join("in000003.bmp")).unwrap();
    std::fs::write(d.join("notes.txt"), "x").unwrap();
    let f: Vec<_> = frames(ImageFolder::open(&d, 25.0).unwrap())
        .map(|f| f.unwrap())
        .collect();
    assert_eq!(
        f.iter().map(|f| f.name.as_str()).collect::<Vec<_>>(),
        ["in000001", "in000002", "in000003"]
    );
    assert_eq!(f[0].data[0], 20);
    assert!((f[2].timestamp - 2.0 / 25.0).abs() < 1e-12);
    gray(9, 6, 0).save(d.join("in000004.png")).unwrap();
    let got: Vec<_> = frames(ImageFolder::open(&d, 25.0).unwrap()).collect();
    assert_eq!(got.len(), 4);
    assert!(got[..3].iter().all(|f| f.is_ok()));
    let e = got[3].as_ref().unwrap_err().to_string();
    assert!(
        e.contains("in000004.png") && e.contains("9x6") && e.contains("8x6"),
        "{e}"
    );
    std::fs::write(d.join("in000000.png"), b"not a png").unwrap();
    let e = frames(ImageFolder::open(&d, 25.0).unwrap())
        .next()
        .unwrap()
        .unwrap_err()
        .to_string();
    assert!(e.contains("in000000.png") && e.contains("decode"), "{e}");
    let empty = tmpdir("empty");
    let e = ImageFolder::open(&empty, 30.0).err().unwrap().to_string();
    assert!(e.contains("no image files"), "{e}");
    let _ = std::fs::remove_dir_all(&d);
    let _ = std::fs::remove_dir_all(&empty);
}

fn y4m(header: &str, w: usize, h: usize, frames: usize, plane_bytes: usize) -> Vec<u8> {
    let mut v = format!("{header}\n").into_bytes();
    for k in 0..frames {
        v.extend_from_slice(b"FRAME\n");
        let luma: Vec<u8> = (0..w * h).map(|i| (i + 10 * k) as u8).collect();
        v.extend_from_slice(&luma);
        v.extend(std::iter::repeat_n(128u8, plane_bytes - w * h));
    }
    v
}

#[test]
fn y4m_colorspaces_and_truncation() {
    // (tag, bytes per frame) for a 5x3 picture (odd sizes round chroma up).
    for (tag, bytes) in [
        ("C420jpeg", 15 + 2 * 3 * 2),
        ("C420mpeg2", 15 + 12),
        ("C422", 15 + 2 * 3 * 3),
        ("C444", 45),
        ("Cmono", 15),
        ("", 27),
    ] {
        let header = format!("YUV4MPEG2 W5 H3 F25:1 Ip A1:1 {tag}");
        let data = y4m(header.trim_end(), 5, 3, 3, bytes);
        let r = Y4mReader::new(Cursor::new(data), "test.y4m").unwrap();
        assert!((r.fps - 25.0).abs() < 1e-12);
        let f: Vec<_> = frames(r).map(|f| f.unwrap()).collect();
        assert_eq!(f.len(), 3, "{tag}");
        assert_eq!(
            f[2].data,
            (0..15).map(|i| (i + 20) as u8).collect::<Vec<_>>(),
            "{tag}"
        );
        assert_eq!(f[1].name, "frame000001");
    }
    // 10-bit: samples are little-endian u16, scaled to 8 bits.
    let mut data = b"YUV4MPEG2 W2 H1 F30000:1001 C444p10\nFRAME\n".to_vec();
    data.extend_from_slice(&[0x00, 0x02, 0xFF, 0x03]); // 512, 1023
    data.extend_from_slice(&[0; 8]);
    let f: Vec<_> = frames(Y4mReader::new(Cursor::new(data), "hi").unwrap())
        .map(|f| f.unwrap())
        .collect();
    assert_eq!(f[0].data, vec![128, 255]);
    // Truncated in the third frame: two frames, then an error naming frame 2.
    let mut data = y4m("YUV4MPEG2 W4 H4 C420jpeg", 4, 4, 3, 24);
    data.truncate(data.len() - 7);
    let got: Vec<_> = frames(Y4mReader::new(Cursor::new(data), "cut.y4m").unwrap()).collect();
    assert_eq!(got.len(), 3);
    assert!(got[0].is_ok() && got[1].is_ok());
    let e = got[2].as_ref().unwrap_err().to_string();
    assert!(
        e.contains("cut.y4m") && e.contains("truncated at frame 2") && e.contains("17 of 24"),
        "{e}"
    );
    // Bad headers.
    for bad in [
        "",
        "RIFF....",
        "YUV4MPEG2 W0 H4",
        "YUV4MPEG2 W4 H4 C999",
        "YUV4MPEG2 W4 H4 F0:1",
    ] {
        assert!(
            Y4mReader::new(Cursor::new(format!("{bad}\n").into_bytes()), "bad").is_err(),
            "{bad:?}"
        );
    }
    let mut data = b"YUV4MPEG2 W2 H2 Cmono\nFRAMX\n".to_vec();
    data.extend_from_slice(&[0; 4]);
    let e = frames(Y4mReader::new(Cursor::new(data), "x").unwrap())
        .next()
        .unwrap()
        .unwrap_err();
    assert!(e.to_string().contains("FRAME"), "{e}");
}

#[test]
fn raw_i420_and_gray() {
    let (w, h) = (6, 4);
    let frame = w * h + 2 * 3 * 2;
    let mut data = Vec::new();
    for k in 0..3u8 {
        data.extend(std::iter::repeat_n(k, w * h));
        data.extend(std::iter::repeat_n(200u8, frame - w * h));
    }
    data.extend_from_slice(&[9; 5]); // a partial 4th frame
    let got: Vec<_> =
        frames(RawReader::new(Cursor::new(data), "stdin", w, h, RawFormat::I420, 30.0).unwrap())
            .collect();
    assert_eq!(got.len(), 4);
    assert_eq!(got[2].as_ref().unwrap().data, vec![2u8; w * h]);
    let e = got[3].as_ref().unwrap_err().to_string();
    assert!(
        e.contains("truncated at frame 3") && e.contains("5 of 36"),
        "{e}"
    );
    let g: Vec<_> = frames(
        RawReader::new(Cursor::new(vec![7u8; 48]), "g", w, h, RawFormat::Gray, 30.0).unwrap(),
    )
    .map(|f| f.unwrap())
    .collect();
    assert_eq!(g.len(), 2);
    assert!(RawReader::new(Cursor::new(vec![]), "z", 0, 4, RawFormat::Gray, 30.0).is_err());
    let odd = RawReader::new(Cursor::new(vec![]), "w", 5, 4, RawFormat::Yuyv, 30.0);
    assert!(odd.is_err_and(|e| e.to_string().contains("even width")));
    // NV12 and YUYV: the luma of each frame, whatever the chroma layout.
    let (w, h) = (4, 2);
    let nv12: Vec<u8> = (0..2 * (w * h + w * h / 2)).map(|i| i as u8).collect();
    let f: Vec<_> = frames(
        RawReader::new(Cursor::new(nv12.clone()), "n", w, h, RawFormat::Nv12, 30.0).unwrap(),
    )
    .map(|f| f.unwrap())
    .collect();
    assert_eq!(f.len(), 2);
    assert_eq!(f[1].data, nv12[12..20]);
    let yuyv: Vec<u8> = (0..2 * w * h).map(|i| i as u8).collect();
    let f = RawReader::new(Cursor::new(yuyv), "y", w, h, RawFormat::Yuyv, 30.0)
        .unwrap()
        .next_frame()
        .unwrap()
        .unwrap();
    assert_eq!(f.data, [0, 2, 4, 6, 8, 10, 12, 14]);
    assert_eq!("YUY2".parse::<RawFormat>(), Ok(RawFormat::Yuyv));
}

fn jpeg(v: u8) -> Vec<u8> {
    let img = gray(16, 8, v);
    let mut out = Vec::new();
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut out, 95)
        .encode(img.as_raw(), 16, 8, image::ExtendedColorType::L8)
        .unwrap();
    out
}

#[test]
fn mjpeg_splits_on_marker_structure() {
    let (a, b) = (jpeg(10), jpeg(100));
    // Insert an APP1 segment whose payload holds a fake embedded JPEG (SOI ... EOI), as an
    // EXIF thumbnail does: a naive EOI search would cut the frame there.
    let mut a2 = a[..2].to_vec();
    let payload = [0xFF, 0xD8, 0xFF, 0xD9, 1, 2, 3];
    a2.extend_from_slice(&[0xFF, 0xE1, 0, (payload.len() + 2) as u8]);
    a2.extend_from_slice(&payload);
    a2.extend_from_slice(&a[2..]);
    let mut stream = b"--boundary\r\nContent-Type: image/jpeg\r\n\r\n".to_vec();
    stream.extend_from_slice(&a2);
    stream.extend_from_slice(b"\r\n--boundary\r\n");
    stream.extend_from_slice(&b);
    stream.extend_from_slice(&b[..b.len() / 2]); // truncated third frame
    let mut r = MjpegReader::new(Cursor::new(stream), "cam.mjpeg", 10.0);
    let f0 = r.next_frame().unwrap().unwrap();
    let f1 = r.next_frame().unwrap().unwrap();
    assert_eq!((f0.width, f0.height, f1.index), (16, 8, 1));
    assert!((f0.data[0] as i32 - 10).abs() <= 3 && (f1.data[0] as i32 - 100).abs() <= 3);
    let e = r.next_frame().unwrap_err().to_string();
    assert!(e.contains("truncated at frame 2"), "{e}");
    assert!(r.next_frame().unwrap().is_none());
    // Clean end.
    let mut r = MjpegReader::new(Cursor::new(jpeg(50)), "one", 10.0);
    assert!(r.next_frame().unwrap().is_some());
    assert!(r.next_frame().unwrap().is_none());
}

#[test]
fn open_recognises_inputs() {
    use twinchange::video::{InputOptions, open};
    let d = tmpdir("open");
    let p = d.join("clip.y4m");
    std::fs::write(&p, y4m("YUV4MPEG2 W4 H2 Cmono", 4, 2, 2, 8)).unwrap();
    let mut s = open(Some(p.to_str().unwrap()), &InputOptions::default()).unwrap();
    assert!(s.describe().contains("y4m"));
    assert_eq!(s.next_frame().unwrap().unwrap().width, 4);
    let p = d.join("clip.raw");
    std::fs::write(&p, vec![1u8; 16]).unwrap();
    let e = open(Some(p.to_str().unwrap()), &InputOptions::default())
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("--format"), "{e}");
    // Containers of compressed video are named, with the way in.
    let p4 = d.join("clip.mp4");
    std::fs::write(&p4, b"\0\0\0\x18ftypisom\0\0\x02\0").unwrap();
    let e = open(Some(p4.to_str().unwrap()), &InputOptions::default())
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("MP4") && e.contains("yuv4mpegpipe"), "{e}");
    let opts = InputOptions {
        format: Some(RawFormat::Gray),
        width: Some(4),
        height: Some(2),
        fps: None,
    };
    let n = frames(open(Some(p.to_str().unwrap()), &opts).unwrap()).count();
    assert_eq!(n, 2);
    let s = open(None, &InputOptions::default()).unwrap();
    assert_eq!(s.len_hint(), Some(300));
    assert!(open(Some("/nonexistent/x.y4m"), &InputOptions::default()).is_err());
    let _ = std::fs::remove_dir_all(&d);
}

/// Every frame of a source until its end or its first error; each frame's colour form (what
/// a kept frame stores and the detector reads) has the frame's size or is an error.
fn drain(mut s: impl FrameSource) -> twinchange::Result<usize> {
    let mut n = 0;
    while let Some(f) = s.next_frame()? {
        assert_eq!(f.data.len(), f.width * f.height, "frame {n}");
        if let Ok(rgb) = f.to_rgb() {
            assert_eq!((rgb.width, rgb.height), (f.width, f.height), "frame {n}");
        }
        if let Ok(rgb) = f.video_rgb() {
            assert_eq!((rgb.width, rgb.height), (f.width, f.height), "frame {n}");
        }
        let _ = f.kept_file();
        n += 1;
    }
    Ok(n)
}

/// Seeded mutations of a y4m and an MJPEG stream (`common::Mutator`, half of the edits in
/// the headers): each reads to its end or stops at an error naming the stream, never a
/// panic. Includes header tokens that are not ASCII (a replacement character where the key
/// letter should be, which once panicked in the header parser).
#[test]
fn mutated_streams_read_or_fail_clearly() {
    let e = Y4mReader::new(Cursor::new(b"YUV4MPEG2 \xe9W4 H4\n".to_vec()), "latin1.y4m");
    assert!(e.is_err());
    let mut hdr = b"YUV4MPEG2 W4 H2 ".to_vec();
    hdr.extend_from_slice(&[0xC3, 0xA9, b'X', b' ', 0xFF, b'\n']);
    hdr.extend_from_slice(b"FRAME\n");
    hdr.extend_from_slice(&[7; 12]);
    assert_eq!(
        drain(Y4mReader::new(Cursor::new(hdr), "odd.y4m").unwrap()).unwrap(),
        1
    );

    let data = y4m("YUV4MPEG2 W6 H4 F25:1 Ip A1:1 C420jpeg", 6, 4, 4, 36);
    let (ok, bad) = common::for_mutants("y4m", &data, 60, 2000, |label, b| {
        let r = Y4mReader::new(Cursor::new(b.to_vec()), label).and_then(drain);
        if let Err(e) = &r {
            assert!(e.to_string().contains(label), "{label}: {e}");
        }
        r.is_ok()
    });
    assert!(ok > 0 && bad > 0, "{ok} / {bad}");

    let mut mj = jpeg(40);
    mj.extend_from_slice(&jpeg(90));
    // And a progressive frame beside a three-scan sequential one (the ffmpeg decode of the
    // coefficient buffer).
    let golden = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/golden/mjpeg");
    let mut multi = std::fs::read(golden.join("p422_rst.mjpeg")).unwrap();
    multi.extend_from_slice(&std::fs::read(golden.join("seq3_q95.mjpeg")).unwrap());
    for (name, stream, n) in [("mjpeg", &mj, 600), ("multiscan.mjpeg", &multi, 300)] {
        common::for_mutants(name, stream, 400, n, |label, b| {
            let r = drain(MjpegReader::new(Cursor::new(b.to_vec()), label, 25.0));
            if let Err(e) = &r {
                assert!(e.to_string().contains(label), "{label}: {e}");
            }
            r.is_ok()
        });
    }
}

/// A RIFF chunk: id, little-endian size, body, a pad byte if the size is odd.
fn chunk(id: &[u8; 4], body: &[u8]) -> Vec<u8> {
    let mut c = id.to_vec();
    c.extend_from_slice(&(body.len() as u32).to_le_bytes());
    c.extend_from_slice(body);
    if body.len() % 2 == 1 {
        c.push(0);
    }
    c
}

fn list(kind: &[u8; 4], parts: &[Vec<u8>]) -> Vec<u8> {
    let mut body = kind.to_vec();
    for p in parts {
        body.extend_from_slice(p);
    }
    chunk(b"LIST", &body)
}

fn le(words: &[u32]) -> Vec<u8> {
    words.iter().flat_map(|w| w.to_le_bytes()).collect()
}

/// The header list of a 16x8 AVI: a video stream (`handler`, `compression`, 25/2 fps)
/// after an audio stream, so the video chunks are `01dc`.
fn avi_header(frames: u32, handler: &[u8; 4], compression: &[u8; 4]) -> Vec<u8> {
    let avih = chunk(
        b"avih",
        &le(&[40_000, 0, 0, 0, frames, 0, 2, 0, 16, 8, 0, 0, 0, 0]),
    );
    let mut strh_a = b"auds".to_vec();
    strh_a.extend_from_slice(&[0; 52]);
    let audio = list(
        b"strl",
        &[chunk(b"strh", &strh_a), chunk(b"strf", &[0; 18])],
    );
    let mut strh_v = b"vids".to_vec();
    strh_v.extend_from_slice(handler);
    strh_v.extend_from_slice(&le(&[0, 0, 0, 2, 25, 0, frames, 0, 0, 0, 0, 0]));
    let mut strf = le(&[40, 16, 8]);
    strf.extend_from_slice(&[1, 0, 24, 0]);
    strf.extend_from_slice(compression);
    strf.extend_from_slice(&[0; 20]);
    let video = list(b"strl", &[chunk(b"strh", &strh_v), chunk(b"strf", &strf)]);
    list(b"hdrl", &[avih, audio, video, chunk(b"JUNK", &[0; 7])])
}

fn riff(kind: &[u8; 4], parts: &[Vec<u8>]) -> Vec<u8> {
    let mut body = kind.to_vec();
    for p in parts {
        body.extend_from_slice(p);
    }
    chunk(b"RIFF", &body)
}

/// A Motion JPEG AVI as recorders write them: audio chunks (odd sizes, so padded) between
/// the frames, a `rec ` list, a zero-length video chunk (frame 3 repeats frame 2), an index
/// after the frame list, and an OpenDML `AVIX` extension with two more frames.
fn sample_avi(j: &[Vec<u8>; 5]) -> Vec<u8> {
    let movi = list(
        b"movi",
        &[
            chunk(b"01wb", &[1, 2, 3]),
            chunk(b"01dc", &j[0]),
            chunk(b"JUNK", &[0; 5]),
            list(b"rec ", &[chunk(b"01dc", &j[1]), chunk(b"01wb", &[9])]),
            chunk(b"01dc", &j[2]),
            chunk(b"01dc", &[]),
        ],
    );
    let mut f = riff(
        b"AVI ",
        &[
            avi_header(6, b"MJPG", b"MJPG"),
            movi,
            chunk(b"idx1", &[0; 16]),
        ],
    );
    f.extend_from_slice(&riff(
        b"AVIX",
        &[list(
            b"movi",
            &[chunk(b"01db", &j[3]), chunk(b"01dc", &j[4])],
        )],
    ));
    f
}

fn five_jpegs() -> [Vec<u8>; 5] {
    [jpeg(10), jpeg(60), jpeg(110), jpeg(160), jpeg(210)]
}

#[test]
fn avi_frames_are_the_mjpeg_frames() {
    let j = five_jpegs();
    let mut r = AviReader::new(Cursor::new(sample_avi(&j)), "cam.avi", 30.0).unwrap();
    assert!((r.fps() - 12.5).abs() < 1e-12, "{}", r.fps());
    assert!(r.describe().contains("MJPG"), "{}", r.describe());
    assert_eq!(r.len_hint(), Some(6));
    let mut got = Vec::new();
    while let Some(f) = r.next_frame().unwrap() {
        got.push(f);
    }
    // The same JPEGs as a plain MJPEG stream, frame 2 doubled for the repeat.
    let mut mj = Vec::new();
    for k in [0, 1, 2, 2, 3, 4] {
        mj.extend_from_slice(&j[k]);
    }
    let want: Vec<_> = frames(MjpegReader::new(Cursor::new(mj), "cam.mjpeg", 12.5))
        .map(|f| f.unwrap())
        .collect();
    assert_eq!(got.len(), 6);
    for (g, w) in got.iter().zip(&want) {
        assert_eq!(
            (g.index, g.width, g.height, &g.name),
            (w.index, w.width, w.height, &w.name)
        );
        assert_eq!(g.data, w.data, "frame {}", g.index);
        assert!((g.timestamp - w.timestamp).abs() < 1e-12);
    }
    // Recognised by content.
    let d = tmpdir("avi");
    let p = d.join("clip.avi");
    std::fs::write(&p, sample_avi(&j)).unwrap();
    let s = twinchange::video::open(
        Some(p.to_str().unwrap()),
        &twinchange::video::InputOptions::default(),
    )
    .unwrap();
    assert!(s.describe().starts_with("avi"), "{}", s.describe());
    assert_eq!(frames(s).count(), 6);
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn avi_truncation_and_other_codecs_are_clear_errors() {
    let j = five_jpegs();
    let full = sample_avi(&j);
    let first_riff = u32::from_le_bytes(full[4..8].try_into().unwrap()) as usize + 8;
    let at = |needle: &[u8]| {
        full.windows(needle.len())
            .position(|w| w == needle)
            .unwrap()
    };
    // Cut inside frame 2's chunk: frames 0 and 1, then an error naming the file.
    let cut = at(&j[2]) + j[2].len() / 2;
    let mut r = AviReader::new(Cursor::new(full[..cut].to_vec()), "cut.avi", 30.0).unwrap();
    assert!(r.next_frame().unwrap().is_some() && r.next_frame().unwrap().is_some());
    let e = r.next_frame().unwrap_err().to_string();
    assert!(
        e.contains("cut.avi") && e.contains("truncated") && e.contains("frame 2"),
        "{e}"
    );
    // Cut between chunks of the frame list: an error too (frames are missing).
    let cut = at(b"01dc\0\0\0\0");
    let r = AviReader::new(Cursor::new(full[..cut].to_vec()), "short.avi", 30.0).unwrap();
    let e = drain(r).unwrap_err().to_string();
    assert!(e.contains("ends") && e.contains("3 complete frames"), "{e}");
    // Without its index and extension (the file ends after the frame list): every frame.
    let cut = at(b"idx1");
    let r = AviReader::new(Cursor::new(full[..cut].to_vec()), "noidx.avi", 30.0).unwrap();
    assert_eq!(drain(r).unwrap(), 4);
    let r = AviReader::new(Cursor::new(full[..first_riff].to_vec()), "one.avi", 30.0).unwrap();
    assert_eq!(drain(r).unwrap(), 4);
    // Zero padding after the file (some writers leave it): every frame, a clean end; and
    // a long run of empty AVIX extensions reads in constant stack.
    let mut padded = full.clone();
    padded.extend_from_slice(&[0; 1000]);
    let r = AviReader::new(Cursor::new(padded), "padded.avi", 30.0).unwrap();
    assert_eq!(drain(r).unwrap(), 6);
    let mut many = full.clone();
    for _ in 0..100_000 {
        many.extend_from_slice(b"RIFF\x04\0\0\0AVIX");
    }
    let r = AviReader::new(Cursor::new(many), "many.avi", 30.0).unwrap();
    assert_eq!(drain(r).unwrap(), 6);
    // Another codec, or no video stream at all.
    let h264 = riff(
        b"AVI ",
        &[avi_header(1, b"H264", b"H264"), list(b"movi", &[])],
    );
    let e = AviReader::new(Cursor::new(h264), "h264.avi", 30.0)
        .err()
        .unwrap()
        .to_string();
    assert!(
        e.contains("h264.avi") && e.contains("'H264'") && e.contains("yuv4mpegpipe"),
        "{e}"
    );
    let mut hdr = avi_header(1, b"MJPG", b"MJPG");
    let v = hdr.windows(4).position(|w| w == b"vids").unwrap();
    hdr[v..v + 4].copy_from_slice(b"txts");
    let e = AviReader::new(Cursor::new(riff(b"AVI ", &[hdr])), "audio.avi", 30.0)
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("no video stream"), "{e}");
    let e = AviReader::new(Cursor::new(b"RIFF\x04\0\0\0WAVE".to_vec()), "x.wav", 30.0)
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("not an AVI"), "{e}");
}

/// Seeded mutations of the sample AVI: every one reads to its end or stops at an error that
/// names the file, never a panic.
#[test]
fn mutated_avis_read_or_fail_clearly() {
    let avi = sample_avi(&five_jpegs());
    let (ok, bad) = common::for_mutants("avi", &avi, 400, 1500, |label, b| {
        let r = AviReader::new(Cursor::new(b.to_vec()), label, 25.0).and_then(drain);
        if let Err(e) = &r {
            assert!(e.to_string().contains(label), "{label}: {e}");
        }
        r.is_ok()
    });
    assert!(ok > 0 && bad > 0, "{ok} / {bad}");
}

/// Frames that leave out their Huffman tables (the "AVI1" Motion JPEG of many webcams)
/// decode with the standard ones (ITU-T T.81 Annex K.3), in an MJPEG stream and in an AVI:
/// the same pixels as the frames with tables (the `image` encoder codes with those tables).
#[test]
fn mjpeg_frames_without_huffman_tables_decode() {
    let j = five_jpegs();
    let bare: Vec<Vec<u8>> = j.iter().map(|f| common::strip_dht(f)).collect();
    assert!(
        bare.iter()
            .all(|b| !b.windows(2).any(|w| w == [0xFF, 0xC4]))
    );
    let stream = |jpegs: &[Vec<u8>]| -> Vec<Vec<u8>> {
        frames(MjpegReader::new(
            Cursor::new(jpegs.concat()),
            "cam.mjpeg",
            25.0,
        ))
        .map(|f| f.unwrap().data)
        .collect()
    };
    assert_eq!(stream(&bare), stream(&j));
    let bare: [Vec<u8>; 5] = bare.try_into().unwrap();
    let from_avi = |a: &[Vec<u8>; 5]| -> Vec<Vec<u8>> {
        frames(AviReader::new(Cursor::new(sample_avi(a)), "cam.avi", 25.0).unwrap())
            .map(|f| f.unwrap().data)
            .collect()
    };
    assert_eq!(from_avi(&bare), from_avi(&j));
    // And as the files of an image folder.
    let d = tmpdir("nodht");
    for (k, b) in bare.iter().enumerate() {
        std::fs::write(d.join(format!("in{k:06}.jpg")), b).unwrap();
    }
    let folder: Vec<Vec<u8>> = frames(ImageFolder::open(&d, 25.0).unwrap())
        .map(|f| f.unwrap().data)
        .collect();
    assert_eq!(folder, stream(&j));
    let _ = std::fs::remove_dir_all(&d);
}

/// A kept frame is stored as it came: the JPEGs of an MJPEG stream or AVI (a repeat is the
/// frame before and took no bytes; a frame without Huffman tables is stored with the standard
/// ones, so it decodes anywhere to the same pixels), the files of a folder (PGM aside: gray),
/// gray raw frames as gray PNGs of their luma.
#[test]
fn kept_frames_are_the_frames_as_they_came() {
    let j = five_jpegs();
    let got: Vec<_> = frames(AviReader::new(Cursor::new(sample_avi(&j)), "cam.avi", 25.0).unwrap())
        .map(|f| f.unwrap())
        .collect();
    for (f, k) in got.iter().zip([0, 1, 2, 2, 3, 4]) {
        let (file, ext) = f.kept_file().unwrap();
        assert_eq!((&file[..], ext), (&j[k][..], "jpg"), "frame {}", f.index);
    }
    assert_eq!(got[2].input_bytes, j[2].len());
    assert_eq!(got[3].input_bytes, 0);
    let bare: Vec<Vec<u8>> = j.iter().map(|f| common::strip_dht(f)).collect();
    for (f, want) in frames(MjpegReader::new(
        Cursor::new(bare.concat()),
        "cam.mjpeg",
        25.0,
    ))
    .map(|f| f.unwrap())
    .zip(&j)
    {
        assert_eq!(f.input_bytes, bare[f.index].len());
        let (file, ext) = f.kept_file().unwrap();
        assert_eq!(ext, "jpg");
        assert!(file.windows(2).any(|w| w == [0xFF, 0xC4]));
        let decode = |b: &[u8]| image::load_from_memory(b).unwrap().to_luma8().into_raw();
        assert_eq!(decode(&file), decode(want), "frame {}", f.index);
    }
    // A folder: an RGB PNG, a JPEG, a PGM and a PPM.
    let d = tmpdir("kept");
    let rgb = image::RgbImage::from_fn(24, 16, |x, y| {
        image::Rgb([(x * 10) as u8, (y * 15) as u8, 200])
    });
    rgb.save(d.join("a.png")).unwrap();
    image::DynamicImage::ImageRgb8(rgb.clone())
        .save(d.join("b.JPG"))
        .unwrap();
    gray(24, 16, 7).save(d.join("c.pgm")).unwrap();
    rgb.save(d.join("d.ppm")).unwrap();
    let got: Vec<_> = frames(ImageFolder::open(&d, 25.0).unwrap())
        .map(|f| f.unwrap())
        .collect();
    assert_eq!(got.len(), 4);
    for (f, name) in got.iter().zip(["a.png", "b.JPG", "c.pgm", "d.ppm"]) {
        let bytes = std::fs::read(d.join(name)).unwrap();
        let (file, ext) = f.kept_file().unwrap();
        assert_eq!(
            (&file[..], ext),
            (&bytes[..], name[2..].to_ascii_lowercase().as_str())
        );
        assert_eq!(f.input_bytes, bytes.len());
    }
    assert_eq!(got[2].data, gray(24, 16, 7).into_raw());
    assert_eq!(got[3].data, got[0].data);
    let _ = std::fs::remove_dir_all(&d);
    // Gray raw frames.
    let raw: Vec<u8> = (0..2 * 6 * 4).map(|i| (i * 5) as u8).collect();
    let f = RawReader::new(Cursor::new(raw), "g", 6, 4, RawFormat::Gray, 30.0)
        .unwrap()
        .next_frame()
        .unwrap()
        .unwrap();
    let (file, ext) = f.kept_file().unwrap();
    assert_eq!(ext, "png");
    assert_eq!(
        image::load_from_memory(&file)
            .unwrap()
            .to_luma8()
            .into_raw(),
        f.data
    );
    assert_eq!(f.input_bytes, 24);
}

/// A kept frame of a YUV stream is stored as an RGB PNG: raw I420, NV12 and YUYV with the
/// pixels of OpenCV's `cvtColor` (`COLOR_YUV2RGB_I420` / `_NV12` / `_YUYV`), y4m streams
/// (4:2:0, 4:2:2, limited and `XCOLORRANGE=FULL`) with those `cv2.VideoCapture` reads
/// (ffmpeg's libswscale); the goldens of tools/goldens_yuv.py: a converted picture and
/// random planes that reach both clamps.
#[test]
fn yuv_frames_are_kept_as_cv2_converts_them() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/golden/yuv");
    let gold: serde_json::Map<String, serde_json::Value> =
        serde_json::from_str(&std::fs::read_to_string(dir.join("cv2.json")).unwrap()).unwrap();
    assert_eq!(gold.len(), 8);
    for (name, want) in &gold {
        let (w, h) = (
            want["width"].as_u64().unwrap() as usize,
            want["height"].as_u64().unwrap() as usize,
        );
        let bytes = std::fs::read(dir.join(name)).unwrap();
        let f = if name.ends_with(".y4m") {
            Y4mReader::new(Cursor::new(bytes.clone()), name.as_str())
                .unwrap()
                .next_frame()
        } else {
            let format: RawFormat = name.rsplit('.').next().unwrap().parse().unwrap();
            RawReader::new(
                Cursor::new(bytes.clone()),
                name.as_str(),
                w,
                h,
                format,
                30.0,
            )
            .unwrap()
            .next_frame()
        }
        .unwrap()
        .unwrap();
        let frame_bytes = if name.ends_with(".yuyv") || name.ends_with("_422.y4m") {
            2 * w * h
        } else {
            w * h * 3 / 2
        };
        assert_eq!(f.input_bytes, frame_bytes, "{name}");
        let (file, ext) = f.kept_file().unwrap();
        assert_eq!(ext, "png");
        let img = image::load_from_memory(&file).unwrap();
        assert_eq!(img.color(), image::ColorType::Rgb8);
        assert_eq!((img.width() as usize, img.height() as usize), (w, h));
        assert_eq!(
            common::fnv1a64(img.to_rgb8().as_raw()),
            want["fnv1a64"].as_str().unwrap(),
            "{name}"
        );
        if name == "source_116x82.y4m" {
            // Full range: Y' passes through where the chroma is neutral, so the picture is
            // brighter than the limited-range one wherever it is dark.
            let planes = &bytes[bytes.len() - w * h * 3 / 2..];
            let mut full = format!("YUV4MPEG2 W{w} H{h} F30:1 C420jpeg XCOLORRANGE=FULL\nFRAME\n")
                .into_bytes();
            full.extend_from_slice(planes);
            let g = Y4mReader::new(Cursor::new(full), "full.y4m")
                .unwrap()
                .next_frame()
                .unwrap()
                .unwrap();
            let fimg = image::load_from_memory(&g.kept_file().unwrap().0)
                .unwrap()
                .to_rgb8();
            assert_ne!(fimg.as_raw(), img.to_rgb8().as_raw());
            assert_eq!(g.data, f.data);
        }
    }
    // Mono y4m frames are gray.
    let mono = y4m("YUV4MPEG2 W4 H2 F25:1 Cmono", 4, 2, 1, 8);
    let g = Y4mReader::new(Cursor::new(mono), "m")
        .unwrap()
        .next_frame()
        .unwrap()
        .unwrap();
    assert!(g.original.is_none());
    assert_eq!(g.input_bytes, 8);
}

/// Animated GIFs (the goldens of tools/goldens_gif.py): every frame has the pixels
/// cv2.VideoCapture gives (partial frames, transparency over the frame before, disposal to
/// background, big palettes, a transparent colour over nothing: white, and the fixtures of
/// ffmpeg's own rules: background colour, disposal 3, frames past or wider than the canvas,
/// indices past the palette), timestamps from the delays (under 20 ms counting as 100), the
/// kept file is a PNG of those pixels; recognised by content; cut or mutated files give
/// their frames up to the damage and an error naming the file, never a panic.
#[test]
fn gif_frames_are_what_cv2_reads() {
    use twinchange::video::GifReader;
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/golden/gif");
    let gold: serde_json::Map<String, serde_json::Value> =
        serde_json::from_str(&std::fs::read_to_string(dir.join("cv2.json")).unwrap()).unwrap();
    assert_eq!(gold.len(), 8);
    for (name, want) in &gold {
        let bytes = std::fs::read(dir.join(name)).unwrap();
        let got: Vec<_> = frames(GifReader::new(bytes.clone(), name.as_str()).unwrap())
            .map(|f| f.unwrap())
            .collect();
        let hashes = want["frames"].as_array().unwrap();
        let times = want["timestamps"].as_array().unwrap();
        assert_eq!(got.len(), hashes.len(), "{name}");
        for (f, (h, t)) in got.iter().zip(hashes.iter().zip(times)) {
            let rgb = f.to_rgb().unwrap();
            assert_eq!(
                (rgb.width as u64, rgb.height as u64),
                (
                    want["width"].as_u64().unwrap(),
                    want["height"].as_u64().unwrap()
                )
            );
            assert_eq!(
                common::fnv1a64(&rgb.data),
                h.as_str().unwrap(),
                "{name} frame {}",
                f.index
            );
            assert!(
                (f.timestamp - t.as_f64().unwrap()).abs() < 1e-9,
                "{name} {}",
                f.timestamp
            );
            let (file, ext) = f.kept_file().unwrap();
            assert_eq!(ext, "png");
            assert_eq!(
                image::load_from_memory(&file).unwrap().to_rgb8().into_raw(),
                rgb.data
            );
        }
        assert_eq!(
            got.iter().map(|f| f.input_bytes).sum::<usize>(),
            bytes.len()
        );
        // Recognised by content (a file, as given to motion or detect).
        let p = tmpdir("gif").join("clip.bin");
        std::fs::write(&p, &bytes).unwrap();
        let s = twinchange::video::open(
            Some(p.to_str().unwrap()),
            &twinchange::video::InputOptions::default(),
        )
        .unwrap();
        assert!(s.describe().starts_with("gif"), "{}", s.describe());
        assert_eq!(frames(s).count(), hashes.len());
    }
    let bytes = std::fs::read(dir.join("opaque.gif")).unwrap();
    for cut in 6..bytes.len() {
        let r = GifReader::new(bytes[..cut].to_vec(), "cut.gif").and_then(drain);
        if let Err(e) = r {
            assert!(e.to_string().contains("cut.gif"), "{cut}: {e}");
        }
    }
    // A frame descriptor claiming 65535x65535 pixels (on an 8x6 canvas) is refused before
    // anything that size is allocated.
    let mut huge = std::fs::read(dir.join("transparent.gif")).unwrap();
    let at = huge.iter().position(|&b| b == 0x2c).unwrap();
    huge[at + 5..at + 9].copy_from_slice(&[0xff; 4]);
    let e = GifReader::new(huge, "huge.gif")
        .and_then(drain)
        .unwrap_err();
    assert!(
        e.to_string().contains("huge.gif") && e.to_string().contains("65535x65535"),
        "{e}"
    );
    for name in ["opaque.gif", "rules.gif"] {
        let bytes = std::fs::read(dir.join(name)).unwrap();
        common::for_mutants(name, &bytes, 40, 1500, |label, b| {
            let r = GifReader::new(b.to_vec(), label).and_then(drain);
            if let Err(e) = &r {
                assert!(e.to_string().contains(label), "{label}: {e}");
            }
            r.is_ok()
        });
    }
}

/// Motion JPEG frames in colour as detect.py's `cv2.VideoCapture` reads them from the stream
/// (the goldens of tools/goldens_mjpeg.py: ffmpeg's IDCT and libswscale's converter, up to
/// 76 levels from cv2.imread's pixels on these): bit-exact at 4:2:0 and 4:2:2 (two
/// qualities, restart intervals), gray, progressive (with successive approximation and
/// restarts) and in three sequential scans, within a level at 4:4:4; a baseline frame
/// without Huffman tables the same; the kept file stays the JPEG, decoded as an image.
#[test]
fn mjpeg_frames_are_what_cv2_videocapture_reads() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/golden/mjpeg");
    let gold: serde_json::Map<String, serde_json::Value> =
        serde_json::from_str(&std::fs::read_to_string(dir.join("cv2.json")).unwrap()).unwrap();
    assert_eq!(gold.len(), 12);
    // An AVI recorded by cv2.VideoWriter: every frame as VideoCapture reads it back.
    let avi = std::fs::read(dir.join("writer.avi")).unwrap();
    let mut r = AviReader::new(Cursor::new(avi), "writer.avi", 10.0).unwrap();
    let mut hashes = Vec::new();
    while let Some(f) = r.next_frame().unwrap() {
        hashes.push(serde_json::Value::from(common::fnv1a64(
            &f.video_rgb().unwrap().data,
        )));
    }
    assert_eq!(
        hashes.as_slice(),
        gold["writer.avi"]["frames"].as_array().unwrap().as_slice()
    );
    let first = |bytes: Vec<u8>, name: &str| {
        MjpegReader::new(Cursor::new(bytes), name, 25.0)
            .next_frame()
            .unwrap()
            .unwrap()
    };
    for (name, want) in gold.iter().filter(|(n, _)| n.ends_with(".mjpeg")) {
        let bytes = std::fs::read(dir.join(name)).unwrap();
        let f = first(bytes.clone(), name);
        let got = f.video_rgb().unwrap();
        assert_eq!(
            (got.width, got.height),
            (
                want["width"].as_u64().unwrap() as usize,
                want["height"].as_u64().unwrap() as usize
            )
        );
        if name == "s444_q90.mjpeg" {
            let cv = image::open(dir.join("s444_q90.cv2.png")).unwrap().to_rgb8();
            let worst = cv
                .as_raw()
                .iter()
                .zip(&got.data)
                .map(|(&a, &b)| a.abs_diff(b))
                .max()
                .unwrap();
            assert!(worst <= 1, "{name}: {worst}");
        } else {
            assert_eq!(
                common::fnv1a64(&got.data),
                want["fnv1a64"].as_str().unwrap(),
                "{name}"
            );
            // AVI1 frames leave out the default tables, which only baseline files use.
            if !twinchange::yolo::jpeg::is_multiscan(&bytes) {
                let stripped = first(common::strip_dht(&bytes), name);
                assert_eq!(stripped.video_rgb().unwrap().data, got.data, "{name}");
            }
        }
        // The kept file is the JPEG itself, which an image reader decodes as libjpeg does.
        assert_eq!(&f.kept_file().unwrap().0[..], &bytes[..]);
        let as_image = f.to_rgb().unwrap();
        let imread_diff = as_image
            .data
            .iter()
            .zip(&got.data)
            .map(|(&a, &b)| a.abs_diff(b))
            .max()
            .unwrap();
        assert_eq!(
            u64::from(imread_diff),
            want["max_diff_imread"].as_u64().unwrap(),
            "{name}"
        );
    }
}

fn u32le(b: &[u8], at: usize) -> u32 {
    u32::from_le_bytes(b[at..at + 4].try_into().unwrap())
}

/// The chunks of a RIFF body `b[from..to]`: (id, position of the header, size).
fn riff_chunks(b: &[u8], from: usize, to: usize) -> Vec<([u8; 4], usize, usize)> {
    let mut out = Vec::new();
    let mut at = from;
    while at + 8 <= to {
        let size = u32le(b, at + 4) as usize;
        out.push((b[at..at + 4].try_into().unwrap(), at, size));
        at += 8 + size + size % 2;
    }
    assert_eq!(at, to, "chunks end where their list does");
    out
}

/// The writer's files read back frame for frame, through every index a player uses: the
/// RIFF / LIST sizes, `idx1` (the first RIFF's frames), the OpenDML super index and its
/// `ix00`s (every frame, across the `AVIX` extensions), the header's counts; a writer
/// dropped before `finish` leaves a file whose frames all read.
#[test]
fn avi_writer_files_read_back_through_every_index() {
    // Frames of odd and even sizes (padding), over RIFFs of at most 6 KB (the header takes 4.5).
    let jpegs: Vec<Vec<u8>> = (0..40u8)
        .map(|k| {
            let img = gray(16, 8, k.wrapping_mul(37));
            let mut out = Vec::new();
            image::codecs::jpeg::JpegEncoder::new_with_quality(&mut out, 50 + k)
                .encode(img.as_raw(), 16, 8, image::ExtendedColorType::L8)
                .unwrap();
            out
        })
        .collect();
    assert!(jpegs.iter().any(|j| j.len() % 2 == 1));
    let limit = 6144u64;
    let mut w =
        AviWriter::with_riff_limit(Cursor::new(Vec::new()), "t.avi", 16, 8, 12.5, limit).unwrap();
    for j in &jpegs {
        w.write_frame(j).unwrap();
    }
    assert_eq!(w.frames(), 40);
    let file = w.finish().unwrap().into_inner();

    // Our reader: every frame as written, the stated rate and length.
    let mut r = AviReader::new(Cursor::new(file.clone()), "t.avi", 30.0).unwrap();
    assert_eq!((r.fps(), FrameSource::fps(&r)), (12.5, Some(12.5)));
    assert_eq!(r.len_hint(), Some(40));
    let mut n = 0;
    while let Some(f) = r.next_frame().unwrap() {
        assert_eq!((f.width, f.height), (16, 8));
        let (bytes, ext) = f.kept_file().unwrap();
        assert_eq!((&bytes[..], ext), (&jpegs[n][..], "jpg"), "frame {n}");
        n += 1;
    }
    assert_eq!(n, 40);

    // The structure: RIFF 'AVI ' then 'AVIX's, each within the limit and sized exactly.
    let riffs = riff_chunks(&file, 0, file.len());
    assert!(riffs.len() >= 3, "{} RIFFs", riffs.len());
    let frame_at = |at: usize, k: usize| {
        assert_eq!(&file[at..at + 4], b"00dc");
        let len = u32le(&file, at + 4) as usize;
        assert_eq!(&file[at + 8..at + 8 + len], &jpegs[k][..], "frame {k}");
    };
    let (mut k, mut ix_seen) = (0usize, Vec::new());
    for (i, &(id, at, size)) in riffs.iter().enumerate() {
        assert_eq!(&id, b"RIFF");
        assert!(size as u64 + 8 <= limit, "RIFF {i}: {size} bytes");
        let kind = &file[at + 8..at + 12];
        assert_eq!(kind, if i == 0 { b"AVI " } else { b"AVIX" });
        let parts = riff_chunks(&file, at + 12, at + 8 + size);
        let movi = parts
            .iter()
            .find(|p| &p.0 == b"LIST" && &file[p.1 + 8..p.1 + 12] == b"movi")
            .unwrap();
        let inner = riff_chunks(&file, movi.1 + 12, movi.1 + 8 + movi.2);
        let (ix, frames_here) = inner.split_last().unwrap();
        assert_eq!(&ix.0, b"ix00");
        for f in frames_here {
            frame_at(f.1, k);
            k += 1;
        }
        // ix00: base + offset is each frame's data.
        let b = ix.1 + 8;
        assert_eq!(u32le(&file, b + 4) as usize, frames_here.len());
        assert_eq!(file[b + 3], 1);
        let base = u64::from_le_bytes(file[b + 12..b + 20].try_into().unwrap()) as usize;
        for (e, f) in frames_here.iter().enumerate() {
            let off = u32le(&file, b + 24 + 8 * e) as usize;
            assert_eq!(base + off, f.1 + 8);
            assert_eq!(u32le(&file, b + 28 + 8 * e) as usize, f.2);
        }
        ix_seen.push((ix.1, ix.2 + 8, frames_here.len()));
        if i == 0 {
            // idx1, after the frame list: offsets from the `movi` tag, keyframes.
            let idx = parts.iter().find(|p| &p.0 == b"idx1").unwrap();
            assert_eq!(idx.2, 16 * frames_here.len());
            for (e, f) in frames_here.iter().enumerate() {
                let at = idx.1 + 8 + 16 * e;
                assert_eq!(&file[at..at + 4], b"00dc");
                assert_eq!(u32le(&file, at + 4), 0x10);
                assert_eq!(u32le(&file, at + 8) as usize + movi.1 + 8, f.1);
                assert_eq!(u32le(&file, at + 12) as usize, f.2);
            }
            // avih counts the first RIFF's frames; strh the stream's.
            assert_eq!(u32le(&file, 48) as usize, frames_here.len());
        }
    }
    assert_eq!(k, 40);
    // The header: strh length and rate, the super index, dmlh's total.
    let hdrl = riff_chunks(&file, 24, 20 + u32le(&file, 16) as usize);
    let strl = hdrl.iter().find(|p| &p.0 == b"LIST").unwrap();
    let strl = riff_chunks(&file, strl.1 + 12, strl.1 + 8 + strl.2);
    let strh = strl[0].1 + 8;
    assert_eq!(&file[strh..strh + 8], b"vidsMJPG");
    assert_eq!((u32le(&file, strh + 20), u32le(&file, strh + 24)), (2, 25));
    assert_eq!(u32le(&file, strh + 32), 40);
    let indx = strl.iter().find(|p| &p.0 == b"indx").unwrap().1 + 8;
    assert_eq!(u32le(&file, indx + 4) as usize, riffs.len());
    for (e, &(at, size, n)) in ix_seen.iter().enumerate() {
        let p = indx + 24 + 16 * e;
        assert_eq!(
            u64::from_le_bytes(file[p..p + 8].try_into().unwrap()) as usize,
            at
        );
        assert_eq!(u32le(&file, p + 8) as usize, size);
        assert_eq!(u32le(&file, p + 12) as usize, n);
    }
    let odml = hdrl
        .iter()
        .find(|p| &file[p.1 + 8..p.1 + 12] == b"odml")
        .unwrap();
    assert_eq!(u32le(&file, odml.1 + 20), 40);

    // Cut short: a writer dropped before `finish` (sizes still 0) reads to its last frame,
    // and a file cut inside a frame gives the frames before it, then a clear error.
    let mut cur = Cursor::new(Vec::new());
    let mut w = AviWriter::with_riff_limit(&mut cur, "live.avi", 16, 8, 30.0, limit).unwrap();
    for j in &jpegs[..25] {
        w.write_frame(j).unwrap();
    }
    drop(w);
    let live = cur.into_inner();
    let read_all = |b: &[u8]| {
        let mut r = AviReader::new(Cursor::new(b.to_vec()), "live.avi", 30.0).unwrap();
        let mut got = Vec::new();
        loop {
            match r.next_frame() {
                Ok(Some(f)) => got.push(f.kept_file().unwrap().0.into_owned()),
                Ok(None) => return (got, None),
                Err(e) => return (got, Some(e.to_string())),
            }
        }
    };
    let (got, err) = read_all(&live);
    assert_eq!((got.len(), err), (25, None));
    assert!(got.iter().zip(&jpegs).all(|(g, j)| g == j));
    let (got, err) = read_all(&live[..live.len() - 10]);
    assert_eq!(got.len(), 24);
    assert!(err.unwrap().contains("truncated"));

    // Sizes and rates an AVI cannot hold are refused by name.
    for (w, h, fps) in [
        (0, 8, 30.0),
        (16, 0, 30.0),
        (70_000, 8, 30.0),
        (16, 8, f64::NAN),
        (16, 8, 0.0),
    ] {
        let e = AviWriter::new(Cursor::new(Vec::new()), "bad.avi", w, h, fps)
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("bad.avi"), "{e}");
    }
}
