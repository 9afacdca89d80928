//! Error bounds of the branch-free f32 transcendental functions in `rsem::real`.
//!
//! The SoA cart-pole and the policy's sigmoid run on `sin_cos_f32` and `exp_f32`, not on
//! libm, so their accuracy is part of the model: these tests pin the documented bounds
//! against f64 libm on dense grids (sin/cos: absolute error ≤ 2e-7 on [−π, π] and ≤ 1e-6
//! on [−100, 100]; exp: relative error ≤ 3e-7 on [−87, 88], exact saturation outside), and
//! that `softplus`/`sigmoid` stay finite with the right limits for |x| up to 1e4, in both
//! lane types. A proptest checks sin² + cos² ≈ 1 over a wide range.

use proptest::prelude::*;
use rsem::real::{exp_f32, sin_cos_f32, Real};

/// `n + 1` evenly spaced f32 points on [lo, hi] (computed in f64, then rounded).
fn grid(lo: f64, hi: f64, n: usize) -> impl Iterator<Item = f32> {
    (0..=n).map(move |i| (lo + (hi - lo) * i as f64 / n as f64) as f32)
}

/// Max absolute error of sin and cos over the points, against f64 libm evaluated at the
/// same (f32) input.
fn max_sin_cos_err(xs: impl Iterator<Item = f32>) -> (f64, f32, f64, f32) {
    let (mut es, mut xs_at, mut ec, mut xc_at) = (0.0f64, 0.0f32, 0.0f64, 0.0f32);
    for x in xs {
        let (s, c) = sin_cos_f32(x);
        let xd = x as f64;
        let e1 = (s as f64 - xd.sin()).abs();
        let e2 = (c as f64 - xd.cos()).abs();
        assert!(e1.is_finite() && e2.is_finite(), "non-finite at x = {x}");
        if e1 > es {
            es = e1;
            xs_at = x;
        }
        if e2 > ec {
            ec = e2;
            xc_at = x;
        }
    }
    (es, xs_at, ec, xc_at)
}

#[test]
fn sin_cos_abs_error_on_pi_range() {
    let pi = std::f64::consts::PI;
    let (es, xs, ec, xc) = max_sin_cos_err(grid(-pi, pi, 2_000_000));
    eprintln!("[-pi, pi]: max |sin err| = {es:.3e} at {xs}, max |cos err| = {ec:.3e} at {xc}");
    assert!(es <= 2e-7, "sin abs error {es:e} at x = {xs}");
    assert!(ec <= 2e-7, "cos abs error {ec:e} at x = {xc}");
    // Exact special points.
    assert_eq!(sin_cos_f32(0.0), (0.0, 1.0));
}

#[test]
fn sin_cos_abs_error_on_wide_range() {
    let (es, xs, ec, xc) = max_sin_cos_err(grid(-100.0, 100.0, 4_000_000));
    eprintln!("[-100, 100]: max |sin err| = {es:.3e} at {xs}, max |cos err| = {ec:.3e} at {xc}");
    assert!(es <= 1e-6, "sin abs error {es:e} at x = {xs}");
    assert!(ec <= 1e-6, "cos abs error {ec:e} at x = {xc}");
}

#[test]
fn sin_cos_trait_methods_agree_with_free_function() {
    for x in grid(-10.0, 10.0, 10_000) {
        let (s, c) = sin_cos_f32(x);
        assert_eq!(Real::sin(x).to_bits(), s.to_bits());
        assert_eq!(Real::cos(x).to_bits(), c.to_bits());
    }
}

#[test]
fn exp_relative_error_on_normal_range() {
    let mut worst = (0.0f64, 0.0f32);
    for x in grid(-87.0, 88.0, 4_000_000) {
        let y = exp_f32(x);
        let r = (x as f64).exp();
        assert!(y.is_finite() && y > 0.0, "exp_f32({x}) = {y}");
        let e = ((y as f64 - r) / r).abs();
        if e > worst.0 {
            worst = (e, x);
        }
    }
    eprintln!(
        "[-87, 88]: max rel exp err = {:.3e} at {}",
        worst.0, worst.1
    );
    assert!(
        worst.0 <= 3e-7,
        "exp rel error {:e} at x = {}",
        worst.0,
        worst.1
    );
    assert_eq!(exp_f32(0.0), 1.0);
    assert_eq!(Real::exp(1.5f32).to_bits(), exp_f32(1.5).to_bits());
}

#[test]
fn exp_saturates_without_nan() {
    assert_eq!(exp_f32(-200.0), 0.0);
    assert_eq!(exp_f32(-1e30), 0.0);
    assert_eq!(exp_f32(f32::NEG_INFINITY), 0.0);
    assert_eq!(exp_f32(100.0), f32::INFINITY);
    assert_eq!(exp_f32(1e30), f32::INFINITY);
    assert_eq!(exp_f32(f32::INFINITY), f32::INFINITY);
    // Every finite input gives a non-NaN, non-negative result, monotone in x.
    let mut prev = 0.0f32;
    for x in grid(-300.0, 300.0, 600_000) {
        let y = exp_f32(x);
        assert!(!y.is_nan() && y >= 0.0, "exp_f32({x}) = {y}");
        assert!(
            y >= prev * (1.0 - 1e-6),
            "exp_f32 not monotone at {x}: {prev} then {y}"
        );
        prev = y;
    }
}

