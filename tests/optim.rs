//! Optimisers and step-size schedules of `rsem::optim`.
//!
//! Pinned here: Adam follows PyTorch's `torch.optim.Adam(maximize=True)` algorithm for
//! three steps on a tiny parameter vector (including a zero-gradient component), in f64
//! and in f32 lanes, against (i) literals obtained by hand/decimal arithmetic and (ii) a
//! straightforward f64 transcription of PyTorch's documented algorithm; non-default
//! β₁, β₂, ε are honoured; SGD is θ + α·g exactly; the three schedules give the right α_k
//! at k = 0, 1, 10.
//!
//! Why: the paper's update is "Adam with decaying step sizes"; an off-by-one in the bias
//! correction or a misplaced ε would change every trained agent.

use rsem::optim::{
    bias_correction, step_size, AdamParams, BiasCorrections, Optimizer, OptimizerKind, Schedule,
};

const THETA0: [f64; 4] = [0.5, -1.0, 2.0, 0.25];
/// Ascent directions g_1, g_2, g_3 (component 2 is zero at steps 1 and 3).
const GRADS: [[f64; 4]; 3] = [
    [0.1, -0.2, 0.0, 3.0],
    [-0.05, -0.2, 0.01, 1.0],
    [0.2, 0.1, 0.0, -2.0],
];
/// Step sizes of the three steps (as a schedule would hand them over).
const LRS: [f64; 3] = [0.01, 0.005, 0.0025];

/// θ after steps 1, 2, 3 with β₁ = 0.9, β₂ = 0.999, ε = 1e-8, from 40-digit decimal
/// arithmetic of PyTorch's algorithm (rounded here to f64 literals).
///
/// Step 1 by hand: m₁ = 0.1·g₁, v₁ = 0.001·g₁², so m̂₁ = g₁, v̂₁ = g₁² and
/// θ₁ = θ₀ + α₁·g₁/(|g₁| + ε):
///   0.5  + 0.01 · 0.1/(0.1 + 1e-8)  = 0.5 + 0.01 · 0.999999900000009999… = 0.5099999990000001
///   −1.0 − 0.01 · 0.2/(0.2 + 1e-8)  = −1 − 0.01 · 0.999999950000002499… = −1.0099999995000000250
///   2.0  + 0.01 · 0/(0 + 1e-8)      = 2.0 (zero gradient: m = v = 0, no move)
///   0.25 + 0.01 · 3/(3 + 1e-8)      = 0.25 + 0.01 · 0.999999996666666677… = 0.2599999999666666668
/// Step 2: m₂ = 0.9·m₁ + 0.1·g₂ = (0.004, −0.038, 0.001, 0.37),
/// v₂ = 0.999·v₁ + 0.001·g₂² = (1.249e-5, 7.996e-5, 1e-7, 9.991e-3),
/// bias corrections 1 − 0.9² = 0.19 and 1 − 0.999² = 0.001999, e.g. component 0:
/// 0.5099999990000001 + 0.005 · (0.004/0.19)/(√(1.249e-5/0.001999) + 1e-8)
/// = 0.5099999990000001 + 0.005 · 0.0210526…/0.0790452… = 0.51133168402983051…
const EXPECTED: [[f64; 4]; 3] = [
    [0.5099999990000001, -1.0099999995, 2.0, 0.2599999999666667],
    [
        0.5113316840298305,
        -1.01499999925,
        2.003720678857316,
        0.2643553197008069,
    ],
    [
        0.5129769629061307,
        -1.0162891326900227,
        2.005158726169939,
        0.26492338275314686,
    ],
];

/// PyTorch's documented Adam (torch.optim.Adam, maximize=True, no weight decay, no
/// amsgrad), transcribed directly in f64:
///   g ← −g (maximize; then the descent below); m ← β₁m + (1−β₁)g; v ← β₂v + (1−β₂)g²;
///   m̂ ← m/(1−β₁ᵗ); v̂ ← v/(1−β₂ᵗ); θ ← θ − α·m̂/(√v̂ + ε).
fn reference_adam(
    adam: AdamParams,
    theta0: &[f64],
    grads: &[[f64; 4]],
    lrs: &[f64],
) -> Vec<Vec<f64>> {
    let mut theta = theta0.to_vec();
    let mut m = vec![0.0; theta.len()];
    let mut v = vec![0.0; theta.len()];
    let mut out = Vec::new();
    for (t, (g, lr)) in grads.iter().zip(lrs).enumerate() {
        let t = (t + 1) as i32;
        for i in 0..theta.len() {
            let gi = -g[i];
            m[i] = adam.beta1 * m[i] + (1.0 - adam.beta1) * gi;
            v[i] = adam.beta2 * v[i] + (1.0 - adam.beta2) * gi * gi;
            let m_hat = m[i] / (1.0 - adam.beta1.powi(t));
            let v_hat = v[i] / (1.0 - adam.beta2.powi(t));
            theta[i] -= lr * m_hat / (v_hat.sqrt() + adam.eps);
        }
        out.push(theta.clone());
    }
    out
}

