"""The deployed policy at the commands its curriculum opened (issue 11's HACL target).

    from mcarl import curriculum_eval
    res = curriculum_eval.evaluate("runs/qs14")     # writes runs/qs14/curriculum_eval/
    print(res["markdown"])

A bin curriculum (HACL, the fixed-rule grid) opens a command bin when the policy tracks the
commands of its neighbours well enough, and training then samples commands from the open bins
only. The paper's claim for HACL is that it opens bins where the robot copes; the target this
module measures is "the fall rate at the commands HACL has opened stays below 10 %"
(``MAX_FALL_RATE``). The training run's own fall statistics cannot say it: they mix pushes,
observation noise and random morphologies, and the curriculum sees only tracking rewards. So:

Protocol
--------
The run's curriculum carry is read from its checkpoint (``mcarl.load_curriculum``, the same
step as the policy). Every open bin gives one command, the centre of its cell (vx, vy, wz; the
quickstart grid has one vy cell, centre 0). The deterministic student policy
(``mcarl.load_policy``) drives the run's training robot (or each of ``robots``) in MuJoCo C
on the project's model with full-body collisions, exactly as the ``mujoco`` evaluation backend
builds it (``mcarl.evaluate.mujoco_models``) and with the env's fall tests (trunk / hip floor
contact, tilt, low base): ``num_envs`` envs per command, ``seconds`` long, metrics after
``settle_seconds`` (``mcarl.sim2sim.evaluate``; no pushes, no noise). Env ``j`` starts from
the default pose plus the config's initial joint noise, draw ``j`` of noise seed 0 whatever
the run's seed, so the seeds of an ablation are measured from the same initial states.

Per robot and open bin: the curriculum's sampling probability, the fall rate, the mean
forward speed, the mean body-frame yaw rate's error ``|w_z - cmd w_z|``, the lateral drift and
the smoothness (``SMOOTH``: PD-target rate and vibration, as the evaluation sweep reports them)
and, in MuJoCo C, the torque saturation (``SATURATION``, as the sweep reports it)
(the 'hacl' and 'grid' kinds; 'range' and 'uniform' draw from a box and are refused by name
before any checkpoint is read). Summary: the fall
rate averaged over the open bins, the same weighted by the curriculum's sampling probabilities
(what training draws), the worst bin, how many bins reach 10 % falls, and PASS / FAIL against
``MAX_FALL_RATE`` for the weighted and the worst-bin reading; the vibration and the torque
saturation weighted the same way, with their worst bins (a curriculum can open bins a policy
reaches only by shaking its legs, or only with its motors at their limits).

Backends (``backend``)
---------------------
* ``mujoco`` (default): the protocol above, the deployment check (another simulator: float64,
  the model's own solver, the PD law at every physics step).
* ``mjx``: the same commands in the training env itself (MJX, float32; the evaluation env of
  ``mcarl.evaluate``: full-body collisions, nominal env factors, no noise, the robot's own
  model and true morphology / control vector), all robots in one compiled program
  (``api.rollout_robots``), env ``j`` of every bin reset from key ``j`` of ``PRNGKey(0)``.
  This separates the two questions a MuJoCo C fall mixes: does the curriculum open bins
  where its own simulator's episodes fall (HACL's claim), or does the policy lose those bins
  only when moved to another simulator (sim-to-sim transfer)?

Files (``<run>/curriculum_eval/``, ``<run>/curriculum_eval_mjx/`` for ``mjx``, unless
``out_dir``): ``curriculum_eval.json`` (settings, the bin grid, every bin's numbers, the
summary; ``markdown(json.load(...))`` re-makes the report) and ``curriculum_eval.md`` (per
robot the summary, then vx x wz maps of the fall rate, the forward speed, the yaw-rate
error, the vibration and the torque saturation; closed bins are ``.``).
"""
from __future__ import annotations

