# The paper grid x baseline: does the update as written (raw weights) produce the agents the
# paper describes ("average training reward near 200"), or does a variance-reducing
# baseline? Same seeds, so every comparison is paired.
name: paper-baselines
description: "beta in {-0.01, 0, +0.01} x baseline in {none, batch_mean, standardize} x 100 seeds"
grid:
  baseline: [none, batch_mean, standardize]
  beta: [-0.01, 0.0, 0.01]
  seeds: 100
