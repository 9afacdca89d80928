# The authors' published cart-pole sweep (run-cartpole-reinforce.py of
# MavridisChristos/RiskSensitiveRL, with rsrl.py's REINFORCE, no baseline): every beta x every
# constant learning rate x 10 seeds, 2000 training episodes (200 train loops x 10 epochs),
# 200-step cap, then 1000 sampled test episodes (100 loops x 10) under each of 7 pole
# half-lengths 0.5 + {-0.3, ..., +0.3}. (The script itself is not in this repository; the
# settings below are as the study's specification describes it.)
#
# What is theirs and what is ours:
# - theirs: beta and lr grids, constant step size (a_outer = a_inner = 0), Adam, one episode
#   per update (episodes_per_iter 1), loss -(log pi * advantage).mean() (reduce: mean),
#   reward-to-go weights, no baseline, gamma 0.99, MLP 4-16-2, 2000 train / 1000 test
#   episodes, the seven test lengths;
# - theirs, reproduced as a convention: their test sets `env.length` after construction, so
#   Gymnasium's polemass_length stays 0.1 * 0.5 = 0.05 (convention: length_only); rsem's
#   default recomputes it (convention: consistent). Both are run, on the same trained agents
#   (each agent is tested under all 13 models; length_only at 0.5 is the nominal model).
# - ours: normalize false and baseline none are rsem's defaults and match theirs; their
#   weight is beta * e^{beta R_t}, ours sign(beta) * e^{beta R_t} (the factor |beta| is a
#   constant gradient scale, which Adam ignores up to its epsilon 1e-8); their seeds seed
#   torch/numpy/gym, ours key rsem's own streams (same seed numbers 0..9), so no run is the
#   same episode sequence as theirs: only the distributions are comparable.
name: authors
description: "authors' sweep: beta in {0, +-0.01, +-0.05, +-0.1} x lr in {0.003, 0.005, 0.007, 0.01}, constant step, 10 seeds, 2000 episodes; tested at 7 pole lengths x 2 conventions"
config:
  schedule: constant
  reduce: mean
  train_episodes: 2000
grid:
  beta: [-0.1, -0.05, -0.01, 0.0, 0.01, 0.05, 0.1]
  lr: [0.003, 0.005, 0.007, 0.01]
  seeds: 10
test:
  episodes: 1000
  models:
    - {length: 0.2}
    - {length: 0.3}
    - {length: 0.4}
    - {length: 0.5}
    - {length: 0.6}
    - {length: 0.7}
    - {length: 0.8}
    - {length: 0.2, convention: length_only}
    - {length: 0.3, convention: length_only}
    - {length: 0.4, convention: length_only}
    - {length: 0.6, convention: length_only}
    - {length: 0.7, convention: length_only}
    - {length: 0.8, convention: length_only}
