//! Pure statistics for comparing the tail of return distributions.
//!
//! Everything here works on plain `&[f64]` slices and has no dependency on
//! the rest of the crate.
//!
//! # Conventions
//!
//! * **Empty input** returns `NaN` (for `f64`-valued statistics) or an empty
//!   vector.
//! * **NaN input**: the order statistics ([`sigma_quantile`],
//!   [`moving_quantile`], [`cvar`], [`median`], [`iqm`], [`quantile_linear`])
//!   return `NaN` if any value they look at is `NaN` (NaN propagates, like
//!   numpy's non-`nan*` functions). [`mean`] propagates NaN arithmetically.
//!   [`count_below`] never counts a NaN (NaN is not below anything).
//! * **Invalid parameters** (a risk level `sigma` outside its documented
//!   range, a zero window, a confidence `level` outside `(0, 1)`, paired
//!   slices of different length) are programmer errors and **panic**.
//! * **Floating-point rounding of `σ·n`**: risk levels are decimal numbers
//!   (0.05, 0.29, …) that are not exact in binary, so `σ·n` for an
//!   "integral" case such as `0.29 · 100` evaluates to `28.999999999999996`.
//!   Before `floor`/`ceil`, a product within `1e-9` (relative) of an integer
//!   is snapped to that integer, so the intended integral case is handled.
//!
//! # Bootstrap
//!
//! The bootstrap functions resample the **seed** (agent) as the unit: the
//! input slices hold one value per seed, and each bootstrap replicate draws
//! `n` seed indices uniformly with replacement. The generator is
//! [`Xoshiro256PlusPlus`] seeded with [`SeedableRng::seed_from_u64`], so
//! results are reproducible for a fixed `seed` (and stable across platforms).
//! Indices are drawn with the multiply-shift map `(u64 · n) >> 64`, whose bias
//! (at most `n / 2^64`) is negligible.
//! Intervals are percentile intervals using numpy's default *linear*
//! interpolation between order statistics (see [`quantile_linear`]).

use rand_core::{Rng, SeedableRng};
use rand_xoshiro::Xoshiro256PlusPlus;
use serde::{Deserialize, Serialize};

/// `true` if any element is NaN.
fn has_nan(xs: &[f64]) -> bool {
    xs.iter().any(|x| x.is_nan())
}

/// Snap `p` to the nearest integer if it is within a relative `1e-9` of it.
fn snap(p: f64) -> f64 {
    let r = p.round();
    if (p - r).abs() <= 1e-9 * r.abs().max(1.0) {
        r
    } else {
        p
    }
}

/// Number of order statistics to skip for the σ-quantile: `floor(σ·n)`
/// (with [`snap`]). The σ-quantile is the `(k+1)`-th smallest value.
fn sigma_rank(n: usize, sigma: f64) -> usize {
    assert!(
        (0.0..1.0).contains(&sigma),
        "sigma must lie in [0, 1), got {sigma}"
    );
    let k = snap(sigma * n as f64).floor() as usize;
    k.min(n.saturating_sub(1))
}

/// The `k`-th smallest (0-based) of `buf` (reorders `buf`). No NaN allowed.
fn kth_smallest(buf: &mut [f64], k: usize) -> f64 {
    *buf.select_nth_unstable_by(k, f64::total_cmp).1
}

/// Empirical σ-quantile: `inf{x : P̂(R ≤ x) > σ}`.
///
/// With `n = xs.len()` this is the `k`-th smallest value (1-based) with
/// `k = floor(σ·n) + 1`: `P̂(R ≤ x_(k)) ≥ k/n > σ` needs `k > σn`.
/// Examples: `n = 20, σ = 0.05` → 2nd smallest; `n = 500, σ = 0.05` → 26th
/// smallest; `σ = 0` → the minimum. Ties are harmless (the result is a value).
///
/// Returns `NaN` for empty input or if any value is `NaN`.
///
/// # Panics
/// If `sigma` is not in `[0, 1)` (for `σ ≥ 1` the set is empty and the
/// infimum would be `+∞`).
pub fn sigma_quantile(xs: &[f64], sigma: f64) -> f64 {
    let k = sigma_rank(xs.len(), sigma);
    if xs.is_empty() || has_nan(xs) {
        return f64::NAN;
    }
    let mut buf = xs.to_vec();
    kth_smallest(&mut buf, k)
}

/// σ-quantile ([`sigma_quantile`]) over each window of `window` consecutive
/// values: element `i` of the output is the σ-quantile of
/// `xs[i .. i + window]`. The output has length `n − window + 1` and is empty
/// if `n < window`. A window containing a NaN yields NaN.
///
/// Cost `O(n · window)` (selection in a scratch buffer per window).
///
/// # Panics
/// If `window == 0` or `sigma` is not in `[0, 1)`.
pub fn moving_quantile(xs: &[f64], window: usize, sigma: f64) -> Vec<f64> {
    assert!(window > 0, "window must be positive");
    let k = sigma_rank(window, sigma);
    if xs.len() < window {
        return Vec::new();
    }
    let mut buf = vec![0.0; window];
    xs.windows(window)
        .map(|w| {
            if has_nan(w) {
                return f64::NAN;
            }
            buf.copy_from_slice(w);
            kth_smallest(&mut buf, k)
        })
        .collect()
}

/// Conditional value at risk (lower tail): the mean of the worst
/// `m = max(1, ceil(σ·n))` values (σ·n snapped as in the module docs), i.e.
/// the mean of the `m` smallest values. `σ = 0` gives the minimum, `σ = 1`
/// the mean. This is the "discrete" CVaR convention (no fractional weight
/// on the boundary atom).
///
/// Returns `NaN` for empty input or if any value is `NaN`.
///
/// # Panics
/// If `sigma` is not in `[0, 1]`.
pub fn cvar(xs: &[f64], sigma: f64) -> f64 {
    assert!(
        (0.0..=1.0).contains(&sigma),
        "sigma must lie in [0, 1], got {sigma}"
    );
    let n = xs.len();
    if n == 0 || has_nan(xs) {
        return f64::NAN;
    }
    let m = (snap(sigma * n as f64).ceil() as usize).clamp(1, n);
    let mut buf = xs.to_vec();
    if m < n {
        buf.select_nth_unstable_by(m - 1, f64::total_cmp);
    }
    mean(&buf[..m])
}

