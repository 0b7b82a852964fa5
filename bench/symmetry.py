"""How mirror-symmetric a run's deployed policy is (a benchmark, not a test).

A policy with pi(M o) = M pi(o) (M: the left-right mirror of envs/symmetry.py) has no
preferred side, so on a mirror-symmetric robot it cannot turn or crab one way more than the
other. This rolls each run's deterministic student policy out in the project's MJX env
(``mcarl.api.rollout_robots``: the robots' own models, nominal factors, no noise) at a zero and a
1 m/s forward command and, on the observations it visits after the first 2 s, evaluates

    mirror error = mean over steps and envs of mean_j (pi(M o) - M pi(o))_j^2

beside the mean squared action (its scale) and the mean |heading change| over the rollout:

    python bench/symmetry.py --runs=runs/ft_zero25/p3,runs/ft_mirror/p3
    python bench/symmetry.py --runs=runs/ft_mirror/p3 --robots=go2 --seconds=8

``ppo.mirror_coef`` (ppo/train.py) trains the first quantity down; this measures it on the
deployed path, which the loss reaches only through the actor and the mirrored adaptation
regression.
"""
import argparse
import shlex
import sys
import time

import numpy as np

ROBOTS = ("go1", "go2", "a1", "mini_cheetah")
OBS_KEYS = ("state", "history", "clock", "morph", "ctrl", "robot_id")


def measure(policy, robots, speed, num_envs, steps, settle_steps):
    """{robot: (mirror error, mean squared action, mean |heading change| deg)}."""
    import jax
    import jax.numpy as jnp

    from mcarl import api
    from mcarl.envs import factors as faclib, symmetry
    from mcarl.evaluate import yaw_of_quat

    mirror = symmetry.make_mirror_obs(faclib.ranges_from_config(policy.config.env.factors))
    apply = jax.jit(policy.apply)
    keys = [k for k in OBS_KEYS if k in dict(policy.spec.obs_shapes) or k == "state"]
    trs = api.rollout_robots(policy, robots, commands=(speed, 0.0, 0.0), num_envs=num_envs,
                               steps=steps, obs_keys=tuple(keys))
    out = {}
    for robot, tr in trs.items():
        obs = {k: v[settle_steps:].reshape((-1,) + v.shape[2:]) for k, v in tr.obs.items()}
        a, am = apply(obs), apply(mirror(obs))
        err = float(jnp.mean(jnp.square(am - symmetry.mirror_joints(a))))
        quats = np.concatenate([np.asarray(tr.qpos0)[None, :, 3:7],
                                np.asarray(tr.qpos[..., 3:7])])
        yaw = np.unwrap(yaw_of_quat(quats), axis=0)
        heading = np.degrees(np.abs(yaw[-1] - yaw[0]))
        out[robot] = (err, float(jnp.mean(jnp.square(a))), float(np.mean(heading)))
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--runs", required=True, help="run dirs (or step dirs), comma separated")
    ap.add_argument("--robots", default=",".join(ROBOTS))
    ap.add_argument("--speeds", default="0,1.0", help="forward commands (m/s)")
    ap.add_argument("--num_envs", type=int, default=4)
    ap.add_argument("--seconds", type=float, default=8.0)
    ap.add_argument("--settle_seconds", type=float, default=2.0)
    ap.add_argument("--out", default=None, help="also write the markdown here (its first line "
                    "the command; launch/write_results.py --bench_series)")
    args = ap.parse_args(argv)
    robots = [r.strip() for r in args.robots.split(",")]
    bad = [r for r in robots if r not in ROBOTS]
    if bad:
        ap.error(f"--robots: unknown {bad}; allowed {list(ROBOTS)}")
    speeds = [float(v) for v in args.speeds.split(",")]
    import mcarl

    t0 = time.time()
    rows = []
    for run in [r.strip() for r in args.runs.split(",")]:
        policy = mcarl.load_policy(run)
        env = policy.config.env
        dt = float(env.decimation * env.sim_dt)  # the policy step
        steps, settle = int(round(args.seconds / dt)), int(round(args.settle_seconds / dt))
        if not 0 <= settle < steps:
            ap.error(f"--settle_seconds={args.settle_seconds}: must be in [0, --seconds)")
        for v in speeds:
            for robot, (err, scale, head) in measure(policy, robots, v, args.num_envs, steps,
                                                     settle).items():
                rows.append((run, robot, v, err, scale, head))
    cmd = " ".join(["python", "bench/symmetry.py"] + [shlex.quote(a) for a in
                                                      (sys.argv[1:] if argv is None else argv)])
    lines = [f"`{cmd}`", "",
             "| run | robot | vx (m/s) | mirror error | mean a^2 | mean abs heading change (deg) |",
             "|---|---|---|---|---|---|"]
    lines += [f"| {run} | {robot} | {v:g} | {err:.4f} | {scale:.3f} | {head:.1f} |"
              for run, robot, v, err, scale, head in rows]
    lines += ["", f"{args.num_envs} envs x {args.seconds:g} s per robot and command in MJX (the "
              f"mirror error over the steps after {args.settle_seconds:g} s; heading over the "
              f"whole rollout)."]
    md = "\n".join(lines) + "\n"
    print(md)
    if args.out:
        with open(args.out, "w") as f:
            f.write(md)
    print(f"wall time {time.time() - t0:.0f} s")


if __name__ == "__main__":
    main()
