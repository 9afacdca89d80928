# Model misspecification: agents trained on the nominal pole (half-length 0.5) and each
# tested under five pole half-lengths (never re-trained per model). Standardized weights,
# so that every beta trains agents worth testing (see results/paper-baselines).
name: robustness
description: "beta in {-0.01, 0, +0.01} x 100 seeds, baseline standardize, tested at pole half-lengths 0.3-0.7"
config:
  baseline: standardize
grid:
  beta: [-0.01, 0.0, 0.01]
  seeds: 100
test:
  episodes: 500
  models:
    - {length: 0.3}
    - {length: 0.4}
    - {length: 0.5}
    - {length: 0.6}
    - {length: 0.7}