/// softplus(x) = ln(1 + e^x): finite, ≥ max(x, 0), ≤ max(x, 0) + ln 2, and the exact
/// limits at ±1e4; compared with an f64 reference where that is meaningful.
#[test]
fn softplus_stable_for_huge_arguments() {
    fn reference(x: f64) -> f64 {
        x.max(0.0) + (-x.abs()).exp().ln_1p()
    }
    for i in -20_000..=20_000 {
        let x = i as f64 * 0.5; // [-1e4, 1e4]
        let s64 = Real::softplus(x);
        let s32 = Real::softplus(x as f32);
        for (s, tol) in [(s64, 1e-15), (s32 as f64, 3e-7)] {
            assert!(s.is_finite(), "softplus({x}) = {s}");
            assert!(
                s >= x.max(0.0) * (1.0 - tol),
                "softplus({x}) = {s} < max(x, 0)"
            );
            assert!(
                s <= x.max(0.0) + std::f64::consts::LN_2 + tol,
                "softplus({x}) = {s}"
            );
            let r = reference(x);
            assert!(
                (s - r).abs() <= tol * r.max(1e-30) + 1e-300,
                "softplus({x}) = {s}, ref {r}"
            );
        }
    }
    assert_eq!(Real::softplus(1e4f64), 1e4);
    assert_eq!(Real::softplus(1e4f32), 1e4);
    assert_eq!(Real::softplus(-1e4f64), 0.0);
    assert_eq!(Real::softplus(-1e4f32), 0.0);
    assert_eq!(Real::softplus(0.0f64), std::f64::consts::LN_2);
    assert!((Real::softplus(0.0f32) - std::f32::consts::LN_2).abs() <= 1e-7);
}

#[test]
fn sigmoid_stable_for_huge_arguments() {
    for i in -20_000..=20_000 {
        let x = i as f64 * 0.5;
        let r = 1.0 / (1.0 + (-x).exp());
        let s64 = Real::sigmoid(x);
        let s32 = Real::sigmoid(x as f32) as f64;
        for (s, tol) in [(s64, 1e-15), (s32, 3e-7)] {
            assert!(
                s.is_finite() && (0.0..=1.0).contains(&s),
                "sigmoid({x}) = {s}"
            );
            assert!((s - r).abs() <= tol, "sigmoid({x}) = {s}, ref {r}");
        }
    }
    assert_eq!(Real::sigmoid(1e4f64), 1.0);
    assert_eq!(Real::sigmoid(1e4f32), 1.0);
    assert_eq!(Real::sigmoid(-1e4f64), 0.0);
    assert_eq!(Real::sigmoid(-1e4f32), 0.0);
    assert_eq!(Real::sigmoid(0.0f64), 0.5);
    assert_eq!(Real::sigmoid(0.0f32), 0.5);
    // Symmetry σ(−x) = 1 − σ(x) up to f32 rounding of the subtraction …
    for x in [0.1f32, 1.0, 3.0, 17.0, 80.0, 1e4] {
        assert!(
            (Real::sigmoid(-x) - (1.0 - Real::sigmoid(x))).abs() <= 6e-8,
            "x = {x}"
        );
    }
    // … but small probabilities keep their *relative* precision (σ(−x) is computed as
    // e^{−x}/(1+e^{−x}), never as 1 − σ(x), which would round σ(−20) to 0 in f32).
    for x in [10.0f32, 20.0, 40.0, 80.0] {
        let exact = 1.0 / (1.0 + (x as f64).exp());
        let got = Real::sigmoid(-x) as f64;
        assert!(
            ((got - exact) / exact).abs() <= 1e-6,
            "sigmoid(-{x}) = {got}, exact {exact}"
        );
    }
}

proptest! {
    #[test]
    fn sin_sq_plus_cos_sq_is_one(x in -1.0e4f32..1.0e4f32) {
        let (s, c) = sin_cos_f32(x);
        let one = (s as f64) * (s as f64) + (c as f64) * (c as f64);
        prop_assert!((one - 1.0).abs() <= 1e-6, "x = {x}: sin^2 + cos^2 = {one}");
    }

    #[test]
    fn sin_cos_close_to_libm_in_policy_range(x in -1.0e3f32..1.0e3f32) {
        let (s, c) = sin_cos_f32(x);
        prop_assert!((s as f64 - (x as f64).sin()).abs() <= 2e-6);
        prop_assert!((c as f64 - (x as f64).cos()).abs() <= 2e-6);
    }
}

/// `rint_f32` is the vectorisable stand-in for `f32::round_ties_even` inside the lane
/// kernels: it must be the same function, bit for bit, on every f32 (all 2³² patterns;
/// NaNs only need to stay NaN).
#[test]
fn rint_f32_equals_round_ties_even_on_every_f32() {
    let mut bad = 0u64;
    for bits in 0..=u32::MAX {
        let x = f32::from_bits(bits);
        let (got, want) = (rsem::real::rint_f32(x), x.round_ties_even());
        let same = if want.is_nan() {
            got.is_nan()
        } else {
            got.to_bits() == want.to_bits()
        };
        if !same {
            bad += 1;
            assert!(bad < 10, "rint_f32({x:e}) = {got:e}, want {want:e}");
        }
    }
    assert_eq!(bad, 0);
}
