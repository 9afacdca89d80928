dataset_id: 8ee9d131616d6bca2cb81f138943dda8
name: authors
description: 'authors'' sweep: beta in {0, +-0.01, +-0.05, +-0.1} x lr in {0.003, 0.005, 0.007, 0.01}, constant step, 10 seeds, 2000 episodes; tested at 7 pole lengths x 2 conventions'
base:
  seed: 0
  beta: 0.0
  max_steps: 200
  hidden: 16
  gamma: 0.99
  optimizer: adam
  lr: 0.01
  schedule: constant
  lr_decay: 0.001
  schedule_unit: iteration
  adam_beta1: 0.9
  adam_beta2: 0.999
  adam_eps: 1e-8
  episodes_per_iter: 1
  m_steps: 1
  train_episodes: 2000
  weighting: reward_to_go
  normalize: false
  reduce: mean
  baseline: none
  train_model:
    gravity: 9.8
    masscart: 1.0
    masspole: 0.1
    length: 0.5
    force_mag: 10.0
    tau: 0.02
  test_episodes: 1000
  test_greedy: false
  test_models:
  - gravity: 9.8
    masscart: 1.0
    masspole: 0.1
    length: 0.2
    force_mag: 10.0
    tau: 0.02
  - gravity: 9.8
    masscart: 1.0
    masspole: 0.1
    length: 0.3
    force_mag: 10.0
    tau: 0.02
  - gravity: 9.8
    masscart: 1.0
    masspole: 0.1
    length: 0.4
    force_mag: 10.0
    tau: 0.02
  - gravity: 9.8
    masscart: 1.0
    masspole: 0.1
    length: 0.5
    force_mag: 10.0
    tau: 0.02
  - gravity: 9.8
    masscart: 1.0
    masspole: 0.1
    length: 0.6
    force_mag: 10.0
    tau: 0.02
  - gravity: 9.8
    masscart: 1.0
    masspole: 0.1
    length: 0.7
    force_mag: 10.0
    tau: 0.02
  - gravity: 9.8
    masscart: 1.0
    masspole: 0.1
    length: 0.8
    force_mag: 10.0
    tau: 0.02
  - gravity: 9.8
    masscart: 1.0
    masspole: 0.1
    length: 0.2
    force_mag: 10.0
    tau: 0.02
    convention: length_only
  - gravity: 9.8
    masscart: 1.0
    masspole: 0.1
    length: 0.3
    force_mag: 10.0
    tau: 0.02
    convention: length_only
  - gravity: 9.8
    masscart: 1.0
    masspole: 0.1
    length: 0.4
    force_mag: 10.0
    tau: 0.02
    convention: length_only
  - gravity: 9.8
    masscart: 1.0
    masspole: 0.1
    length: 0.6
    force_mag: 10.0
    tau: 0.02
    convention: length_only
  - gravity: 9.8
    masscart: 1.0
    masspole: 0.1
    length: 0.7
    force_mag: 10.0
    tau: 0.02
    convention: length_only
  - gravity: 9.8
    masscart: 1.0
    masspole: 0.1
    length: 0.8
    force_mag: 10.0
    tau: 0.02
    convention: length_only
axes:
- - beta
  - - -0.1
    - -0.05
    - -0.01
    - 0.0
    - 0.01
    - 0.05
    - 0.1
- - lr
  - - 0.003
    - 0.005
    - 0.007
    - 0.01
seeds:
- 0
- 1
- 2
- 3
- 4
- 5
- 6
- 7
- 8
- 9
