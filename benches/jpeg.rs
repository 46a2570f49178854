//! Criterion benches of the JPEG decoder (`yolo::jpeg::decode`, libjpeg-exact): bus.jpg
//! (810x1080 4:2:0 baseline, from ../shared/data when present) and the progressive and
//! multi-scan fixtures of tests/golden/jpeg; throughput in pixels.
//!
//!     cargo bench --bench jpeg [-- FILTER]

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use std::path::Path;

fn jpeg(c: &mut Criterion) {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut cases = vec![];
    let bus = root.join("../shared/data/images/bus.jpg");
    match std::fs::read(&bus) {
        Ok(b) => cases.push(("bus_baseline".to_string(), b)),
        Err(_) => eprintln!("skip bus.jpg: {} is missing", bus.display()),
    }
    for name in ["prog420", "deep_sa", "seq3"] {
        let p = root.join(format!("tests/golden/jpeg/{name}.jpg"));
        cases.push((name.to_string(), std::fs::read(p).expect("fixture")));
    }
    let mut g = c.benchmark_group("jpeg_decode");
    for (name, bytes) in &cases {
        let (w, h, _) = twinchange::yolo::jpeg::decode(bytes)
            .expect("decodes")
            .expect("own path");
        g.throughput(Throughput::Elements((w * h) as u64));
        g.bench_function(name, |b| {
            b.iter(|| twinchange::yolo::jpeg::decode(std::hint::black_box(bytes)))
        });
    }
    g.finish();
}

criterion_group!(benches, jpeg);
criterion_main!(benches);
