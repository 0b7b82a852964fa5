"""Env steps per second of the joystick env against bare MJX and MuJoCo C (not a test).

For each batch size N (default 64, 256, 1024), side by side, on the same robot MJCF (systems'
generated Go1, feet-only collisions) and the same 4 substeps of 0.005 s per env step:

* ``env``      : ``JoystickEnv.batch_step`` (random morphology per episode, env factors,
                 auto-reset, observations, history, all reward terms), T steps in a lax.scan;
* ``env/vmap`` : ``jax.vmap(JoystickEnv.step)`` (reset branch evaluated for every env), optional;
* ``env/nofl`` : the env without the joints' dry friction (``env.frictionloss = False``: no MJX
                 friction-loss rows, the frictionless joint model before issue 10), to state
                 the cost of the vendor-grade joint model (also its damping / armature / latency
                 factors are in both);
* ``env/damp`` : the env with the dry friction as implicit damping
                 (``env.frictionloss_model = "damping"``: no friction-loss rows, envs/config.py);
* ``env/rough``: the env on uneven ground (``env.terrain.amplitude = 0.03``: each foot's floor
                 plane moved under it before every physics step, envs/terrain.py);
* ``mjx``      : a bare ``jax.vmap(mjx.step)`` loop (lax.scan over T x fori_loop(4)) on the
                 base System with the same PD-target sequence, nothing else;
* ``mjx/hfield``: the same bare loop with the floor a real height field (``sim2sim.rough_terrain``
                 +-3 cm, 0.2 m grid: MJX's height-field collider, 4 contacts per foot), the
                 alternative the env's foot planes avoid;
* ``C``        : ``mujoco.rollout`` on the MjModel of the same MJCF, same controls, over
                 ``--threads`` threads (one MjData per thread).

Actions are N(0, ``--action-std``) per step (PD target = default + action_scale a, x hip_scale
on hips, for the bare loops, as the env does for Go1's true control vector), so the solver does comparable work
in all loops (MJX's Newton solver stops early when the robot is at rest). Repeats are
interleaved, each starting at the next loop (no loop always runs right after another), and the
median is reported (the machine is shared). Overhead = env time / mjx
time - 1 (everything above physics, including the per-env Systems).

    python bench/env_throughput.py [--envs 64 256 1024] [--steps 20] [--repeats 5] [--vmap]
"""
from __future__ import annotations

import argparse
import time
import warnings

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mcarl._quiet import import_mjx

import_mjx()  # before mujoco.mjx's own import: its "Failed to import warp" lines go to DEBUG
from mujoco import mjx, rollout  # noqa: E402

from brax.io import mjcf as brax_mjcf  # noqa: E402