import dataclasses
import json
import os
from typing import Any, Dict, List, Optional, Sequence

import numpy as np

MAX_FALL_RATE = 0.10  # issue 11: fall rate at the commands HACL has opened, "below 10 %"
OUT_DIR = "curriculum_eval"
OUT_DIRS = {"mujoco": OUT_DIR, "mjx": OUT_DIR + "_mjx"}  # per backend
BACKENDS = tuple(OUT_DIRS)
_WHERE = {"mujoco": "in MuJoCo C on the project's model (full-body collisions)",
          "mjx": "in MJX, the training simulator (the evaluation env: full-body collisions, "
                 "nominal env factors)"}
BIN_KINDS = ("hacl", "grid")  # the curricula that open bins one by one
FILE = "curriculum_eval.json"
# smoothness per bin (sim2sim.smoothness: PD-target rate, rad per policy step RMS; vibration,
# the share of joint-velocity power above sim2sim.VIBRATION_HZ), both backends; None in rows
# written before they were measured
SMOOTH = ("target_rate", "vibration")
# the torque saturation per bin (sim2sim.torque_saturation: the share of the window the most
# saturated motor holds its torque limit, mean over envs): MuJoCo C only (the MJX rows carry
# None), None in rows written before it was measured
SATURATION = "torque_saturation"
# the per-bin readings the summary weights by the sampling probabilities and reports the worst
# bin of, when every open bin has one
WEIGHTED = ("vibration", SATURATION)


def opened_commands(grid, cstate) -> Dict[str, np.ndarray]:
    """Bin ids [K], cell centres [K, 3] (vx, vy, wz) and sampling probabilities [K] (they sum
    to 1 over the open bins) of the open bins of a curriculum carry, in bin-id order."""
    open_ = np.asarray(cstate.open, bool)
    if open_.shape != (grid.size,):
        raise ValueError(f"curriculum carry: open mask of shape {open_.shape}, the grid has "
                         f"{grid.size} bins")
    ids = np.flatnonzero(open_)
    if ids.size == 0:
        raise ValueError("curriculum carry: no open bin")
    w = np.asarray(cstate.weights, np.float64)[ids]
    if not (np.all(w >= 0) and w.sum() > 0):
        raise ValueError("curriculum carry: the open bins' weights are not a distribution "
                         f"(sum {w.sum()!r}, min {w.min()!r})")
    return dict(bin_ids=ids, commands=grid.centers()[ids], prob=w / w.sum())


def summarise(rows: Sequence[Dict[str, Any]], max_fall_rate: float = MAX_FALL_RATE
              ) -> Dict[str, Any]:
    """The summary of per-bin rows (``fall_rate``, ``prob``; see the module docstring)."""
    falls = np.array([r["fall_rate"] for r in rows], np.float64)
    prob = np.array([r["prob"] for r in rows], np.float64)
    worst = int(np.argmax(falls))
    weighted = float(np.dot(prob, falls) / prob.sum())
    out = dict(
        open_bins=len(rows), fall_rate_mean=float(falls.mean()), fall_rate_weighted=weighted,
        worst_fall_rate=float(falls[worst]), worst_command=list(rows[worst]["command"]),
        bins_at_or_above=int((falls >= max_fall_rate).sum()), max_fall_rate=max_fall_rate,
        weighted_pass=bool(weighted < max_fall_rate),
        worst_pass=bool(falls[worst] < max_fall_rate))
    for key in WEIGHTED:  # as training draws the bins, and the worst bin
        # over the bins that have a value (none: an MJX or an older report; some: in MuJoCo C
        # a bin whose every env fell within its first second has none), the probabilities
        # renormalised over them; ``<key>_measured`` says how many
        have = [i for i, r in enumerate(rows) if r.get(key) is not None]
        if have:
            x = np.array([rows[i][key] for i in have], np.float64)
            p = prob[have]  # (NaN if the measured bins are never drawn)
            out.update({f"{key}_weighted": (float(np.dot(p, x) / p.sum()) if p.sum() > 0
                                            else float("nan")),
                        f"{key}_max": float(x.max()),
                        f"{key}_max_command": list(rows[have[int(np.argmax(x))]]["command"]),
                        f"{key}_measured": len(have)})
    return out


