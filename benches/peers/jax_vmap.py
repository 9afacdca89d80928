#!/usr/bin/env python3
"""Peer: JAX, many agents at once: jit + vmap over agents + lax.scan over a fixed 200-step
horizon with done masks (and lax.scan over the training iterations).

Environment: gymnax's CartPole-v1 (`--env gymnax`, the default when gymnax imports) with
`max_steps_in_episode=200`, or the same cart-pole written here in jnp (`--env jnp`).
gymnax's physics are Gymnasium's (same constants, explicit Euler, same formulas, strict
termination; `check_physics.py` compares them step by step); JAX computes in float32 unless
`--x64`. Policy: MLP 4-16 ReLU-2 softmax; optax Adam(lr 0.01, decayed lr/(1 + 0.001 k)),
gamma 0.99, one episode + one Adam step per iteration per agent,
loss = -sign(beta) * sum_t mask_t w_t log pi(a_t|s_t). Test: 500 episodes per agent with
sampled actions (vmapped over agents and episodes).

Timing: the train and test programs are compiled ahead of time (`jit(...).lower().compile()`,
reported as compile_s) and then run once each; train_s / test_s are those runs' wall
seconds (with block_until_ready). env_steps counts only alive transitions; masked_steps
counts every lane-step the scan computed (agents x episodes x 200).
"""

import importlib.util
import os
import time

import _common as C

p = C.parser(__doc__.splitlines()[1], default_agents=256, quick_agents=16)
p.add_argument("--env", choices=["gymnax", "jnp"], default=None,
               help="cart-pole implementation (default gymnax if importable)")
p.add_argument("--loop", choices=["scan", "python"], default="scan",
               help="training iterations as one lax.scan (default) or a python loop "
                    "over a jitted iteration")
p.add_argument("--threads", type=int, default=0,
               help="0: XLA's default (all cores); 1: one core (affinity + XLA flags)")
p.add_argument("--x64", action="store_true", help="float64 (jax_enable_x64)")
args = C.finish_args(p, p.parse_args())

if args.threads == 1:
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "")
                               + " --xla_cpu_multi_thread_eigen=false"
                               + " intra_op_parallelism_threads=1").strip()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import optax  # noqa: E402

if args.x64:
    jax.config.update("jax_enable_x64", True)


# --- environment ---------------------------------------------------------------------------
from jnp_cartpole import JnpCartPole  # noqa: E402

if args.env is None:
    args.env = "gymnax" if importlib.util.find_spec("gymnax") else "jnp"
    if args.env == "jnp":
        C.log("jax_vmap: gymnax is not installed; using the jnp cart-pole")

if args.env == "gymnax":
    import gymnax

    env, env_params = gymnax.make("CartPole-v1")
    env_params = env_params.replace(max_steps_in_episode=C.HORIZON)
else:
    env, env_params = JnpCartPole(C.HORIZON), None

SIGN = C.direction_sign(args.beta)
BETA = args.beta
GAMMA = args.gamma


# --- policy and training ---------------------------------------------------------------------
def init_params(key):
    k = jax.random.split(key, 4)
    a1, a2 = 1.0 / np.sqrt(4), 1.0 / np.sqrt(C.HIDDEN)
    return {
        "W1": jax.random.uniform(k[0], (4, C.HIDDEN), minval=-a1, maxval=a1),
        "b1": jax.random.uniform(k[1], (C.HIDDEN,), minval=-a1, maxval=a1),
        "W2": jax.random.uniform(k[2], (C.HIDDEN, 2), minval=-a2, maxval=a2),
        "b2": jax.random.uniform(k[3], (2,), minval=-a2, maxval=a2),
    }


def logits_fn(P, obs):
    h = jax.nn.relu(obs @ P["W1"] + P["b1"])
    return h @ P["W2"] + P["b2"]


optimizer = optax.adam(learning_rate=lambda k: args.lr / (1.0 + args.lr_decay * k))


def rollout(P, key, record):
    """One episode over a fixed horizon; alive[t] marks the real transitions."""
    k_reset, k_steps = jax.random.split(key)
    obs, st = env.reset(k_reset, env_params)

    def body(carry, k):
        obs, st, alive = carry
        k_a, k_s = jax.random.split(k)
        a = jax.random.categorical(k_a, logits_fn(P, obs))
        obs2, st2, _r, term, trunc, _info = env.step(k_s, st, a, env_params)
        alive2 = alive & ~(term | trunc)
        out = (obs, a, alive) if record else alive
        return (obs2, st2, alive2), out

    _, out = jax.lax.scan(body, (obs, st, jnp.bool_(True)), jax.random.split(k_steps, C.HORIZON))
    return out


