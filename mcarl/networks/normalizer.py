"""Running observation normaliser: a pure Welford / Chan carry, one statistic per obs part.

For each normalised part ``k`` the carry holds the sample count ``n`` (shared by all parts, since
every part is observed once per env step), the running mean ``mu_k`` and the population variance
``var_k``. A batch ``X`` (rows = samples) with mean ``m``, variance ``s2`` and size ``b`` is merged
with Chan et al.'s parallel update (the batched form of Welford's algorithm)::

    d    = m - mu
    n'   = n + b
    mu'  = mu + d * b / n'
    var' = (var * n + s2 * b + d^2 * n * b / n') / n'

Normalisation is ``clip((x - mu) / max(sqrt(var), std_min), -clip, clip)``. ``std_min`` (1e-2)
keeps features that never vary in training (a morphology component fixed by a preset, a one-hot
robot id with one robot) from blowing up at deployment on another robot; ``clip`` (10) follows
rsl_rl's observation clipping of 100 scaled to normalised units (legged_gym clips normalised
observations at 100; brax does not clip). Both are arguments.

Parts absent from the carry (e.g. ``robot_id``, or ``privileged`` at deployment) pass through
/ are skipped, so the same function serves the teacher (training) and student (deployment) paths.
"""
from typing import Dict, Mapping, Sequence

import flax.struct
import jax
import jax.numpy as jnp


@flax.struct.dataclass
class Normalizer:
    count: jax.Array  # scalar float32, samples seen
    mean: Dict[str, jax.Array]
    var: Dict[str, jax.Array]


def normalizer_init(obs_example: Mapping[str, jax.Array], keys: Sequence[str]) -> Normalizer:
    """Empty statistics (mean 0, var 1, count 0) for ``keys`` of a single-env obs example."""
    missing = [k for k in keys if k not in obs_example]
    if missing:
        raise ValueError(
            f"normalize_keys={tuple(keys)}: {missing} not in the observation; "
            f"available parts: {sorted(obs_example)}"
        )
    mean = {k: jnp.zeros(jnp.shape(obs_example[k]), jnp.float32) for k in keys}
    var = {k: jnp.ones(jnp.shape(obs_example[k]), jnp.float32) for k in keys}
    return Normalizer(count=jnp.zeros((), jnp.float32), mean=mean, var=var)


def normalizer_update(
    nstate: Normalizer, obs_batch: Mapping[str, jax.Array], mask: jax.Array | None = None
) -> Normalizer:
    """Merge a batch of observations (any number of leading batch axes) into the statistics.

    ``mask`` (same leading shape, bool/float) optionally drops samples (weight 0).
    """
    mean, var = {}, {}
    count = nstate.count
    b = None
    for k in nstate.mean:
        feat_ndim = nstate.mean[k].ndim
        x = jnp.asarray(obs_batch[k], jnp.float32)
        x = x.reshape((-1,) + x.shape[x.ndim - feat_ndim:])
        if mask is None:
            w = jnp.ones((x.shape[0],), jnp.float32)
        else:
            w = jnp.asarray(mask, jnp.float32).reshape(-1)
        wb = w.reshape((-1,) + (1,) * feat_ndim)
        b = jnp.sum(w)
        safe_b = jnp.maximum(b, 1.0)
        bm = jnp.sum(x * wb, axis=0) / safe_b
        bv = jnp.sum(wb * (x - bm) ** 2, axis=0) / safe_b
        tot = count + b
        safe_tot = jnp.maximum(tot, 1.0)
        d = bm - nstate.mean[k]
        mean[k] = nstate.mean[k] + d * b / safe_tot
        m2 = nstate.var[k] * count + bv * b + d**2 * count * b / safe_tot
        # With nothing seen yet (tot == 0) keep the initial unit variance.
        var[k] = jnp.where(tot > 0, m2 / safe_tot, nstate.var[k])
    new_count = count if b is None else count + b
    return Normalizer(count=new_count, mean=mean, var=var)


def normalize(
    nstate: Normalizer, obs: Mapping[str, jax.Array], std_min: float = 1e-2, clip: float = 10.0
) -> Dict[str, jax.Array]:
    """Normalised copy of ``obs``; parts without statistics are returned unchanged."""
    out = {}
    for k, x in obs.items():
        if k in nstate.mean:
            std = jnp.maximum(jnp.sqrt(nstate.var[k]), std_min)
            out[k] = jnp.clip((x - nstate.mean[k]) / std, -clip, clip)
        else:
            out[k] = x
    return out