/// Arithmetic mean; `NaN` for empty input.
pub fn mean(xs: &[f64]) -> f64 {
    if xs.is_empty() {
        return f64::NAN;
    }
    xs.iter().sum::<f64>() / xs.len() as f64
}

/// Median; the average of the two middle values for even `n`.
/// `NaN` for empty input or if any value is `NaN`.
pub fn median(xs: &[f64]) -> f64 {
    let n = xs.len();
    if n == 0 || has_nan(xs) {
        return f64::NAN;
    }
    let mut buf = xs.to_vec();
    let hi = kth_smallest(&mut buf, n / 2);
    if n % 2 == 1 {
        hi
    } else {
        // After selection, everything left of n/2 is <= hi; its max is the
        // lower middle value.
        let lo = buf[..n / 2]
            .iter()
            .copied()
            .fold(f64::NEG_INFINITY, f64::max);
        0.5 * (lo + hi)
    }
}

/// Interquartile mean (rliable's IQM): `scipy.stats.trim_mean(x, 0.25)`.
///
/// Sort, cut `g = floor(n/4)` values from each end, and average the
/// remaining `n − 2g` values. E.g. IQM of `1..=8` is `mean(3,4,5,6) = 4.5`;
/// for `n < 4` nothing is cut. `NaN` for empty input or if any value is NaN.
pub fn iqm(xs: &[f64]) -> f64 {
    let n = xs.len();
    if n == 0 || has_nan(xs) {
        return f64::NAN;
    }
    let g = n / 4;
    let mut buf = xs.to_vec();
    buf.sort_unstable_by(f64::total_cmp);
    mean(&buf[g..n - g])
}

/// Number of values strictly below `threshold` (NaN values never count).
pub fn count_below(xs: &[f64], threshold: f64) -> usize {
    xs.iter().filter(|&&x| x < threshold).count()
}

/// Fraction of values strictly below `threshold`: `count_below / n`
/// (NaN values count in `n` but never below). `NaN` for empty input.
pub fn fraction_below(xs: &[f64], threshold: f64) -> f64 {
    if xs.is_empty() {
        return f64::NAN;
    }
    count_below(xs, threshold) as f64 / xs.len() as f64
}

/// Certainty equivalent `CE_β = (1/β)·log mean e^{βx}` of a sample (the
/// exponential-utility criterion that risk-sensitive REINFORCE optimises,
/// the paper's eq. 3 with the expectation replaced by the sample mean);
/// the mean for `β = 0` (its limit).
///
/// Computed in log space, so it is finite for any `|β|·x` that f64 holds
/// (no overflow of `e^{βx}` at `β = 1`, `x = 1000`): with `m = max βx_i`,
/// `log mean e^{βx} = m + log1p(mean(expm1(βx_i − m)))`. The `expm1` /
/// `log1p` pair keeps full relative precision as `β → 0`, where
/// `e^{βx_i − m}` are all close to 1 and a plain `ln(mean(exp))` would
/// cancel. Lies in `[min x, max x]` (Jensen); β < 0 weights the low
/// returns (risk-averse, `CE ≤ mean`), β > 0 the high ones.
///
/// `NaN` for empty input, a NaN value or a non-finite β.
pub fn certainty_equivalent(xs: &[f64], beta: f64) -> f64 {
    if xs.is_empty() || has_nan(xs) || !beta.is_finite() {
        return f64::NAN;
    }
    if beta == 0.0 {
        return mean(xs);
    }
    let m = xs
        .iter()
        .map(|&x| beta * x)
        .fold(f64::NEG_INFINITY, f64::max);
    let s = xs.iter().map(|&x| (beta * x - m).exp_m1()).sum::<f64>() / xs.len() as f64;
    let ce = (m + s.ln_1p()) / beta;
    // Rounding can push the result a few ulps outside the sample's range.
    let (lo, hi) = xs
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &x| {
            (a.min(x), b.max(x))
        });
    ce.clamp(lo, hi)
}

/// Unbiased sample variance `Σ(x − x̄)²/(n − 1)` (numpy `var(ddof=1)`),
/// two-pass. `NaN` for fewer than two values or a NaN value.
pub fn variance(xs: &[f64]) -> f64 {
    if xs.len() < 2 {
        return f64::NAN;
    }
    let m = mean(xs);
    xs.iter().map(|&x| (x - m) * (x - m)).sum::<f64>() / (xs.len() - 1) as f64
}

/// Holm's step-down adjustment of p-values (family-wise error control):
/// with the `m` finite p-values sorted, `p̃_(i) = max_{j ≤ i} min(1, (m −
/// j + 1)·p_(j))` (1-based `i`, `j`). Returned in input order; NaN entries
/// stay NaN and do not count towards `m`.
pub fn holm(p: &[f64]) -> Vec<f64> {
    let mut idx: Vec<usize> = (0..p.len()).filter(|&i| !p[i].is_nan()).collect();
    idx.sort_by(|&a, &b| p[a].total_cmp(&p[b]).then(a.cmp(&b)));
    let m = idx.len();
    let mut out = vec![f64::NAN; p.len()];
    let mut running = 0.0f64;
    for (j, &i) in idx.iter().enumerate() {
        running = running.max(((m - j) as f64 * p[i]).min(1.0));
        out[i] = running;
    }
    out
}

