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

/// `int_of_integral_f32` replaces the saturating `q as i32` in `sin_cos_f32` and `exp_f32`:
/// for every f32 |x| ≤ 2²² (every integral f32 in that range is some `rint_f32(x)`), it must
/// give the cast's integer.
#[test]
fn int_of_integral_f32_equals_cast_on_every_rounded_f32_up_to_2_pow_22() {
    use rsem::real::{int_of_integral_f32, rint_f32};
    let limit = (1u32 << 22) as f32;
    let mut checked = 0u64;
    for bits in 0..=u32::MAX {
        let x = f32::from_bits(bits);
        if x.is_nan() || x.abs() > limit {
            continue;
        }
        let q = rint_f32(x);
        let (got, want) = (int_of_integral_f32(q), q as i32);
        assert_eq!(got, want, "x = {x:e}, q = {q:e}");
        checked += 1;
    }
    // Both signs of every f32 up to 2²² (and ±0): 2·(bits(2²²) + 1) patterns.
    assert_eq!(checked, 2 * (limit.to_bits() as u64 + 1));
}

/// The previous `sin_cos_f32`, with the saturating cast: the reference the new one must
/// equal bit for bit where the cart-pole can call it.
fn sin_cos_f32_with_cast(x: f32) -> (f32, f32) {
    const FRAC_2_PI: f32 = std::f32::consts::FRAC_2_PI;
    const DP1: f32 = 1.570_312_5;
    const DP2: f32 = 4.837_513e-4;
    const DP3: f32 = 7.549_79e-8;
    let q = rsem::real::rint_f32(x * FRAC_2_PI);
    let r = ((x - q * DP1) - q * DP2) - q * DP3;
    let z = r * r;
    let s = ((-1.951_529_6e-4 * z + 8.332_161e-3) * z - 1.666_665_5e-1) * z * r + r;
    let c = ((2.443_315_7e-5 * z - 1.388_731_6e-3) * z + 4.166_664_6e-2) * z * z - 0.5 * z + 1.0;
    let qi = q as i32;
    let swap = (qi & 1) != 0;
    let (sv, cv) = if swap { (c, s) } else { (s, c) };
    let sin_sign = if (qi & 2) != 0 { -1.0 } else { 1.0 };
    let cos_sign = if ((qi + 1) & 2) != 0 { -1.0 } else { 1.0 };
    (sv * sin_sign, cv * cos_sign)
}

/// The previous `exp_f32`, with the saturating cast.
fn exp_f32_with_cast(x: f32) -> f32 {
    const LOG2E: f32 = std::f32::consts::LOG2_E;
    const LN2_HI: f32 = 0.693_359_4;
    const LN2_LO: f32 = -2.121_944_4e-4;
    let xc = x.clamp(-87.336_54, 88.722_83);
    let n = rsem::real::rint_f32(xc * LOG2E);
    let r = (xc - n * LN2_HI) - n * LN2_LO;
    let p = (((((1.987_569_1e-4 * r + 1.398_2e-3) * r + 8.333_452e-3) * r + 4.166_579_6e-2) * r
        + 1.666_666_5e-1)
        * r
        + 0.5)
        * r
        * r
        + r
        + 1.0;
    let ni = n as i32;
    let n1 = ni >> 1;
    let n2 = ni - n1;
    let s1 = f32::from_bits(((n1 + 127) as u32) << 23);
    let s2 = f32::from_bits(((n2 + 127) as u32) << 23);
    let y = p * s1 * s2;
    if x > 88.722_83 {
        f32::INFINITY
    } else if x < -87.336_54 {
        0.0
    } else {
        y
    }
}

fn same_bits(a: f32, b: f32) -> bool {
    a.to_bits() == b.to_bits() || (a.is_nan() && b.is_nan())
}

/// `sin_cos_f32` equals the cast version bit for bit: on every f32 with 0.5 ≤ |x| ≤ 8 (below
/// 0.5, q = 0 on both; the range crosses the quadrant boundaries ±π/4, ±3π/4, ±5π/4, ±7π/4),
/// and on every 61st bit pattern up to |x| = 2²²·π/2 (where the bit trick is exact), plus
/// ±0, the quadrant boundaries' neighbours and the cart-pole's range.
#[test]
fn sin_cos_f32_equals_the_cast_version_bit_for_bit() {
    let check = |x: f32| {
        let (s, c) = rsem::real::sin_cos_f32(x);
        let (s0, c0) = sin_cos_f32_with_cast(x);
        assert!(
            same_bits(s, s0) && same_bits(c, c0),
            "x = {x:e}: ({s:e}, {c:e}) vs ({s0:e}, {c0:e})"
        );
    };
    let (lo, hi) = (0.5f32.to_bits(), 8.0f32.to_bits());
    for bits in lo..=hi {
        check(f32::from_bits(bits));
        check(-f32::from_bits(bits));
    }
    let top = (4_194_304.0f32 * std::f32::consts::FRAC_PI_2).to_bits();
    for bits in (0..=top).step_by(61) {
        check(f32::from_bits(bits));
        check(-f32::from_bits(bits));
    }
    for x in [0.0f32, -0.0, 0.25, -0.25, 0.2095, -0.2095] {
        check(x);
    }
}

/// `exp_f32` equals the cast version bit for bit on every finite f32 in [−100, 100] step by
/// 7 bit patterns, on every f32 in [−1, 1] above 2⁻²⁶ in magnitude, and at the specials
/// (its n is clamped to [−126, 128], inside the bit trick's range, for every input).
#[test]
fn exp_f32_equals_the_cast_version_bit_for_bit() {
    let check = |x: f32| {
        let (y, y0) = (exp_f32(x), exp_f32_with_cast(x));
        assert!(same_bits(y, y0), "x = {x:e}: {y:e} vs {y0:e}");
    };
    for bits in (0..=100.0f32.to_bits()).step_by(7) {
        check(f32::from_bits(bits));
        check(-f32::from_bits(bits));
    }
    for bits in (2.0f32.powi(-26)).to_bits()..=1.0f32.to_bits() {
        check(f32::from_bits(bits));
        check(-f32::from_bits(bits));
    }
    for x in [
        0.0f32,
        -0.0,
        88.722_83,
        88.722_84,
        -87.336_54,
        -87.336_55,
        1e30,
        -1e30,
        f32::INFINITY,
        f32::NEG_INFINITY,
        f32::NAN,
        f32::MAX,
        f32::MIN,
    ] {
        check(x);
    }
}
