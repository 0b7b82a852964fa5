"""Robustness grid (a benchmark, not a test): sim-to-sim in MuJoCo C under model variations.

The run's deployed student policy (mcarl/sim2sim.py: MuJoCo C, float64, PD at every physics
step, the metrics of mcarl/evaluate.py) drives the project's own model of each robot, changed
one axis at a time around the nominal model, plus two corners. The policy always observes the
robot's nominal morphology / control vectors: the cells are model errors it is not told about.

Nominal: ``systems.to_mjcf(robot, collisions="all")`` (full-body contacts, as the evaluation),
timestep 0.005 s, Euler, Newton 4 / 8 iterations, pyramidal cone, impratio 1, the spec's
vendor-grade joints (Unitree damping 1 / 2 / 2 or 2, frictionloss 0.2, armature 0.01; Mini
Cheetah damping 0.01, frictionloss 0.2, armature J N^2).

=====================  ======================================================================
cell                   change from nominal
=====================  ======================================================================
nominal                -
damping_{0,1,2,3}      joint damping of all 12 leg joints = 0 / 1 / 2 / 3 N m s/rad
frictionloss_{0,0.4}   joint dry friction = 0 / 0.4 N m (0.2 is nominal)
armature_x2.5          joint armature x 2.5 (x 1 is nominal)
timestep_0.002         timestep 0.002 s (10 physics steps per policy step; 0.005 is nominal)
elliptic_impratio100   elliptic cone, impratio 100, and MuJoCo's default solver iterations
                       100 / ls 50 (see below)
feet_only              only the feet collide (nominal: full body)
foot_radius_+15 / -15  foot sphere radius x 1.15 / x 0.85 (start height recomputed)
leg_mass_+10           hip, thigh, calf and foot masses and inertias x 1.1
vendor_feet            menagerie's Unitree foot contact: solimp (0.015, 1, 0.031), friction
                       (0.8, 0.02, 0.01), condim 6, the feet's parameters win (priority)
hardware               damping 2, frictionloss 0.2, armature 0.01, timestep 0.002, elliptic
                       cone impratio 100 (100 / 50 iterations), full-body collisions and
                       menagerie's foot contact: the public vendor-grade MJCF models' joint,
                       contact and solver settings
hardest                the harder end of every axis at once: damping 3, frictionloss 0.4,
                       armature x 2.5, timestep 0.005 (the coarse step; the fine one only
                       helps), elliptic cone impratio 100 (100 / 50), foot radius -15 %, leg
                       masses +10 %, full-body collisions
push_0.5 / push_1.0    the nominal model, and at t = 4 s the base's horizontal velocity jumps
                       by 0.5 / 1.0 m/s, the 4 envs of a command pushed forward, left, back
                       and right (``sim2sim.Push``; legged_gym trains with pushes of up to
                       1.0 m/s: LeggedRobotCfg.domain_rand max_push_vel_xy)
latency_10ms / _20ms   the nominal model, the PD targets applied 10 / 20 ms late (the previous
                       target holds for 2 / 4 of the 4 physics steps of a policy step;
                       ``sim2sim`` ``latency``, the env's factors.latency rule); training
                       draws 0-20 ms (env factors.latency)
obs_noise_x1 / _x2     the nominal model, uniform sensor noise of 1x / 2x the training
                       amplitudes on the IMU and joint encoders (``sim2sim`` ``obs_noise``;
                       legged_gym's noise_scales: angular velocity 0.2 rad/s, gravity 0.05,
                       joint positions 0.01 rad, joint velocities 1.5 rad/s)
obs_noise_<sensor>     1x the training noise on one sensor only (ang_vel, gravity, dof_pos,
                       dof_vel; ``sim2sim`` ``noise_sensors``: that sensor's entries of the
                       obs_noise_x1 cell's draws): which sensor's noise a policy tolerates
hardware_deploy        hardware, with 10 ms latency and 1x sensor noise: the vendor-grade
                       model as a robot's controller sees it
rough_{1,2,5}cm        the nominal model on uneven ground (``sim2sim.rough_terrain``): the
                       floor plane becomes a height field, heights uniform in +-1 / 2 / 5 cm
                       on a 0.2 m grid, linear between the grid points, flat within 0.5 m of
                       the start (legged_gym's rough terrain: +-5 cm on a 0.2 m grid,
                       terrain_utils.random_uniform_terrain with downsampled_scale 0.2). The
                       policies are blind and trained on flat ground: what a lawn, a cable
                       or a floor mat does to them
slope_up/down_5/10deg  the nominal model on a ramp of 5 / 10 deg rising (up) or falling
                       (down) along the start heading (``sim2sim.slope``: gravity turned
                       about the world y axis, the floor unchanged; the IMU's gravity input
                       turns with it). A 10 % grade is 5.7 deg; legged_gym's slope terrain
                       reaches 23 deg. No policy trains on one unless env.terrain.slope
=====================  ======================================================================

The push, latency, noise and hardware_deploy cells are the deployment cells (``kind``
"deployment" in grid.json), the rough and slope cells the terrain cells (``kind`` "terrain"):
launch/write_results.py reports both apart from the model cells, so a grid's count of entries
meeting the targets in the model cells stays comparable with grids written before they existed.

Solver iterations with impratio 100: the model's MJX-tuned 4 / 8 iterations do not converge
with impratio 100 in MuJoCo C and pump energy into the contacts (measured: a zero-action Go2
jumps to 0.49 m and 4/4 envs fall within 3 s, pyramidal or elliptic; with 100 / 50 it stands
like the nominal model), so the impratio-100 cells use MuJoCo's default iterations.

All (cell, robot, command, env) rollouts run in one batch (``sim2sim.evaluate``: the policy is
applied once per step to the whole batch; physics on ``--threads`` threads). Writes
``<out>/grid.json`` (settings and every sim2sim result), ``<out>/grid.md`` (rows = cells;
per robot and command: forward speed / fall rate, and at command 0 the mean |vy| and
|heading change| over envs; then the cells where a trunk or hip geom went below the floor, the
share of envs per robot and command: the grid's fall rule is the issue's height and tilt test,
so a robot dragging a hip is not a fall here, while the env and launch/evaluate.py end the
episode there; then the vibration per cell, robot and walking command: the share of the
joint-velocity power above 10 Hz, sim2sim's smoothness metric; then the torque saturation:
the share of the time the most saturated motor holds its torque limit) and ``<out>/grid.png``
(speed / command and fall rate heat maps).

    python bench/robustness.py --run=runs/quickstart                    # all cells, 4 robots
    python bench/robustness.py --run=runs/quickstart --robots=go1 --cells=nominal,damping_0
    python bench/robustness.py --bundle=deploy/go2      # a deploy bundle (launch/export.py),
                                                         # its own NumPy controller, its robot
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from typing import Callable, Dict, List, Tuple

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from mcarl.systems.specs import JOINTS, LEGS, ROBOTS  # noqa: E402

COMMANDS = (0.0, 0.5, 1.0, 1.5)
PUSH_TIME_S = 4.0
IMPRATIO100 = {"cone": "elliptic", "impratio": 100.0, "iterations": 100, "ls_iterations": 50}


# ------------------------------------------------------------------------------ MjSpec edits
def _leg_joints(spec):
    return [spec.joint(f"{leg}_{j}_joint") for leg in LEGS for j in JOINTS]


def set_damping(v: float) -> Callable:
    def edit(spec):
        for j in _leg_joints(spec):
            d = np.array(j.damping, np.float64)
            d[0] = v
            j.damping = d
    return edit


def set_frictionloss(v: float) -> Callable:
    def edit(spec):
        for j in _leg_joints(spec):
            j.frictionloss = v
    return edit


def scale_armature(k: float = None, value: float = None) -> Callable:
    def edit(spec):
        for j in _leg_joints(spec):
            j.armature = value if value is not None else j.armature * k
    return edit


def scale_foot_radius(k: float) -> Callable:
    def edit(spec):
        for leg in LEGS:
            g = spec.geom(f"{leg}_foot")
            size = np.array(g.size, np.float64)
            size[0] *= k
            g.size = size
    return edit


def scale_leg_masses(k: float) -> Callable:
    def edit(spec):
        for leg in LEGS:
            for part in ("hip", "thigh", "calf", "foot"):
                b = spec.body(f"{leg}_{part}")
                b.mass = b.mass * k
                b.inertia = np.array(b.inertia, np.float64) * k
    return edit


def vendor_feet(spec) -> None:
    """The foot contact of menagerie's Unitree models (MEN_GO1 / MEN_GO2 / MEN_A1 foot class):
    soft solimp (0.015, 1, 0.031), friction (0.8, 0.02, 0.01), condim 6, and foot priority
    (the feet's parameters win over the floor's)."""
    floor_priority = spec.geom("floor").priority
    for leg in LEGS:
        g = spec.geom(f"{leg}_foot")
        g.solimp = np.array([0.015, 1.0, 0.031, 0.5, 2.0])
        g.friction = np.array([0.8, 0.02, 0.01])
        g.condim = 6
        g.priority = floor_priority + 1


def chain(*edits: Callable) -> Callable:
    def edit(spec):
        for e in edits:
            e(spec)
    return edit


# ------------------------------------------------------------------------------ cells
# cell arguments of the rollout, not of the model
ROLLOUT_KEYS = ("push", "latency", "obs_noise", "noise_sensors")
DEPLOYMENT_KIND = "deployment"
TERRAIN_KIND = "terrain"
# the terrain cells' height amplitudes (cm) and grid spacing (m): legged_gym's rough terrain
# is +-5 cm on a 0.2 m grid (terrain_utils.random_uniform_terrain, downsampled_scale 0.2)
ROUGH_CM = (1.0, 2.0, 5.0)
ROUGH_SPACING = 0.2
# the slope cells' ramps (deg; > 0 uphill along the start heading): a 10 % grade is 5.7 deg,
# legged_gym's slope terrain reaches 0.4 rad (23 deg) at the top of its curriculum
SLOPE_DEG = (-10.0, -5.0, 5.0, 10.0)


def cells() -> Dict[str, Tuple[str, dict]]:
    """name -> (description, prepare_model keyword arguments; ``ROLLOUT_KEYS``: the cell's
    ``sim2sim.Push``, latency (s), observation-noise scale and noisy sensors, passed to the
    rollout instead)."""
    from mcarl.sim2sim import NOISE_SENSORS, Push, rough_terrain, slope

    out = {"nominal": ("the project's model, full-body collisions", {})}
    for v in (0, 1, 2, 3):
        out[f"damping_{v}"] = (f"joint damping {v} N m s/rad", dict(model_edit=set_damping(v)))
    for v in (0, 0.4):
        out[f"frictionloss_{v}"] = (f"joint frictionloss {v} N m",
                                    dict(model_edit=set_frictionloss(v)))
    out["armature_x2.5"] = ("joint armature x2.5", dict(model_edit=scale_armature(2.5)))
    out["timestep_0.002"] = ("timestep 0.002 s", dict(options={"timestep": 0.002}))
    out["elliptic_impratio100"] = ("elliptic cone, impratio 100, 100/50 iterations",
                                   dict(options=IMPRATIO100))
    out["feet_only"] = ("only the feet collide", dict(collisions="feet"))
    out["foot_radius_+15"] = ("foot radius x1.15", dict(model_edit=scale_foot_radius(1.15)))
    out["foot_radius_-15"] = ("foot radius x0.85", dict(model_edit=scale_foot_radius(0.85)))
    out["leg_mass_+10"] = ("leg link masses x1.1", dict(model_edit=scale_leg_masses(1.1)))
    out["vendor_feet"] = ("menagerie's foot contact: solimp (0.015, 1, 0.031), friction 0.8, "
                          "condim 6", dict(model_edit=vendor_feet))
    out["hardware"] = (
        "damping 2, frictionloss 0.2, armature 0.01, timestep 0.002, elliptic impratio 100, "
        "menagerie foot contact",
        dict(options=dict(IMPRATIO100, timestep=0.002),
             model_edit=chain(set_damping(2.0), set_frictionloss(0.2),
                              scale_armature(value=0.01), vendor_feet)))
    out["hardest"] = (
        "damping 3, frictionloss 0.4, armature x2.5, timestep 0.005, elliptic impratio 100, "
        "foot radius -15 %, leg masses +10 %",
        dict(options=dict(IMPRATIO100, timestep=0.005),
             model_edit=chain(set_damping(3.0), set_frictionloss(0.4), scale_armature(2.5),
                              scale_foot_radius(0.85), scale_leg_masses(1.1))))
    for v in (0.5, 1.0):
        out[f"push_{v:.1f}"] = (f"nominal model, a {v:g} m/s push at {PUSH_TIME_S:g} s from 4 "
                              "directions", dict(push=Push(PUSH_TIME_S, v)))
    for ms in (10, 20):
        out[f"latency_{ms}ms"] = (f"nominal model, PD targets {ms} ms late",
                                  dict(latency=ms / 1000.0))
    for k in (1, 2):
        out[f"obs_noise_x{k}"] = (f"nominal model, {k}x the training sensor noise",
                                  dict(obs_noise=float(k)))
    for sensor in NOISE_SENSORS:
        out[f"obs_noise_{sensor}"] = (f"nominal model, 1x the training noise on {sensor} only",
                                      dict(obs_noise=1.0, noise_sensors=(sensor,)))
    hw = out["hardware"][1]
    out["hardware_deploy"] = ("hardware, 10 ms latency, 1x the training sensor noise",
                              dict(hw, latency=0.01, obs_noise=1.0))
    for cm in ROUGH_CM:
        out[f"rough_{cm:g}cm"] = (
            f"nominal model on uneven ground: heights uniform in +-{cm:g} cm on a "
            f"{ROUGH_SPACING:g} m grid, flat within 0.5 m of the start",
            dict(model_edit=rough_terrain(cm / 100.0, spacing=ROUGH_SPACING),
                 kind=TERRAIN_KIND))
    for deg in SLOPE_DEG:
        way = "up" if deg > 0 else "down"
        out[f"slope_{way}_{abs(deg):g}deg"] = (
            f"nominal model on a {abs(deg):g} deg ramp, walking {way}hill (gravity turned "
            "about the world y axis, sim2sim.slope)",
            dict(model_edit=slope(deg), kind=TERRAIN_KIND))
    return out


def cell_kind(kwargs: dict) -> str:
    """"deployment": a cell that changes what the controller sees or when (pushes, latency,
    sensor noise), not only the model; "terrain": the ground is not the flat floor; else
    "model"."""
    if any(k in kwargs for k in ROLLOUT_KEYS):
        return DEPLOYMENT_KIND
    return kwargs.get("kind", "model")


# ------------------------------------------------------------------------------ outputs
def _drift(c):
    """mean |vy| (m/s) and mean |heading change| (deg) over the envs of one command."""
    return (float(np.mean(np.abs(c["per_env"]["vy"]))),
            float(np.mean(np.abs(c["per_env"]["heading_change_deg"]))))


def grid_markdown(grid: dict, robots, commands) -> str:
    heads = ["cell"]
    for rb in robots:
        heads += [f"{rb} {v:g}" for v in commands] + [f"{rb} drift@0"]
    lines = ["Forward speed (m/s) / fall rate per robot and commanded vx; drift@0 = mean |vy| "
             "(m/s), mean |heading change| (deg) at command 0.", "",
             "| " + " | ".join(heads) + " |", "|" + "|".join("---" for _ in heads) + "|"]
    for name, cell in grid["cells"].items():
        row = [name]
        for rb in robots:
            cs = cell["robots"][rb]["commands"]
            row += [f"{c['speed_mean'] + 0.0:.2f} / {c['fall_rate']:.0%}".replace("-0.00", "0.00")
                    for c in cs]
            zero = [c for c in cs if c["command"] == [0.0, 0.0, 0.0]]
            if zero:
                vy, hd = _drift(zero[0])
                row.append(f"{vy:.2f}, {hd:.0f}°")
            else:
                row.append("-")
        lines.append("| " + " | ".join(row) + " |")
    lines += contact_markdown(grid, robots, commands)
    lines += vibration_markdown(grid, robots, commands)
    lines += saturation_markdown(grid, robots, commands)
    return "\n".join(lines) + "\n"


def vibration_markdown(grid: dict, robots, commands) -> list:
    """Lines of the vibration table (sim2sim ``vibration``: the share of joint-velocity power
    above 10 Hz, mean over the envs; a clean trot < 0.1, a policy walking by vibrating ~0.9)
    per cell at the walking commands; [] for grids written before sim2sim recorded it."""
    return _walking_table(
        grid, robots, commands, "vibration",
        "Vibration: the share of the joint-velocity power above 10 Hz (mean over the envs, "
        "after the settle and before a fall; a clean 3 Hz trot < 0.1, a gait made of 10-25 Hz "
        "shaking ~0.9; sim2sim module docstring):")


def saturation_markdown(grid: dict, robots, commands) -> list:
    """Lines of the torque-saturation table (sim2sim ``torque_saturation``: the share of the
    time the most saturated motor holds its torque limit, mean over the envs) per cell at the
    walking commands; [] for grids written before sim2sim recorded it."""
    return _walking_table(
        grid, robots, commands, "torque_saturation",
        "Torque saturation: the share of the time the most saturated of the 12 motors holds "
        "its torque limit (counted per physics step, mean over the envs, after the settle and "
        "before a fall; sim2sim module docstring):")


def _walking_table(grid: dict, robots, commands, key: str, intro: str) -> list:
    """Lines of a table of the sim2sim per-command metric ``key`` per cell, robot and walking
    command; [] if no cell recorded it."""
    walk = [i for i, v in enumerate(commands) if v > 0]
    rows, seen = [], False
    for name, cell in grid["cells"].items():
        vals = [cell["robots"][rb]["commands"][i].get(key) for rb in robots for i in walk]
        seen |= any(v is not None for v in vals)
        rows.append(_row(name, vals, "{:.2f}"))
    if not seen:
        return []
    return _table(intro, ["cell"] + [f"{rb} {commands[i]:g}" for rb in robots for i in walk],
                  rows)


def _row(name: str, vals, fmt: str) -> str:
    """A table row: the cell's name, then each value in ``fmt`` ("-" for None)."""
    return "| " + " | ".join([name] + ["-" if v is None else fmt.format(v) for v in vals]) + " |"


