//! The policy π_θ(a|s): an MLP obs(4) → H ReLU → 2 logits → softmax.
//!
//! Parameters of L agents are stored *lane-minor*: one flat `Vec<[T; L]>` where entry `i`
//! holds parameter `i` of every lane's agent. All kernels loop over lanes innermost, so
//! one pass evaluates L independent agents in SIMD, and each lane's arithmetic is the same
//! sequence of IEEE operations whatever else shares the pack.
//!
//! Flat layout for hidden width H (P = 7H + 2 parameters):
//! `w1[j][i]` at `4j + i` (j < H, i < 4), `b1[j]` at `4H + j`, `w2[a][j]` at `5H + aH + j`
//! (a ∈ {0, 1}), `b2[a]` at `7H + a`.
//!
//! With two actions only the logit difference d = z₁ − z₀ matters: π(1|s) = σ(d),
//! log π(1|s) = −softplus(−d), log π(0|s) = −softplus(d), and ∂ log π(a|s)/∂d = a − σ(d).
//! These are the stable forms (no exp of a large positive number anywhere).

use crate::real::Real;
use crate::rng::{uniform_f64, LaneStreams, Stream};

/// Parameter count for hidden width `h`.
pub const fn n_params(h: usize) -> usize {
    7 * h + 2
}

/// Offsets of each block in the flat parameter vector.
#[derive(Clone, Copy, Debug)]
pub struct Layout {
    pub hidden: usize,
}

impl Layout {
    pub fn new(hidden: usize) -> Self {
        Layout { hidden }
    }
    pub fn n_params(&self) -> usize {
        n_params(self.hidden)
    }
    #[inline(always)]
    pub fn w1(&self, j: usize, i: usize) -> usize {
        4 * j + i
    }
    #[inline(always)]
    pub fn b1(&self, j: usize) -> usize {
        4 * self.hidden + j
    }
    #[inline(always)]
    pub fn w2(&self, a: usize, j: usize) -> usize {
        5 * self.hidden + a * self.hidden + j
    }
    #[inline(always)]
    pub fn b2(&self, a: usize) -> usize {
        7 * self.hidden + a
    }
}

/// One agent's initial parameters, like PyTorch's `nn.Linear` default: weights and biases
/// from U(−1/√fan_in, 1/√fan_in) (fan_in 4 for the first layer, H for the second).
pub fn init_params(hidden: usize, rng: &mut Stream) -> Vec<f64> {
    let lay = Layout::new(hidden);
    let mut p = vec![0.0; lay.n_params()];
    let k1 = 1.0 / (4.0f64).sqrt();
    let k2 = 1.0 / (hidden as f64).sqrt();
    // PyTorch draws the weight matrix, then the bias, layer by layer; we keep that order.
    for j in 0..hidden {
        for i in 0..4 {
            p[lay.w1(j, i)] = uniform_f64(rng, -k1, k1);
        }
    }
    for j in 0..hidden {
        p[lay.b1(j)] = uniform_f64(rng, -k1, k1);
    }
    for a in 0..2 {
        for j in 0..hidden {
            p[lay.w2(a, j)] = uniform_f64(rng, -k2, k2);
        }
    }
    for a in 0..2 {
        p[lay.b2(a)] = uniform_f64(rng, -k2, k2);
    }
    p
}

/// Pack single-agent parameter vectors (one per lane) into lane-minor form.
pub fn pack<T: Real, const L: usize>(agents: &[Vec<f64>; L]) -> Vec<[T; L]> {
    let n = agents[0].len();
    (0..n)
        .map(|i| std::array::from_fn(|l| T::from_f64(agents[l][i])))
        .collect()
}

/// Lane `l`'s parameters as f64.
pub fn unpack_lane<T: Real, const L: usize>(params: &[[T; L]], l: usize) -> Vec<f64> {
    params.iter().map(|p| p[l].to_f64()).collect()
}

/// Forward pass for L lanes: fills the hidden pre-activations `pre` (length H) and returns
/// the logit difference d = z₁ − z₀ per lane.
#[inline(always)]
pub fn forward<T: Real, const L: usize>(
    lay: Layout,
    params: &[[T; L]],
    obs: &[[T; L]; 4],
    pre: &mut [[T; L]],
) -> [T; L] {
    if lay.hidden == 16 {
        return forward_fixed::<T, L, 16>(lay, params, obs, pre);
    }
    let h = lay.hidden;
    let mut z0 = params[lay.b2(0)];
    let mut z1 = params[lay.b2(1)];
    let o = *obs;
    for j in 0..h {
        // One fused lane loop over local copies per hidden unit: nested `for i { for l }`
        // loops over rows of the parameter slice were vectorised along the wrong axis (i,
        // with gathers) or not at all. Per lane the operations and their order are those of
        // the textbook loop: acc = (((b1 + w1₀·o₀) + w1₁·o₁) + w1₂·o₂) + w1₃·o₃.
        let w: [[T; L]; 4] = params[lay.w1(j, 0)..lay.w1(j, 0) + 4]
            .try_into()
            .expect("4 inputs");
        let (b1, w20, w21) = (
            params[lay.b1(j)],
            params[lay.w2(0, j)],
            params[lay.w2(1, j)],
        );
        pre[j] = unit(b1, &w, w20, w21, &o, &mut z0, &mut z1);
    }
    // Explicit lane loops, not `std::array::from_fn`: from_fn is not always inlined, and an
    // outlined helper is compiled at baseline (SSE2) outside the ISA wrappers of
    // `crate::simd` (it was ~25% of the samples when it happened).
    let mut d = [T::ZERO; L];
    for l in 0..L {
        d[l] = z1[l] - z0[l];
    }
    d
}

