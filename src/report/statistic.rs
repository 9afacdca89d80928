//! The statistic registry: every per-run statistic of the report defined once — its
//! column key, how it prints, its table heading and how it is computed from one run's
//! test returns.
//!
//! Aggregation, pairing, the tables, summary.csv / summary.json and the figures iterate
//! over [`registry`] and never name a statistic except to pick one for a figure, so a
//! new statistic is one entry there.

use std::fmt;
use std::sync::Arc;

use super::number::fmt_plain;
use super::options::ReportOptions;
use super::stats;

/// How a statistic is printed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    /// In return units: 2 decimals.
    Return,
    /// A fraction or probability: 3 decimals.
    Fraction,
}

impl Kind {
    pub fn decimals(self) -> usize {
        match self {
            Kind::Return => 2,
            Kind::Fraction => 3,
        }
    }
}

/// One run's test returns under one test model, with what several statistics share.
pub struct Sample<'a> {
    pub returns: &'a [f64],
    /// The run's β (NaN when the dataset does not say).
    pub own_beta: f64,
    /// Moving-window σ-quantile curve ([`stats::moving_quantile`]).
    pub moving: &'a [f64],
    /// Variance of the returns (n − 1 denominator).
    pub variance: f64,
    pub opts: &'a ReportOptions,
}

type Compute = Arc<dyn Fn(&Sample) -> f64 + Send + Sync>;

/// A per-run statistic.
#[derive(Clone)]
pub struct Stat {
    /// Column prefix in summary.csv / summary.json and table heading.
    pub key: String,
    pub kind: Kind,
    /// What it is, for the table heading.
    pub description: String,
    compute: Compute,
}

impl fmt::Debug for Stat {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Stat")
            .field("key", &self.key)
            .field("kind", &self.kind)
            .finish()
    }
}

impl Stat {
    fn new(
        key: impl Into<String>,
        kind: Kind,
        description: String,
        compute: impl Fn(&Sample) -> f64 + Send + Sync + 'static,
    ) -> Stat {
        Stat {
            key: key.into(),
            kind,
            description,
            compute: Arc::new(compute),
        }
    }

    pub fn compute(&self, s: &Sample) -> f64 {
        (self.compute)(s)
    }
}

/// Index of the σ-quantile in [`registry`] (the statistic of `p_improve`).
pub const QUANTILE: usize = 0;

/// The statistics, in table order: the eight order / location statistics (fixed
/// positions, [`QUANTILE`] first), `ce` (own β), one `ce_{b}` per `--ce-beta` value `b`,
/// `variance`, `std`.
pub fn registry(opts: &ReportOptions) -> Vec<Stat> {
    use Kind::{Fraction, Return};
    let s = opts.sigma;
    let t = fmt_plain(opts.threshold);
    let mut v = vec![
        Stat::new(
            "quantile",
            Return,
            format!("{s}-quantile of the run's test returns"),
            |x| stats::sigma_quantile(x.returns, x.opts.sigma),
        ),
        Stat::new(
            "cvar",
            Return,
            format!("CVaR_{s}: mean of the run's worst ceil({s}·n) test returns"),
            |x| stats::cvar(x.returns, x.opts.sigma),
        ),
        Stat::new("mean", Return, "mean test return".into(), |x| {
            stats::mean(x.returns)
        }),
        Stat::new("median", Return, "median test return".into(), |x| {
            stats::median(x.returns)
        }),
        Stat::new(
            "iqm",
            Return,
            "interquartile mean of the test returns".into(),
            |x| stats::iqm(x.returns),
        ),
        Stat::new(
            "count_below",
            Return,
            format!("number of test episodes with return < {t}"),
            |x| stats::count_below(x.returns, x.opts.threshold) as f64,
        ),
        Stat::new(
            "frac_below",
            Fraction,
            format!("fraction of test episodes with return < {t}"),
            |x| stats::fraction_below(x.returns, x.opts.threshold),
        ),
        Stat::new(
            "moving_quantile_mean",
            Return,
            format!(
                "mean over the moving-window {s}-quantile curve (window {})",
                opts.window
            ),
            |x| stats::mean(x.moving),
        ),
        Stat::new(
            "ce",
            Return,
            "certainty equivalent CE_β = (1/β)·log mean e^{βR} of the test returns at the \
             run's own β (mean for β = 0)"
                .into(),
            |x| stats::certainty_equivalent(x.returns, x.own_beta),
        ),
    ];
    for &b in &opts.ce_betas {
        v.push(Stat::new(
            format!("ce_{}", fmt_plain(b)),
            Return,
            format!(
                "certainty equivalent CE_{{{}}} = (1/β)·log mean e^{{βR}} of the test returns \
                 at the evaluation β = {} (the same criterion for every agent)",
                fmt_plain(b),
                fmt_plain(b)
            ),
            move |x| stats::certainty_equivalent(x.returns, b),
        ));
    }
    v.push(Stat::new(
        "variance",
        Return,
        "variance of the test returns (n − 1 denominator)".into(),
        |x| x.variance,
    ));
    v.push(Stat::new(
        "std",
        Return,
        "standard deviation of the test returns (sqrt of variance)".into(),
        |x| x.variance.sqrt(),
    ));
    v
}