def _table(intro: str, heads, rows) -> list:
    """Lines of a markdown table after a blank line and its one-line introduction."""
    return ["", intro, "", "| " + " | ".join(heads) + " |",
            "|" + "|".join("---" for _ in heads) + "|"] + rows


def contact_markdown(grid: dict, robots, commands) -> list:
    """Lines of the body-contact table: per cell with any, the share of envs whose trunk or a
    hip was below the floor at some step up to and including a fall's step, or to the end
    (sim2sim ``touch_rate``; the grid's fall rule, height and tilt, does not end an episode
    there, the env's termination and launch/evaluate.py do); [] for grids without it or
    without any contact."""
    rows = []
    for name, cell in grid["cells"].items():
        rates = [c.get("touch_rate") for rb in robots for c in cell["robots"][rb]["commands"]]
        if any(r for r in rates if r is not None):
            rows.append(_row(name, rates, "{:.0%}"))
    if not rows:
        return []
    return _table("Trunk or a hip below the floor (share of envs, at some policy step up to and "
                  "including a fall's step, or to the end; not a fall by the grid's rule, one by "
                  "the env's termination and launch/evaluate.py), the cells with any:",
                  ["cell"] + [f"{rb} {v:g}" for rb in robots for v in commands], rows)


def grid_heatmap(grid: dict, robots, commands, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(grid["cells"])
    fwd = [i for i, v in enumerate(commands) if v > 0]
    ratio = np.array([[grid["cells"][n]["robots"][rb]["commands"][i]["speed_mean"] / commands[i]
                       for rb in robots for i in fwd] for n in names])
    fall = np.array([[grid["cells"][n]["robots"][rb]["commands"][i]["fall_rate"]
                      for rb in robots for i in range(len(commands))] for n in names])
    cols_r = [f"{rb} {commands[i]:g}" for rb in robots for i in fwd]
    cols_f = [f"{rb} {v:g}" for rb in robots for v in commands]
    fig, axes = plt.subplots(1, 2, figsize=(0.55 * (len(cols_r) + len(cols_f)) + 4,
                                            0.38 * len(names) + 2.2))
    for ax, data, cols, title, cmap, vmax in (
            (axes[0], ratio, cols_r, "forward speed / command", "RdYlGn", 1.2),
            (axes[1], fall, cols_f, "fall rate", "Reds", 1.0)):
        im = ax.imshow(data, cmap=cmap, vmin=0.0, vmax=vmax, aspect="auto")
        ax.set_xticks(range(len(cols)), cols, rotation=90, fontsize=7)
        ax.set_yticks(range(len(names)), names, fontsize=7)
        ax.set_title(title, fontsize=9)
        for (r, c), v in np.ndenumerate(data):
            ax.text(c, r, f"{v:.2f}", ha="center", va="center", fontsize=5)
        fig.colorbar(im, ax=ax, fraction=0.03)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)