MAPS = (("fall_rate", "Fall rate (vx rows in m/s, wz columns in rad/s):", ".2f"),
        ("speed_mean", "Forward speed (m/s, body frame, mean over envs after the settle "
         "time):", ".2f"),
        ("yaw_rate_error", "Yaw-rate error |w_z - cmd w_z| (rad/s):", ".2f"),
        ("vibration", "Vibration (share of the joint-velocity power above 10 Hz):", ".2f"),
        (SATURATION, "Torque at limit (the most saturated motor's share of the time, mean "
         "over envs):", ".2f"))
# the summary line of each WEIGHTED reading
_WEIGHTED_TEXT = {"vibration": "vibration (share of the joint-velocity power above 10 Hz)",
                  SATURATION: "torque at limit (the most saturated motor's share of the time)"}


def _map(rows, grid: Dict[str, Any], key: str, fmt: str) -> List[str]:
    """A vx (rows, high first) x wz (columns) markdown map of ``key`` over vy-averaged open
    bins; '.' where no bin of that (vx, wz) cell is open, '-' where the open ones have no
    value (``None``). ``grid``: n_bins, low, high."""
    from mcarl.curriculum.base import BinGrid

    g = BinGrid(tuple(grid["n_bins"]), np.asarray(grid["low"], np.float64),
                np.asarray(grid["high"], np.float64))
    n_vx, _, n_wz = g.n_bins
    acc = np.zeros((n_vx, n_wz))
    cnt = np.zeros((n_vx, n_wz), int)  # open bins
    have = np.zeros((n_vx, n_wz), int)  # open bins with a value
    index = g.index()
    for r in rows:
        ix, _, iz = index[r["bin_id"]]
        cnt[ix, iz] += 1
        if r.get(key) is not None:
            acc[ix, iz] += r[key]
            have[ix, iz] += 1
    cols = [iz for iz in range(n_wz) if cnt[:, iz].any()]
    vxs = [ix for ix in range(n_vx) if cnt[ix].any()]
    vx_c, wz_c = g.axis_centers(0), g.axis_centers(2)
    head = ["vx \\ wz"] + [f"{wz_c[iz]:+.2f}" for iz in cols]
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join("---" for _ in head) + "|"]
    for ix in reversed(vxs):
        cells = [("." if not cnt[ix, iz] else "-" if not have[ix, iz]
                  else format(acc[ix, iz] / have[ix, iz], fmt)) for iz in cols]
        lines.append(f"| {vx_c[ix]:.2f} | " + " | ".join(cells) + " |")
    return lines