fn run_adam_f64(adam: AdamParams) -> Vec<Vec<f64>> {
    let mut params: Vec<[f64; 1]> = THETA0.iter().map(|&v| [v]).collect();
    let mut opt = Optimizer::<f64, 1>::new(OptimizerKind::Adam, adam, 4);
    let mut out = Vec::new();
    for (k, (g, lr)) in GRADS.iter().zip(LRS).enumerate() {
        assert_eq!(opt.steps_taken(), k as u64);
        let g: Vec<[f64; 1]> = g.iter().map(|&v| [v]).collect();
        opt.ascend(&mut params, &g, lr);
        out.push(params.iter().map(|p| p[0]).collect());
    }
    assert_eq!(opt.steps_taken(), 3);
    out
}

#[test]
fn adam_f64_matches_pytorch_literals_and_formula() {
    let got = run_adam_f64(AdamParams::default());
    let formula = reference_adam(AdamParams::default(), &THETA0, &GRADS, &LRS);
    for k in 0..3 {
        for i in 0..4 {
            // A few ulps of |θ| ≤ 2.
            assert!(
                (got[k][i] - EXPECTED[k][i]).abs() <= 2e-15,
                "step {} param {i}: {} vs literal {}",
                k + 1,
                got[k][i],
                EXPECTED[k][i]
            );
            assert!(
                (got[k][i] - formula[k][i]).abs() <= 2e-15,
                "step {} param {i}: {} vs formula {}",
                k + 1,
                got[k][i],
                formula[k][i]
            );
        }
    }
    // The literal check is not vacuous: the moves are O(1e-2), not O(1e-15).
    assert!((EXPECTED[2][0] - THETA0[0]).abs() > 1e-3);
    // Zero gradient at step 1: that component did not move at all.
    assert_eq!(got[0][2], 2.0);
}

#[test]
fn adam_honours_nondefault_hyperparameters() {
    let adam = AdamParams {
        beta1: 0.5,
        beta2: 0.75,
        eps: 1e-3,
    };
    let got = run_adam_f64(adam);
    let formula = reference_adam(adam, &THETA0, &GRADS, &LRS);
    let default = reference_adam(AdamParams::default(), &THETA0, &GRADS, &LRS);
    for k in 0..3 {
        for i in 0..4 {
            assert!(
                (got[k][i] - formula[k][i]).abs() <= 2e-15,
                "step {} param {i}",
                k + 1
            );
        }
    }
    // And they matter: the trajectory differs from the default one.
    assert!((got[2][0] - default[2][0]).abs() > 1e-4);
}

/// f32 lanes: lane 0 runs the vector above, lane 1 its mirror image (θ₀ → −θ₀, g → −g,
/// which Adam maps to exactly −θ), lane 2 the same as lane 0 (lanes are independent).
#[test]
fn adam_f32_lanes_match_pytorch_values() {
    const L: usize = 3;
    let mut params: Vec<[f32; L]> = THETA0
        .iter()
        .map(|&v| [v as f32, -v as f32, v as f32])
        .collect();
    let mut opt = Optimizer::<f32, L>::new(OptimizerKind::Adam, AdamParams::default(), 4);
    for (k, (g, lr)) in GRADS.iter().zip(LRS).enumerate() {
        let g: Vec<[f32; L]> = g.iter().map(|&v| [v as f32, -v as f32, v as f32]).collect();
        opt.ascend(&mut params, &g, lr);
        for i in 0..4 {
            let want = EXPECTED[k][i];
            let got = params[i][0] as f64;
            // f32 rounding of θ (ulp(2) = 2.4e-7) accumulated over 3 steps; the moves
            // themselves are ≥ 1e-3 per step, so this still pins the update to < 0.1%.
            assert!(
                (got - want).abs() <= 1e-6,
                "step {} param {i}: f32 {got} vs {want}",
                k + 1
            );
            assert_eq!(
                params[i][1],
                -params[i][0],
                "mirror lane, step {} param {i}",
                k + 1
            );
            assert_eq!(
                params[i][2].to_bits(),
                params[i][0].to_bits(),
                "lane independence"
            );
        }
    }
}

