//! Exact DMD on a linear system with known complex eigenvalues.

use faer::{Mat, c64};
use twinchange::dmd::{Compression, DmdOptions, Method, Rank, fit};

/// Snapshots x_k = sum_p Re(phi_p lambda_p^k) of a linear system with eigenvalues
/// `lambda` (conjugate pairs, so the data are real): rank = 2 * pairs + reals.
fn system(n: usize, m: usize) -> (Mat<f64>, Vec<c64>) {
    let pairs = [(0.99, 0.1), (0.95, 0.5), (0.9, 1.3)];
    let reals = [1.0, 0.8];
    let mut state = 7u64;
    let mut rnd = || {
        state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((state >> 11) as f64 / (1u64 << 53) as f64) - 0.5
    };
    let mut d = Mat::<f64>::zeros(n, m);
    let mut lambdas = Vec::new();
    for &(r, th) in &pairs {
        let l = c64::from_polar(r, th);
        lambdas.push(l);
        lambdas.push(l.conj());
        let phi: Vec<c64> = (0..n).map(|_| c64::new(rnd(), rnd())).collect();
        for k in 0..m {
            let lk = l.powu(k as u32);
            for i in 0..n {
                d[(i, k)] += 2.0 * (phi[i] * lk).re;
            }
        }
    }
    for &l in &reals {
        lambdas.push(c64::new(l, 0.0));
        let phi: Vec<f64> = (0..n).map(|_| rnd()).collect();
        for k in 0..m {
            for i in 0..n {
                d[(i, k)] += phi[i] * l.powi(k as i32);
            }
        }
    }
    (d, lambdas)
}

fn sorted(mut v: Vec<c64>) -> Vec<c64> {
    v.sort_by(|a, b| a.re.total_cmp(&b.re).then(a.im.total_cmp(&b.im)));
    v
}

fn max_err(a: &[c64], b: &[c64]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).norm())
        .fold(0.0, f64::max)
}

#[test]
fn recovers_known_eigenvalues_gram_svd_and_compressed() {
    let (d, truth) = system(300, 40);
    let truth = sorted(truth);
    for (name, opts) in [
        (
            "gram",
            DmdOptions {
                rank: Rank::Fixed(8),
                method: Method::Gram,
                ..Default::default()
            },
        ),
        (
            "svd",
            DmdOptions {
                rank: Rank::Fixed(8),
                method: Method::Svd,
                ..Default::default()
            },
        ),
        (
            "svd energy",
            DmdOptions {
                rank: Rank::Energy(1.0 - 1e-14),
                method: Method::Svd,
                ..Default::default()
            },
        ),
        (
            "compressed gram",
            DmdOptions {
                rank: Rank::Fixed(8),
                method: Method::Gram,
                compression: Some(Compression { rows: 60, seed: 1 }),
                ..Default::default()
            },
        ),
    ] {
        let f = fit(d.as_ref(), &opts).unwrap();
        assert_eq!(f.rank, 8, "{name}");
        let got = sorted(f.eigenvalues.clone());
        let e = max_err(&got, &truth);
        // Tolerance 1e-8 on every eigenvalue (the data are exactly rank 8).
        assert!(
            e < 1e-8,
            "{name}: max eigenvalue error {e:e}\n{got:?}\n{truth:?}"
        );
        // The DMD reconstruction reproduces the data (relative 1e-6).
        let rec = f.reconstruct(25.0);
        let (num, den) = (0..d.nrows()).fold((0.0, 0.0), |(a, b), i| {
            (a + (rec[i] - d[(i, 25)]).powi(2), b + d[(i, 25)].powi(2))
        });
        assert!(
            (num / den).sqrt() < 1e-6,
            "{name}: reconstruction error {}",
            (num / den).sqrt()
        );
        // Background = the mode with lambda = 1 (omega = 0).
        let bg = f.eigenvalues[f.background];
        assert!(
            (bg - c64::new(1.0, 0.0)).norm() < 1e-8,
            "{name}: background {bg}"
        );
        assert!(
            f.omegas
                .iter()
                .all(|w| w.re.is_finite() && w.im.is_finite())
        );
    }
}

#[test]
fn continuous_time_eigenvalues_use_dt() {
    let (d, _) = system(120, 30);
    let f = fit(
        d.as_ref(),
        &DmdOptions {
            rank: Rank::Fixed(8),
            dt: 0.5,
            ..Default::default()
        },
    )
    .unwrap();
    for (l, w) in f.eigenvalues.iter().zip(&f.omegas) {
        assert!(((w * 0.5).exp() - l).norm() < 1e-10);
    }
}

#[test]
// Parallel vectors compared element by element: an index reads clearest.
#[allow(clippy::needless_range_loop)]
fn rank_zero_and_constant_data() {
    let zeros = Mat::<f64>::zeros(50, 10);
    for method in [Method::Gram, Method::Svd] {
        let e = fit(
            zeros.as_ref(),
            &DmdOptions {
                method,
                ..Default::default()
            },
        )
        .unwrap_err();
        assert!(e.to_string().contains("rank 0"), "{e}");
    }
    // Constant frames: rank 1, lambda = 1, background = the frame, foreground 0; no NaN.
    let c = Mat::<f64>::from_fn(50, 10, |i, _| 10.0 + i as f64);
    for method in [Method::Gram, Method::Svd] {
        let f = fit(
            c.as_ref(),
            &DmdOptions {
                method,
                ..Default::default()
            },
        )
        .unwrap();
        assert_eq!(f.rank, 1);
        assert!((f.eigenvalues[0] - c64::new(1.0, 0.0)).norm() < 1e-9);
        let x: Vec<f64> = (0..50).map(|i| 10.0 + i as f64).collect();
        let s = f.separate(&x, 3.0).unwrap();
        for i in 0..50 {
            assert!((s.background[i] - x[i]).abs() < 1e-6, "{method:?}");
            assert!(s.foreground[i].abs() < 1e-6 && s.foreground[i].is_finite());
        }
    }
}

#[test]
// Parallel vectors compared element by element: an index reads clearest.
#[allow(clippy::needless_range_loop)]
fn negative_residual_correction_sums_to_frame() {
    let (d, _) = system(80, 20);
    let f = fit(
        d.as_ref(),
        &DmdOptions {
            rank: Rank::Fixed(3),
            ..Default::default()
        },
    )
    .unwrap();
    let x: Vec<f64> = (0..80).map(|i| d[(i, 5)]).collect();
    let s = f.separate(&x, 5.0).unwrap();
    for i in 0..80 {
        assert!(s.foreground[i] >= 0.0);
        assert!((s.foreground[i] + s.background[i] - x[i]).abs() < 1e-9);
        assert!((s.residual[i] - (x[i] - f.background_frame(5.0)[i])).abs() < 1e-9);
    }
}
