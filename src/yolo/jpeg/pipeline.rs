//! A sequential scan decoded by two threads at once: the producer entropy-decodes MCU rows
//! (inherently serial) into a ring of [`RING`] coefficient rows, and the consumer hands them
//! to the sink ([`McuRows`]: the IDCT, and for RGB output the upsampling and colour
//! conversion of the rows they complete). Each MCU row is taken exactly once, in order,
//! under the sink's lock, so the output is the same bytes as one thread's.
//!
//! Progress never depends on both halves running: when the ring is full the producer
//! consumes a row itself (if the consumer is not at it), and a consumer that starts only
//! after the producer ended (one free worker) drains what is left. A failed or panicking half
//! raises `stop`, which ends the other's waits.

use super::{Entropy, McuRows, SeqScan};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Mutex, PoisonError};

/// MCU rows of coefficients between the producer and the consumer.
const RING: usize = 4;

/// Raises the flag when dropped unless disarmed (a half that failed or panicked).
struct StopOnDrop<'a>(&'a AtomicBool, bool);

impl StopOnDrop<'_> {
    fn disarm(mut self) {
        self.1 = false;
    }
}

impl Drop for StopOnDrop<'_> {
    fn drop(&mut self) {
        if self.1 {
            self.0.store(true, Ordering::Release);
        }
    }
}

/// Wait a little: spin briefly, then give the core away (the other half may be sharing it).
fn backoff(spins: &mut u32) {
    if *spins < 64 {
        std::hint::spin_loop();
    } else {
        std::thread::yield_now();
    }
    *spins += 1;
}

/// Decode every MCU row of `scan` from `e` into `out` (which has taken none yet).
pub(super) fn run(scan: &SeqScan, e: &mut Entropy, out: &mut impl McuRows) -> Result<(), String> {
    let n = scan.grid().1;
    let len = scan.row_len();
    let slots: Vec<Mutex<Vec<i32>>> = (0..RING).map(|_| Mutex::new(vec![0; len])).collect();
    // Rows in the ring so far, and rows consumed (`out.taken()`, published).
    let produced = AtomicUsize::new(0);
    let consumed = AtomicUsize::new(0);
    let stop = AtomicBool::new(false);
    let out = Mutex::new(out);
    // Consume up to `max` of the rows produced and not yet consumed.
    let drain = |em: &mut dyn McuRows, max: usize| {
        for _ in 0..max {
            let next = em.taken();
            if next >= produced.load(Ordering::Acquire) {
                break;
            }
            let mut slot = slots[next % RING]
                .lock()
                .unwrap_or_else(PoisonError::into_inner);
            em.take(&slot);
            // Zeroed here, off the producer's path (it writes coded coefficients only).
            slot.fill(0);
            drop(slot);
            consumed.store(next + 1, Ordering::Release);
        }
    };
    let (res, ()) = rayon::join(
        || {
            let guard = StopOnDrop(&stop, true);
            for my in 0..n {
                let mut spins = 0;
                while my >= consumed.load(Ordering::Acquire) + RING {
                    if stop.load(Ordering::Acquire) {
                        return Err("JPEG decoding stopped".to_string());
                    }
                    match out.try_lock() {
                        Ok(mut em) => drain(&mut **em, 1),
                        Err(_) => backoff(&mut spins),
                    }
                }
                let mut slot = slots[my % RING]
                    .lock()
                    .unwrap_or_else(PoisonError::into_inner);
                scan.decode_row(e, my, &mut slot)?;
                drop(slot);
                produced.store(my + 1, Ordering::Release);
            }
            guard.disarm();
            Ok(())
        },
        || {
            let guard = StopOnDrop(&stop, true);
            let mut spins = 0;
            loop {
                let done = {
                    let mut em = out.lock().unwrap_or_else(PoisonError::into_inner);
                    drain(&mut **em, usize::MAX);
                    em.taken() == n
                };
                if done {
                    break;
                }
                while produced.load(Ordering::Acquire) <= consumed.load(Ordering::Acquire) {
                    if stop.load(Ordering::Acquire) {
                        return;
                    }
                    backoff(&mut spins);
                }
            }
            guard.disarm();
        },
    );
    res
}