#[test]
fn sgd_is_theta_plus_lr_times_g_exactly() {
    // f64
    let mut p64: Vec<[f64; 2]> = THETA0.iter().map(|&v| [v, 10.0 * v]).collect();
    let mut want64 = p64.clone();
    let mut opt = Optimizer::<f64, 2>::new(OptimizerKind::Sgd, AdamParams::default(), 4);
    // f32
    let mut p32: Vec<[f32; 2]> = THETA0
        .iter()
        .map(|&v| [v as f32, -3.0 * v as f32])
        .collect();
    let mut want32 = p32.clone();
    let mut opt32 = Optimizer::<f32, 2>::new(OptimizerKind::Sgd, AdamParams::default(), 4);
    for (g, lr) in GRADS.iter().zip(LRS) {
        let g64: Vec<[f64; 2]> = g.iter().map(|&v| [v, -v]).collect();
        opt.ascend(&mut p64, &g64, lr);
        let g32: Vec<[f32; 2]> = g.iter().map(|&v| [v as f32, 2.0 * v as f32]).collect();
        opt32.ascend(&mut p32, &g32, lr);
        for i in 0..4 {
            for l in 0..2 {
                want64[i][l] += lr * g64[i][l];
                want32[i][l] += (lr as f32) * g32[i][l];
                assert_eq!(p64[i][l].to_bits(), want64[i][l].to_bits());
                assert_eq!(p32[i][l].to_bits(), want32[i][l].to_bits());
            }
        }
    }
    assert_eq!(opt.steps_taken(), 3);
    // One literal: θ₀[0] + 0.01·0.1 + 0.005·(−0.05) + 0.0025·0.2 = 0.50125.
    assert!((p64[0][0] - 0.50125).abs() <= 1e-15);
}

#[test]
fn schedules_at_k_0_1_10() {
    let lr = 0.01;
    for k in [0u64, 1, 10] {
        assert_eq!(step_size(lr, Schedule::Constant, 0.123, k), 0.01);
    }
    // Exponential: α·decayᵏ with decay = 0.5 (exact in binary).
    assert_eq!(step_size(lr, Schedule::Exponential, 0.5, 0), 0.01);
    assert_eq!(step_size(lr, Schedule::Exponential, 0.5, 1), 0.005);
    assert_eq!(step_size(lr, Schedule::Exponential, 0.5, 10), 0.01 / 1024.0);
    assert!((step_size(lr, Schedule::Exponential, 0.5, 10) - 9.765625e-6).abs() <= 1e-20);
    // Exponential with decay = 0.99: 0.01, 0.0099, 0.01·0.99¹⁰ = 0.009043820750088043…
    assert!((step_size(lr, Schedule::Exponential, 0.99, 1) - 0.0099).abs() <= 1e-17);
    assert!((step_size(lr, Schedule::Exponential, 0.99, 10) - 0.009043820750088043).abs() <= 1e-17);
    // Inverse: α/(1 + a·k) with a = 0.001: 0.01, 0.01/1.001 = 0.00999000999000999…,
    // 0.01/1.01 = 0.00990099009900990…
    assert_eq!(step_size(lr, Schedule::Inverse, 0.001, 0), 0.01);
    assert!((step_size(lr, Schedule::Inverse, 0.001, 1) - 0.00999000999000999).abs() <= 1e-17);
    assert!((step_size(lr, Schedule::Inverse, 0.001, 10) - 0.009900990099009901).abs() <= 1e-17);
    // The paper's default (a = 0.001) halves α over 1000 updates.
    assert!((step_size(lr, Schedule::Inverse, 0.001, 1000) - 0.005).abs() <= 1e-17);
}

/// The trainer's table of Adam bias corrections gives the bits of computing them, at every
/// t it stores, in any order of asking, and beyond what it stores; and stepping with them
/// (`ascend_corrected`) is `ascend_at`.
#[test]
fn bias_correction_table_equals_computing_them() {
    for adam in [
        AdamParams::default(),
        AdamParams {
            beta1: 0.5,
            beta2: 0.75,
            eps: 0.0,
        },
    ] {
        let mut table = BiasCorrections::new(adam);
        let ts: Vec<u64> = (0..3000)
            .chain([7, 1, 2999, 1 << 20, (1 << 20) + 1, u32::MAX as u64])
            .collect();
        for &t in &ts {
            let (a, b) = table.at(t);
            let (c, d) = bias_correction(adam, t);
            assert_eq!(
                (a.to_bits(), b.to_bits()),
                (c.to_bits(), d.to_bits()),
                "t = {t}"
            );
        }
        assert_eq!(bias_correction(adam, 3).0, 1.0 - adam.beta1.powi(3));
        let (mut p1, mut p2) = (vec![[0.5f32; 1], [-1.0]], vec![[0.5f32; 1], [-1.0]]);
        let mut o1 = Optimizer::<f32, 1>::new(OptimizerKind::Adam, adam, 2);
        let mut o2 = o1.clone();
        for t in 1..=50u64 {
            let g = [[0.1f32 * t as f32], [-0.3]];
            o1.ascend_at(&mut p1, &g, 0.01, t);
            o2.ascend_corrected(&mut p2, &g, 0.01, table.at(t));
        }
        assert_eq!(p1, p2);
        assert_ne!(p1, vec![[0.5f32; 1], [-1.0]], "the steps moved θ");
    }
}
