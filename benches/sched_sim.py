#!/usr/bin/env python3
"""A simulation of rsem's sweep scheduler (src/sweep.rs), to estimate lane occupancy and
parallel efficiency at thread counts this machine does not have (e.g. 16).

It is a model, not a measurement. Inputs are measured: every agent's training episode
lengths and test env-steps come from a real dataset (`train_curves/`, `runs/` of an
`rsem run`), and the cost of one pack step of width W (ns, all lanes alive, M-steps
included) and of one test env-step come from `--step-ns` / `--test-ns` (defaults: measured
on the 2-core AVX-512 Xeon of results/bench, 1 thread). Assumptions: threads never wait
for each other except through the agent pool (no memory-bandwidth or frequency effects, no
other load), a pack step costs the same whatever number of its lanes is alive, records are
written by a writer thread off the trainers (its CPU is not modelled).

Policies:
- `queues`: the earlier scheduler, without the tail hand-over: each pack key's runs split round-robin
  into q = max(1, min(threads, n/32), ceil(n/1024)) fixed queues of 16 lane slots, one per
  rayon task; a queue's lanes go idle once it is empty.
- `pool`: one shared agent pool per pack key; every thread runs packs that draw from it;
  once the pool has no fresh agents, a pack whose live agents are ≤ W/2 hands them over at
  their episode boundaries and the thread starts a pack of width next_pow2(available) ≤ 16
  on what the pool holds (lanes that go idle poll the pool each step).

Efficiency at T threads = time at 1 thread / (T × time at T threads), same policy.

  python3 benches/sched_sim.py DATASET [--threads 1 2 16] [--scale N]

`--scale N` builds an N-times larger grid from the dataset's agents (agent k of the big grid
replays the agent k mod n of its own β in seed order, i.e. the paper grid's β-major run
order); say so when reporting.
"""
import argparse
import bisect
import glob
import heapq
import os
import sys

import pyarrow.parquet as pq

# ns per pack step of width W (all lanes alive; env step + forward + per-lane M-steps),
# measured with `train_pack::<W>` on 16 copies of one agent, 1 thread, AVX-512 path.
STEP_NS = {1: 477.0, 2: 546.0, 4: 640.0, 8: 1068.0, 16: 1718.0}
TEST_NS = 24.0  # ns per test env-step (test runs only, packs of 16: 41 M env-steps/s)


def load(ds):
    curves = {}
    for f in glob.glob(os.path.join(ds, "train_curves", "*.parquet")):
        t = pq.read_table(f, columns=["run_id", "episode", "length"]).to_pydict()
        for r, e, n in zip(t["run_id"], t["episode"], t["length"]):
            curves.setdefault(r, []).append((e, n))
    runs = {}
    for f in glob.glob(os.path.join(ds, "runs", "*.parquet")):
        t = pq.read_table(f, columns=["run_id", "beta", "test_env_steps"]).to_pydict()
        for r, b, s in zip(t["run_id"], t["beta"], t["test_env_steps"]):
            runs[r] = (b, s)
    agents = []
    for r in sorted(curves):
        lens = [n for _, n in sorted(curves[r])]
        pre = [0]
        for n in lens:
            pre.append(pre[-1] + n)
        agents.append({"id": r, "beta": runs[r][0], "pre": pre, "test": runs[r][1]})
    return agents


def scale(agents, n):
    if n == 1:
        return agents
    by_beta = {}
    for a in agents:
        by_beta.setdefault(a["beta"], []).append(a)
    out = []
    for b in sorted(by_beta, key=lambda b: min(a["id"] for a in by_beta[b])):
        src = by_beta[b]
        for k in range(len(src) * n):
            out.append(dict(src[k % len(src)], id=len(out)))
    return out


def width(n):
    w = 1
    while w < n and w < 16:
        w *= 2
    return w


class Pack:
    """One pack on one thread: W lane slots, the time of its step 0, its step counter.
    A lane holds [agent, base, episode]: the agent's episode e starts at pack step
    base + pre[e]."""

    def __init__(self, w, t0):
        self.w, self.t0, self.step, self.ver = w, t0, 0, 0
        self.lanes = [None] * w
        self.handing = False
        self.tests = []

    def time_of(self, step):
        return self.t0 + step * STEP_NS[self.w]

    def live(self):
        return sum(1 for ln in self.lanes if ln)