/// Two-sided bootstrap p-value of "the mean is 0" from a bootstrap
/// distribution of the mean: `2·(1 + k)/(B + 1)`, capped at 1, where `B` is the
/// number of replicates and `k = min(#{Δ* ≤ 0}, #{Δ* ≥ 0})`. The `+1`s
/// (Davison & Hinkley 1997, eq. 4.11) count the observed sample among the
/// replicates, so the p-value is never 0: with `B` replicates nothing smaller
/// than `2/(B + 1)` can be resolved, and a bare `k/B` of 0 would overstate the
/// evidence (especially with few seeds). NaN for an empty distribution or one
/// with a NaN.
pub fn bootstrap_p_value(dist: &[f64]) -> f64 {
    if dist.is_empty() || has_nan(dist) {
        return f64::NAN;
    }
    let le = dist.iter().filter(|&&d| d <= 0.0).count();
    let ge = dist.iter().filter(|&&d| d >= 0.0).count();
    let k = le.min(ge) as f64;
    (2.0 * (1.0 + k) / (dist.len() as f64 + 1.0)).min(1.0)
}

/// Quantile with numpy's default (`method="linear"`) interpolation:
/// with sorted values `x_0 ≤ … ≤ x_{n−1}` and `h = (n−1)·q`, returns
/// `x_⌊h⌋ + (h − ⌊h⌋)(x_{⌊h⌋+1} − x_⌊h⌋)`. Used for bootstrap percentiles
/// and for across-seed bands.
///
/// `NaN` for empty input or if any value is NaN.
///
/// # Panics
/// If `q` is not in `[0, 1]`.
pub fn quantile_linear(xs: &[f64], q: f64) -> f64 {
    assert!((0.0..=1.0).contains(&q), "q must lie in [0, 1], got {q}");
    if xs.is_empty() || has_nan(xs) {
        return f64::NAN;
    }
    let mut buf = xs.to_vec();
    buf.sort_unstable_by(f64::total_cmp);
    quantile_sorted(&buf, q)
}

/// [`quantile_linear`] on already sorted, NaN-free, non-empty data.
fn quantile_sorted(sorted: &[f64], q: f64) -> f64 {
    let n = sorted.len();
    let h = (n - 1) as f64 * q;
    let lo = (h.floor() as usize).min(n - 1);
    let hi = (lo + 1).min(n - 1);
    let frac = h - lo as f64;
    let (a, b) = (sorted[lo], sorted[hi]);
    if frac == 0.0 || a == b {
        a
    } else {
        a + frac * (b - a)
    }
}

/// Empirical CDF as step points: for each distinct value `x` (ascending),
/// `(x, P̂(R ≤ x))`. NaN values are dropped (and not counted in `n`).
pub fn ecdf(xs: &[f64]) -> Vec<(f64, f64)> {
    let mut buf: Vec<f64> = xs.iter().copied().filter(|x| !x.is_nan()).collect();
    buf.sort_unstable_by(f64::total_cmp);
    let n = buf.len() as f64;
    let mut out: Vec<(f64, f64)> = Vec::new();
    for (i, &x) in buf.iter().enumerate() {
        let f = (i + 1) as f64 / n;
        match out.last_mut() {
            Some(last) if last.0 == x => last.1 = f,
            _ => out.push((x, f)),
        }
    }
    out
}

/// A point estimate with a confidence interval `[lo, hi]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Ci {
    pub point: f64,
    pub lo: f64,
    pub hi: f64,
}

impl Ci {
    /// An all-NaN interval (used for empty input).
    pub const NAN: Ci = Ci {
        point: f64::NAN,
        lo: f64::NAN,
        hi: f64::NAN,
    };

    /// `hi − lo`.
    pub fn width(&self) -> f64 {
        self.hi - self.lo
    }

    /// `lo ≤ x ≤ hi` (false if anything is NaN).
    pub fn contains(&self, x: f64) -> bool {
        self.lo <= x && x <= self.hi
    }
}

/// The deterministic generator used by all bootstrap functions.
pub fn bootstrap_rng(seed: u64) -> Xoshiro256PlusPlus {
    Xoshiro256PlusPlus::seed_from_u64(seed)
}

/// Uniform index in `0..n` (multiply-shift; `n > 0`): every resample of the report draws
/// its indices with this.
pub fn uniform_index(rng: &mut impl Rng, n: usize) -> usize {
    ((rng.next_u64() as u128 * n as u128) >> 64) as usize
}

/// The bootstrap distribution: `reps` values of `stat` on resamples (with
/// replacement, same size) of `per_seed`, in generation order. Empty if
/// `per_seed` is empty or `reps == 0`.
pub fn bootstrap_distribution(
    per_seed: &[f64],
    stat: impl Fn(&[f64]) -> f64,
    reps: usize,
    seed: u64,
) -> Vec<f64> {
    let n = per_seed.len();
    if n == 0 {
        return Vec::new();
    }
    let mut rng = bootstrap_rng(seed);
    let mut buf = vec![0.0; n];
    (0..reps)
        .map(|_| {
            for slot in buf.iter_mut() {
                *slot = per_seed[uniform_index(&mut rng, n)];
            }
            stat(&buf)
        })
        .collect()
}

/// Percentile bootstrap confidence interval with the seed as resampling unit.
///
/// `per_seed` holds one value per seed (agent); each of `reps` replicates
/// resamples it with replacement and evaluates `stat` (typically [`mean`]).
/// `lo`/`hi` are the `(1−level)/2` and `(1+level)/2` quantiles of the
/// bootstrap distribution with numpy-style linear interpolation
/// ([`quantile_linear`]); `point = stat(per_seed)`.
///
/// Reproducible for a fixed `seed`. Empty `per_seed` gives [`Ci::NAN`];
/// `reps == 0`, or a NaN among the bootstrap values, gives NaN `lo`/`hi`.
///
/// # Panics
/// If `level` is not in `(0, 1)`.
pub fn bootstrap_ci(
    per_seed: &[f64],
    stat: impl Fn(&[f64]) -> f64,
    reps: usize,
    level: f64,
    seed: u64,
) -> Ci {
    assert!(
        level > 0.0 && level < 1.0,
        "level must lie in (0, 1), got {level}"
    );
    if per_seed.is_empty() {
        return Ci::NAN;
    }
    let point = stat(per_seed);
    let mut dist = bootstrap_distribution(per_seed, &stat, reps, seed);
    if dist.is_empty() || has_nan(&dist) {
        return Ci {
            point,
            lo: f64::NAN,
            hi: f64::NAN,
        };
    }
    dist.sort_unstable_by(f64::total_cmp);
    Ci {
        point,
        lo: quantile_sorted(&dist, (1.0 - level) / 2.0),
        hi: quantile_sorted(&dist, (1.0 + level) / 2.0),
    }
}

