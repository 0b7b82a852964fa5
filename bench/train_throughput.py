"""Training throughput: env steps/s of one full PPO iteration (rollout + update) of mcarl's
learner vs brax's ``brax.training.agents.ppo.train`` on the same env and network sizes.

    python bench/train_throughput.py                       # 256 and 1024 envs, auto env
    python bench/train_throughput.py --envs 4096 --iters 5 --train-seconds 120   # (bench/gpu.sh)
    python bench/train_throughput.py --env toy --no-brax
    python bench/train_throughput.py --envs 256 1024 --iters 3 --repeats 2   # docs/results.md

``--repeats R`` runs every (implementation, N) R times, alternated (mcarl, brax, mcarl, ...),
and the table gives the median steps/s, its range and the ratio of the medians: one short
measurement per side moved by 2x between sessions on this shared 2-core machine.

Env: ``--env auto`` uses the real Go1 joystick env (``mcarl.envs.JoystickEnv``) when it imports
and builds, else falls back to the toy env (``mcarl.envs.toy``) with a message.

What is timed. mcarl: ``trainer.train_iteration`` (one jitted program: T = 24 steps x N envs
rollout, GAE, 5 epochs x 4 minibatches, adaptation regression), timed over ``--iters``
iterations after a first (compiling) call. brax: ``ppo.train`` with num_envs = N,
unroll_length = 24, batch_size = N / 4, num_minibatches = 4, num_updates_per_batch = 5, so one
brax training step consumes the same N x 24 env steps and makes the same 20 gradient steps;
its own ``training/sps`` of the second training epoch (``--iters`` steps, compile excluded).
Networks: mcarl's paper networks (actor/critic [512, 256, 128] ELU + morphology encoder
[128, 64] + env-factor encoder [256, 128] -> 18 + adaptation module [256, 32] -> 18); brax's
policy and value MLPs [512, 256, 128] ELU on the flat observation [state, privileged, morph]
(brax has no encoders; a thin adapter flattens the dict observation). brax's env wrapper is
its EpisodeWrapper (the episode bookkeeping brax's PPO reads) and VmapWrapper, without its
AutoResetWrapper: the env resets itself inside ``step``.

Rows: ``mcarl`` trains the paper's networks (above); ``mcarl-plain`` (``--mcarl-nets``) the same
learner with ``NetworkConfig(use_privileged=False)``: actor / critic [512, 256, 128] on [state,
clock, z_m], no env-factor encoder and no adaptation module, i.e. brax's work: the ratio of that
row is the learner and env step against brax's on the same networks. ``mcarl-mirror``
(``--mcarl-nets mirror``) is the ``mcarl`` row with the left-right mirror loss
(ppo.mirror_coef = 1: per minibatch a second pass of the actor, the morphology and
env-factor encoders and the adaptation module on the mirrored observations, and one more of
the env-factor encoder for the mirrored adaptation target); the line under the table gives
its steps/s over the ``mcarl`` row's, measured in the same run (``python
bench/train_throughput.py --envs 256 --mcarl-nets paper mirror --no-brax --repeats 2``).

``MFLOP/step`` is the
dense-layer arithmetic of one env step (rollout forward + ``num_epochs`` x forward and backward,
counted as 3 x forward, of every layer a sample passes through; the adaptation module's target
forward included), from the parameter shapes; ``GFLOP/s`` = that x steps/s, a lower bound on
the rate of the dense arithmetic (the measured time also holds the env step).

Each (implementation, N) runs in its own subprocess so ``resource.getrusage`` maxrss is that
run's peak host memory; on a GPU the device's ``peak_bytes_in_use`` is printed too.
"""
import argparse
import functools
import json
import os
import resource
import statistics
import subprocess
import sys
import time

import jax.numpy as jnp

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
from mcarl._quiet import import_mjx  # noqa: E402 -- before brax, which imports mujoco.mjx

import_mjx()
from brax.envs.base import Env  # noqa: E402


def _setup_jax():
    import jax

    cache = os.environ.get("MCARL_JAX_CACHE",
                           os.path.join(os.path.expanduser("~"), ".cache", "mcarl", "jax"))
    jax.config.update("jax_compilation_cache_dir", cache)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
    if not hasattr(jax, "device_put_replicated"):
        # brax 0.14.2 calls jax.device_put_replicated (removed in jax 0.10). Stacking copies
        # along a new leading axis is what pmap needs from it.
        import jax.numpy as jnp

        def device_put_replicated(x, devices):
            return jax.tree.map(lambda a: jnp.stack([jnp.asarray(a)] * len(devices)), x)

        jax.device_put_replicated = device_put_replicated
    return jax


