# The JAX peer's workload (benches/peers/jax_vmap.py, full mode, --agents 300), for
# benches/compare.sh: the paper protocol (every key at its default) with 300 agents at
# beta = 0. The paper grid mixes beta = +-0.01 agents, which learn little without a baseline
# and so end their episodes early; this grid makes rsem run what the peer runs, so the two
# run times compare the same work.
name: peer-workload
description: "300 seeds at beta = 0, paper protocol: the JAX peer's workload"
grid:
  beta: [0.0]
  seeds: 300
