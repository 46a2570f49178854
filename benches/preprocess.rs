//! Criterion benches of `detect`'s pre-processing besides the JPEG decoder (`benches/jpeg.rs`):
//! bus.jpg (810x1080, from ../shared/data when present) letterboxed into the 480x640
//! network input (`yolo::letterbox::letterbox_tensor`, what `Detector::preprocess` runs),
//! and a 640x480 4:2:0 video frame made RGB (`video::yuv::to_rgb`) with libswscale's and
//! with the JFIF arithmetic.
//!
//!     cargo bench --bench preprocess [-- FILTER]

use criterion::{Criterion, criterion_group, criterion_main};
use std::path::Path;
use twinchange::video::yuv::{Converter, Planes, Range, to_rgb};

fn preprocess(c: &mut Criterion) {
    let mut g = c.benchmark_group("preprocess");
    let bus = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/images/bus.jpg");
    match twinchange::yolo::RgbImage::open(&bus) {
        Ok(img) => {
            let mut t = twinchange::nn::Tensor::new();
            g.bench_function("letterbox_bus_rect", |b| {
                b.iter(|| {
                    twinchange::yolo::letterbox::letterbox_tensor(
                        &img,
                        [640, 640],
                        true,
                        32,
                        &mut t,
                    )
                })
            });
        }
        Err(e) => eprintln!("skip the letterbox: {e}"),
    }
    // A smooth frame with detail in every plane (values vary along both axes).
    let (w, h) = (640usize, 480usize);
    let plane = |pw: usize, ph: usize, k: usize| -> Vec<u8> {
        (0..pw * ph)
            .map(|i| ((i % pw) * 3 + (i / pw) * k) as u8)
            .collect()
    };
    let (y, cb, cr) = (
        plane(w, h, 1),
        plane(w / 2, h / 2, 5),
        plane(w / 2, h / 2, 7),
    );
    let p = Planes {
        y: &y,
        cb: &cb,
        cr: &cr,
        width: w,
        height: h,
        sx: 2,
        sy: 2,
    };
    for (name, conv) in [("swscale", Converter::Ffmpeg), ("jfif", Converter::OpenCv)] {
        g.bench_function(format!("yuv420_640x480_{name}"), |b| {
            b.iter(|| to_rgb(std::hint::black_box(&p), Range::Full, conv))
        });
    }
    g.finish();
}

criterion_group!(benches, preprocess);
criterion_main!(benches);
