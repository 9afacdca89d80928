#!/usr/bin/env python3
"""Peer: hand-written numpy REINFORCE, one agent at a time, scalar episode loop.

Cart-pole is Gymnasium's CartPoleEnv re-typed in Python floats (same constants, same
explicit-Euler step, same order of operations, same strict termination test, reset from
U(-0.05, 0.05)), capped at 200 steps. Policy: MLP 4-16 ReLU-2 softmax in numpy float64,
forward per step during the rollout; after the episode, one batched forward/backward over
the episode's steps and one hand-written Adam step (PyTorch's Adam: bias-corrected moments,
eps 1e-8 outside the square root), lr 0.01 decayed lr/(1 + 0.001 k), gamma 0.99,
loss = -sign(beta) * sum_t w_t log pi(a_t|s_t). Init like nn.Linear: U(+-1/sqrt(fan_in)).
"""

import math
import time

import _common as C

import numpy as np

args = None  # set by main()

# --- Gymnasium's CartPoleEnv, in Python floats ------------------------------------------
GRAVITY = 9.8
MASSCART = 1.0
MASSPOLE = 0.1
TOTAL_MASS = MASSPOLE + MASSCART
LENGTH = 0.5
POLEMASS_LENGTH = MASSPOLE * LENGTH
FORCE_MAG = 10.0
TAU = 0.02
THETA_THRESHOLD = 12 * 2 * math.pi / 360
X_THRESHOLD = 2.4


def cartpole_step(x, x_dot, theta, theta_dot, action):
    force = FORCE_MAG if action == 1 else -FORCE_MAG
    costheta = math.cos(theta)
    sintheta = math.sin(theta)
    temp = (force + POLEMASS_LENGTH * (theta_dot * theta_dot) * sintheta) / TOTAL_MASS
    thetaacc = (GRAVITY * sintheta - costheta * temp) / (
        LENGTH * (4.0 / 3.0 - MASSPOLE * (costheta * costheta) / TOTAL_MASS))
    xacc = temp - POLEMASS_LENGTH * thetaacc * costheta / TOTAL_MASS
    x = x + TAU * x_dot
    x_dot = x_dot + TAU * xacc
    theta = theta + TAU * theta_dot
    theta_dot = theta_dot + TAU * thetaacc
    terminated = (x < -X_THRESHOLD or x > X_THRESHOLD
                  or theta < -THETA_THRESHOLD or theta > THETA_THRESHOLD)
    return x, x_dot, theta, theta_dot, terminated


# --- policy ------------------------------------------------------------------------------
def init_params(rng):
    k1 = 1.0 / math.sqrt(4)
    k2 = 1.0 / math.sqrt(C.HIDDEN)
    return {
        "W1": rng.uniform(-k1, k1, (4, C.HIDDEN)),
        "b1": rng.uniform(-k1, k1, C.HIDDEN),
        "W2": rng.uniform(-k2, k2, (C.HIDDEN, 2)),
        "b2": rng.uniform(-k2, k2, 2),
    }


def prob_right(P, s):
    """pi(a=1 | s) for one state (the per-step forward of the rollout)."""
    h = np.maximum(s @ P["W1"] + P["b1"], 0.0)
    z = h @ P["W2"] + P["b2"]
    return 1.0 / (1.0 + math.exp(z[0] - z[1]))  # softmax over two logits


def grads(P, S, A, W, sign):
    """Gradient of loss = -sign * sum_t W_t log pi(A_t | S_t)."""
    zh = S @ P["W1"] + P["b1"]
    h = np.maximum(zh, 0.0)
    z = h @ P["W2"] + P["b2"]
    z = z - z.max(axis=1, keepdims=True)
    e = np.exp(z)
    pr = e / e.sum(axis=1, keepdims=True)
    onehot = np.zeros_like(pr)
    onehot[np.arange(len(A)), A] = 1.0
    gz = (-sign) * W[:, None] * (onehot - pr)  # d loss / d logits
    gh = (gz @ P["W2"].T) * (zh > 0.0)
    return {"W1": S.T @ gh, "b1": gh.sum(0), "W2": h.T @ gz, "b2": gz.sum(0)}


class Adam:
    def __init__(self, P, lr, decay, b1=0.9, b2=0.999, eps=1e-8):
        self.lr, self.decay, self.b1, self.b2, self.eps = lr, decay, b1, b2, eps
        self.m = {k: np.zeros_like(v) for k, v in P.items()}
        self.v = {k: np.zeros_like(v) for k, v in P.items()}
        self.t = 0

    def step(self, P, G):
        lr = self.lr / (1.0 + self.decay * self.t)
        self.t += 1
        bc1 = 1.0 - self.b1 ** self.t
        bc2 = 1.0 - self.b2 ** self.t
        for k in P:
            m = self.m[k]
            v = self.v[k]
            m *= self.b1
            m += (1.0 - self.b1) * G[k]
            v *= self.b2
            v += (1.0 - self.b2) * G[k] * G[k]
            P[k] -= (lr / bc1) * m / (np.sqrt(v) / math.sqrt(bc2) + self.eps)


def episode(P, rng, record):
    x, x_dot, theta, theta_dot = (float(v) for v in rng.uniform(-0.05, 0.05, 4))
    states, actions = [], []
    n = 0
    while n < C.HORIZON:
        s = np.array((x, x_dot, theta, theta_dot))
        a = 1 if rng.random() < prob_right(P, s) else 0
        if record:
            states.append(s)
            actions.append(a)
        x, x_dot, theta, theta_dot, terminated = cartpole_step(x, x_dot, theta, theta_dot, a)
        n += 1
        if terminated:
            break
    return n, states, actions


def run_agent(seed):
    rng = np.random.default_rng(seed)
    P = init_params(rng)
    opt = Adam(P, args.lr, args.lr_decay)
    sign = C.direction_sign(args.beta)
    train_returns = []
    t0, c0 = time.perf_counter(), time.process_time()
    for _ in range(args.train_episodes):
        n, states, actions = episode(P, rng, record=True)
        rtg = np.empty(n)
        R = 0.0
        for t in range(n - 1, -1, -1):
            R = 1.0 + args.gamma * R
            rtg[t] = R
        W = rtg if args.beta == 0.0 else np.exp(args.beta * rtg)
        opt.step(P, grads(P, np.stack(states), np.array(actions), W, sign))
        train_returns.append(n)
    t1, c1 = time.perf_counter(), time.process_time()
    test_returns = [episode(P, rng, record=False)[0] for _ in range(args.test_episodes)]
    t2, c2 = time.perf_counter(), time.process_time()
    return (t1 - t0, t2 - t1, c1 - c0, c2 - c1), train_returns, test_returns


def main():
    global args
    p = C.parser(__doc__.splitlines()[1], default_agents=1)
    args = C.finish_args(p, p.parse_args())
    C.run_agents(args, "numpy_reinforce", run_agent, threads=1, versions_=C.versions("numpy"))


if __name__ == "__main__":
    main()