/// Hidden unit j of [`forward`] for every lane: its pre-activation
/// (((b1 + w1₀·o₀) + w1₁·o₁) + w1₂·o₂) + w1₃·o₃ (returned), and its ReLU's terms added to z₀, z₁.
#[inline(always)]
#[allow(clippy::needless_range_loop)]
fn unit<T: Real, const L: usize>(
    b1: [T; L],
    w: &[[T; L]; 4],
    w20: [T; L],
    w21: [T; L],
    o: &[[T; L]; 4],
    z0: &mut [T; L],
    z1: &mut [T; L],
) -> [T; L] {
    let mut acc = b1;
    for l in 0..L {
        let mut a = acc[l];
        a += w[0][l] * o[0][l];
        a += w[1][l] * o[1][l];
        a += w[2][l] * o[2][l];
        a += w[3][l] * o[3][l];
        acc[l] = a;
        let hj = a.max(T::ZERO);
        z0[l] += w20[l] * hj;
        z1[l] += w21[l] * hj;
    }
    acc
}

/// [`forward`] for a hidden width known at compile time (the paper's 16): the same
/// operations in the same order per lane, with the unit loop unrolled and the parameter
/// offsets constants (the runtime-width loop re-derived and bounds-checked them per unit:
/// about half its instructions).
#[inline(always)]
#[allow(clippy::needless_range_loop)]
fn forward_fixed<T: Real, const L: usize, const H: usize>(
    lay: Layout,
    params: &[[T; L]],
    obs: &[[T; L]; 4],
    pre: &mut [[T; L]],
) -> [T; L] {
    debug_assert_eq!(lay.hidden, H);
    let (params, pre) = (&params[..n_params(H)], &mut pre[..H]);
    let mut z0 = params[7 * H];
    let mut z1 = params[7 * H + 1];
    let o = *obs;
    for j in 0..H {
        let w = [
            params[4 * j],
            params[4 * j + 1],
            params[4 * j + 2],
            params[4 * j + 3],
        ];
        let (b1, w20, w21) = (params[4 * H + j], params[5 * H + j], params[6 * H + j]);
        pre[j] = unit(b1, &w, w20, w21, &o, &mut z0, &mut z1);
    }
    let mut d = [T::ZERO; L];
    for l in 0..L {
        d[l] = z1[l] - z0[l];
    }
    d
}

/// π(1|s) per lane from the logit difference.
#[inline(always)]
pub fn prob_right<T: Real, const L: usize>(d: &[T; L]) -> [T; L] {
    let mut p = [T::ZERO; L];
    for l in 0..L {
        p[l] = d[l].sigmoid();
    }
    p
}

/// The action of every lane: greedy (d > 0, i.e. π(1|s) > ½), or sampled with one uniform
/// per lane from the lane's stream (every lane draws, so a lane's k-th step always uses its
/// stream's k-th number after the reset draws).
#[inline(always)]
#[allow(clippy::needless_range_loop)]
pub(crate) fn choose_actions<T: Real, const L: usize>(
    d: &[T; L],
    rngs: &mut LaneStreams<L>,
    greedy: bool,
) -> [bool; L] {
    // Lane loops written out (not `array::from_fn`, which may be outlined and then compiled
    // at baseline, outside the ISA wrapper).
    let mut right = [false; L];
    if greedy {
        for l in 0..L {
            right[l] = d[l] > T::ZERO;
        }
    } else {
        let p = prob_right(d);
        let bits = rngs.next_u64();
        let mut u = [T::ZERO; L];
        for l in 0..L {
            u[l] = T::unit_from_bits(bits[l]);
        }
        for l in 0..L {
            right[l] = u[l] < p[l];
        }
    }
    right
}

/// log π(a|s) per lane (a = 1 when `right[l]`).
#[inline(always)]
pub fn log_prob<T: Real, const L: usize>(d: &[T; L], right: &[bool; L]) -> [T; L] {
    let mut lp = [T::ZERO; L];
    for l in 0..L {
        let x = if right[l] { -d[l] } else { d[l] };
        lp[l] = -x.softplus();
    }
    lp
}

