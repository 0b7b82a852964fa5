"""Cost of one curriculum update (and one sample) at a given env count.

    python bench/curriculum_cost.py                     # all kinds, 4096 events / envs
    python bench/curriculum_cost.py --kinds hacl --events 10000 --repeats 50

For each kind: jit ``update`` and ``sample``, warm up, then time ``--repeats`` calls (each fed the
previous call's carry, as in training) and print the median in ms. Events are the episode ends of
one training iteration; with 4096 envs and 20 s episodes that is far fewer than 4096 per iteration
in practice, so ``--events 4096`` (every env ending an episode) is the worst case. For context: a
PPO iteration at 4096 envs takes seconds on CPU, so HACL's update is a small fraction of it.
"""
from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np

from mcarl.curriculum import KINDS, default_config, make_curriculum


def median_ms(fn, n: int) -> float:
    times = []
    for _ in range(n):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        times.append(time.perf_counter() - t0)
    return 1e3 * float(np.median(times))


def bench_kind(kind: str, events: int, envs: int, repeats: int, overrides: dict) -> dict:
    cfg = default_config(kind)
    if kind == "hacl" and overrides:
        cfg.hacl.update(overrides)
    cur = make_curriculum(cfg)
    update, sample = jax.jit(cur.update), jax.jit(cur.sample, static_argnums=2)
    key = jax.random.key(0)
    state = cur.init(key)
    k1, k2, k3 = jax.random.split(jax.random.key(1), 3)
    _, bins = sample(state, k1, events)
    r_lin = jax.random.uniform(k2, (events,))
    r_ang = jax.random.uniform(k3, (events,))
    mask = jnp.ones((events,), bool)

    t0 = time.perf_counter()
    jax.block_until_ready(update(state, bins, r_lin, r_ang, mask))
    compile_s = time.perf_counter() - t0
    holder = {"s": state}

    def one_update():
        holder["s"] = update(holder["s"], bins, r_lin, r_ang, mask)
        return holder["s"]

    for _ in range(3):
        one_update()
    upd = median_ms(one_update, repeats)
    jax.block_until_ready(sample(holder["s"], k1, envs))
    smp = median_ms(lambda: sample(holder["s"], k1, envs), repeats)
    return dict(kind=kind, update_ms=upd, sample_ms=smp, compile_s=compile_s)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--kinds", nargs="+", default=list(KINDS), choices=KINDS)
    ap.add_argument("--events", type=int, default=4096, help="episode-end events per update")
    ap.add_argument("--envs", type=int, default=4096, help="commands drawn per sample call")
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--input-bins", type=int, default=None,
                    help="HACL: bins fed to the LSTM per update (default: config's 256)")
    ap.add_argument("--replay-len", type=int, default=None, help="HACL: replay window K")
    args = ap.parse_args(argv)
    overrides = {k: v for k, v in (("input_bins", args.input_bins),
                                   ("replay_len", args.replay_len)) if v is not None}
    print(f"device: {jax.devices()[0].device_kind} ({jax.default_backend()}), "
          f"events/update {args.events}, envs/sample {args.envs}, median of {args.repeats}")
    for kind in args.kinds:
        r = bench_kind(kind, args.events, args.envs, args.repeats, overrides)
        extra = f" {overrides}" if kind == "hacl" and overrides else ""
        print(f"{kind:8s}{extra}: update {r['update_ms']:8.2f} ms   sample {r['sample_ms']:7.3f} ms"
              f"   (first call incl. compile {r['compile_s']:.1f} s)")


if __name__ == "__main__":
    main()