def simulate(agents, threads, policy):
    if policy == "queues":
        n = len(agents)
        q = max(1, min(threads, n // 32), -(-n // 1024))
        queues = [agents[j::q] for j in range(q)]
    else:
        queues = [list(agents)]
    qpos = [0] * len(queues)
    next_task = [0]
    src = [None] * threads  # the queue a thread draws from
    migrants = []  # (agent, episode) handed over, oldest first
    packs = [None] * threads
    clock = [0.0] * threads
    computed = [0]
    events = []

    def fresh_left(s):
        return qpos[s] < len(queues[s])

    def take(th):
        if policy == "pool" and migrants:
            return migrants.pop(0)
        s = src[th]
        if fresh_left(s):
            qpos[s] += 1
            return (queues[s][qpos[s] - 1], 0)
        return None

    def load(p, l, job):
        a, ep = job
        p.lanes[l] = [a, p.step - a["pre"][ep], ep]

    def advance(p, t):
        # bring an idle-polling pack's step counter up to time t (its lanes keep stepping)
        s = max(p.step, int(-(-(t - p.t0) // STEP_NS[p.w])))
        computed[0] += p.w * (s - p.step)
        p.step = s

    def test_cost(p):
        c = sum(a["test"] for a in p.tests) * TEST_NS
        p.tests = []
        return c

    def start(th, t):
        if policy == "queues":
            while src[th] is None or not fresh_left(src[th]):
                if next_task[0] >= len(queues):
                    return None
                src[th] = next_task[0]
                next_task[0] += 1
            w = width(len(queues[src[th]]))
        else:
            src[th] = 0
            avail = len(migrants) + len(queues[0]) - qpos[0]
            if avail == 0:
                return None
            w = width(avail)
        p = Pack(w, t)
        for l in range(w):
            j = take(th)
            if j is None:
                break
            load(p, l, j)
        return p

    def schedule(th):
        p = packs[th]
        if p is None:
            return
        p.ver += 1
        ends = []
        for a, base, ep in (ln for ln in p.lanes if ln):
            ends.append(base + (a["pre"][ep + 1] if p.handing else a["pre"][-1]))
        if ends:
            s = min(ends)
            heapq.heappush(events, (p.time_of(s), th, p.ver, s))

    for th in range(threads):
        packs[th] = start(th, 0.0)
        schedule(th)
    while events:
        t, th, ver, s = heapq.heappop(events)
        p = packs[th]
        if p is None or p.ver != ver:
            continue
        computed[0] += p.w * (s - p.step)
        p.step = s
        for l, ln in enumerate(p.lanes):
            if ln is None:
                continue
            a, base, ep = ln
            if base + a["pre"][-1] == s:  # agent done
                p.lanes[l] = None
                p.tests.append(a)
                if len(p.tests) >= 16:
                    p.t0 += test_cost(p)
                if not p.handing:
                    j = take(th)
                    if j is not None:
                        load(p, l, j)
            elif p.handing and base + a["pre"][ep + 1] == s:  # boundary: hand over
                p.lanes[l] = None
                migrants.append((a, ep + 1))
        if policy == "pool":
            # idle lanes poll the pool every step: migrants go to packs with room
            for o in range(threads):
                q = packs[o]
                if q is None or q.handing or not migrants or q.live() == q.w:
                    continue
                if o != th:
                    advance(q, t)
                for l in range(q.w):
                    if q.lanes[l] is None and migrants:
                        load(q, l, migrants.pop(0))
                if o != th:
                    schedule(o)
            if not fresh_left(0) and not p.handing and p.w > 1 and 0 < p.live() <= p.w // 2:
                p.handing = True
                for ln in p.lanes:
                    if ln:  # its current episode: the last that started at or before s
                        a, base, _ = ln
                        ln[2] = bisect.bisect_right(a["pre"], s - base) - 1
        if p.live() == 0:
            tt = p.time_of(s) + test_cost(p)
            clock[th] = tt
            packs[th] = start(th, tt)
            schedule(th)
            if policy == "pool":
                for o in range(threads):  # idle threads wake for migrants
                    if packs[o] is None and migrants:
                        packs[o] = start(o, max(clock[o], tt))
                        schedule(o)
        else:
            schedule(th)
    total = sum(a["pre"][-1] for a in agents)
    return max(clock), total / max(computed[0], 1)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("dataset")
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2, 16])
    ap.add_argument("--scale", type=int, default=1)
    ap.add_argument("--policy", nargs="+", default=["queues", "pool"])
    args = ap.parse_args()
    agents = scale(load(args.dataset), args.scale)
    print(f"simulation (not a measurement): {len(agents)} agents from {args.dataset}"
          + (f" replayed {args.scale}×" if args.scale > 1 else ""))
    print(f"{'policy':<7} {'threads':>7} {'time (model s)':>14} {'occupancy':>9} {'efficiency':>10}")
    for pol in args.policy:
        t1 = None
        for th in sorted(set([1] + args.threads)):
            t, occ = simulate(agents, th, pol)
            if th == 1:
                t1 = t
            if th in args.threads:
                print(f"{pol:<7} {th:>7} {t / 1e9:14.3f} {occ:9.1%} {t1 / (th * t):10.1%}")


if __name__ == "__main__":
    sys.exit(main())