/// Paired bootstrap CI for `mean(a_i − b_i)`: `a` and `b` are per-seed
/// values for the same seeds; seed indices are resampled (i.e. the
/// differences `d_i = a_i − b_i` are resampled), as in [`bootstrap_ci`].
/// Identical inputs give exactly `Ci { point: 0, lo: 0, hi: 0 }`.
///
/// # Panics
/// If `a.len() != b.len()` or `level` is not in `(0, 1)`.
pub fn paired_diff_ci(a: &[f64], b: &[f64], reps: usize, level: f64, seed: u64) -> Ci {
    assert_eq!(a.len(), b.len(), "paired samples must have equal length");
    let d: Vec<f64> = a.iter().zip(b).map(|(x, y)| x - y).collect();
    bootstrap_ci(&d, mean, reps, level, seed)
}

/// [`paired_diff_ci`] and the two-sided bootstrap p-value
/// ([`bootstrap_p_value`]) of `mean(a − b) = 0`, from the same replicates
/// (same `seed`, so the interval is identical to [`paired_diff_ci`]'s).
///
/// # Panics
/// As [`paired_diff_ci`].
pub fn paired_diff_ci_p(a: &[f64], b: &[f64], reps: usize, level: f64, seed: u64) -> (Ci, f64) {
    let ci = paired_diff_ci(a, b, reps, level, seed);
    let d: Vec<f64> = a.iter().zip(b).map(|(x, y)| x - y).collect();
    (
        ci,
        bootstrap_p_value(&bootstrap_distribution(&d, mean, reps, seed)),
    )
}

/// Per-pair improvement score: 1 if `a > b`, ½ if `a == b`, 0 if `a < b`,
/// NaN if either is NaN.
fn improvement_scores(a: &[f64], b: &[f64]) -> Vec<f64> {
    assert_eq!(a.len(), b.len(), "paired samples must have equal length");
    a.iter()
        .zip(b)
        .map(|(x, y)| match x.partial_cmp(y) {
            Some(std::cmp::Ordering::Greater) => 1.0,
            Some(std::cmp::Ordering::Equal) => 0.5,
            Some(std::cmp::Ordering::Less) => 0.0,
            None => f64::NAN,
        })
        .collect()
}

/// Paired probability of improvement `P(a > b)`: the fraction of pairs
/// `(a_i, b_i)` with `a_i > b_i`, counting ties as ½ (so
/// `prob_improvement(a, b) + prob_improvement(b, a) == 1`).
/// `NaN` for empty input or if any pair contains a NaN.
///
/// # Panics
/// If `a.len() != b.len()`.
pub fn prob_improvement(a: &[f64], b: &[f64]) -> f64 {
    mean(&improvement_scores(a, b))
}