def make_env(kind):
    """-> (env, name). ``kind``: auto | go1 | toy."""
    if kind in ("auto", "go1"):
        try:
            from mcarl.envs import JoystickEnv

            return JoystickEnv(), "go1"
        except Exception as e:  # noqa: BLE001 -- a fallback with a message is the point
            if kind == "go1":
                raise
            print(f"[bench] real env unavailable ({type(e).__name__}: {e}); using the toy env",
                  file=sys.stderr)
    from mcarl.envs.toy import ToyJoystickEnv

    return ToyJoystickEnv(history_len=30), "toy"


def _mem():
    import jax

    out = {"maxrss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0}
    try:
        stats = jax.devices()[0].memory_stats() or {}
        if "peak_bytes_in_use" in stats:
            out["device_peak_mb"] = stats["peak_bytes_in_use"] / 2**20
    except Exception:  # noqa: BLE001 -- CPU devices have no memory stats
        pass
    return out


def dense_mflop(kernel_shapes, epochs):
    """Dense-layer MFLOP per env step: rollout forward + ``epochs`` x (forward + backward, the
    backward counted as 2 x forward) of layers with (fan_in, fan_out) ``kernel_shapes``."""
    fwd = sum(2.0 * a * b for a, b in kernel_shapes)
    return (1 + 3 * epochs) * fwd / 1e6


def worker_mcarl(env_kind, n, iters, T, train_seconds=0.0, nets="paper"):
    jax = _setup_jax()
    from mcarl.networks import NetworkConfig
    from mcarl.ppo import PPOConfig, make_train

    env, name = make_env(env_kind)
    cfg = PPOConfig(num_envs=n, rollout_length=T, donate=True,
                    mirror_coef=1.0 if nets == "mirror" else 0.0,
                    network=NetworkConfig(use_privileged=nets in ("paper", "mirror")))
    trainer = make_train(cfg, env)
    t0 = time.time()
    ts = trainer.init(jax.random.PRNGKey(0))
    jax.block_until_ready(ts)
    shapes = [tuple(x.shape) for x in jax.tree.leaves(ts.params) if x.ndim == 2]
    mflop = dense_mflop(shapes, cfg.num_epochs)
    if nets in ("paper", "mirror"):
        # the adaptation module runs no rollout forward (no student envs here); the teacher
        # latent is computed once more per minibatch as the adaptation target
        adapt = [tuple(x.shape) for x in jax.tree.leaves(ts.params["adapt"]) if x.ndim == 2]
        enc = [tuple(x.shape) for x in jax.tree.leaves(ts.params["policy"]["env_enc"])
               if x.ndim == 2]
        mflop += (-dense_mflop(adapt, 0) + cfg.num_epochs * dense_mflop(enc, 0))
    t_init = time.time() - t0
    t0 = time.time()
    ts, m = trainer.train_iteration(ts)
    jax.block_until_ready(m)
    t_first = time.time() - t0
    t0 = time.time()
    for _ in range(iters):
        ts, m = trainer.train_iteration(ts)
    jax.block_until_ready(m)
    dt = time.time() - t0
    res = dict(impl="mcarl" if nets == "paper" else f"mcarl-{nets}", env=name, num_envs=n,
               init_s=t_init, first_iter_s=t_first, sps=iters * n * T / dt, iter_s=dt / iters,
               mflop_per_step=mflop, device=str(jax.devices()[0]))
    if train_seconds > 0:
        curve = []
        t0 = time.time()
        it = 0
        while time.time() - t0 < train_seconds:
            ts, m = trainer.train_iteration(ts)
            it += 1
            if it % 10 == 0:
                m = jax.device_get(m)
                row = dict(iteration=it, env_steps=float(ts.env_steps), wall_s=time.time() - t0,
                           reward_per_step=float(m["reward_per_step"]),
                           episode_return=float(m["episode_return"]), r_lin=float(m["r_lin"]),
                           adaptation_loss=float(m.get("adaptation_loss", float("nan"))),
                           learning_rate=float(m["learning_rate"]))
                curve.append(row)
                print("[train] " + json.dumps(row), file=sys.stderr, flush=True)
        res["train_curve"] = curve
    res.update(_mem())
    return res


class FlatObs(Env):
    """brax-facing adapter: dict obs -> flat [state, privileged, morph] array. The inner env
    needs its dict obs back in ``step``; it rides along in ``info['_dict_obs']``."""

    def __init__(self, inner):
        import jax

        self.inner = inner
        self._inner_keys = tuple(jax.eval_shape(inner.reset, jax.random.PRNGKey(0)).info)

    def _flat(self, st):
        o = st.obs
        flat = jnp.concatenate([o["state"], o["privileged"], o["morph"]], axis=-1)
        return st.replace(obs=flat, info={**st.info, "_dict_obs": o})

    def reset(self, rng):
        return self._flat(self.inner.reset(rng))

    def step(self, state, action):
        obs = state.info["_dict_obs"]
        # The inner env sees only its own info keys; those brax's wrappers added ride along.
        info = {k: state.info[k] for k in self._inner_keys}
        extra = {k: v for k, v in state.info.items() if k not in info and k != "_dict_obs"}
        nxt = self.inner.step(state.replace(obs=obs, info=info), action)
        return self._flat(nxt.replace(info={**nxt.info, **extra}))

    @property
    def observation_size(self):
        sz = self.inner.observation_size
        return int(sz["state"][0] + sz["privileged"][0] + sz["morph"][0])

    @property
    def action_size(self):
        return self.inner.action_size

    @property
    def backend(self):
        return "mcarl"


def worker_brax(env_kind, n, iters, T):
    jax = _setup_jax()
    import flax.linen as nn
    from brax.envs.wrappers.training import EpisodeWrapper, VmapWrapper
    from brax.training.agents.ppo import networks as ppo_networks
    from brax.training.agents.ppo import train as ppo

    env, name = make_env(env_kind)
    benv = FlatObs(env)
    sps, times = [], []
    t_start = time.time()

    def progress(step, metrics):
        times.append(time.time() - t_start)
        sps.append(float(metrics["training/sps"]))

    net = functools.partial(ppo_networks.make_ppo_networks,
                            policy_hidden_layer_sizes=(512, 256, 128),
                            value_hidden_layer_sizes=(512, 256, 128), activation=nn.elu)
    ppo.train(environment=benv, num_timesteps=2 * iters * n * T, num_evals=3, run_evals=False,
              wrap_env_fn=lambda e, episode_length, action_repeat, **kw: VmapWrapper(
                  EpisodeWrapper(e, episode_length, action_repeat)),
              episode_length=getattr(env, "episode_steps", getattr(env, "episode_length", 1000)), num_envs=n,
              unroll_length=T, batch_size=n // 4, num_minibatches=4, num_updates_per_batch=5,
              learning_rate=1e-3, entropy_cost=0.01, discounting=0.99, gae_lambda=0.95,
              clipping_epsilon=0.2, max_grad_norm=1.0, normalize_observations=True,
              vf_loss_coefficient=1.0, network_factory=net, progress_fn=progress, seed=0)
    n_in = benv.observation_size
    mflop = dense_mflop(list(zip((n_in, 512, 256, 128), (512, 256, 128, 2 * env.action_size)))
                        + list(zip((n_in, 512, 256, 128), (512, 256, 128, 1))), 5)
    res = dict(impl="brax", env=name, num_envs=n, first_iter_s=times[0] if times else None,
               sps=sps[-1], sps_all=sps, mflop_per_step=mflop, device=str(jax.devices()[0]))
    res.update(_mem())
    return res


def _run_worker(args_list):
    cmd = [sys.executable, os.path.abspath(__file__), "--worker"] + args_list
    p = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
    sys.stderr.write("".join(ln + "\n" for ln in p.stderr.splitlines()
                             if ln.startswith("[train]") or ln.startswith("[bench]")))
    for ln in p.stdout.splitlines()[::-1]:
        if ln.startswith("RESULT "):
            return json.loads(ln[7:])
    return {"error": (p.stderr or p.stdout)[-2000:]}


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--envs", type=int, nargs="+", default=[256, 1024])
    ap.add_argument("--iters", type=int, default=3)
    ap.add_argument("--rollout", type=int, default=24)
    ap.add_argument("--env", default="auto", choices=["auto", "go1", "toy"])
    ap.add_argument("--no-brax", action="store_true")
    ap.add_argument("--mcarl-nets", nargs="+", default=["paper", "plain"],
                    choices=["paper", "plain", "mirror"],
                    help="mcarl rows: the paper's networks and/or brax's work (no privileged "
                         "path: no env-factor encoder, no adaptation module) and/or the "
                         "paper's networks with the mirror loss (ppo.mirror_coef = 1; its "
                         "MFLOP/step leaves the mirrored passes out; needs the go1 env)")
    ap.add_argument("--repeats", type=int, default=1,
                    help="runs of every (implementation, N), alternated; the table's medians")
    ap.add_argument("--train-seconds", type=float, default=0.0,
                    help="after timing, train mcarl at the largest N for this long")
    ap.add_argument("--json", default=None, help="write all results to this file")
    ap.add_argument("--worker", nargs="*", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.worker is not None:
        impl, env_kind, n, iters, T, tsec = a.worker
        if impl.startswith("mcarl"):
            nets = impl.split("-", 1)[1] if "-" in impl else "paper"
            res = worker_mcarl(env_kind, int(n), int(iters), int(T), float(tsec), nets)
        else:
            res = worker_brax(env_kind, int(n), int(iters), int(T))
        print("RESULT " + json.dumps(res), flush=True)
        return
    for n in a.envs:
        if n % 4:
            raise SystemExit(f"--envs {n}: must be divisible by 4 (minibatches)")
    if a.repeats < 1:
        raise SystemExit(f"--repeats {a.repeats}: must be >= 1")
    results = []
    for rep in range(a.repeats):
        for i, n in enumerate(a.envs):
            last = i == len(a.envs) - 1 and rep == a.repeats - 1
            tsec = a.train_seconds if last else 0.0
            impls = ["mcarl" if v == "paper" else f"mcarl-{v}" for v in a.mcarl_nets]
            for impl in impls + ([] if a.no_brax else ["brax"]):
                r = _run_worker([impl, a.env, str(n), str(a.iters), str(a.rollout),
                                 str(tsec if impl == impls[0] else 0.0)])
                r.setdefault("impl", impl)
                r.setdefault("num_envs", n)
                r["repeat"] = rep
                results.append(r)
                print(json.dumps({k: v for k, v in r.items() if k != "train_curve"}), flush=True)
    if a.json:
        with open(a.json, "w") as f:
            json.dump(results, f, indent=1)
    # Table last: per (implementation, N) the median over the repeats.
    print()
    print(f"{'impl':11} {'env':5} {'N':>6} {'first it s':>10} {'steps/s':>10} {'range':>13} "
          f"{'ratio':>6} {'MFLOP/step':>10} {'GFLOP/s':>7} {'maxrss MB':>9} {'dev MB':>8}")
    groups = {}
    for r in results:
        groups.setdefault((r["impl"], r["num_envs"]), []).append(r)
    med = {k: statistics.median(r["sps"] for r in g if "sps" in r)
           for k, g in groups.items() if any("sps" in r for r in g)}
    for (impl, n), g in groups.items():
        ok = [r for r in g if "error" not in r]
        if not ok:
            print(f"{impl:11} {'-':5} {n:>6} ERROR: {g[0]['error'].strip().splitlines()[-1][:80]}")
            continue
        sps = sorted(r["sps"] for r in ok)
        ratio = med[(impl, n)] / med[("brax", n)] \
            if impl.startswith("mcarl") and ("brax", n) in med else None
        mflop = ok[0].get("mflop_per_step", float("nan"))
        rng = f"{sps[0]:.0f}-{sps[-1]:.0f}" if len(sps) > 1 else ""
        first = statistics.median(r.get("first_iter_s") or 0.0 for r in ok)
        print(f"{impl:11} {ok[0]['env']:5} {n:>6} {first:10.1f} {med[(impl, n)]:10.0f} {rng:>13} "
              f"{'' if ratio is None else f'{ratio:6.2f}':>6} "
              f"{mflop:10.1f} {mflop * med[(impl, n)] / 1e3:7.0f} "
              f"{max(r['maxrss_mb'] for r in ok):9.0f} "
              f"{max(r.get('device_peak_mb', float('nan')) for r in ok):8.0f}")
    for n in a.envs:
        if ("mcarl-mirror", n) in med and ("mcarl", n) in med:
            print(f"mirror loss at N={n}: mcarl-mirror / mcarl steps/s = "
                  f"{med[('mcarl-mirror', n)] / med[('mcarl', n)]:.2f}")
    if len(results) > len(groups):
        print(f"({a.repeats} runs per row, alternated; steps/s = median, range = min-max, "
              f"ratio = mcarl median / brax median)")
    for r in results:
        if r.get("train_curve"):
            c = r["train_curve"]
            print(f"\ntraining mcarl N={r['num_envs']}: {len(c) * 10} iterations, "
                  f"{c[-1]['env_steps']:.3g} env steps in {c[-1]['wall_s']:.0f} s; reward/step "
                  f"{c[0]['reward_per_step']:.3f} -> {c[-1]['reward_per_step']:.3f}, r_lin "
                  f"{c[0]['r_lin']:.3f} -> {c[-1]['r_lin']:.3f}")


if __name__ == "__main__":
    main()
