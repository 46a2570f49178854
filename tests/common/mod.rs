//! Helpers shared by the integration tests (`mod common;` in each test file that needs them).

use twinchange::nn::rng::SplitMix64;

/// Seeded mutations of a valid input file, for the "bad input never panics" tests: each
/// mutant has one to six edits (a byte overwritten, a bit flipped, a byte inserted, the rest
/// cut off), half of them inside the first `head` bytes, where the headers are.
#[allow(dead_code)]
pub struct Mutator(SplitMix64);

#[allow(dead_code)]
impl Mutator {
    pub fn new(seed: u64) -> Mutator {
        Mutator(SplitMix64::new(seed))
    }

    fn next(&mut self) -> u64 {
        self.0.next_u64()
    }

    pub fn mutant(&mut self, bytes: &[u8], head: usize) -> Vec<u8> {
        let mut b = bytes.to_vec();
        for _ in 0..1 + self.next() % 6 {
            if b.is_empty() {
                break;
            }
            let at = self.next() as usize % b.len();
            let at = if self.next() & 1 == 0 {
                at % b.len().min(head.max(1))
            } else {
                at
            };
            match self.next() % 4 {
                0 => b[at] = self.next() as u8,
                1 => b[at] ^= 1 << (self.next() % 8),
                2 => b.truncate(at.max(1)),
                _ => b.insert(at, self.next() as u8),
            }
        }
        b
    }
}

/// Run `check` on `rounds` mutants of `bytes` (see [`Mutator`]), each labelled
/// `{name}#{round}`: `check` returns whether the mutant was accepted and asserts what an
/// accepted or refused mutant must satisfy; a panic inside it fails the test with the label.
/// Returns (accepted, refused).
#[allow(dead_code)]
pub fn for_mutants(
    name: &str,
    bytes: &[u8],
    head: usize,
    rounds: usize,
    mut check: impl FnMut(&str, &[u8]) -> bool,
) -> (usize, usize) {
    let mut m = Mutator::new(0x9e37_79b9_7f4a_7c15 ^ bytes.len() as u64);
    let (mut accepted, mut refused) = (0, 0);
    for round in 0..rounds {
        let b = m.mutant(bytes, head);
        let label = format!("{name}#{round}");
        match std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| check(&label, &b))) {
            Ok(true) => accepted += 1,
            Ok(false) => refused += 1,
            Err(_) => panic!("{label}: panicked on a mutated input ({} bytes)", b.len()),
        }
    }
    eprintln!("{name}: {accepted} mutants accepted, {refused} refused");
    (accepted, refused)
}

/// `jpeg` without its DHT segments, as many webcams send Motion JPEG frames.
// Each test crate that declares `mod common;` compiles it apart; not all use this one.
#[allow(dead_code)]
pub fn strip_dht(jpeg: &[u8]) -> Vec<u8> {
    let mut out = jpeg[..2].to_vec();
    let mut i = 2;
    loop {
        let code = jpeg[i + 1];
        if code == 0xDA {
            out.extend_from_slice(&jpeg[i..]);
            return out;
        }
        let len = u16::from_be_bytes([jpeg[i + 2], jpeg[i + 3]]) as usize;
        if code != 0xC4 {
            out.extend_from_slice(&jpeg[i..i + 2 + len]);
        }
        i += 2 + len;
    }
}

/// The check of the image-decoding mutation tests: a mutant decodes to a non-empty image
/// (`true`) or fails with an error naming its label (`false`); a panic fails the test.
#[allow(dead_code)]
pub fn decodes_or_names(label: &str, bytes: &[u8]) -> bool {
    match twinchange::yolo::RgbImage::decode(label, bytes) {
        Ok(img) => {
            assert!(img.width > 0 && img.height > 0, "{label}");
            true
        }
        Err(e) => {
            assert!(e.to_string().contains(label), "{label}: {e}");
            false
        }
    }
}

/// FNV-1a 64 of `b` as 16 hex digits (the goldens' pixel hashes, `tools/goldens_jpeg.fnv1a64`).
#[allow(dead_code)]
pub fn fnv1a64(b: &[u8]) -> String {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for &x in b {
        h = (h ^ x as u64).wrapping_mul(0x100_0000_01b3);
    }
    format!("{h:016x}")
}

/// A command's run ended well; else the failure shows its stderr.
#[allow(dead_code)]
pub fn assert_ok(out: &std::process::Output) {
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}