/// [`prob_improvement`] with a paired percentile bootstrap CI (seed indices
/// resampled, as in [`paired_diff_ci`]).
///
/// # Panics
/// If `a.len() != b.len()` or `level` is not in `(0, 1)`.
pub fn prob_improvement_ci(a: &[f64], b: &[f64], reps: usize, level: f64, seed: u64) -> Ci {
    bootstrap_ci(&improvement_scores(a, b), mean, reps, level, seed)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn seq(lo: i32, hi: i32) -> Vec<f64> {
        (lo..=hi).map(f64::from).collect()
    }

    #[test]
    fn sigma_quantile_rank() {
        // n = 20, σ = 0.05 → 2nd smallest (values shuffled).
        let mut xs = seq(1, 20);
        xs.reverse();
        assert_eq!(sigma_quantile(&xs, 0.05), 2.0);
        // n = 500, σ = 0.05 → 26th smallest.
        let xs: Vec<f64> = (0..500).map(|i| ((i * 7919) % 500) as f64).collect();
        assert_eq!(sigma_quantile(&xs, 0.05), 25.0);
        // σ·n not integral: n = 10, σ = 0.05 → floor(0.5)+1 = 1st smallest.
        assert_eq!(sigma_quantile(&seq(1, 10), 0.05), 1.0);
        // n = 10, σ = 0.25 → floor(2.5)+1 = 3rd.
        assert_eq!(sigma_quantile(&seq(1, 10), 0.25), 3.0);
        // σ = 0 → minimum.
        assert_eq!(sigma_quantile(&[3.0, 1.0, 2.0], 0.0), 1.0);
        // σ close to 1 → maximum.
        assert_eq!(sigma_quantile(&[3.0, 1.0, 2.0], 0.99), 3.0);
    }

    #[test]
    fn sigma_quantile_integral_products_are_snapped() {
        // 0.29 * 100 = 28.999999999999996 in floating point; the intended
        // integral case needs k = 29 + 1 = 30.
        assert!(std::hint::black_box(0.29f64) * 100.0 < 29.0);
        assert_eq!(sigma_quantile(&seq(1, 100), 0.29), 30.0);
        // 0.07 * 100 = 7.000000000000001 → floor is 7 anyway.
        assert_eq!(sigma_quantile(&seq(1, 100), 0.07), 8.0);
        // σ·n = 1 exactly: n = 4, σ = 0.25 → 2nd smallest, not the 1st.
        assert_eq!(sigma_quantile(&[10.0, 40.0, 30.0, 20.0], 0.25), 20.0);
        // Definition check: P̂(R ≤ x) > σ at the answer, ≤ σ just below it.
        let xs = seq(1, 100);
        for &s in &[0.01, 0.05, 0.1, 0.29, 0.5, 0.75] {
            let q = sigma_quantile(&xs, s);
            assert!(fraction_below(&xs, q + 0.5) > s, "σ={s}");
            assert!(fraction_below(&xs, q) <= s + 1e-12, "σ={s}");
        }
    }

    #[test]
    fn sigma_quantile_ties_and_small() {
        // Sorted: 1 1 1 5 5 9 → n = 6, σ = 0.4 → floor(2.4)+1 = 3rd → 1.
        let xs = [5.0, 1.0, 9.0, 1.0, 5.0, 1.0];
        assert_eq!(sigma_quantile(&xs, 0.4), 1.0);
        // σ = 0.5 → floor(3)+1 = 4th → 5 (P̂(R ≤ 1) = 0.5 is not > 0.5).
        assert_eq!(sigma_quantile(&xs, 0.5), 5.0);
        // All equal.
        assert_eq!(sigma_quantile(&[7.0; 13], 0.05), 7.0);
        // n = 1.
        assert_eq!(sigma_quantile(&[42.0], 0.05), 42.0);
        assert_eq!(sigma_quantile(&[42.0], 0.0), 42.0);
        assert_eq!(sigma_quantile(&[42.0], 0.9), 42.0);
        // Empty and NaN.
        assert!(sigma_quantile(&[], 0.05).is_nan());
        assert!(sigma_quantile(&[1.0, f64::NAN], 0.05).is_nan());
    }

    #[test]
    #[should_panic]
    fn sigma_quantile_rejects_sigma_one() {
        sigma_quantile(&[1.0, 2.0], 1.0);
    }

    #[test]
    fn moving_quantile_cases() {
        let xs = [5.0, 3.0, 8.0, 1.0, 9.0, 2.0];
        // Window 3, σ = 0.05 → window minimum.
        assert_eq!(moving_quantile(&xs, 3, 0.05), vec![3.0, 1.0, 1.0, 1.0]);
        // Window 3, σ = 0.5 → floor(1.5)+1 = 2nd smallest (median).
        assert_eq!(moving_quantile(&xs, 3, 0.5), vec![5.0, 3.0, 8.0, 2.0]);
        // n == window → one value; n < window → empty.
        assert_eq!(moving_quantile(&xs, 6, 0.5), vec![sigma_quantile(&xs, 0.5)]);
        assert!(moving_quantile(&xs, 7, 0.05).is_empty());
        assert!(moving_quantile(&[], 1, 0.05).is_empty());
        // Window 1 → identity.
        assert_eq!(moving_quantile(&xs, 1, 0.3), xs.to_vec());
        // NaN only poisons the windows that contain it.
        let ys = [1.0, 2.0, f64::NAN, 4.0, 5.0, 6.0];
        let m = moving_quantile(&ys, 2, 0.05);
        assert_eq!(m.len(), 5);
        assert_eq!(m[0], 1.0);
        assert!(m[1].is_nan() && m[2].is_nan());
        assert_eq!(&m[3..], &[4.0, 5.0]);
    }

    #[test]
    fn moving_quantile_paper_sizes() {
        let xs: Vec<f64> = (0..500).map(|i| ((i * 37) % 200 + 1) as f64).collect();
        let m = moving_quantile(&xs, 20, 0.05);
        assert_eq!(m.len(), 481);
        for (i, &q) in m.iter().enumerate() {
            let mut w = xs[i..i + 20].to_vec();
            w.sort_by(f64::total_cmp);
            assert_eq!(q, w[1]);
        }
    }

    #[test]
    fn cvar_cases() {
        let xs = seq(1, 20);
        // σ = 0.05, n = 20 → worst 1 value.
        assert_eq!(cvar(&xs, 0.05), 1.0);
        // σ = 0.1 → worst 2 → 1.5; σ = 0.12 → ceil(2.4) = 3 → 2.
        assert_eq!(cvar(&xs, 0.1), 1.5);
        assert_eq!(cvar(&xs, 0.12), 2.0);
        // 0.07*100 = 7.000000000000001 must give the worst 7, not 8.
        assert_eq!(cvar(&seq(1, 100), 0.07), 4.0);
        // σ = 0 → at least one value (minimum); σ = 1 → mean.
        assert_eq!(cvar(&[4.0, 2.0, 9.0], 0.0), 2.0);
        assert_eq!(cvar(&[4.0, 2.0, 9.0], 1.0), 5.0);
        // Ties.
        assert_eq!(cvar(&[3.0, 1.0, 1.0, 8.0], 0.5), 1.0);
        assert!(cvar(&[], 0.05).is_nan());
        assert!(cvar(&[1.0, f64::NAN], 0.5).is_nan());
    }

    #[test]
    fn location_statistics() {
        assert_eq!(mean(&[1.0, 2.0, 6.0]), 3.0);
        assert!(mean(&[]).is_nan());
        assert_eq!(median(&[3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(&[4.0, 1.0, 3.0, 2.0]), 2.5);
        assert_eq!(median(&[5.0]), 5.0);
        assert_eq!(median(&[1.0, 1.0, 9.0, 9.0]), 5.0);
        assert!(median(&[]).is_nan());
        // IQM: scipy.stats.trim_mean(x, 0.25).
        assert_eq!(iqm(&seq(1, 8)), 4.5); // mean(3,4,5,6)
        let mut shuffled = seq(1, 8);
        shuffled.swap(0, 7);
        shuffled.swap(2, 5);
        assert_eq!(iqm(&shuffled), 4.5);
        assert_eq!(iqm(&seq(1, 10)), 5.5); // cut 2 each side: mean(3..=8)
        assert_eq!(iqm(&[1.0, 2.0, 3.0, 100.0, 200.0]), 35.0); // cut 1: mean(2,3,100)
        assert_eq!(iqm(&[1.0, 2.0, 30.0]), 11.0); // n < 4: nothing cut
        assert_eq!(iqm(&[1.0, 2.0, 3.0, 1000.0]), 2.5);
        assert!(iqm(&[]).is_nan());
    }

    #[test]
    fn counting() {
        let xs = [1.0, 2.0, 2.0, 3.0, f64::NAN];
        assert_eq!(count_below(&xs, 2.0), 1);
        assert_eq!(count_below(&xs, 2.5), 3);
        assert_eq!(fraction_below(&xs, 2.5), 0.6);
        assert!(fraction_below(&[], 1.0).is_nan());
    }

    #[test]
    fn linear_quantile_matches_numpy() {
        // numpy.quantile([1, 2, 3, 4], [0, .25, .5, .9, 1]) = 1, 1.75, 2.5, 3.7, 4
        let xs = [4.0, 1.0, 3.0, 2.0];
        assert_eq!(quantile_linear(&xs, 0.0), 1.0);
        assert_eq!(quantile_linear(&xs, 0.25), 1.75);
        assert_eq!(quantile_linear(&xs, 0.5), 2.5);
        assert!((quantile_linear(&xs, 0.9) - 3.7).abs() < 1e-12);
        assert_eq!(quantile_linear(&xs, 1.0), 4.0);
        // numpy.quantile(range(1, 11), 0.025) = 1.225
        assert!((quantile_linear(&seq(1, 10), 0.025) - 1.225).abs() < 1e-12);
        assert_eq!(quantile_linear(&[3.0], 0.3), 3.0);
        assert!(quantile_linear(&[], 0.3).is_nan());
    }

    #[test]
    fn ecdf_steps() {
        let e = ecdf(&[2.0, 1.0, 2.0, 5.0]);
        assert_eq!(e, vec![(1.0, 0.25), (2.0, 0.75), (5.0, 1.0)]);
        assert!(ecdf(&[]).is_empty());
    }

    #[test]
    fn bootstrap_reproducible_and_seed_dependent() {
        let xs: Vec<f64> = (0..100).map(|i| ((i * 53) % 97) as f64).collect();
        let a = bootstrap_ci(&xs, mean, 2000, 0.95, 7);
        let b = bootstrap_ci(&xs, mean, 2000, 0.95, 7);
        assert_eq!(a, b);
        let c = bootstrap_ci(&xs, mean, 2000, 0.95, 8);
        assert_ne!((a.lo, a.hi), (c.lo, c.hi));
        assert_eq!(a.point, mean(&xs));
        assert!(a.lo < a.point && a.point < a.hi, "{a:?}");
        // Roughly the normal-theory width 2·1.96·sd/√n.
        let m = mean(&xs);
        let sd = (xs.iter().map(|x| (x - m).powi(2)).sum::<f64>() / 99.0).sqrt();
        let expect = 2.0 * 1.96 * sd / 10.0;
        assert!((a.width() / expect - 1.0).abs() < 0.15, "{a:?} vs {expect}");
        // JSON serialisation.
        let j = serde_json::to_string(&a).unwrap();
        assert!(j.contains("\"point\"") && j.contains("\"lo\"") && j.contains("\"hi\""));
    }

    #[test]
    fn bootstrap_degenerate_inputs() {
        let c = bootstrap_ci(&[3.0], mean, 100, 0.95, 1);
        assert_eq!(
            c,
            Ci {
                point: 3.0,
                lo: 3.0,
                hi: 3.0
            }
        );
        let e = bootstrap_ci(&[], mean, 100, 0.95, 1);
        assert!(e.point.is_nan() && e.lo.is_nan() && e.hi.is_nan());
        let z = bootstrap_ci(&[1.0, 2.0], mean, 0, 0.95, 1);
        assert_eq!(z.point, 1.5);
        assert!(z.lo.is_nan() && z.hi.is_nan());
        assert!(bootstrap_distribution(&[1.0], mean, 0, 1).is_empty());
        assert_eq!(bootstrap_distribution(&[1.0, 2.0], mean, 10, 1).len(), 10);
    }

    #[test]
    fn bootstrap_with_other_statistic() {
        let xs = seq(1, 50);
        let c = bootstrap_ci(&xs, iqm, 500, 0.9, 3);
        assert_eq!(c.point, iqm(&xs));
        assert!(c.contains(c.point));
    }

    #[test]
    fn paired_diff_identical_is_exactly_zero() {
        let a: Vec<f64> = (0..40).map(|i| (i * i % 17) as f64 + 0.1).collect();
        let c = paired_diff_ci(&a, &a, 1000, 0.95, 42);
        assert_eq!(
            c,
            Ci {
                point: 0.0,
                lo: 0.0,
                hi: 0.0
            }
        );
        assert_eq!(c.width(), 0.0);
    }

    #[test]
    fn paired_diff_shift() {
        let a: Vec<f64> = (0..60).map(|i| ((i * 31) % 23) as f64).collect();
        let b: Vec<f64> = a.iter().map(|x| x - 2.0).collect();
        // Constant shift → every resampled mean difference is 2.
        let c = paired_diff_ci(&a, &b, 500, 0.95, 1);
        assert!((c.point - 2.0).abs() < 1e-12);
        assert!((c.lo - 2.0).abs() < 1e-12 && (c.hi - 2.0).abs() < 1e-12);
        // Noisy difference: CI contains the point and is reproducible.
        let b2: Vec<f64> = a
            .iter()
            .enumerate()
            .map(|(i, x)| x - (i % 5) as f64)
            .collect();
        let c2 = paired_diff_ci(&a, &b2, 2000, 0.95, 9);
        assert_eq!(c2, paired_diff_ci(&a, &b2, 2000, 0.95, 9));
        assert!((c2.point - 2.0).abs() < 1e-12);
        assert!(c2.lo < 2.0 && 2.0 < c2.hi);
    }

    #[test]
    #[should_panic]
    fn paired_length_mismatch_panics() {
        paired_diff_ci(&[1.0], &[1.0, 2.0], 10, 0.95, 0);
    }

    #[test]
    fn prob_improvement_cases() {
        let a = [3.0, 2.0, 5.0, 1.0];
        let b = [1.0, 2.0, 6.0, 0.0];
        // wins: 1, tie: ½, loss: 0, win: 1 → 2.5 / 4.
        assert_eq!(prob_improvement(&a, &b), 0.625);
        assert_eq!(prob_improvement(&b, &a), 0.375);
        assert_eq!(prob_improvement(&a, &a), 0.5);
        assert!(prob_improvement(&[], &[]).is_nan());
        assert!(prob_improvement(&[f64::NAN], &[1.0]).is_nan());
        let c = prob_improvement_ci(&a, &b, 1000, 0.95, 5);
        assert_eq!(c.point, 0.625);
        assert!(c.lo >= 0.0 && c.hi <= 1.0 && c.contains(0.625));
        let same = prob_improvement_ci(&a, &a, 100, 0.95, 5);
        assert_eq!(
            same,
            Ci {
                point: 0.5,
                lo: 0.5,
                hi: 0.5
            }
        );
    }

    #[test]
    fn certainty_equivalent_hand_computed() {
        // β = 0 → mean.
        assert_eq!(certainty_equivalent(&[1.0, 2.0, 6.0], 0.0), 3.0);
        // β = ln 2, x = {0, 1}: (1/ln2)·ln((1 + 2)/2) = log2(1.5).
        let b = std::f64::consts::LN_2;
        let ce = certainty_equivalent(&[0.0, 1.0], b);
        assert!((ce - 1.5f64.log2()).abs() < 1e-15, "{ce}");
        // β = −ln 2, x = {0, 1}: −log2((1 + ½)/2) = −log2(0.75) = 0.4150…
        let ce = certainty_equivalent(&[0.0, 1.0], -b);
        assert!((ce + 0.75f64.log2()).abs() < 1e-15, "{ce}");
        // A constant sample is its own CE at every β.
        for beta in [-3.0, -0.01, 0.01, 2.0] {
            assert_eq!(certainty_equivalent(&[7.0; 5], beta), 7.0);
        }
        // Risk-averse ≤ mean ≤ risk-seeking; monotone in β.
        let xs = [10.0, 200.0, 150.0, 30.0];
        let m = mean(&xs);
        let lo = certainty_equivalent(&xs, -0.05);
        let hi = certainty_equivalent(&xs, 0.05);
        assert!(lo < certainty_equivalent(&xs, -0.01) && certainty_equivalent(&xs, -0.01) < m);
        assert!(m < certainty_equivalent(&xs, 0.01) && certainty_equivalent(&xs, 0.01) < hi);
        assert!(certainty_equivalent(&[], 0.1).is_nan());
        assert!(certainty_equivalent(&[1.0, f64::NAN], 0.1).is_nan());
        assert!(certainty_equivalent(&[1.0], f64::INFINITY).is_nan());
    }

    #[test]
    fn certainty_equivalent_small_beta_limit() {
        // CE_β = mean + β·var_pop/2 + O(β²) as β → 0; at |β| = 1e-12 the
        // result must equal the mean to ~1e-12 relative, not lose digits.
        let xs: Vec<f64> = (1..=200).map(|i| f64::from(i * 37 % 200 + 1)).collect();
        let m = mean(&xs);
        for beta in [1e-12, -1e-12, 1e-300, -1e-300] {
            let ce = certainty_equivalent(&xs, beta);
            assert!((ce - m).abs() <= 1e-9 * m, "β={beta}: {ce} vs {m}");
        }
        let var_pop = xs.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / xs.len() as f64;
        let beta = 1e-6;
        let ce = certainty_equivalent(&xs, beta);
        let approx = m + beta * var_pop / 2.0;
        assert!((ce - approx).abs() < 1e-6, "{ce} vs {approx}");
    }

    #[test]
    fn certainty_equivalent_large_beta_is_stable() {
        // e^{βx} overflows f64 at βx > 709; log space does not.
        let xs = [1000.0, 999.0, 10.0];
        let ce = certainty_equivalent(&xs, 1.0);
        // log((e^1000 + e^999 + e^10)/3) = 1000 + log((1 + e^-1 + e^-990)/3).
        let want = 1000.0 + ((1.0 + (-1.0f64).exp()) / 3.0).ln();
        assert!((ce - want).abs() < 1e-12, "{ce} vs {want}");
        // Very risk-averse: → the minimum.
        let ce = certainty_equivalent(&xs, -50.0);
        let want = 10.0 + (3.0f64).ln() / 50.0;
        assert!((ce - want).abs() < 1e-12, "{ce} vs {want}");
        let ce = certainty_equivalent(&xs, -1e6);
        assert!(ce.is_finite() && (ce - 10.0).abs() < 1e-5, "{ce}");
        // Negative and non-integer returns.
        let ys = [-5.5, -1.25, 3.75];
        let ce = certainty_equivalent(&ys, 0.3);
        let want = (ys.iter().map(|y| (0.3 * y).exp()).sum::<f64>() / 3.0).ln() / 0.3;
        assert!((ce - want).abs() < 1e-12, "{ce} vs {want}");
    }

    #[test]
    fn variance_matches_numpy_ddof1() {
        // numpy.var([1, 2, 3, 4], ddof=1) = 1.6666…
        assert!((variance(&[1.0, 2.0, 3.0, 4.0]) - 5.0 / 3.0).abs() < 1e-15);
        assert_eq!(variance(&[7.0; 9]), 0.0);
        // Large offset: two-pass keeps it exact.
        assert_eq!(variance(&[1e9 + 1.0, 1e9 + 3.0]), 2.0);
        assert!(variance(&[1.0]).is_nan());
        assert!(variance(&[]).is_nan());
        assert!(variance(&[1.0, f64::NAN]).is_nan());
    }

    #[test]
    fn holm_textbook_example() {
        // Holm (1979)-style example, as in Wikipedia "Holm–Bonferroni
        // method": p = 0.01, 0.04, 0.03, 0.005 (m = 4) → sorted 0.005,
        // 0.01, 0.03, 0.04 → 4·0.005 = 0.02, 3·0.01 = 0.03, 2·0.03 = 0.06,
        // max(0.06, 1·0.04) = 0.06. R: p.adjust(c(.01,.04,.03,.005), "holm")
        // = 0.03 0.06 0.06 0.02.
        let adj = holm(&[0.01, 0.04, 0.03, 0.005]);
        let want = [0.03, 0.06, 0.06, 0.02];
        for (a, w) in adj.iter().zip(want) {
            assert!((a - w).abs() < 1e-15, "{adj:?}");
        }
        // Capped at 1; NaN ignored and kept.
        let adj = holm(&[0.5, f64::NAN, 0.6]);
        assert_eq!(adj[0], 1.0);
        assert!(adj[1].is_nan());
        assert_eq!(adj[2], 1.0);
        assert!(holm(&[]).is_empty());
        assert_eq!(holm(&[0.2]), vec![0.2]);
    }

    #[test]
    fn bootstrap_p_values() {
        // B = 4: k = 0 → 2·1/5; k = 1 → 2·2/5; never 0.
        assert_eq!(bootstrap_p_value(&[1.0, 2.0, 3.0, 4.0]), 0.4);
        assert_eq!(bootstrap_p_value(&[-1.0, 2.0, 3.0, 4.0]), 0.8);
        assert_eq!(bootstrap_p_value(&[-1.0, -2.0, 3.0, 4.0]), 1.0);
        assert_eq!(bootstrap_p_value(&[0.0, 0.0]), 1.0);
        assert!(bootstrap_p_value(&[]).is_nan());
        // Same replicates as paired_diff_ci.
        let a: Vec<f64> = (0..30).map(|i| f64::from(i % 7)).collect();
        let b: Vec<f64> = (0..30).map(|i| f64::from(i % 5)).collect();
        let (ci, p) = paired_diff_ci_p(&a, &b, 500, 0.95, 3);
        assert_eq!(ci, paired_diff_ci(&a, &b, 500, 0.95, 3));
        assert!((0.0..=1.0).contains(&p));
        // A CI that excludes 0 at 95% has p ≤ 0.05 (same replicates).
        let c: Vec<f64> = a.iter().map(|x| x + 3.0 + 0.1 * x).collect();
        let (ci, p) = paired_diff_ci_p(&c, &a, 500, 0.95, 3);
        assert!(ci.lo > 0.0 && p <= 0.05, "{ci:?} {p}");
    }
    proptest! {
        #[test]
        fn prop_sigma_quantile_definition(
            xs in prop::collection::vec(1u32..200, 1..300),
            sigma in 0.0f64..0.999,
        ) {
            let xs: Vec<f64> = xs.into_iter().map(f64::from).collect();
            let q = sigma_quantile(&xs, sigma);
            // q is a sample value with P̂(R ≤ q) > σ ...
            prop_assert!(xs.contains(&q));
            let n = xs.len() as f64;
            let le = xs.iter().filter(|&&x| x <= q).count() as f64 / n;
            prop_assert!(le > sigma - 1e-9 * n);
            // ... and every smaller value has P̂(R ≤ x) ≤ σ.
            let lt = count_below(&xs, q) as f64 / n;
            prop_assert!(lt <= sigma + 1e-9);
        }

        #[test]
        fn prop_moving_quantile_matches_pointwise(
            xs in prop::collection::vec(-50.0f64..50.0, 0..80),
            window in 1usize..25,
            sigma in 0.0f64..0.99,
        ) {
            let m = moving_quantile(&xs, window, sigma);
            prop_assert_eq!(m.len(), (xs.len() + 1).saturating_sub(window));
            for (i, &v) in m.iter().enumerate() {
                prop_assert_eq!(v, sigma_quantile(&xs[i..i + window], sigma));
            }
        }

        #[test]
        fn prop_order_between_min_and_max(xs in prop::collection::vec(-1e3f64..1e3, 1..100), s in 0.0f64..1.0) {
            let lo = xs.iter().copied().fold(f64::INFINITY, f64::min);
            let hi = xs.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            let tol = 1e-9 * (1.0 + lo.abs().max(hi.abs()));
            for v in [cvar(&xs, s), median(&xs), iqm(&xs), mean(&xs), quantile_linear(&xs, s)] {
                prop_assert!(v >= lo - tol && v <= hi + tol);
            }
            // The mean of the worst values never exceeds the overall mean.
            prop_assert!(cvar(&xs, s) <= mean(&xs) + tol);
        }

        #[test]
        fn prop_bootstrap_ci_ordered_and_reproducible(
            xs in prop::collection::vec(0.0f64..200.0, 1..60),
            seed in any::<u64>(),
        ) {
            let c = bootstrap_ci(&xs, mean, 200, 0.9, seed);
            prop_assert!(c.lo <= c.hi);
            let lo = xs.iter().copied().fold(f64::INFINITY, f64::min);
            let hi = xs.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            prop_assert!(c.lo >= lo - 1e-9 && c.hi <= hi + 1e-9);
            prop_assert_eq!(c, bootstrap_ci(&xs, mean, 200, 0.9, seed));
        }

        #[test]
        fn prop_prob_improvement_antisymmetric(
            pairs in prop::collection::vec((0u8..5, 0u8..5), 1..50),
        ) {
            let a: Vec<f64> = pairs.iter().map(|p| f64::from(p.0)).collect();
            let b: Vec<f64> = pairs.iter().map(|p| f64::from(p.1)).collect();
            let p = prob_improvement(&a, &b) + prob_improvement(&b, &a);
            prop_assert!((p - 1.0).abs() < 1e-12);
        }
    }
}
