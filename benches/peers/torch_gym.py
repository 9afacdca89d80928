#!/usr/bin/env python3
"""Peer: PyTorch + Gymnasium, one agent at a time, in the style of PyTorch's REINFORCE example
(pytorch/examples reinforcement_learning/reinforce.py), minus its dropout and return
normalisation (the paper uses raw weights).

Workload (the paper protocol): Gymnasium CartPole-v1 capped at 200 steps
(`gym.make(..., max_episode_steps=200)`, i.e. a TimeLimit wrapper), MLP 4-16 ReLU-2 softmax,
Adam(lr 0.01, decayed lr/(1 + 0.001 k)), gamma 0.99, one episode and one Adam step per
iteration, loss = -sign(beta) * sum_t w_t log pi(a_t|s_t), w_t = R_t (beta = 0) or
exp(beta R_t); 1000 training episodes, then 500 test episodes with sampled actions.
"""

import time

import _common as C

p = C.parser(__doc__.splitlines()[1], default_agents=1)
p.add_argument("--threads", type=int, default=1, help="torch.set_num_threads (default 1)")
args = C.finish_args(p, p.parse_args())

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402
import torch.nn as nn  # noqa: E402
import torch.nn.functional as F  # noqa: E402
import torch.optim as optim  # noqa: E402
from torch.distributions import Categorical  # noqa: E402

torch.set_num_threads(args.threads)


class Policy(nn.Module):
    def __init__(self):
        super().__init__()
        self.affine1 = nn.Linear(4, C.HIDDEN)
        self.affine2 = nn.Linear(C.HIDDEN, 2)

    def forward(self, x):
        x = F.relu(self.affine1(x))
        return F.softmax(self.affine2(x), dim=1)


def select_action(policy, state, log_probs=None):
    state = torch.from_numpy(state).float().unsqueeze(0)
    probs = policy(state)
    m = Categorical(probs)
    action = m.sample()
    if log_probs is not None:
        log_probs.append(m.log_prob(action))
    return action.item()


def finish_episode(optimizer, scheduler, log_probs, rewards):
    R = 0.0
    returns = []
    for r in rewards[::-1]:
        R = r + args.gamma * R
        returns.insert(0, R)
    returns = torch.tensor(returns)
    w = returns if args.beta == 0.0 else torch.exp(args.beta * returns)
    sign = C.direction_sign(args.beta)
    loss = -sign * (w * torch.cat(log_probs)).sum()
    optimizer.zero_grad()
    loss.backward()
    optimizer.step()
    scheduler.step()


def run_agent(seed):
    torch.manual_seed(seed)
    env = gym.make("CartPole-v1", max_episode_steps=C.HORIZON)
    env.reset(seed=seed)
    env.action_space.seed(seed)
    policy = Policy()
    optimizer = optim.Adam(policy.parameters(), lr=args.lr)
    scheduler = optim.lr_scheduler.LambdaLR(optimizer, lambda k: 1.0 / (1.0 + args.lr_decay * k))

    train_returns = []
    t0, c0 = time.perf_counter(), time.process_time()
    for _ in range(args.train_episodes):
        state, _ = env.reset()
        log_probs, rewards = [], []
        while True:
            action = select_action(policy, state, log_probs)
            state, reward, terminated, truncated, _ = env.step(action)
            rewards.append(reward)
            if terminated or truncated:
                break
        finish_episode(optimizer, scheduler, log_probs, rewards)
        train_returns.append(len(rewards))
    t1, c1 = time.perf_counter(), time.process_time()

    test_returns = []
    with torch.no_grad():
        for _ in range(args.test_episodes):
            state, _ = env.reset()
            n = 0
            while True:
                action = select_action(policy, state)
                state, reward, terminated, truncated, _ = env.step(action)
                n += 1
                if terminated or truncated:
                    break
            test_returns.append(n)
    t2, c2 = time.perf_counter(), time.process_time()
    env.close()
    return (t1 - t0, t2 - t1, c1 - c0, c2 - c1), train_returns, test_returns


C.run_agents(args, "torch_gym", run_agent, threads=args.threads,
             versions_=C.versions("torch", "gymnasium", "numpy"))