# ------------------------------------------------------------------------------ main
def run_cells(policy, names, robots, commands, *, vectors=None, num_envs=4, seconds=8.0,
              settle_seconds=2.0, seed=0, threads=2, heading_hold=None):
    """(grid.json's ``cells``: name -> description, kind and per robot the sim2sim result's
    dict, the number of envs, the seconds the rollouts took, models built before) of
    ``policy`` on the cells ``names`` (of ``cells()``) and ``robots``, all in one batch
    (``sim2sim.evaluate``). ``vectors``: a bundle's robot vectors
    (``BundlePolicy.model_kwargs`` without the robot)."""
    from mcarl import sim2sim as s2s

    all_cells = cells()
    keys: List[Tuple[str, str]] = [(c, r) for c in names for r in robots]
    kw = {c: {k: v for k, v in all_cells[c][1].items() if k not in ROLLOUT_KEYS + ("kind",)}
          for c in names}
    models = [s2s.prepare_model(r, name=f"{c}/{r}", **kw[c], **(vectors or {}))
              for c, r in keys]
    rollout = {k: [all_cells[c][1].get(k, default) for c, _ in keys]
               for k, default in (("push", None), ("latency", 0.0), ("obs_noise", 0.0),
                                  ("noise_sensors", s2s.NOISE_SENSORS))}
    t_sim = time.time()
    results = s2s.evaluate(policy, models, commands, num_envs=num_envs, seconds=seconds,
                           settle_seconds=settle_seconds, seed=seed, threads=threads,
                           heading_hold=heading_hold, **rollout)
    sim_s = time.time() - t_sim
    out: Dict[str, dict] = {}
    for (c, r), res in zip(keys, results):
        cell = out.setdefault(c, dict(description=all_cells[c][0],
                                      kind=cell_kind(all_cells[c][1]), robots={}))
        cell["robots"][r] = res.to_dict()
    return out, len(models) * len(commands) * num_envs, sim_s


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    src = ap.add_mutually_exclusive_group(required=True)
    src.add_argument("--run", help="run dir (or checkpoint step dir)")
    src.add_argument("--bundle", help="deploy bundle dir (launch/export.py): run by its own "
                     "NumPy controller, on its robot with its gains and vectors")
    ap.add_argument("--out", default=None, help="output dir (default <run>/robustness, "
                    "robustness_heading_hold with --heading_hold, then _seed<s> for "
                    "--train_seed=s of a num_seeds > 1 run; <bundle>-robustness)")
    ap.add_argument("--num_envs", type=int, default=4, help="envs per cell, robot and command")
    ap.add_argument("--seconds", type=float, default=8.0)
    ap.add_argument("--settle_seconds", type=float, default=2.0)
    ap.add_argument("--robots", default=None, help=f"comma separated (default "
                    f"{','.join(ROBOTS)}; a bundle's robot with --bundle)")
    ap.add_argument("--commands", default=",".join(f"{v:g}" for v in COMMANDS),
                    help="forward speeds vx (m/s)")
    ap.add_argument("--cells", default=None, help="subset of cells, comma separated")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0, help="seed of the initial-state draws")
    ap.add_argument("--heading_hold", type=float, default=None,
                    help="gain (1/s) of an operator's heading loop (sim2sim.heading_hold)")
    ap.add_argument("--train_seed", type=int, default=None,
                    help="which seed of a num_seeds > 1 run to load (default 0)")
    args = ap.parse_args(argv)
    if args.bundle and args.train_seed is not None:
        ap.error("--train_seed selects a seed of a run; a bundle holds one policy")
    args.train_seed = args.train_seed or 0

    t0 = time.time()
    import mcarl
    from mcarl import sim2sim as s2s

    all_cells = cells()
    names = list(all_cells) if args.cells is None else [c.strip() for c in args.cells.split(",")]
    unknown = [c for c in names if c not in all_cells]
    if unknown:
        ap.error(f"unknown cells {unknown}; available: {list(all_cells)}")
    robots = [r.strip() for r in (args.robots or ",".join(ROBOTS)).split(",")]
    bad = [r for r in robots if r not in ROBOTS]
    if bad:
        ap.error(f"unknown robots {bad}; available: {ROBOTS}")
    commands = [float(v) for v in args.commands.split(",")]
    vectors = {}
    if args.bundle:
        policy = s2s.load_bundle(args.bundle)
        if args.robots is not None and len(robots) > 1:
            ap.error(f"--robots={args.robots}: a bundle is one robot's")
        try:
            vectors = policy.model_kwargs(None if args.robots is None else robots[0])
        except ValueError as err:
            ap.error(f"--robots: {err}")
        robots = [vectors.pop("robot")]
    else:
        policy = mcarl.load_policy(args.run, seed=args.train_seed)
    if args.out is None and args.bundle:  # beside the bundle: the bundle dir stays the artifact
        out = (os.path.normpath(args.bundle) + "-robustness"
               + ("" if args.heading_hold is None else "_heading_hold"))
    elif args.out is None:  # as eval_dir_name: _heading_hold, then _seed<s> of a num_seeds run
        from mcarl.evaluate import seed_of_run

        s = seed_of_run(args.run, args.train_seed)
        out = os.path.join(args.run, "robustness"
                           + ("" if args.heading_hold is None else "_heading_hold")
                           + ("" if s is None else f"_seed{s}"))
    else:
        out = args.out
    os.makedirs(out, exist_ok=True)
    grid_cells, batch_envs, sim_s = run_cells(
        policy, names, robots, commands, vectors=vectors, num_envs=args.num_envs,
        seconds=args.seconds, settle_seconds=args.settle_seconds, seed=args.seed,
        threads=args.threads, heading_hold=args.heading_hold)
    grid = dict(run=os.path.abspath(args.run or args.bundle), bundle=bool(args.bundle),
                policy_step=policy.step, robots=robots,
                commands=commands, num_envs=args.num_envs, seconds=args.seconds,
                settle_seconds=args.settle_seconds, seed=args.seed,
                train_seed=None if args.bundle else args.train_seed,
                heading_hold=args.heading_hold,
                threads=args.threads, batch_envs=batch_envs,
                simulate_s=round(sim_s, 1), cells=grid_cells)
    md = grid_markdown(grid, robots, commands)
    with open(os.path.join(out, "grid.json"), "w") as f:
        json.dump(grid, f, indent=1, allow_nan=False)
    with open(os.path.join(out, "grid.md"), "w") as f:
        f.write(md)
    grid_heatmap(grid, robots, commands, os.path.join(out, "grid.png"))
    print(md)
    print(f"wrote {out}/grid.json, grid.md, grid.png")
    print(f"{grid['batch_envs']} envs x {args.seconds:g} s: simulate {sim_s:.1f} s, wall time "
          f"{time.time() - t0:.1f} s")


if __name__ == "__main__":
    main()