from mcarl import systems  # noqa: E402
from mcarl.envs import JoystickEnv, default_config  # noqa: E402
from mcarl.sim2sim import rough_terrain  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--envs", type=int, nargs="+", default=[64, 256, 1024])
    ap.add_argument("--steps", type=int, default=20, help="env steps per timed call")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--threads", type=int, default=2, help="MuJoCo C rollout threads")
    ap.add_argument("--action-std", type=float, default=0.5)
    ap.add_argument("--morph-mode", default="random", choices=("random", "fixed"))
    ap.add_argument("--vmap", action="store_true", help="also time jax.vmap(env.step)")
    args = ap.parse_args()

    cfg = default_config()
    cfg.morph_mode = args.morph_mode
    env = JoystickEnv(cfg)
    cfg_nofl = default_config()
    cfg_nofl.morph_mode = args.morph_mode
    cfg_nofl.frictionloss = False
    env_nofl = JoystickEnv(cfg_nofl)
    cfg_damp = default_config()
    cfg_damp.morph_mode = args.morph_mode
    cfg_damp.frictionloss_model = "damping"
    env_damp = JoystickEnv(cfg_damp)
    cfg_rough = default_config()
    cfg_rough.morph_mode = args.morph_mode
    cfg_rough.terrain.amplitude = 0.03
    env_rough = JoystickEnv(cfg_rough)
    base = env.base_sys
    spec = mujoco.MjSpec.from_string(systems.to_mjcf(cfg.robot, collisions=cfg.collisions))
    rough_terrain(0.03)(spec)
    hf_mj = spec.compile()
    hf_mj.opt.timestep = float(cfg.sim_dt)
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*Brax System.*")
        base_hf = brax_mjcf.load_model(hf_mj)
    mj = systems.load_mj_model(cfg.robot, collisions=cfg.collisions)
    q_default = np.asarray(mj.key_qpos[0, 7:19])
    c_true = np.asarray(env.true_ctrl)  # action_scale, hip_scale of the robot's control vector
    scale = c_true[2] * np.array([c_true[3], 1.0, 1.0] * 4)
    T, rows = args.steps, []
    print(f"device: {jax.devices()[0].platform}, jax {jax.__version__}, mujoco "
          f"{mujoco.__version__}, robot {cfg.robot}, morph {args.morph_mode}, T {T}")

    for n in args.envs:
        keys = jax.random.split(jax.random.PRNGKey(0), T)
        acts = args.action_std * jax.random.normal(jax.random.PRNGKey(1), (T, n, 12))
        targets = jnp.asarray(q_default, jnp.float32) + jnp.asarray(scale, jnp.float32) * acts
        s0 = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(2), n))

        @jax.jit
        def env_roll(s):
            return jax.lax.scan(lambda s, a: (env.batch_step(s, a), None), s, acts)[0]

        @jax.jit
        def nofl_roll(s):
            return jax.lax.scan(lambda s, a: (env_nofl.batch_step(s, a), None), s, acts)[0]

        s0_nofl = jax.jit(jax.vmap(env_nofl.reset))(jax.random.split(jax.random.PRNGKey(2), n))

        @jax.jit
        def damp_roll(s):
            return jax.lax.scan(lambda s, a: (env_damp.batch_step(s, a), None), s, acts)[0]

        s0_damp = jax.jit(jax.vmap(env_damp.reset))(jax.random.split(jax.random.PRNGKey(2), n))

        @jax.jit
        def rough_roll(s):
            return jax.lax.scan(lambda s, a: (env_rough.batch_step(s, a), None), s, acts)[0]

        s0_rough = jax.jit(jax.vmap(env_rough.reset))(
            jax.random.split(jax.random.PRNGKey(2), n))

        @jax.jit
        def vmap_roll(s):
            return jax.lax.scan(lambda s, a: (jax.vmap(env.step)(s, a), None), s, acts)[0]

        def bare(sys_):
            @jax.jit
            def roll(d):
                def one(d, tgt):
                    d = d.replace(ctrl=tgt)
                    return jax.lax.fori_loop(0, env.cfg.decimation,
                                             lambda _, x: mjx.step(sys_, x), d)
                return jax.lax.scan(lambda d, tgt: (jax.vmap(one)(d, tgt), None), d,
                                    targets)[0]
            return roll

        bare_roll, hf_roll = bare(base), bare(base_hf)
        d_hf = jax.vmap(lambda q: mjx.make_data(base_hf).replace(qpos=q))(s0.pipeline_state.qpos)

        # MuJoCo C: same initial states and control sequence (each target held 4 substeps)
        d0 = mujoco.MjData(mj)
        nstate = mujoco.mj_stateSize(mj, mujoco.mjtState.mjSTATE_FULLPHYSICS)
        init = np.zeros((n, nstate))
        for i in range(n):
            d0.qpos[:] = np.asarray(s0.pipeline_state.qpos[i])
            d0.qvel[:] = 0.0
            mujoco.mj_getState(mj, d0, init[i], mujoco.mjtState.mjSTATE_FULLPHYSICS)
        ctrl = np.repeat(np.asarray(targets, np.float64).transpose(1, 0, 2), env.cfg.decimation,
                         axis=1)
        datas = [mujoco.MjData(mj) for _ in range(args.threads)]

        def c_roll():
            rollout.rollout(mj, datas, init, ctrl)

        fns = {"env": (env_roll, s0), "env/nofl": (nofl_roll, s0_nofl),
               "env/damp": (damp_roll, s0_damp), "env/rough": (rough_roll, s0_rough),
               "mjx": (bare_roll, s0.pipeline_state), "mjx/hfield": (hf_roll, d_hf)}
        if args.vmap:
            fns["env/vmap"] = (vmap_roll, s0)
        compile_s = {}
        for k, (f, x) in fns.items():
            t = time.time()
            jax.block_until_ready(f(x))
            compile_s[k] = time.time() - t
        c_roll()
        runs = {k: (lambda f=f, x=x: jax.block_until_ready(f(x))) for k, (f, x) in fns.items()}
        runs["C"] = c_roll
        names = list(runs)
        times = {k: [] for k in names}
        for r in range(args.repeats):
            # each repeat starts the round at the next loop: with a fixed order the env on the
            # flat floor (always timed first, after MuJoCo C's threads) came out 13-40 % slower
            # than the same env on uneven ground, and the two measure equal timed alone,
            # interleaved (1024 envs: 5,196 and 5,242 env steps/s)
            for k in names[r % len(names):] + names[:r % len(names)]:
                t = time.time()
                runs[k]()
                times[k].append(time.time() - t)
        med = {k: float(np.median(v)) for k, v in times.items()}
        sps = {k: n * T / v for k, v in med.items()}
        rows.append((n, sps, compile_s))
        print(f"N={n}: " + ", ".join(f"{k} {v:,.0f}/s" for k, v in sps.items())
              + " | compile " + ", ".join(f"{k} {v:.0f}s" for k, v in compile_s.items()),
              flush=True)

    print("\n| envs | env steps/s | env, no joint friction | joint-friction cost | "
          "env, friction as damping | speed-up of damping | bare MJX | "
          f"overhead vs MJX | MuJoCo C ({args.threads} thr) | env / C | env, uneven ground | "
          "its cost | bare MJX, height field | height field / plane |"
          + (" vmap(step) |" if args.vmap else ""))
    print("|" + "---|" * (14 + bool(args.vmap)))
    for n, sps, _ in rows:
        line = (f"| {n} | {sps['env']:,.0f} | {sps['env/nofl']:,.0f} | "
                f"{sps['env/nofl'] / sps['env'] - 1:+.1%} | {sps['env/damp']:,.0f} | "
                f"{sps['env/damp'] / sps['env']:.2f}x | {sps['mjx']:,.0f} | "
                f"{sps['mjx'] / sps['env'] - 1:+.1%} | {sps['C']:,.0f} | "
                f"{sps['env'] / sps['C']:.2f} | {sps['env/rough']:,.0f} | "
                f"{sps['env'] / sps['env/rough'] - 1:+.1%} | {sps['mjx/hfield']:,.0f} | "
                f"{sps['mjx/hfield'] / sps['mjx']:.2f}x |")
        if args.vmap:
            line += f" {sps['env/vmap']:,.0f} |"
        print(line)


if __name__ == "__main__":
    main()
