#!/usr/bin/env python3
"""Raw cart-pole stepping without a policy (random actions), for the environment's share of
the cost: Gymnasium's numpy vector cart-pole (CartPoleVectorEnv, 200-step cap) x1024,
gymnax vmapped x1024 (jit + lax.scan), and, for scale, Gymnasium's scalar
gym.make("CartPole-v1", max_episode_steps=200) stepped one env at a time.

Prints one JSON line per environment: {peer: "env_only/<name>", envs, steps (lane-steps
computed), real_steps (real transitions: Gymnasium's vector env spends a step on each
reset, NEXT_STEP autoreset; gymnax resets inside the step), wall_s, steps_per_s,
real_steps_per_s, compile_s, versions}.
"""

import argparse
import json
import os
import time

import _common as C

ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
ap.add_argument("--envs", type=int, default=1024)
ap.add_argument("--steps", type=int, default=None, help="vector steps per env (default 2000, quick 200)")
ap.add_argument("--scalar-steps", type=int, default=None, help="steps of the scalar env (default 100000, quick 10000)")
ap.add_argument("--mode", choices=["full", "quick"], default=None)
ap.add_argument("--only", choices=["gymnasium_vector", "gymnax_vmap", "gymnasium_scalar"], action="append")
ap.add_argument("--json", action="store_true")
args = ap.parse_args()
if args.mode is None:
    args.mode = "quick" if C.quick_default() else "full"
quick = args.mode == "quick"
if args.steps is None:
    args.steps = 200 if quick else 2000
if args.scalar_steps is None:
    args.scalar_steps = 10_000 if quick else 100_000
which = args.only or ["gymnasium_vector", "gymnax_vmap", "gymnasium_scalar"]


def out(name, envs, steps, real, wall, compile_s=None, **extra):
    rec = {"peer": f"env_only/{name}", "mode": args.mode, "envs": envs, "steps": int(steps),
           "real_steps": int(real), "wall_s": wall, "steps_per_s": steps / wall,
           "real_steps_per_s": real / wall, "compile_s": compile_s, "cpu": C.cpu_name(),
           "nproc": os.cpu_count(), "loadavg_1m": os.getloadavg()[0], **extra}
    print(json.dumps(rec) if args.json else json.dumps(rec, indent=1), flush=True)


if "gymnasium_vector" in which:
    import gymnasium
    import numpy as np
    from gymnasium.envs.classic_control.cartpole import CartPoleVectorEnv

    venv = CartPoleVectorEnv(num_envs=args.envs, max_episode_steps=C.HORIZON)
    venv.reset(seed=0)
    rng = np.random.default_rng(0)
    prev_done = np.zeros(args.envs, dtype=bool)
    real = 0
    t0 = time.perf_counter()
    for _ in range(args.steps):
        a = rng.integers(0, 2, args.envs)
        _, _, term, trunc, _ = venv.step(a)
        real += int((~prev_done).sum())
        prev_done = term | trunc
    wall = time.perf_counter() - t0
    out("gymnasium_vector", args.envs, args.envs * args.steps, real, wall,
        versions=C.versions("gymnasium", "numpy"))

if "gymnax_vmap" in which:
    try:
        import gymnax
        import jax
    except Exception as e:  # noqa: BLE001
        C.log(f"env_only: skipping gymnax_vmap: {e}")
    else:
        env, params = gymnax.make("CartPole-v1")
        params = params.replace(max_steps_in_episode=C.HORIZON)

        def run(key):
            keys = jax.random.split(key, args.envs)
            _, st = jax.vmap(env.reset, in_axes=(0, None))(keys, params)

            def body(st, k):
                ka, ks = jax.random.split(k)
                a = jax.random.randint(ka, (args.envs,), 0, 2)
                _, st, _, term, trunc, _ = jax.vmap(env.step, in_axes=(0, 0, 0, None))(
                    jax.random.split(ks, args.envs), st, a, params)
                return st, (term | trunc).sum()

            st, dones = jax.lax.scan(body, st, jax.random.split(key, args.steps))
            return dones.sum()

        key = jax.random.PRNGKey(0)
        t0 = time.perf_counter()
        fn = jax.jit(run).lower(key).compile()
        compile_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        episodes = int(jax.block_until_ready(fn(key)))
        wall = time.perf_counter() - t0
        n = args.envs * args.steps
        out("gymnax_vmap", args.envs, n, n, wall, compile_s=compile_s, episodes_ended=episodes,
            dtype="float32", versions=C.versions("gymnax", "jax", "jaxlib"))

if "gymnasium_scalar" in which:
    import gymnasium as gym
    import numpy as np

    env = gym.make("CartPole-v1", max_episode_steps=C.HORIZON)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    acts = rng.integers(0, 2, args.scalar_steps).tolist()
    t0 = time.perf_counter()
    for a in acts:
        _, _, term, trunc, _ = env.step(a)
        if term or trunc:
            env.reset()
    wall = time.perf_counter() - t0
    out("gymnasium_scalar", 1, args.scalar_steps, args.scalar_steps, wall,
        note="includes reset() calls", versions=C.versions("gymnasium", "numpy"))