/// Accumulate `scale[l] · ∇_θ log π(a|s)` into `grad` for every lane, given the forward
/// pass's pre-activations and logit difference at `obs`.
///
/// The scale multiplies ∂log π/∂d first and everything downstream is linear in it; the
/// trainer and the eq. (8) reference test both go through this one function, so their
/// floating-point association is the same.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
pub fn accumulate_grad<T: Real, const L: usize>(
    lay: Layout,
    params: &[[T; L]],
    obs: &[[T; L]; 4],
    pre: &[[T; L]],
    d: &[T; L],
    right: &[bool; L],
    scale: &[T; L],
    grad: &mut [[T; L]],
) {
    let h = lay.hidden;
    // c = scale · ∂ log π(a|s)/∂d;  ∂/∂z₁ = c, ∂/∂z₀ = −c.
    // a − σ(d) is σ(−d) for a = 1 and −σ(d) for a = 0; written so, it keeps full relative
    // precision when the taken action was already likely.
    let mut c = [T::ZERO; L];
    for l in 0..L {
        let g = if right[l] {
            (-d[l]).sigmoid()
        } else {
            -d[l].sigmoid()
        };
        c[l] = scale[l] * g;
    }
    for l in 0..L {
        grad[lay.b2(1)][l] += c[l];
        grad[lay.b2(0)][l] -= c[l];
    }
    let o = *obs;
    for j in 0..h {
        let (w20, w21) = (params[lay.w2(0, j)], params[lay.w2(1, j)]);
        let pj = pre[j];
        // Load the unit's seven gradient rows, update them in one fused lane loop, store
        // them back: nested loops over slice rows were vectorised along the wrong axis (with
        // gathers and scatters) — 60% of the samples. Per lane and per parameter the
        // operations are unchanged: grad += term, in step order.
        let (g21, g20, gb1) = (grad[lay.w2(1, j)], grad[lay.w2(0, j)], grad[lay.b1(j)]);
        let (mut g21, mut g20, mut gb1) = (g21, g20, gb1);
        let mut gw: [[T; L]; 4] = grad[lay.w1(j, 0)..lay.w1(j, 0) + 4]
            .try_into()
            .expect("4 inputs");
        for l in 0..L {
            let on = pj[l] > T::ZERO;
            let hj = if on { pj[l] } else { T::ZERO };
            g21[l] += c[l] * hj;
            g20[l] -= c[l] * hj;
            let g = c[l] * (w21[l] - w20[l]);
            let dh = if on { g } else { T::ZERO };
            gb1[l] += dh;
            gw[0][l] += dh * o[0][l];
            gw[1][l] += dh * o[1][l];
            gw[2][l] += dh * o[2][l];
            gw[3][l] += dh * o[3][l];
        }
        grad[lay.w2(1, j)] = g21;
        grad[lay.w2(0, j)] = g20;
        grad[lay.b1(j)] = gb1;
        grad[lay.w1(j, 0)..lay.w1(j, 0) + 4].copy_from_slice(&gw);
    }
}

/// Single-agent convenience for tests and tools: log π(a|s) and its gradient, in f64.
pub fn log_prob_and_grad(
    hidden: usize,
    params: &[f64],
    s: &[f64; 4],
    right: bool,
) -> (f64, Vec<f64>) {
    let lay = Layout::new(hidden);
    let p: Vec<[f64; 1]> = params.iter().map(|&v| [v]).collect();
    let obs = [[s[0]], [s[1]], [s[2]], [s[3]]];
    let mut pre = vec![[0.0]; hidden];
    let d = forward(lay, &p, &obs, &mut pre);
    let lp = log_prob(&d, &[right])[0];
    let mut g = vec![[0.0]; lay.n_params()];
    accumulate_grad(lay, &p, &obs, &pre, &d, &[right], &[1.0], &mut g);
    (lp, g.into_iter().map(|v| v[0]).collect())
}

crate::simd::isa_dispatch! {
    /// The policy kernels alone over a batch of observations, compiled for `isa`: forward
    /// at every observation and, when `backward`, ∇log π accumulated into `grad` with unit
    /// weights. Returns the sum of the logit differences (so nothing is optimised away).
    /// For throughput benchmarks.
    pub fn kernels_on<const L: usize>(
        hidden: usize,
        params: &[[f32; L]],
        obs: &[[[f32; L]; 4]],
        grad: &mut [[f32; L]],
        backward: bool
    ) -> f32 => kernels_body
}

#[inline(always)]
fn kernels_body<const L: usize>(
    hidden: usize,
    params: &[[f32; L]],
    obs: &[[[f32; L]; 4]],
    grad: &mut [[f32; L]],
    backward: bool,
) -> f32 {
    let lay = Layout::new(hidden);
    let mut pre = [[0.0f32; L]; 64];
    let pre = &mut pre[..hidden.min(64)];
    assert_eq!(pre.len(), hidden, "kernels_on: hidden ≤ 64");
    let mut acc = [0.0f32; L];
    let ones = [1.0f32; L];
    for (t, o) in obs.iter().enumerate() {
        let d = forward(lay, params, o, pre);
        if backward {
            let mut right = [false; L];
            for (l, r) in right.iter_mut().enumerate() {
                *r = (l + t) & 1 == 0;
            }
            accumulate_grad(lay, params, o, pre, &d, &right, &ones, grad);
        }
        for l in 0..L {
            acc[l] += d[l];
        }
    }
    acc.iter().sum()
}
