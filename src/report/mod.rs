//! Reporting: statistics on per-seed test returns and the figures built
//! from them.
//!
//! * [`stats`] — pure order statistics (σ-quantile, moving quantile, CVaR,
//!   IQM, …) and seed-level bootstrap confidence intervals.
//! * [`plot`] — PNG + SVG figures (moving tail quantile, lower-tail ECDF,
//!   training curves, statistic vs parameter) drawn with plotters and an
//!   embedded DejaVu Sans font.

pub mod plot;
pub mod stats;
