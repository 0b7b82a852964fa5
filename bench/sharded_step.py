"""The env step over a 2-device mesh against 1 device: cost per env (not a test).

Issue 12 part 1: with ``ppo.num_devices = D > 1`` the learner used to fall back to
``jax.vmap(env.step)``, which draws a whole new episode (morphology edit, derived constants,
observations) for every env on every step. ``mcarl.ppo.batched_step`` now runs the env's
compacted-reset ``batch_step`` on each device's shard of envs (``jax.shard_map``).

Side by side in one process with D host CPU devices (``XLA_FLAGS`` is set here before JAX
starts), the same N envs and T steps in a ``lax.scan``, repeats interleaved, medians:

* ``1 dev batch_step``    : ``batched_step(env)`` on one device (the 1-device training path);
* ``D dev shard_map``     : ``batched_step(env, mesh)``, N/D envs per device;
* ``D dev vmap(step)``    : the former fallback, ``jax.vmap(env.step)`` with the env axis sharded.

Per-env cost = time / (N T). On a CPU the D host devices share the machine's cores, so the
D-device rows measure the work done, not a speed-up: the target is that the shard_map row costs
what the 1-device row costs (within 10 %), and the vmap row shows what the fallback cost.

    python bench/sharded_step.py [--envs 256] [--steps 20] [--repeats 5] [--devices 2]
"""
from __future__ import annotations

import argparse
import os
import sys
import time


def _args():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--envs", type=int, default=256)
    ap.add_argument("--steps", type=int, default=20, help="env steps per timed call")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--devices", type=int, default=2, help="host CPU devices of the mesh")
    ap.add_argument("--action-std", type=float, default=0.5)
    ap.add_argument("--episode-s", type=float, default=None,
                    help="episode length in s (default the env's 20 s; short episodes make "
                         "resets frequent, where vmap(step) and batch_step differ most)")
    return ap.parse_args()


def main():
    args = _args()
    if "jax" in sys.modules:
        raise RuntimeError("bench/sharded_step.py must set XLA_FLAGS before JAX is imported")
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") +
                               f" --xla_force_host_platform_device_count={args.devices}")
    os.environ.setdefault("JAX_PLATFORMS", "cpu")
    import jax
    import numpy as np
    from jax.sharding import Mesh, NamedSharding, PartitionSpec as P

    from mcarl.envs import JoystickEnv, default_config
    from mcarl.ppo import batched_step

    n, T, D = args.envs, args.steps, args.devices
    if n % D:
        raise ValueError(f"--envs={n} must be a multiple of --devices={D}")
    cfg = default_config()
    if args.episode_s is not None:
        cfg.episode_length_s = args.episode_s
    env = JoystickEnv(cfg)
    mesh = Mesh(jax.devices()[:D], ("env",))
    shard = NamedSharding(mesh, P("env"))
    tshard = NamedSharding(mesh, P(None, "env"))
    s0 = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(0), n))
    acts = args.action_std * jax.random.normal(jax.random.PRNGKey(1), (T, n, env.action_size))

    def roll(step):
        return jax.jit(lambda s, a: jax.lax.scan(lambda s, x: (step(s, x), s.done.sum()), s, a))

    cases = {
        "1 dev batch_step": (roll(batched_step(env)), s0, acts),
        f"{D} dev shard_map": (roll(batched_step(env, mesh)), jax.device_put(s0, shard),
                               jax.device_put(acts, tshard)),
        f"{D} dev vmap(step)": (roll(jax.vmap(env.step)), jax.device_put(s0, shard),
                                jax.device_put(acts, tshard)),
    }
    print(f"jax {jax.__version__}, {jax.device_count()} host devices, robot {cfg.robot}, "
          f"N {n}, T {T}, episode {cfg.episode_length_s} s", flush=True)
    compile_s, dones = {}, {}
    for k, (f, s, a) in cases.items():
        t = time.time()
        out = jax.block_until_ready(f(s, a))
        compile_s[k] = time.time() - t
        dones[k] = int(np.asarray(out[1]).sum())
    times = {k: [] for k in cases}
    for _ in range(args.repeats):
        for k, (f, s, a) in cases.items():
            t = time.time()
            jax.block_until_ready(f(s, a))
            times[k].append(time.time() - t)
    med = {k: float(np.median(v)) for k, v in times.items()}
    base = med["1 dev batch_step"]
    print("\n| path | us per env step | vs 1 device | resets in the timed call | compile s |")
    print("|---|---|---|---|---|")
    for k in cases:
        print(f"| {k} | {1e6 * med[k] / (n * T):.1f} | {med[k] / base:.2f}x | {dones[k]} | "
              f"{compile_s[k]:.0f} |")


if __name__ == "__main__":
    main()
