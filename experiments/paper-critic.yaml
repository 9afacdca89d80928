# The fair test of the paper's tail claim: the paper grid with a learned
# state-value baseline V_phi(s) (baseline: critic, an MLP 4-16-1 with its own Adam, fitted
# to the E-step targets e^{beta R_t} / R_t of each sample after it has served as that
# sample's baseline). Unlike a per-episode standardised baseline, a critic keeps beta's
# effect: it subtracts a function of the state, not a per-episode affine map of the
# weights. Everything else is the paper protocol (see experiments/paper.yaml); the
# schedule alpha/(1 + 0.001 k) is ours (the paper says only "decaying step sizes").
name: paper-critic
description: "beta in {-0.01, 0, +0.01} x 100 seeds, paper protocol, baseline critic"
config:
  baseline: critic
grid:
  beta: [-0.01, 0.0, 0.01]
  seeds: 100
