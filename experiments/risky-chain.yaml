# The risky_chain study (issue 13): does risk-sensitive REINFORCE as EM learn the exact
# risk-sensitive optimum? β straddles the defaults' switch points (README, "risky_chain");
# gamma 1 because the exact solver's criterion (`rsem solve`) is the undiscounted return.
# `rsem solve experiments/risky-chain.yaml --out results/risky-chain` gives the exact answer.
# Training on risky_chain is not wired into the trainer yet (`rsem run` refuses it), and
# `baseline: critic` is refused until the trainer uses it: add it to the axis then.
name: risky-chain
description: "risky_chain, beta in {0, +-0.01, +-0.03, +-0.1, +-0.3} x baseline x 100 seeds, gamma 1"
config:
  env: risky_chain
  gamma: 1.0
grid:
  beta: [-0.3, -0.1, -0.03, -0.01, 0.0, 0.01, 0.03, 0.1, 0.3]
  baseline: [none]
  seeds: 100
