"""Shared bits of the peer benchmarks: the protocol's defaults, argument parsing, the JSON line.

Every peer prints exactly one JSON object per line on stdout when run with `--json`
(human-readable text otherwise goes to stderr), with the fields

    peer, mode, agents, train_episodes, test_episodes, train_s, test_s, compile_s,
    env_steps, masked_steps, steps_per_s, train_s_per_agent, test_s_per_agent,
    mean_last100_train_return, mean_test_return, threads, versions, ...

`env_steps` counts real (alive) transitions only: the sum of all training and test episode
lengths. `steps_per_s` = env_steps / (train_s + test_s); compile time is never included.
`compile_s` and `masked_steps` are null for the peers that have no such thing.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
from importlib import metadata

# One BLAS/OpenMP thread for the numpy and torch peers (set before either is imported).
for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

# The paper protocol (see experiments/paper.yaml and docs/grid.md).
HORIZON = 200
HIDDEN = 16
LR = 0.01
LR_DECAY = 0.001  # lr_k = lr / (1 + decay * k), k = update index (the paper's schedule)
GAMMA = 0.99
TRAIN_EPISODES = 1000
TEST_EPISODES = 500

QUICK_TRAIN = 100
QUICK_TEST = 50


def quick_default() -> bool:
    return os.environ.get("PEERS_QUICK", "0") not in ("", "0", "false", "no")


def parser(description: str, default_agents: int = 1, quick_agents: int | None = None):
    p = argparse.ArgumentParser(description=description)
    p.add_argument("--mode", choices=["full", "quick"], default=None,
                   help="full: 1000 train + 500 test episodes; quick: 100 + 50 "
                        "(default: quick when PEERS_QUICK=1, else full)")
    p.add_argument("--agents", type=int, default=None,
                   help=f"number of agents (default {default_agents}"
                        + (f", {quick_agents} in quick mode" if quick_agents else "") + ")")
    p.add_argument("--train-episodes", type=int, default=None)
    p.add_argument("--test-episodes", type=int, default=None)
    p.add_argument("--beta", type=float, default=0.0,
                   help="risk sensitivity; 0 = REINFORCE (w_t = R_t), else w_t = exp(beta R_t)")
    p.add_argument("--gamma", type=float, default=GAMMA)
    p.add_argument("--lr", type=float, default=LR)
    p.add_argument("--lr-decay", type=float, default=LR_DECAY,
                   help="lr_k = lr/(1 + decay*k); 0 for a constant rate")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", action="store_true", help="print one JSON line on stdout")
    p._peer_defaults = (default_agents, quick_agents)  # type: ignore[attr-defined]
    return p


def finish_args(p, args):
    if args.mode is None:
        args.mode = "quick" if quick_default() else "full"
    quick = args.mode == "quick"
    default_agents, quick_agents = p._peer_defaults
    if args.agents is None:
        args.agents = quick_agents if (quick and quick_agents) else default_agents
    if args.train_episodes is None:
        args.train_episodes = QUICK_TRAIN if quick else TRAIN_EPISODES
    if args.test_episodes is None:
        args.test_episodes = QUICK_TEST if quick else TEST_EPISODES
    return args


def direction_sign(beta: float) -> float:
    """sign(beta), and +1 for REINFORCE (beta = 0): the loss is -sign * sum w log pi."""
    return -1.0 if beta < 0.0 else 1.0


def versions(*names: str) -> dict:
    out = {"python": platform.python_version()}
    for n in names:
        try:
            out[n] = metadata.version(n)
        except metadata.PackageNotFoundError:
            out[n] = None
    return out


def cpu_name() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor()


def emit(args, peer: str, *, train_s: float, test_s: float, env_steps: int,
         train_returns_last100: float, test_return: float, versions_: dict,
         compile_s: float | None = None, masked_steps: int | None = None,
         threads: int | None = None, **extra):
    rec = {
        "peer": peer,
        "mode": args.mode,
        "agents": args.agents,
        "train_episodes": args.train_episodes,
        "test_episodes": args.test_episodes,
        "beta": args.beta,
        "train_s": round(train_s, 6),
        "test_s": round(test_s, 6),
        "compile_s": None if compile_s is None else round(compile_s, 6),
        "env_steps": int(env_steps),
        "masked_steps": None if masked_steps is None else int(masked_steps),
        "steps_per_s": env_steps / (train_s + test_s) if train_s + test_s > 0 else None,
        "train_s_per_agent": train_s / args.agents,
        "test_s_per_agent": test_s / args.agents,
        "mean_last100_train_return": train_returns_last100,
        "mean_test_return": test_return,
        "threads": threads,
        "cpu": cpu_name(),
        "nproc": os.cpu_count(),
        "loadavg_1m": os.getloadavg()[0],  # others' load during the run skews the timings
        "versions": versions_,
    }
    rec.update(extra)
    if args.json:
        print(json.dumps(rec), flush=True)
    else:
        for k, v in rec.items():
            print(f"{k:>26}: {v}", flush=True)
    return rec


def log(*a):
    print(*a, file=sys.stderr, flush=True)


def run_agents(args, peer: str, run_agent, *, threads: int, versions_: dict):
    """Run args.agents agents one after another, log each, and emit the JSON line.

    `run_agent(seed)` returns ((train_s, test_s, train_cpu_s, test_cpu_s), train_returns,
    test_returns).
    """
    import numpy as np

    train_s = test_s = train_cpu = test_cpu = 0.0
    steps = 0
    last100, test_mean = [], []
    for a in range(args.agents):
        (tr, te, ctr, cte), train_ret, test_ret = run_agent(args.seed + a)
        train_s += tr
        test_s += te
        train_cpu += ctr
        test_cpu += cte
        steps += sum(train_ret) + sum(test_ret)
        last100.append(float(np.mean(train_ret[-100:])))
        test_mean.append(float(np.mean(test_ret)) if test_ret else float("nan"))
        log(f"{peer} agent {a}: train {tr:.2f}s test {te:.2f}s "
            f"last100 {last100[-1]:.1f} test {test_mean[-1]:.1f}")
    emit(args, peer, train_s=train_s, test_s=test_s, env_steps=steps,
         train_returns_last100=float(np.mean(last100)), test_return=float(np.mean(test_mean)),
         train_cpu_s=train_cpu, test_cpu_s=test_cpu, threads=threads, versions_=versions_)
