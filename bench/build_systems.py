"""Benchmark: ms to build a batch of morphed Systems (edit.apply, jit + vmap), and for context
the ms of one batched mjx.step on the same batch.

    python bench/build_systems.py [--robot go1] [--batch 256] [--reps 10]

Prints the median over --reps runs after a warm-up (compile) run. The edit includes the derived
constants (kinematics + CRB + 18x18 inverse + 17 body Jacobians per System).
"""
import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np
from mcarl._quiet import import_mjx

import_mjx()  # before mujoco.mjx's own import: its "Failed to import warp" lines go to DEBUG
from mujoco import mjx  # noqa: E402

from mcarl import systems as S
from mcarl.systems import edit


def _median_ms(fn, reps):
    out = fn()
    jax.block_until_ready(out)  # warm-up / compile
    ts = []
    for _ in range(reps):
        t = time.perf_counter()
        jax.block_until_ready(fn())
        ts.append(1e3 * (time.perf_counter() - t))
    return float(np.median(ts)), out


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--robot", default="go1", choices=S.ROBOTS)
    p.add_argument("--batch", type=int, default=256)
    p.add_argument("--reps", type=int, default=10)
    p.add_argument("--preset", default="paper", choices=S.PRESETS)
    a = p.parse_args()
    base = S.load_system(a.robot)
    r = S.ranges(a.preset)
    keys = jax.random.split(jax.random.PRNGKey(0), a.batch)
    morph, ctrl = jax.jit(jax.vmap(lambda k: S.sample(k, r)))(keys)
    build = jax.jit(jax.vmap(lambda m, c: edit.apply(base, m, c)))
    t0 = time.perf_counter()
    jax.block_until_ready(build(morph, ctrl))
    compile_s = time.perf_counter() - t0
    ms_build, systems = _median_ms(lambda: build(morph, ctrl), a.reps)

    qpos = jax.vmap(lambda m: edit.home_qpos(base, m))(morph)
    ctrl0 = jnp.broadcast_to(jnp.asarray(base.key_ctrl[0]), (a.batch, base.nu))
    data = jax.vmap(lambda q, c: mjx.make_data(base).replace(qpos=q, ctrl=c))(qpos, ctrl0)
    step = jax.jit(jax.vmap(mjx.step))
    ms_step, _ = _median_ms(lambda: step(systems, data), a.reps)
    print(f"device {jax.devices()[0].platform}, robot {a.robot}, batch {a.batch}")
    print(f"build {a.batch} morphed Systems (edit.apply, jit+vmap): {ms_build:.2f} ms "
          f"(median of {a.reps}; first call incl. compile {compile_s:.1f} s)")
    print(f"one batched mjx.step on {a.batch} envs: {ms_step:.2f} ms (median of {a.reps})")


if __name__ == "__main__":
    main()
