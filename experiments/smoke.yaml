# A tiny grid for CI: a few beta x a few seeds, short training, two test models.
name: smoke
config:
  train_episodes: 60
  baseline: standardize
grid:
  beta: [-0.01, 0.0, 0.01]
  seeds: 4
test:
  episodes: 40
  models:
    - {length: 0.5}
    - {length: 0.7}
