//! What a hot section (`twinchange::runtime::hot`) saves: a parallel region that follows a
//! pause, as the layers of a forward pass follow each other's serial work. Each iteration
//! pauses 50 us on the calling thread, then joins two 20 us halves; outside a section the
//! pool's other worker has gone to sleep by then and must be woken, inside one it is
//! spinning on pending work. (Needs at least 2 threads: `RAYON_NUM_THREADS` or all cores.)
//!
//!     cargo bench --bench runtime

use criterion::{Criterion, criterion_group, criterion_main};
use std::time::{Duration, Instant};

fn spin(d: Duration) {
    let t = Instant::now();
    while t.elapsed() < d {
        std::hint::spin_loop();
    }
}

fn region() {
    spin(Duration::from_micros(50));
    rayon::join(
        || spin(Duration::from_micros(20)),
        || spin(Duration::from_micros(20)),
    );
}

fn bench(c: &mut Criterion) {
    eprintln!("runtime bench: {} threads", rayon::current_num_threads());
    let mut g = c.benchmark_group("pause_50us_then_join_2x20us");
    g.bench_function("outside_pool", |b| b.iter(region));
    g.bench_function("hot_section", |b| {
        b.iter_custom(|iters| {
            twinchange::runtime::hot(|| {
                let t = Instant::now();
                for _ in 0..iters {
                    region();
                }
                t.elapsed()
            })
        })
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