def loss_fn(P, O, A, M):
    logp = jax.nn.log_softmax(logits_fn(P, O))
    logp = jnp.take_along_axis(logp, A[:, None], axis=1)[:, 0]
    m = M.astype(logp.dtype)

    def rtg_body(R, mt):
        R = mt * (1.0 + GAMMA * R)
        return R, R

    _, rtg = jax.lax.scan(rtg_body, jnp.zeros((), logp.dtype), m, reverse=True)
    w = rtg if BETA == 0.0 else jnp.exp(BETA * rtg) * m
    return -SIGN * jnp.sum(m * w * logp)


def train_iter(P, opt_state, key):
    O, A, M = rollout(P, key, record=True)
    g = jax.grad(loss_fn)(P, O, A, M)
    updates, opt_state = optimizer.update(g, opt_state, P)
    return optax.apply_updates(P, updates), opt_state, M.sum()


v_train_iter = jax.vmap(train_iter)


def train_all(P, opt_state, keys):  # keys: (iterations, agents, 2)
    def body(carry, k):
        P, s = carry
        P, s, n = v_train_iter(P, s, k)
        return (P, s), n

    (P, opt_state), lengths = jax.lax.scan(body, (P, opt_state), keys)
    return P, opt_state, lengths


def test_all(P, keys):  # keys: (agents, episodes, 2)
    def one(P, k):
        return rollout(P, k, record=False).sum()

    return jax.vmap(jax.vmap(one, in_axes=(None, 0)), in_axes=(0, 0))(P, keys)


# --- run -------------------------------------------------------------------------------------
N, E_TR, E_TE = args.agents, args.train_episodes, args.test_episodes
root = jax.random.PRNGKey(args.seed)
k_init, k_train, k_test = jax.random.split(root, 3)
P = jax.vmap(init_params)(jax.random.split(k_init, N))
opt_state = jax.vmap(optimizer.init)(P)
train_keys = jax.random.split(k_train, E_TR * N).reshape(E_TR, N, -1)
test_keys = jax.random.split(k_test, N * E_TE).reshape(N, E_TE, -1)
jax.block_until_ready((P, opt_state, train_keys, test_keys))

t0 = time.perf_counter()
if args.loop == "scan":
    train_c = jax.jit(train_all).lower(P, opt_state, train_keys).compile()
else:
    iter_c = jax.jit(v_train_iter).lower(P, opt_state, train_keys[0]).compile()
test_c = jax.jit(test_all).lower(P, test_keys).compile()
compile_s = time.perf_counter() - t0
C.log(f"jax_vmap: compiled in {compile_s:.2f}s (env {args.env}, loop {args.loop}, "
      f"devices {jax.devices()})")

t0, c0 = time.perf_counter(), time.process_time()
if args.loop == "scan":
    P, opt_state, lengths = train_c(P, opt_state, train_keys)
    lengths = np.asarray(jax.block_until_ready(lengths))
else:
    out = []
    for i in range(E_TR):
        P, opt_state, n = iter_c(P, opt_state, train_keys[i])
        out.append(n)
    lengths = np.asarray(jax.block_until_ready(jnp.stack(out))) if out else np.zeros((0, N))
t1, c1 = time.perf_counter(), time.process_time()
test_lengths = np.asarray(jax.block_until_ready(test_c(P, test_keys)))
t2, c2 = time.perf_counter(), time.process_time()

train_s, test_s = t1 - t0, t2 - t1
env_steps = int(lengths.sum()) + int(test_lengths.sum())
masked = N * (E_TR + E_TE) * C.HORIZON
last100 = float(lengths[-100:].mean()) if E_TR else float("nan")
test_mean = float(test_lengths.mean()) if E_TE else float("nan")
C.log(f"jax_vmap: train {train_s:.2f}s test {test_s:.2f}s last100 {last100:.1f} "
      f"test {test_mean:.1f} alive/masked {env_steps / masked:.3f}")

C.emit(args, "jax_vmap", train_s=train_s, test_s=test_s, env_steps=env_steps,
       train_returns_last100=last100, test_return=test_mean, compile_s=compile_s,
       masked_steps=masked, train_cpu_s=c1 - c0, test_cpu_s=c2 - c1,
       threads=(1 if args.threads == 1 else os.cpu_count()),
       masked_steps_per_s=masked / (train_s + test_s) if train_s + test_s > 0 else None,
       env=args.env, loop=args.loop, dtype="float64" if args.x64 else "float32",
       versions_=C.versions("jax", "jaxlib", "gymnax", "optax", "flax", "numpy"))