def markdown(res: Dict[str, Any], all_maps: str = "every") -> str:
    """The report of a result dict: per robot the summary and the fall-rate map, and the
    speed, yaw-rate-error, vibration and torque-saturation maps (the last two where the
    summary has them) for every robot (``all_maps="every"``) or only for the training robot
    (``"train"``: docs/results.md's shorter form)."""
    st = res["settings"]
    verdict = lambda ok: "PASS" if ok else "FAIL"  # noqa: E731
    first = next(iter(res["robots"].values()))["summary"]
    out = [
        f"Commands: the centres of the {first['open_bins']} bins the {res['curriculum']} "
        f"curriculum had open at checkpoint {res['checkpoint_step']}, "
        f"{_WHERE[res.get('backend', 'mujoco')]}, deterministic student, "
        f"{st['num_envs']} envs per command, {st['seconds']:g} s (settle "
        f"{st['settle_seconds']:g} s), no pushes or noise.", ""]
    for robot, rr in res["robots"].items():
        s = rr["summary"]
        train = robot == res["train_robot"]
        out += [
            f"**{robot}**" + (" (the training robot)" if train else ""), "",
            f"- fall rate over the open bins: mean {s['fall_rate_mean']:.1%}, weighted by the "
            f"curriculum's sampling probabilities {s['fall_rate_weighted']:.1%}: "
            f"{verdict(s['weighted_pass'])} (target < {s['max_fall_rate']:.0%})",
            f"- worst bin: {s['worst_fall_rate']:.0%} at (vx, vy, wz) = ("
            + ", ".join(f"{v:g}" for v in s["worst_command"]) + f"); {s['bins_at_or_above']} "
            f"of {s['open_bins']} bins at >= {s['max_fall_rate']:.0%}: "
            f"{verdict(s['worst_pass'])}"]
        for key in WEIGHTED:
            if f"{key}_weighted" in s:
                n = s.get(f"{key}_measured", s["open_bins"])
                out.append(f"- {_WEIGHTED_TEXT[key]}: weighted {s[key + '_weighted']:.2f}, "
                           f"worst {s[key + '_max']:.2f} at (vx, vy, wz) = ("
                           + ", ".join(f"{v:g}" for v in s[key + "_max_command"]) + ")"
                           + ("" if n == s["open_bins"] else
                              f"; over the {n} of {s['open_bins']} bins measured (in the "
                              "others every env fell too early)"))
        out.append("")
        for key, title, fmt in MAPS:
            if key in WEIGHTED and f"{key}_weighted" not in s:
                continue
            if key == "fall_rate" or all_maps == "every" or train:
                out += [title, ""] + _map(rr["bins"], res["grid"], key, fmt) + [""]
    return "\n".join(out)


def _check_kind(kind: str) -> None:
    if kind not in BIN_KINDS:
        raise ValueError(f"curriculum.kind: {kind!r} opens no command bins; this check needs "
                         f"one of {BIN_KINDS}")


def _run_mjx(policy, settings, commands, num_envs: int):
    """Per robot, per command: fall_rate, speed_mean, vy_mean, yaw_rate_error,
    heading_change_deg of ``num_envs`` MJX envs (the ``mjx`` backend, module docstring), and
    the wall time (s, compile included)."""
    import time

    import jax

    from mcarl import api
    from mcarl import evaluate as ev

    t = time.time()
    c0 = ev.eval_env_config(settings.robots[0], policy.config.env, settings)
    dt = float(c0.sim_dt * c0.decimation)
    cmd = np.repeat(np.asarray(commands, np.float32), num_envs, axis=0)  # command-major
    keys = jax.random.split(jax.random.PRNGKey(0), num_envs)
    trajs = api.rollout_robots(policy, settings.robots, commands=cmd, num_envs=len(cmd),
                               steps=max(1, int(round(settings.seconds / dt))),
                               key=keys[np.tile(np.arange(num_envs), len(commands))],
                               env_config=c0, obs_keys=())
    vxs = [float(c[0]) for c in commands]
    out = [ev._robot_rows(robot, trajs[robot], cmd, vxs, settings,
                          ev.eval_env_config(robot, policy.config.env, settings))
           for robot in settings.robots]
    return out, time.time() - t