/// Index of a statistic by its key.
pub fn stat_index(stats: &[Stat], key: &str) -> Option<usize> {
    stats.iter().position(|s| s.key == key)
}

/// The statistics of one run under one model, in `stats_list` order; `own_beta` is the
/// run's β (for `ce`). Also returns the moving-quantile curve.
pub fn run_stats(
    returns: &[f64],
    own_beta: f64,
    stats_list: &[Stat],
    opts: &ReportOptions,
) -> (Vec<f64>, Vec<f64>) {
    let moving = stats::moving_quantile(returns, opts.window, opts.sigma);
    let sample = Sample {
        returns,
        own_beta,
        moving: &moving,
        variance: stats::variance(returns),
        opts,
    };
    let v = stats_list.iter().map(|st| st.compute(&sample)).collect();
    (v, moving)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn run_statistics() {
        let opts = ReportOptions {
            sigma: 0.05,
            window: 5,
            threshold: 10.0,
            ..ReportOptions::default()
        };
        let xs: Vec<f64> = (1..=20).map(f64::from).collect();
        let list = registry(&opts);
        let (v, moving) = run_stats(&xs, 0.5, &list, &opts);
        assert_eq!(v[QUANTILE], 2.0); // floor(0.05·20)+1 = 2nd smallest
        assert_eq!(v[1], 1.0); // worst ceil(1) = 1 value
        assert_eq!(v[2], 10.5);
        assert_eq!(v[3], 10.5);
        assert_eq!(v[4], 10.5);
        assert_eq!(v[5], 9.0);
        assert_eq!(v[6], 0.45);
        assert_eq!(moving.len(), 16);
        assert_eq!(moving[0], 1.0); // window of 5: floor(0.25)+1 = minimum
        assert_eq!(
            v[7],
            stats::mean(&(1..=16).map(f64::from).collect::<Vec<_>>())
        );
        // ce (own β = 0.5), ce_-0.01, ce_0.01, variance, std.
        let keys: Vec<&str> = list.iter().map(|s| s.key.as_str()).collect();
        assert_eq!(
            &keys[8..],
            &["ce", "ce_-0.01", "ce_0.01", "variance", "std"]
        );
        assert_eq!(v[8], stats::certainty_equivalent(&xs, 0.5));
        assert_eq!(v[9], stats::certainty_equivalent(&xs, -0.01));
        assert_eq!(v[10], stats::certainty_equivalent(&xs, 0.01));
        assert_eq!(v[11], 35.0); // var(1..=20, ddof=1) = 20·21/12
        assert_eq!(v[12], 35f64.sqrt());
        assert_eq!(list[6].kind, Kind::Fraction);
        assert!(list
            .iter()
            .filter(|s| s.key != "frac_below")
            .all(|s| s.kind == Kind::Return));
    }
}
