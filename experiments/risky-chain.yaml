# The risky_chain study: does risk-sensitive REINFORCE as EM learn the exact
# risk-sensitive optimum? β straddles the defaults' switch points (docs/environments.md);
# gamma 1 because the exact solver's criterion (`rsem solve`) is the undiscounted return.
#   rsem solve experiments/risky-chain.yaml --out results/risky-chain   # the exact answer
#   rsem run   experiments/risky-chain.yaml --out results/risky-chain   # what learning did
#   rsem report results/risky-chain                                    # learned vs exact
# Paper's settings: the MLP 4→16→2, Adam lr 0.01 with the inverse decay, one episode and
# one M-step per EM iteration (update 8). Ours: the environment, gamma 1, 3000 training
# episodes (chain episodes are 5–10 steps, so this is ~30k env-steps per agent), 1000
# test episodes, baseline none and critic.
name: risky-chain
description: "risky_chain, beta in {0, +-0.01, +-0.03, +-0.1, +-0.3} x baseline {none, critic} x 100 seeds, gamma 1"
config:
  env: risky_chain
  gamma: 1.0
  train_episodes: 3000
grid:
  beta: [-0.3, -0.1, -0.03, -0.01, 0.0, 0.01, 0.03, 0.1, 0.3]
  baseline: [none, critic]
  seeds: 100
test:
  episodes: 1000
