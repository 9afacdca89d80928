# Does any beta magnitude thin the tail, with a baseline that keeps beta's effect, under
# model misspecification? Every beta in a log-spaced symmetric grid, under three
# baselines: none (the paper's estimator), critic (a learned V_phi(s), see
# experiments/paper-critic.yaml) and batch_mean over N = 8 episodes per EM iteration
# (the mean weight of the batch at each step; with N = 1 it would be a per-episode shift).
# normalize: true rescales every weight by a constant fixed per run (2^-j with
# j = round(beta * R_max / ln 2) for beta > 0, nothing for beta <= 0; see docs/grid.md), so
# beta = 0.3 and 1 do not overflow f32; Adam sees it only through its epsilon. Note that for
# beta < 0 the weights e^{beta R} underflow to 0 once beta R < -103 (beta = -1 at R > 103). Every other setting is the paper protocol (experiments/paper.yaml;
# the inverse schedule alpha/(1 + 0.001 k) is ours). Agents are trained once on the nominal
# pole (half-length 0.5) and each tested under five half-lengths; diverged runs are kept in
# the statistics (at the worst return, see `rsem report --diverged`).
name: beta-sweep
description: "beta in {0, +-0.001, +-0.003, +-0.01, +-0.03, +-0.1, +-0.3, +-1} x baseline {none, critic, batch_mean N=8} x 100 seeds, normalize, tested at pole half-lengths 0.3-0.7"
config:
  normalize: true
grid:
  beta: [-1.0, -0.3, -0.1, -0.03, -0.01, -0.003, -0.001, 0.0, 0.001, 0.003, 0.01, 0.03, 0.1, 0.3, 1.0]
  seeds: 100
variants:
  - {baseline: none, episodes_per_iter: 1}
  - {baseline: critic, episodes_per_iter: 1}
  - {baseline: batch_mean, episodes_per_iter: 8}
test:
  episodes: 500
  models:
    - {length: 0.3}
    - {length: 0.4}
    - {length: 0.5}
    - {length: 0.6}
    - {length: 0.7}
