#!/usr/bin/env python3
"""Check that every peer's cart-pole is Gymnasium's: step the same initial states with the
same random actions through Gymnasium's CartPoleEnv (float64 state), numpy_reinforce's
Python-float cart-pole, gymnax's CartPole (step_env, no auto-reset) and jnp_cartpole, and
report the largest state difference and any disagreement on the termination step.

    python check_physics.py [--x64] [--episodes 200] [--json]

Without --x64 the JAX environments run in float32 (what jax_vmap.py uses by default), so
their differences are float32 rounding; with --x64 they should agree to ~1e-15.
"""

import argparse
import json

import numpy as np

ap = argparse.ArgumentParser()
ap.add_argument("--x64", action="store_true")
ap.add_argument("--episodes", type=int, default=200)
ap.add_argument("--seed", type=int, default=0)
ap.add_argument("--json", action="store_true")
ap.add_argument("--mode", default=None, help="ignored (run_peers.sh passes it)")
args = ap.parse_args()

import jax  # noqa: E402

if args.x64:
    jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402
from gymnasium.envs.classic_control.cartpole import CartPoleEnv  # noqa: E402

import numpy_reinforce as NR  # noqa: E402
from jnp_cartpole import JnpCartPole  # noqa: E402

try:
    import gymnax
    from gymnax.environments.classic_control.cartpole import EnvState
    gx_env, gx_params = gymnax.make("CartPole-v1")
    gx_params = gx_params.replace(max_steps_in_episode=200)
    gx_step = jax.jit(lambda st, a: gx_env.step_env(jax.random.PRNGKey(0), st, a, gx_params))
except Exception as e:  # noqa: BLE001
    print(f"gymnax unavailable: {e}")
    gymnax = None

jc = JnpCartPole(200)
jc_step = jax.jit(lambda st, a: jc.step(jax.random.PRNGKey(0), st, a))

rng = np.random.default_rng(args.seed)
env = CartPoleEnv()
env.reset(seed=args.seed)
diff = {"numpy_reinforce": 0.0, "gymnax": 0.0, "jnp_cartpole": 0.0}
term_mismatch = {k: 0 for k in diff}
steps = 0
for ep in range(args.episodes):
    s0 = rng.uniform(-0.05, 0.05, 4)
    env.state = s0.copy()
    env.steps_beyond_terminated = None
    py = tuple(float(v) for v in s0)
    dt = jnp.float64 if args.x64 else jnp.float32
    gx = EnvState(x=jnp.asarray(s0[0], dt), x_dot=jnp.asarray(s0[1], dt),
                  theta=jnp.asarray(s0[2], dt), theta_dot=jnp.asarray(s0[3], dt),
                  time=0) if gymnax else None
    js = (jnp.asarray(s0, dt), jnp.int32(0))
    for t in range(200):
        a = int(rng.integers(0, 2))
        _, _, term, _, _ = env.step(a)
        ref = np.asarray(env.state, dtype=np.float64)
        steps += 1
        *py, py_term = NR.cartpole_step(*py, a)
        diff["numpy_reinforce"] = max(diff["numpy_reinforce"], float(np.abs(np.array(py) - ref).max()))
        term_mismatch["numpy_reinforce"] += int(py_term != term)
        if gymnax:
            _, gx, _, gx_term, _ = gx_step(gx, jnp.int32(a))
            g = np.array([gx.x, gx.x_dot, gx.theta, gx.theta_dot], dtype=np.float64)
            diff["gymnax"] = max(diff["gymnax"], float(np.abs(g - ref).max()))
            term_mismatch["gymnax"] += int(bool(gx_term) != term)
        _, js_new, _, j_term, j_trunc, _ = jc_step(js, jnp.int32(a))
        if not (bool(j_term) or bool(j_trunc)):  # a done step returns the reset state
            diff["jnp_cartpole"] = max(diff["jnp_cartpole"],
                                       float(np.abs(np.asarray(js_new[0], np.float64) - ref).max()))
        term_mismatch["jnp_cartpole"] += int(bool(j_term) != term)
        js = js_new
        if term:
            break

rec = {"peer": "check_physics", "check": "physics", "dtype": "float64" if args.x64 else "float32", "episodes": args.episodes,
       "steps": steps, "max_abs_state_diff": diff, "termination_mismatches": term_mismatch}
if not gymnax:
    rec["max_abs_state_diff"]["gymnax"] = rec["termination_mismatches"]["gymnax"] = None
print(json.dumps(rec) if args.json else json.dumps(rec, indent=1))
