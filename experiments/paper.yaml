# The paper's sweep (Sec. VI), across 100 seeds instead of one.
# Every key not given here takes the paper's default (see docs/grid.md):
# 200-step cart-pole, MLP 4-16-2, Adam lr 0.01 with decay lr/(1 + 0.001 k), gamma 0.99,
# one episode and one gradient step per update (eq. 8), raw weights (no baseline),
# 1000 training episodes, 500 sampled test runs under the nominal model.
name: paper
description: "beta in {-0.01, 0, +0.01} x 100 seeds, paper protocol"
grid:
  beta: [-0.01, 0.0, 0.01]
  seeds: 100
