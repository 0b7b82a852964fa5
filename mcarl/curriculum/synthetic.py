"""A synthetic reward landscape to exercise a curriculum without an env or learner.

The "policy" tracks a command (vx, vy, wz) with a fixed, known normalised reward (no learning):

    r_lin = exp(-((vx - 0.5) / 4.5)^2 - (vy / 2.5)^2 - (wz / 8)^2)
    r_ang = exp(-(wz / 3.5)^2 - (vx / 10)^2)

High near small commands (slightly easier forward than backward), decaying smoothly, and the
region where a frontier rule at (lin 0.8, ang 0.7) keeps opening bins is connected to the initial
box: r_lin >= 0.8 for vx in about [-1.6, 2.6] (vy = wz = 0), r_ang >= 0.7 for |wz| <= about 2.1.
So a working curriculum grows beyond the initial vx, wz box [-1, 1] but stops well inside the
max box. Observed episode rewards are the landscape at the sampled command plus Gaussian noise,
clipped to [0, 1].

:func:`run` drives ``sample -> rewards -> update`` for a number of iterations inside one
``lax.scan`` and returns the final carry and the bin weights after every iteration.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from mcarl.curriculum.base import Curriculum, CurriculumState


def bump_rewards(commands: jax.Array) -> tuple[jax.Array, jax.Array]:
    """[..., 3] commands -> (r_lin, r_ang), each [...] in (0, 1]."""
    vx, vy, wz = commands[..., 0], commands[..., 1], commands[..., 2]
    r_lin = jnp.exp(-((vx - 0.5) / 4.5) ** 2 - (vy / 2.5) ** 2 - (wz / 8.0) ** 2)
    r_ang = jnp.exp(-(wz / 3.5) ** 2 - (vx / 10.0) ** 2)
    return r_lin, r_ang


def run(cur: Curriculum, key: jax.Array, n_updates: int, n_envs: int, *, noise: float = 0.05,
        event_frac: float = 1.0, state: CurriculumState | None = None):
    """``n_updates`` iterations of: draw ``n_envs`` commands, observe noisy rewards for a random
    ``event_frac`` of them (the mask), update. Returns (final state, weights [n_updates, B])."""
    k_init, k_run = jax.random.split(key)
    state = cur.init(k_init) if state is None else state

    def body(st, k):
        ks, kn, km = jax.random.split(k, 3)
        commands, bins = cur.sample(st, ks, n_envs)
        r_lin, r_ang = bump_rewards(commands)
        eps = noise * jax.random.normal(kn, (2, n_envs))
        r_lin = jnp.clip(r_lin + eps[0], 0.0, 1.0)
        r_ang = jnp.clip(r_ang + eps[1], 0.0, 1.0)
        mask = jax.random.uniform(km, (n_envs,)) < event_frac
        st = cur.update(st, bins, r_lin, r_ang, mask)
        return st, cur.weights(st)

    return jax.lax.scan(body, state, jax.random.split(k_run, n_updates))