def evaluate(run: str, *, seed: int = 0, step: Optional[int] = None,
             robots: Optional[Sequence[str]] = None, num_envs: int = 4, seconds: float = 8.0,
             settle_seconds: float = 2.0, threads: Optional[int] = None,
             backend: str = "mujoco", out_dir: Optional[str] = None,
             write: bool = True) -> Dict[str, Any]:
    """Evaluate a run's policy at its curriculum's open bins (module docstring) on ``robots``
    (default: the run's training robot) in ``backend`` ("mujoco" or "mjx"); returns the
    result dict (``robots`` -> ``bins`` and ``summary``; ``settings``, ``markdown``, ...) and
    writes its files."""
    from mcarl import api, sim2sim
    from mcarl import evaluate as ev

    # the numbers, robots and backend are checked (eval.Settings), and the run's curriculum
    # kind, before any checkpoint is read
    if backend not in BACKENDS:
        raise ValueError(f"backend: {backend!r}; allowed {BACKENDS}")
    if backend == "mjx" and threads is not None:
        raise ValueError("threads: MuJoCo C's worker threads; backend='mjx' takes none")
    probe = ev.Settings(robots=tuple(robots or ("go1",)), speeds=(0.0,), num_envs=num_envs,
                        seconds=seconds, settle_seconds=settle_seconds,
                        backend=backend).validate()
    run_dir, ck_dir, _ = api.resolve_checkpoint(run)
    if run_dir is not None:
        _check_kind(api.read_config(run_dir).curriculum.kind)
    cur, cstate, ck_step = api.load_curriculum(run, seed=seed, step=step)
    _check_kind(cur.kind)
    policy = api.load_policy(run, seed=seed, step=ck_step)
    env_cfg = policy.config.env
    settings = dataclasses.replace(probe, robots=tuple(robots or (str(env_cfg.robot),)))
    opened = opened_commands(cur.grid, cstate)
    commands = [tuple(float(x) for x in c) for c in opened["commands"]]
    keys = ("fall_rate", "speed_mean", "vy_mean", "yaw_rate_error", "heading_change_deg")
    keys += SMOOTH + (SATURATION,)
    if backend == "mujoco":
        # every seed of a run is measured from the same initial states (noise draw 0)
        results = sim2sim.evaluate(
            policy, ev.mujoco_models(settings, env_cfg), commands,
            num_envs=num_envs, seconds=seconds, settle_seconds=settle_seconds, seed=0,
            threads=threads or ev.default_threads(), **ev.mujoco_fall_tests(env_cfg))
        per_cmd = [[{k: getattr(c, k, None) for k in keys} for c in r.commands]
                   for r in results]
        wall = results[0].settings.get("wall_s")
    else:
        per_cmd, wall = _run_mjx(policy, settings, commands, num_envs)
    per_robot = {}
    for robot, rows in zip(settings.robots, per_cmd):
        bins = [dict(bin_id=int(b), command=list(c), prob=float(p),
                     **{k: None if row.get(k) is None else float(row[k]) for k in keys})
                for b, p, c, row in zip(opened["bin_ids"], opened["prob"], commands, rows)]
        per_robot[robot] = dict(bins=bins, summary=summarise(bins))
    res = dict(run=os.path.abspath(run), seed=seed, checkpoint_step=ck_step,
               step_asked=step,
               curriculum=cur.kind, backend=backend,
               grid=dict(n_bins=list(cur.grid.n_bins), low=[float(x) for x in cur.grid.low],
                         high=[float(x) for x in cur.grid.high]),
               train_robot=str(env_cfg.robot),
               settings=dict(robots=list(settings.robots), num_envs=num_envs, seconds=seconds,
                             settle_seconds=settle_seconds,
                             wall_s=wall),
               robots=per_robot)
    res["markdown"] = markdown(res)
    if write:
        # (a checkpoints dir without config.json beside it: the dir that holds it)
        # seed s of a num_seeds > 1 run: <dir>_seed<s> (launch/write_results.py's layout)
        sp = ev.seed_part(policy.config, seed)
        out_dir = out_dir or os.path.join(run_dir or os.path.dirname(ck_dir),
                                          OUT_DIRS[backend] + ("" if sp is None
                                                               else f"_seed{sp}"))
        os.makedirs(out_dir, exist_ok=True)
        with open(os.path.join(out_dir, FILE), "w") as f:
            json.dump(res, f, indent=1)
        with open(os.path.join(out_dir, "curriculum_eval.md"), "w") as f:
            f.write(res["markdown"])
        res["out_dir"] = out_dir
    return res
