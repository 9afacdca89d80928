"""Gymnasium's CartPoleEnv in jnp, with gymnax's interface (reset/step with auto-reset).

The fallback environment of jax_vmap.py (`--env jnp`) and a subject of check_physics.py.
Same constants, explicit Euler, same order of operations, strict termination test,
reset from U(-0.05, 0.05); truncation after `max_steps` steps.
"""

import jax
import jax.numpy as jnp
import numpy as np


class JnpCartPole:
    """Gymnasium's CartPoleEnv in jnp, with gymnax's interface (reset/step, auto-reset)."""

    gravity, masscart, masspole, length, force_mag, tau = 9.8, 1.0, 0.1, 0.5, 10.0, 0.02
    total_mass = masspole + masscart
    polemass_length = masspole * length
    theta_threshold = 12 * 2 * np.pi / 360
    x_threshold = 2.4

    def __init__(self, max_steps):
        self.max_steps = max_steps

    def reset(self, key, params=None):
        s = jax.random.uniform(key, (4,), minval=-0.05, maxval=0.05)
        return s, (s, jnp.int32(0))

    def step(self, key, state, action, params=None):
        s, t = state
        x, x_dot, theta, theta_dot = s[0], s[1], s[2], s[3]
        force = jnp.where(action == 1, self.force_mag, -self.force_mag)
        costheta, sintheta = jnp.cos(theta), jnp.sin(theta)
        temp = (force + self.polemass_length * (theta_dot * theta_dot) * sintheta) / self.total_mass
        thetaacc = (self.gravity * sintheta - costheta * temp) / (
            self.length * (4.0 / 3.0 - self.masspole * (costheta * costheta) / self.total_mass))
        xacc = temp - self.polemass_length * thetaacc * costheta / self.total_mass
        s2 = jnp.stack([x + self.tau * x_dot, x_dot + self.tau * xacc,
                        theta + self.tau * theta_dot, theta_dot + self.tau * thetaacc])
        t2 = t + 1
        term = ((s2[0] < -self.x_threshold) | (s2[0] > self.x_threshold)
                | (s2[2] < -self.theta_threshold) | (s2[2] > self.theta_threshold))
        trunc = t2 >= self.max_steps
        done = term | trunc
        obs_re, (s_re, t_re) = self.reset(key)
        s3 = jnp.where(done, s_re, s2)
        t3 = jnp.where(done, t_re, t2)
        return s3, (s3, t3), jnp.ones(()), term, trunc, {}
