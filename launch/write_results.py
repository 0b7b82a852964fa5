"""Write docs/results.md from measured runs (nothing in it is typed by hand).

    python launch/write_results.py --quickstart=runs/quickstart [--long=runs/long] \
        [--also=TAG=TITLE=RUN_DIR ...] [--bench=runs/bench_env.md] \
        [--bench_sharded=runs/bench_sharded.md] [--bench_eval=runs/bench_eval.md] \
        [--bench_train=runs/bench_train.txt] \
        [--notes=NOTES.md] \
        [--out=docs/results.md]

Reads, for each run given: ``metrics.csv`` (training curve), ``eval/`` (``launch/evaluate.py``:
Table 3 and the vx / vy / yaw sweep in the project's MJX env or in MuJoCo C on the same model,
as ``eval.json`` says, full-body collisions),
``robustness/grid.json`` (``bench/robustness.py``: MuJoCo C sim-to-sim over model variations),
``curriculum_eval/curriculum_eval.json`` (``launch/curriculum_eval.py``: the policy at the
command bins its curriculum opened) and ``timings.json`` when present (wall times of the README steps in seconds, e.g.
``{"train_s": 1100, "evaluate_s": 200}``, measured by whoever ran them).
Copies the figures it links (training curve, sweep, grid heat map) into ``docs/results/``.
Checks the issue-10 targets on the grid and the evaluation and prints PASS / FAIL per target
in the document, so a stale or failing claim cannot survive a re-run.
"""
from __future__ import annotations

import argparse
import csv
import datetime
import hashlib
import json
import math
import os
import shutil
import subprocess
import sys
from typing import Dict, List, Optional, Tuple

TARGET_SPEEDS = (0.5, 1.0, 1.5)
MIN_SPEED_RATIO = 0.85
MAX_FALL = 0.05


def meets_target(speed: float, command: float, fall_rate: float) -> bool:
    """The issue-10 speed and fall targets at one commanded speed."""
    return speed >= MIN_SPEED_RATIO * command and fall_rate <= MAX_FALL


# mcarl.evaluate.ROBOT_NAMES, not imported: that module imports JAX
ROBOT_NAMES = {"go1": "Go1", "go2": "Go2", "a1": "A1", "mini_cheetah": "Mini Cheetah"}
MAX_VY0 = 0.05       # m/s at zero command
MAX_HEADING0 = 10.0  # deg over the evaluation at zero command
CURVE_COLUMNS = (
    ("env_steps", "env steps", "{:,.0f}"), ("wall_s", "wall (s)", "{:.0f}"),
    ("episode_return", "episode return", "{:.1f}"), ("episode_length", "episode length", "{:.0f}"),
    ("r_lin", "r_lin", "{:.2f}"), ("r_ang", "r_ang", "{:.2f}"),
    ("env/forward_speed", "forward speed (m/s)", "{:.2f}"),
    ("env/cmd_vx", "mean cmd vx (m/s)", "{:.2f}"),
    ("env/lin_vel_error", "lin. error (m/s)", "{:.2f}"),
    ("curriculum/vx_max", "HACL vx max", "{:.2f}"),
    ("action_std", "std", "{:.2f}"), ("kl", "KL", "{:.3f}"),
    ("kl_teacher", "KL (teacher envs)", "{:.3f}"), ("learning_rate", "lr", "{:.1e}"),
)


def _git(*args) -> str:
    try:
        return subprocess.check_output(("git",) + args, text=True,
                                       stderr=subprocess.DEVNULL).strip()
    except (OSError, subprocess.CalledProcessError):
        return "?"


def _read_csv(path: str) -> List[Dict[str, str]]:
    with open(path) as f:
        return list(csv.DictReader(f))


def _num(row, key) -> Optional[float]:
    v = row.get(key, "")
    try:
        return float(v)
    except (TypeError, ValueError):
        return None


def curve_table(metrics: List[Dict[str, str]], points: int = 5) -> str:
    rows = [r for r in metrics if _num(r, "episode_return") is not None]
    if len({r.get("seed", "0") for r in rows}) > 1:  # a num_seeds > 1 run: seed 0's curve
        rows = [r for r in rows if r.get("seed", "0") == "0"]
    if not rows:
        return "(no metrics)\n"
    idx = sorted({round(i * (len(rows) - 1) / (points - 1)) for i in range(points)})
    cols = [c for c in CURVE_COLUMNS if c[0] in rows[0]]
    out = ["| iteration | " + " | ".join(c[1] for c in cols) + " |",
           "|---|" + "---|" * len(cols)]
    for i in idx:
        r = rows[i]
        cells = []
        for key, _, fmt in cols:
            v = _num(r, key)
            cells.append("-" if v is None else fmt.format(v))
        out.append(f"| {r['iteration']} | " + " | ".join(cells) + " |")
    return "\n".join(out) + "\n"


def _read(path: str) -> Optional[str]:
    if not os.path.isfile(path):
        return None
    with open(path) as f:
        return f.read()


def eval_targets(sweep: List[Dict[str, str]]) -> List[str]:
    """Target lines for the evaluation's sweep.csv rows (either backend)."""
    lines = []
    by_robot: Dict[str, Dict[float, Dict[str, str]]] = {}
    for r in sweep:
        by_robot.setdefault(r["robot"], {})[float(r["cmd_vx"])] = r
    for robot, rows in by_robot.items():
        bad = []
        for v in TARGET_SPEEDS:
            r = rows.get(v)
            if r is None:
                bad.append(f"{v:g} m/s not evaluated")
                continue
            sp, fr = float(r["speed_mean"]), float(r["fall_rate"])
            if not meets_target(sp, v, fr):
                bad.append(f"{v:g} m/s: {sp:.2f} m/s, {fr:.0%} falls")
        r0 = rows.get(0.0)
        if r0 is not None and "vy_mean" in r0:
            vy, hd = abs(float(r0["vy_mean"])), abs(float(r0["heading_change_deg"]))
            if vy >= MAX_VY0 or hd >= MAX_HEADING0:
                bad.append(f"at 0 m/s |vy| {vy:.3f} m/s, heading change {hd:.1f} deg")
        lines.append(f"- {robot}: " + ("PASS" if not bad else "FAIL (" + "; ".join(bad) + ")"))
    return lines


MAX_FALL_OPENED = 0.10  # issue 11: fall rate at the commands HACL has opened


def hacl_frontier(cfg: dict, metrics: List[Dict[str, str]],
                  sweep: List[Dict[str, str]]) -> List[str]:
    """Issue 11's HACL target: the evaluation's fall rate at the forward commands the
    curriculum opened beyond its initial box (final ``curriculum/vx_max`` of the run, the
    largest over seeds) stays below 10 %."""
    cur = cfg.get("curriculum", {})
    if cur.get("kind") != "hacl" or not metrics or "curriculum/vx_max" not in metrics[-1]:
        return []
    last_it = metrics[-1]["iteration"]
    vx_max = max(float(r["curriculum/vx_max"]) for r in metrics if r["iteration"] == last_it)
    init_hi = float(cur["vx_init"][1])
    head = (f"HACL frontier: initial vx box [{float(cur['vx_init'][0]):g}, {init_hi:g}] m/s, "
            f"opened to {vx_max:g} m/s by the end of training.")
    if vx_max <= init_hi + 1e-6:
        return [head + " No vx bin beyond the initial box was opened, so on this forward "
                "sweep the fall-rate target at opened commands (< 10 %) holds only vacuously; "
                "every opened (vx, wz) bin is measured by launch/curriculum_eval.py (its "
                "section below, where it was run).", ""]
    opened = [r for r in sweep if init_hi < float(r["cmd_vx"]) <= vx_max + 1e-6]
    if not opened:
        return [head + " The evaluation sweep has no command in the opened range.", ""]
    worst = max(opened, key=lambda r: float(r["fall_rate"]))
    ok = float(worst["fall_rate"]) < MAX_FALL_OPENED
    return [head + f" Evaluation commands in ({init_hi:g}, {vx_max:g}] m/s: worst fall rate "
            f"{float(worst['fall_rate']):.0%} ({worst['robot']} at {float(worst['cmd_vx']):g} "
            f"m/s): {'PASS' if ok else 'FAIL'} (target < 10 %).", ""]


def _is_model_cell(name: str, cell: dict) -> bool:
    """A model cell of a robustness grid (bench/robustness.py ``kind`` "model": issue 10's
    targets). The deployment cells (pushes, action latency, sensor noise) and the terrain cells
    (uneven ground) are reported apart; grids written before the kind existed had only push
    cells of those sorts."""
    return cell.get("kind", "model") == "model" and not name.startswith("push_")


def target_entries(grid: dict):
    """(cell name, command result) of every (cell, robot) of a robustness grid at the target
    speeds, deployment cells (pushes, latency, sensor noise) and terrain cells included."""
    return [(name, c) for name, cell in grid["cells"].items() for robot in grid["robots"]
            for c in cell["robots"][robot]["commands"] if float(c["command"][0]) in TARGET_SPEEDS]


def grid_targets(grid: dict) -> List[str]:
    """Target lines for the MuJoCo C robustness grid: every model cell, per robot (the issue-10
    targets), then one line per deployment or terrain cell (not a target: falls after a shove;
    speeds and falls with latency, sensor noise or uneven ground, per robot), then the count of
    entries met."""
    lines = []
    model_cells = {n: c for n, c in grid["cells"].items() if _is_model_cell(n, c)}
    for robot in grid["robots"]:
        worst_ratio, worst_fall, fails, drift = 1e9, 0.0, [], []
        for name, cell in model_cells.items():
            for c in cell["robots"][robot]["commands"]:
                v = float(c["command"][0])
                if v in TARGET_SPEEDS:
                    ratio = c["speed_mean"] / v
                    worst_ratio = min(worst_ratio, ratio)
                    worst_fall = max(worst_fall, c["fall_rate"])
                    if not meets_target(c["speed_mean"], v, c["fall_rate"]):
                        fails.append(f"{name}@{v:g}")
                elif v == 0.0:
                    pe = c["per_env"]
                    vy = max(abs(x) for x in pe["vy"])
                    hd = max(abs(x) for x in pe["heading_change_deg"])
                    if vy >= MAX_VY0 or hd >= MAX_HEADING0:
                        drift.append(f"{name} (|vy| {vy:.2f}, {hd:.0f} deg)")
        n_cells = len(model_cells)
        status = "PASS" if not fails and not drift else "FAIL"
        txt = (f"- {robot}: {status}; worst speed/command {worst_ratio:.2f}, worst fall rate "
               f"{worst_fall:.0%} over {n_cells} cells x {len(TARGET_SPEEDS)} speeds")
        if fails:
            txt += f"; {len(fails)} failing (cell@speed): " + ", ".join(fails[:12])
            txt += " ..." if len(fails) > 12 else ""
        if drift:
            txt += "; zero-command drift over target in: " + ", ".join(drift[:6])
        lines.append(txt)
    for name, cell in grid["cells"].items():
        if _is_model_cell(name, cell):
            continue
        speeds = " / ".join(f"{float(c['command'][0]):g}" for c in
                            cell["robots"][grid["robots"][0]]["commands"])
        per = []
        for robot in grid["robots"]:
            cs = cell["robots"][robot]["commands"]
            if name.startswith("push_"):  # falls after the shove
                per.append(f"{robot} " + " / ".join(f"{c['fall_rate']:.0%}" for c in cs))
            else:  # latency / sensor noise / terrain: speed and falls, as the model cells
                per.append(f"{robot} " + " / ".join(
                    f"{c['speed_mean'] + 0.0:.2f} {c['fall_rate']:.0%}".replace("-0.00", "0.00")
                    for c in cs))
        what = "fall rate" if name.startswith("push_") else "speed (m/s) and fall rate"
        lines.append(f"- {name} ({cell['description']}): {what} at {speeds} m/s: "
                     + "; ".join(per))
    # one number per grid, to compare runs: the (cell, robot, speed) entries at the target
    # speeds that meet the speed and fall targets, model cells and all cells (deployment and
    # terrain too)
    cells = grid["cells"]
    met = [(name, meets_target(c["speed_mean"], float(c["command"][0]), c["fall_rate"]))
           for name, c in target_entries(grid)]
    model = [ok for name, ok in met if _is_model_cell(name, cells[name])]
    # grids written before the kinds existed had push cells without one
    kinds = {c.get("kind", "push") for n, c in cells.items() if not _is_model_cell(n, c)}
    if "deployment" in kinds:
        kinds.discard("push")  # push cells are deployment cells
    extra = " and ".join(sorted(kinds)) or "push"
    lines.append(f"- entries meeting the speed and fall targets: {sum(model)} of {len(model)} "
                 f"in the model cells, {sum(ok for _, ok in met)} of {len(met)} with the {extra} "
                 "cells")
    return lines


def _copy(src: str, dst_dir: str, name: str) -> Optional[str]:
    if not os.path.isfile(src):
        return None
    os.makedirs(dst_dir, exist_ok=True)
    shutil.copyfile(src, os.path.join(dst_dir, name))
    return f"results/{name}"


# What a run directory holds besides its checkpoints and TensorBoard events: the summaries this
# script reads, small enough to keep in the repository (docs/results/runs/<tag>/), so that
# docs/results.md can be re-made on a checkout that does not have the runs (runs/ is not
# committed, and a fresh checkout starts without it).
ARCHIVE_FILES = frozenset((
    "config.json", "code.json", "metrics.csv", "timings.json", "train_done.json",
    "table.json", "table.md", "eval.json", "sweep.csv", "grid.json", "grid.md", "grid.png",
    "training.png", "curriculum_eval.json"))
# (robustness_checkpoints: bench/checkpoint_series.py's grids, one per checkpoint; its table is
# kept instead, as a benchmark's: --bench_series)
ARCHIVE_SKIP_DIRS = frozenset(("checkpoints", "tb", "robustness_checkpoints"))
ARCHIVE_SOURCE = "archived_from.json"


def archive(run: str, dst: str) -> str:
    """Copy ``run``'s summaries (``ARCHIVE_FILES``, in their sub-directories; no checkpoints)
    into ``dst``, replacing what was there, and return ``dst``. ``run`` already an archive (it
    has ``archived_from.json``): returned as it is, so a re-make reads the archive."""
    if os.path.isfile(os.path.join(run, ARCHIVE_SOURCE)) or \
            os.path.abspath(run) == os.path.abspath(dst):  # never replace a run with itself
        return run
    if not os.path.isdir(run):
        raise FileNotFoundError(f"{run}: no such run directory")
    before, old_source = _tree_digest(dst), _archive_source(dst)
    if os.path.isdir(dst):
        shutil.rmtree(dst)
    for dirpath, dirnames, filenames in os.walk(run):
        # (dot directories: a run moved aside by train.py --overwrite, .replaced/)
        dirnames[:] = sorted(d for d in dirnames
                             if d not in ARCHIVE_SKIP_DIRS and not d.startswith("."))
        for name in filenames:
            if name in ARCHIVE_FILES:
                rel = os.path.relpath(os.path.join(dirpath, name), run)
                os.makedirs(os.path.dirname(os.path.join(dst, rel)), exist_ok=True)
                shutil.copyfile(os.path.join(dirpath, name), os.path.join(dst, rel))
    os.makedirs(dst, exist_ok=True)
    rel = os.path.relpath(run)  # as typed from the current directory where it is below it
    source = dict(run=os.path.abspath(run) if rel.startswith("..") else rel,
                  archived=datetime.date.today().isoformat())
    if old_source.get("run") == source["run"] and before == _tree_digest(dst):
        # the same files from the same run: the date it was first archived on
        source["archived"] = old_source.get("archived", source["archived"])
    with open(os.path.join(dst, ARCHIVE_SOURCE), "w") as f:
        json.dump(source, f, indent=1)
    return dst


def _archive_source(root: str) -> dict:
    """``root``'s archived_from.json as a dict ({} where it is missing or unreadable)."""
    try:
        with open(os.path.join(root, ARCHIVE_SOURCE)) as f:
            rec = json.load(f)
    except (OSError, ValueError):
        return {}
    return rec if isinstance(rec, dict) else {}


def _tree_digest(root: str) -> Dict[str, str]:
    """{relative path: sha256} of the files under ``root`` but its ``ARCHIVE_SOURCE`` ({} if
    there is no such dir): what an archive holds, to tell a re-made one from a changed one."""
    out = {}
    for dirpath, _, filenames in os.walk(root):
        for name in filenames:
            path = os.path.join(dirpath, name)
            rel = os.path.relpath(path, root)
            if rel != ARCHIVE_SOURCE:
                with open(path, "rb") as f:
                    out[rel] = hashlib.sha256(f.read()).hexdigest()
    return out


def shown_path(run: str) -> str:
    """The run directory as its commands were typed: the source of an archive."""
    src = os.path.join(run, ARCHIVE_SOURCE)
    if os.path.isfile(src):
        with open(src) as f:
            return json.load(f)["run"]
    return run


def code_line(run: str) -> Optional[str]:
    """'Trained with code at commit X' from the run's ``code.json`` (mcarl/run.py)."""
    rec = _read(os.path.join(run, "code.json"))
    if not rec:
        return None
    starts = json.loads(rec)
    commits = []
    for r in starts:
        c = (r.get("commit") or "?")[:7] + (" (with uncommitted changes)" if r.get("dirty") else "")
        if c not in commits:
            commits.append(c)
    return ("Trained with the code at commit " + ", then ".join(f"`{c}`" for c in commits)
            + (f" ({len(starts)} starts)" if len(starts) > 1 else "") + ".")


def run_section(title: str, run: str, tag: str, docs_dir: str) -> List[str]:
    out = [f"## {title}", ""]
    cfg = json.load(open(os.path.join(run, "config.json")))
    timings = json.loads(_read(os.path.join(run, "timings.json")) or "{}")
    shown = shown_path(run)
    out.append(f"Run `{shown}`: variant {cfg['variant']}, scale {cfg['scale']}, "
               f"{cfg['ppo']['num_envs']} envs, {cfg['total_env_steps']:,} env steps, "
               f"base robot {cfg['env']['robot']}, morph preset {cfg['env']['morph_preset']}.")
    code = code_line(run)
    if code:
        out.append(code)
    if timings:
        out.append("Wall times (2 cores): " + ", ".join(f"{k} {v:.0f} s"
                                                      for k, v in timings.items()) + ".")
    out.append("")
    metrics_path = os.path.join(run, "metrics.csv")
    metrics = _read_csv(metrics_path) if os.path.isfile(metrics_path) else []
    if metrics:
        out += ["Training curve (rollout means; `metrics.csv`):", "",
                curve_table(metrics)]
        shutil.copyfile(metrics_path, os.path.join(docs_dir, "results", f"{tag}_metrics.csv"))
    fig = _copy(os.path.join(run, "plots", "training.png"), os.path.join(docs_dir, "results"),
                f"{tag}_training.png")
    if fig:
        out += [f"![training]({fig})", ""]
    ev = os.path.join(run, "eval")
    if not os.path.isdir(ev) and os.path.isdir(os.path.join(run, "eval_seed0")):
        ev = os.path.join(run, "eval_seed0")  # a launch/ablation.py run: seed 0
        out += ["(A `launch/ablation.py` run: seed 0's evaluation and grid.)", ""]
    rob = os.path.join(run, "robustness")
    if not os.path.isdir(rob) and os.path.isdir(os.path.join(run, "robustness_seed0")):
        rob = os.path.join(run, "robustness_seed0")
    out += _eval_block(ev, run, cfg, metrics, tag, docs_dir, "")
    out += run_latency(run, cfg["variant"])
    out += _curriculum_block(run)
    out += _grid_block(rob, run, tag, docs_dir, "")
    # the same with an operator's heading loop (launch/evaluate.py / bench/robustness.py
    # --heading_hold), where it was run
    hold = _hold_gain(os.path.join(run, "eval_heading_hold"),
                      os.path.join(run, "robustness_heading_hold"))
    if hold is not None:
        title = f" with an operator's heading loop (gain {hold:g} 1/s)"
        out += _eval_block(os.path.join(run, "eval_heading_hold"), run, cfg, [], tag + "_hold",
                           docs_dir, title, f" --heading_hold={hold:g}")
        out += _grid_block(os.path.join(run, "robustness_heading_hold"), run, tag + "_hold",
                           docs_dir, title, f" --heading_hold={hold:g} "
                           "--out=<run>/robustness_heading_hold")
    teacher = os.path.join(run, "eval_teacher")
    if os.path.isfile(os.path.join(teacher, "eval.json")):
        with open(os.path.join(teacher, "eval.json")) as f:
            st = json.load(f)["settings"]
        flags = (" --policy_path=teacher --robots=" + ",".join(st["robots"])
                 + " --speeds=" + ",".join(f"{v:g}" for v in st["speeds"]))
        out += _eval_block(teacher, run, cfg, [], tag + "_teacher", docs_dir, "", flags)
    return out


def _hold_gain(ev_dir: str, rob_dir: str) -> Optional[float]:
    """The heading-hold gain of a run's heading-hold evaluation or grid (None: neither)."""
    for path, key in ((os.path.join(ev_dir, "eval.json"), ("settings", "heading_hold")),
                      (os.path.join(rob_dir, "grid.json"), ("heading_hold",))):
        if os.path.isfile(path):
            d = json.load(open(path))
            for k in key:
                d = d.get(k) if isinstance(d, dict) else None
            if d is not None:
                return float(d)
    return None


def _eval_block(ev: str, run: str, cfg: dict, metrics, tag: str, docs_dir: str, title: str,
                flags: str = "") -> List[str]:
    out = []
    table = _read(os.path.join(ev, "table.md"))
    if table:
        meta = {}
        if os.path.isfile(os.path.join(ev, "eval.json")):
            with open(os.path.join(ev, "eval.json")) as f:
                meta = json.load(f)
        backend = _ablation().BACKEND_NAMES[meta.get("backend", "mjx")]
        who = ("the teacher path: privileged base velocity and env factors, a simulation-only "
               "diagnostic" if meta.get("policy_path") == "teacher" else "deterministic student")
        out += [f"### {backend} evaluation ({who}, full-body collisions){title}",
                "",
                f"`python launch/evaluate.py --run={shown_path(run)}{flags}`", "", table.strip(), ""]
        sweep_csv = os.path.join(ev, "sweep.csv")
        if os.path.isfile(sweep_csv):
            shutil.copyfile(sweep_csv, os.path.join(docs_dir, "results", f"{tag}_sweep.csv"))
            out += ["Targets (0.5 / 1.0 / 1.5 m/s: >= 85 % of the command, <= 5 % falls; at 0 "
                    "m/s |vy| < 0.05 m/s, heading change < 10 deg):", ""]
            sweep = _read_csv(sweep_csv)
            out += eval_targets(sweep) + [""]
            if metrics:
                out += hacl_frontier(cfg, metrics, sweep)
    return out


def _curriculum_flags(res: dict) -> str:
    """The launch/curriculum_eval.py flags that reproduce a result (defaults left out)."""
    st = res["settings"]
    flags = [f"--robots={','.join(st['robots'])}"]
    if res.get("seed"):
        flags.append(f"--seed={res['seed']}")
    if res.get("step_asked") is not None:
        flags.append(f"--step={res['step_asked']}")
    for name, default in (("num_envs", 4), ("seconds", 8.0), ("settle_seconds", 2.0)):
        if st[name] != default:
            flags.append(f"--{name}={st[name]:g}")
    if res.get("backend", "mujoco") != "mujoco":
        flags.append(f"--backend={res['backend']}")
    return " ".join(flags)


# launch/curriculum_eval.py's backends: (output dir, the name in titles); mcarl.curriculum_eval's
# OUT_DIRS, not imported (that package imports JAX)
CURRICULUM_EVALS = (("mujoco", "curriculum_eval", "MuJoCo C"),
                    ("mjx", "curriculum_eval_mjx", "MJX, the training simulator"))


def _curriculum_block(run: str) -> List[str]:
    """The policy at the command bins its curriculum opened (launch/curriculum_eval.py), in
    each simulator it was run in."""
    out = []
    for _, sub, name in CURRICULUM_EVALS:
        path = os.path.join(run, sub, "curriculum_eval.json")
        if not os.path.isfile(path):
            continue
        with open(path) as f:
            res = json.load(f)
        out += [f"### At the commands the curriculum opened ({name}, deterministic student)",
                "", f"`python launch/curriculum_eval.py --run={shown_path(run)} "
                f"{_curriculum_flags(res)}` (issue 11's HACL target: < 10 % falls at the opened "
                f"commands; {res['settings']['wall_s']:.0f} s; the speed and yaw-rate "
                f"maps of the other robots are in the run's {sub}/curriculum_eval.md)", "",
                _curriculum_eval().markdown(res, all_maps="train").strip(), ""]
    return out


def _curriculum_eval():
    """mcarl.curriculum_eval, imported only where a result is shown (its maps use the bin
    grid of mcarl.curriculum, which imports JAX)."""
    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    from mcarl import curriculum_eval

    return curriculum_eval


def _grid_block(rob: str, run: str, tag: str, docs_dir: str, title: str,
                flags: str = "") -> List[str]:
    out = []
    grid_json = os.path.join(rob, "grid.json")
    if os.path.isfile(grid_json):
        grid = json.load(open(grid_json))
        out += [f"### MuJoCo C robustness grid (sim-to-sim, deterministic student){title}", "",
                f"`python bench/robustness.py --run={shown_path(run)}{flags}` ({grid['num_envs']} envs per "
                f"cell, robot and command, {grid['seconds']:g} s; simulate {grid['simulate_s']} "
                f"s for {grid['batch_envs']} envs on {grid['threads']} threads)", "",
                (_read(os.path.join(rob, "grid.md")) or "").strip(), "",
                "Targets in every cell (0.5 / 1.0 / 1.5 m/s: >= 85 % of the command, <= 5 % "
                "falls; at 0 m/s |vy| < 0.05 m/s and heading change < 10 deg in every env):", ""]
        out += grid_targets(grid) + [""]
        fig = _copy(os.path.join(rob, "grid.png"),
                    os.path.join(docs_dir, "results"), f"{tag}_grid.png")
        if fig:
            out += [f"![grid]({fig})", ""]
    return out


def _ablation():
    """launch/ablation.py as a module (the table code and the backend names)."""
    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    import ablation

    return ablation


def ablation_section(title: str, root: str) -> List[str]:
    """The Table 3 ablation of a launch/ablation.py root, re-made from its run dirs."""
    ablation = _ablation()

    meta_path = os.path.join(root, "table.json")
    if not os.path.isfile(meta_path):
        return [f"## {title}", "", f"(no ablation at {root})", ""]
    with open(meta_path) as f:
        meta = json.load(f)
    args = argparse.Namespace(**meta["args"]) if meta.get("args") else None
    if args is not None and os.path.isfile(os.path.join(root, ARCHIVE_SOURCE)):
        args.root = shown_path(root)  # the command as it was typed, not the archive's path
    md = ablation.write_table(root, meta["variants"], args)
    return ([f"## {title}", "", md.strip(), ""] + ablation_latency(root, meta["variants"])
            + ablation_curriculum(root, meta["variants"]))


_EVAL_DIR = r"eval(?:_latency_([0-9.e+-]+)ms)?(?:_(mjx|mujoco))?"


def _eval_dirs(wd: str, seeded: bool = True
               ) -> Tuple[Dict[Tuple[str, Optional[float]], Dict[int, str]], Optional[str]]:
    """({(simulator, latency): {seed: dir}}, the run's own simulator) of a run's evaluations
    with a plain student path: ``eval`` (the run's own simulator: the one its eval.json names),
    ``eval_<backend>`` (the other one) and ``eval_latency_<ms>ms[_<backend>]``
    (launch/evaluate.py [--backend] [--latency]), each with ``_seed<k>`` where ``seeded`` (a
    launch/ablation.py variant: --seed; else seed 0); the latency is the one the evaluation
    recorded (None where the dir name sets none: the config's own); the own simulator None
    where the plain evaluation is missing."""
    import re

    out: Dict[Tuple[str, Optional[float]], Dict[int, str]] = {}
    own = None
    for d in sorted(os.listdir(wd)) if os.path.isdir(wd) else []:
        m = re.fullmatch(_EVAL_DIR + (r"_seed(\d+)" if seeded else ""), d)
        path = os.path.join(wd, d, "eval.json")
        if not m or not os.path.isfile(path):
            continue
        with open(path) as f:
            ev = json.load(f)
        backend = ev.get("backend", "mjx")
        lat = None
        if m.group(1) is not None:
            lat = ev.get("settings", {}).get("latency")
            if lat is None:
                continue
            lat = float(lat)
        elif m.group(2) is None and own is None:  # the plain eval[_seed<k>]
            own = backend
        seed = int(m.group(3)) if seeded else 0
        out.setdefault((backend, lat), {})[seed] = os.path.join(wd, d)
    return out, own


def _latency_rows(label: str, wd: str, seeded: bool) -> Tuple[List[str], set]:
    """The latency table's rows of one run (``label`` in the first column) and the simulators
    they are in: per simulator, the run's own first (its 0 ms row: the plain evaluation), then
    each other one a latency was evaluated in (its 0 ms row where it was run), each 0 ms row
    followed by the latencies in increasing order; ([], set()) where no latency was evaluated."""
    ablation = _ablation()
    groups, own = _eval_dirs(wd, seeded)
    with_lat = {b for b, lat in groups if lat is not None}
    if not with_lat:
        return [], set()

    def read(dirs):  # {seed: eval.json}
        out = {}
        for k in sorted(dirs):
            with open(os.path.join(dirs[k], "eval.json")) as f:
                out[k] = json.load(f)
        return out

    rows, used = [], set()
    for b in ([own] if own else []) + sorted(with_lat - {own}):
        plain = read(groups.get((b, None), {}))
        # the plain evaluation's latency as it recorded it (None: the env's nominal 0 ms)
        lat0 = next((float(e["settings"]["latency"]) for e in plain.values()
                     if e.get("settings", {}).get("latency") is not None), 0.0)
        lats = sorted((lat, d) for (bb, lat), d in groups.items() if bb == b and lat is not None)
        for lat, evals in ([(lat0, plain)] if plain else []) + [(x, read(d)) for x, d in lats]:
            used.add(b)
            cells = []
            for r in ablation.ROBOT_ORDER:
                got, falls = [], []
                for ev in evals.values():
                    t = {row["robot"]: row for row in ev["table"]}
                    if r in t:
                        got.append(float(t[r]["speed_mean"]))
                        falls.append(max((float(x["fall_rate"]) for x in ev["sweep"]
                                          if x["robot"] == r and any(
                                              abs(float(x["cmd_vx"]) - c) < 1e-6
                                              for c in ablation.GRID_SPEEDS)), default=0.0))
                if got:
                    m, sd = ablation._mean_std(got)
                    cells.append(f"{m:.2f} ± {sd:.2f} ({ablation._mean_std(falls)[0]:.0%})")
                else:
                    cells.append("-")
            rows.append(f"| {label} | {ablation.BACKEND_NAMES.get(b, b)} | {lat * 1000:g} ms | "
                        f"{len(evals)} | " + " | ".join(cells) + " |")
    return rows, used


def _latency_table(command: str, dirs: str, rows: List[str], backends: set) -> List[str]:
    ablation = _ablation()
    robots, titles = ablation.ROBOT_ORDER, ablation.ROBOT_TITLES
    where = " and ".join(ablation.BACKEND_NAMES.get(b, b) for b in sorted(backends))
    return ["### Table 3 at an action latency", "",
            f"`{command}` (every env's PD targets that late, the env's latency rule; "
            f"mcarl/evaluate.py \"Action latency\"), {where}, written to {dirs}; 0 ms in the "
            "run's own simulator is the evaluation above (the training range is 0-20 ms). Per "
            "robot: the Table 3 cell, mean ± std over seeds, and in brackets the worst fall "
            "rate at 0.5 / 1.0 / 1.5 m/s (mean over seeds); - where a robot was not "
            "evaluated.", "",
            "| Variant | simulator | latency | seeds | " + " | ".join(titles[r] for r in robots)
            + " |", "|---|---|---|---|" + "---|" * len(robots)] + rows + [""]


def ablation_latency(root: str, variants) -> List[str]:
    """Table 3 at an action latency, beside the 0 ms evaluation, for each variant of an
    ablation root whose seeds were evaluated with ``launch/evaluate.py --latency``
    (``<variant>/eval_latency_<ms>ms[_<backend>]_seed<k>/``), per simulator: the run's own
    (its 0 ms row ``eval_seed<k>``) and, where a latency was evaluated in it, the other one
    (its 0 ms row ``eval_<backend>_seed<k>`` where that was run); [] where none was."""
    rows, backends = [], set()
    for v in variants:
        r, b = _latency_rows(v.upper(), os.path.join(root, v), seeded=True)
        rows += r
        backends |= b
    if not rows:
        return []
    return _latency_table(
        f"python launch/evaluate.py --run={shown_path(root)}/<variant> --seed=<k> --latency=<s>",
        "`<variant>/eval_latency_<ms>ms_seed<k>` (with `--backend=<the other simulator>`: "
        "`eval_latency_<ms>ms_<backend>_seed<k>`, its 0 ms row `eval_<backend>_seed<k>`)",
        rows, backends)


def run_latency(run: str, variant: str) -> List[str]:
    """The same table for one run's ``eval_latency_<ms>ms[_<backend>]/`` (launch/evaluate.py
    --run --latency [--backend]); [] where none was evaluated."""
    rows, backends = _latency_rows(variant.upper(), run, seeded=False)
    if not rows:
        return []
    return _latency_table(
        f"python launch/evaluate.py --run={shown_path(run)} --latency=<s>",
        "`eval_latency_<ms>ms` (with `--backend=<the other simulator>`: "
        "`eval_latency_<ms>ms_<backend>`, its 0 ms row `eval_<backend>`)", rows, backends)


def _seed_evals(root: str, variant: str, sub: str = "curriculum_eval") -> List[dict]:
    """The ``<sub>/curriculum_eval.json`` of each seed of a variant
    (``<sub>_seed0``, ``<sub>_seed1``, ... while present)."""
    out = []
    while True:
        path = os.path.join(root, variant, f"{sub}_seed{len(out)}", "curriculum_eval.json")
        if not os.path.isfile(path):
            return out
        with open(path) as f:
            out.append(json.load(f))


def ablation_curriculum(root: str, variants) -> List[str]:
    """Tables of launch/curriculum_eval.py's summaries over an ablation's variants and seeds
    (``<root>/<variant>/curriculum_eval_seed<k>/curriculum_eval.json``, and
    ``curriculum_eval_mjx_seed<k>`` for the MJX backend), where it was run."""
    out = []
    for _, sub, name in CURRICULUM_EVALS:
        out += _ablation_curriculum(root, variants, sub, name)
    return out


def _ablation_curriculum(root: str, variants, sub: str, name: str) -> List[str]:
    names = ROBOT_NAMES
    rows, first = [], None
    for v in variants:
        evals = _seed_evals(root, v, sub)
        for k, e in enumerate(evals):
            first = first or e
            same = ("robots", "num_envs", "seconds", "settle_seconds")
            if [e["settings"][x] for x in same] != [first["settings"][x] for x in same]:
                raise ValueError(
                    f"{root}/{v}/{sub}_seed{k}: evaluated with robots / num_envs / "
                    f"seconds {[e['settings'][x] for x in same]}, the table's first entry with "
                    f"{[first['settings'][x] for x in same]}: re-run it with the same flags")
        if not evals:
            continue
        bins = " / ".join(str(next(iter(e["robots"].values()))["summary"]["open_bins"])
                          for e in evals)
        cells = []
        for rb in first["settings"]["robots"]:
            sums = [e["robots"][rb]["summary"] for e in evals]
            cells.append(" / ".join(f"{s['fall_rate_weighted']:.0%} ({s['worst_fall_rate']:.0%})"
                                    for s in sums))
        rows.append(f"| {v.upper()} | {evals[0]['curriculum']} | {bins} | "
                    + " | ".join(cells) + " |")
    if not rows:
        return []
    st = first["settings"]
    head = ["Variant", "Curriculum", "open bins"] + [names.get(r, r) for r in st["robots"]]
    shown = shown_path(root)
    flags = _curriculum_flags(dict(first, seed=0))
    return [f"### Falls at the commands each variant's curriculum opened ({name})", "",
            f"`python launch/curriculum_eval.py --run={shown}/<variant> --seed=<k> {flags} "
            f"--out={shown}/<variant>/{sub}_seed<k>` (every open bin's centre "
            f"command, deterministic student, {st['num_envs']} envs, {st['seconds']:g} s). Per "
            "seed (seed 0 / seed 1 / ...): the fall rate weighted by the curriculum's sampling "
            "probabilities, in brackets the worst open bin's; issue 11's target is < 10 %.", "",
            "| " + " | ".join(head) + " |", "|" + "|".join("---" for _ in head) + "|"] \
        + rows + [""]


def _compare_entry(run: str, seed: Optional[int]) -> dict:
    """One trained policy of a recipe comparison: its evaluation and robustness grid (a run
    dir's ``eval/`` and ``robustness/``; a num_seeds run's ``eval_seed<k>/`` and
    ``robustness_seed<k>/``, launch/ablation.py's layout)."""
    sub = (lambda d: d) if seed is None else (lambda d: f"{d}_seed{seed}")
    paths = {"eval": os.path.join(run, sub("eval"), "eval.json"),
             "grid": os.path.join(run, sub("robustness"), "grid.json")}
    missing = [p for p in paths.values() if not os.path.isfile(p)]
    if missing:
        raise FileNotFoundError(f"--compare: {run} (seed {seed}) has no {missing}")
    with open(paths["eval"]) as f:
        ev = json.load(f)
    with open(paths["grid"]) as f:
        grid = json.load(f)
    model = [c for name, c in target_entries(grid)
             if _is_model_cell(name, grid["cells"][name])]
    met = sum(meets_target(c["speed_mean"], float(c["command"][0]), c["fall_rate"])
              for c in model)
    falls = sum(c["fall_rate"] > MAX_FALL for c in model)
    sweep = {(r["robot"], float(r["cmd_vx"])): r for r in ev["sweep"]}
    return dict(ev=ev, met=met, falls=falls, n=len(model), sweep=sweep,
                headings=grid_headings(grid))


def grid_headings(grid: dict) -> Dict[str, Tuple[float, float]]:
    """Per robot of a robustness grid, over its model cells: the worst env's |heading change|
    at a zero command (deg; what the issue-10 target reads) and the mean over the cells, the
    target speeds and the envs of |heading change| walking (deg; a yaw drift an operator has
    to steer against, which no target counts; envs that fell left out: their heading runs to
    the fall). NaN where the grid has no such entry."""
    model = [c for n, c in grid["cells"].items() if _is_model_cell(n, c)]
    out = {}
    for robot in grid["robots"]:
        zero, walk = [], []
        for cell in model:
            for c in cell["robots"][robot]["commands"]:
                pe = c["per_env"]
                hd = [abs(float(x)) for x in pe["heading_change_deg"]]
                v = float(c["command"][0])
                if v == 0.0:
                    zero += hd
                elif v in TARGET_SPEEDS:
                    fell = pe.get("fell") or [False] * len(hd)
                    walk += [h for h, f in zip(hd, fell) if not f]
        out[robot] = (max(zero, default=float("nan")),
                      sum(walk) / len(walk) if walk else float("nan"))
    return out


def _deg(x: float) -> str:
    return f"{x:.0f}" if math.isfinite(x) else "-"


def compare_section(title: str, entries: List[str]) -> List[str]:
    """Recipes compared over their seeds: per trained policy, the MuJoCo C grid's entries
    meeting issue 10's targets, the evaluation's speed at 0.5 / 1.0 / 1.5 m/s per robot, its
    zero-command heading change, the grid's heading changes (``grid_headings``); then each
    recipe's mean +- std over its policies (the headings: means).

    ``entries``: ``RECIPE:RUN`` or ``RECIPE:RUN#SEED`` (a num_seeds run's seed)."""
    import numpy as np

    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    from mcarl.analysis import response_text, speed_response  # NumPy only

    names, robots = ROBOT_NAMES, _ablation().ROBOT_ORDER
    backends = _ablation().BACKEND_NAMES
    rows, groups, first = [], {}, None
    for spec in entries:
        recipe, _, where = spec.partition(":")
        run, _, seed = where.partition("#")
        if not (recipe and run):
            raise ValueError(f"--compare: need RECIPE:RUN[#SEED], got {spec!r}")
        e = _compare_entry(run, int(seed) if seed else None)
        first = first or e
        if e["n"] != first["n"]:
            raise ValueError(f"--compare: {run} has a grid of {e['n']} model entries, the "
                             f"first entry {first['n']}: run the same cells")
        speeds = []
        for rb in robots:
            v = [e["sweep"].get((rb, s)) for s in TARGET_SPEEDS]
            speeds.append(" / ".join("-" if r is None else f"{float(r['speed_mean']):.2f}"
                                     + ("*" if float(r["fall_rate"]) > MAX_FALL else "")
                                     for r in v))
        z = [e["sweep"].get((rb, 0.0)) for rb in robots]
        zero = " / ".join("-" if r is None else f"{abs(float(r['heading_change_deg'])):.0f}"
                          for r in z)
        hds = e["headings"]
        grid_hd = " / ".join(", ".join(_deg(x) for x in hds[rb]) if rb in hds else "-"
                             for rb in robots)
        parent = os.path.dirname(os.path.normpath(run))  # a variant of a kept ablation root
        shown = (os.path.join(shown_path(parent), os.path.basename(os.path.normpath(run)))
                 if os.path.isfile(os.path.join(parent, ARCHIVE_SOURCE)) else shown_path(run))
        rows.append(f"| {recipe} | `{shown}`{'' if not seed else f' seed {seed}'} | "
                    f"{backends[e['ev'].get('backend', 'mjx')]} | "
                    f"{e['met']} | {e['falls']} | " + " | ".join(speeds) + f" | {zero} | "
                    f"{grid_hd} |")
        g = groups.setdefault(recipe, dict(met=[], falls=[], error={rb: [] for rb in robots},
                                           slope={rb: [] for rb in robots},
                                           zero_hd={rb: [] for rb in robots},
                                           walk_hd={rb: [] for rb in robots}))
        g["met"].append(e["met"])
        g["falls"].append(e["falls"])
        for rb in robots:
            if rb in hds:  # (NaN: no such entry in that grid)
                for key, x in zip(("zero_hd", "walk_hd"), hds[rb]):
                    if math.isfinite(x):
                        g[key][rb].append(x)
            er = [abs(float(e["sweep"][(rb, s)]["speed_mean"]) - s) / s for s in TARGET_SPEEDS
                  if (rb, s) in e["sweep"]]
            g["error"][rb].append(float(np.mean(er)) if er else float("nan"))
            g["slope"][rb].append(speed_response(e["ev"]["sweep"], rb, TARGET_SPEEDS, MAX_FALL))
    head = (["recipe", "policy", "evaluation", f"grid entries met (of {first['n']})",
             f"grid entries > {MAX_FALL:.0%} falls"]
            + [f"{names[rb]} vx at 0.5 / 1 / 1.5" for rb in robots]
            + ["heading change at 0 m/s (deg, Go1 / Go2 / MC / A1)",
               "grid heading change (deg; at 0 m/s, worst; walking, mean), Go1 / Go2 / MC / A1"])
    ms = lambda xs: f"{np.mean(xs):.1f} ± {np.std(xs):.1f}"
    mean_or_none = lambda xs: float(np.mean(xs)) if xs else None
    ghead = (["recipe", "policies", "grid entries met", f"grid entries > {MAX_FALL:.0%} falls"]
             + [f"{names[rb]} tracking error" for rb in robots]
             + ["speed response (Go1 / Go2 / MC / A1)",
                "grid heading change at 0 m/s, worst (deg, Go1 / Go2 / MC / A1)",
                "grid heading change walking, mean (deg, Go1 / Go2 / MC / A1)"])
    hd_text = lambda xs: f"{np.mean(xs):.0f}" if xs else "-"  # noqa: E731
    grows = [f"| {k} | {len(g['met'])} | {ms(g['met'])} | {ms(g['falls'])} | "
             + " | ".join(f"{np.mean(g['error'][rb]):.2f} ± {np.std(g['error'][rb]):.2f}"
                          for rb in robots)
             + " | " + " / ".join(response_text(mean_or_none([x for x in g["slope"][rb]
                                                       if x is not None])) for rb in robots)
             + " | " + " / ".join(hd_text(g["zero_hd"][rb]) for rb in robots)
             + " | " + " / ".join(hd_text(g["walk_hd"][rb]) for rb in robots)
             + " |" for k, g in groups.items()]
    return ([f"## {title}", "",
             "Per trained policy: the MuJoCo C robustness grid's (model cell, robot, speed) "
             f"entries at {' / '.join(f'{s:g}' for s in TARGET_SPEEDS)} m/s meeting issue 10's "
             f"targets (>= {MIN_SPEED_RATIO:.0%} of the command, <= {MAX_FALL:.0%} falls) and "
             f"those with more than {MAX_FALL:.0%} falls; the evaluation's forward speed (m/s, "
             f"* = more than {MAX_FALL:.0%} falls) and heading change over the episode at zero "
             "command; the grid's heading change over its model cells: the worst env's at zero "
             f"command (issue 10's target: < {MAX_HEADING0:g} deg) and the mean over the envs "
             f"at {' / '.join(f'{s:g}' for s in TARGET_SPEEDS)} m/s (a walking yaw drift the "
             "operator steers against; no target counts it).", "",
             "| " + " | ".join(head) + " |", "|" + "|".join("---" for _ in head) + "|"]
            + rows + ["", "Per recipe, mean ± std over its policies (tracking error: the mean "
                          "over 0.5 / 1 / 1.5 m/s of the evaluation's |vx - command| / command, "
                          "overshoot counted as undershoot; speed response: the least-squares "
                          "slope of vx over those of the commands with <= "
                          f"{MAX_FALL:.0%} falls, mean over the policies with two or more such "
                          "commands (- if none), 1 = the speed follows the command, 0 = a gait "
                          "that ignores it; the grid's heading changes as above, mean over "
                          "the policies):", "",
                      "| " + " | ".join(ghead) + " |", "|" + "|".join("---" for _ in ghead) + "|"]
            + grows + [""])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quickstart", required=True)
    ap.add_argument("--quickstart_title", default="Quickstart (README main command)",
                    help="the title of --quickstart's section")
    ap.add_argument("--long", default=None)
    ap.add_argument("--also", action="append", default=[],
                    help="TAG=TITLE=RUN_DIR: another run's section (e.g. an earlier recipe)")
    ap.add_argument("--ablation", action="append", default=[],
                    help="TITLE=ROOT: a launch/ablation.py root (its table.md, re-made here)")
    ap.add_argument("--compare", action="append", default=[],
                    help="TITLE=RECIPE:RUN[#SEED],RECIPE:RUN[#SEED],...: recipes compared over "
                         "their seeds (grid and evaluation summaries per policy and per recipe)")
    ap.add_argument("--bench", default=None, help="markdown printed by bench/env_throughput.py")
    ap.add_argument("--bench_sharded", default=None,
                    help="markdown printed by bench/sharded_step.py (2 host devices)")
    ap.add_argument("--bench_eval", default=None,
                    help="markdown printed by bench/eval_time.py (evaluation wall time)")
    ap.add_argument("--bench_train", default=None,
                    help="the output of bench/train_throughput.py (mcarl's PPO against brax's)")
    ap.add_argument("--bench_friction", default=None,
                    help="markdown printed by bench/friction_model.py (dry friction as rows vs "
                         "as damping, MuJoCo C)")
    ap.add_argument("--bench_series", action="append", default=[],
                    help="TITLE=PATH: a bench/checkpoint_series.py table (repeatable)")
    ap.add_argument("--notes", default=None, help="a markdown file appended verbatim (analysis)")
    ap.add_argument("--out", default="docs/results.md")
    ap.add_argument("--archive", default="results/runs",
                    help="where each run's summaries are kept, relative to --out's directory "
                         "(a run given from there is read as it is; '' = keep none)")
    ap.add_argument("--code_commit", default=None,
                    help="commit the runs were trained with (default: HEAD)")
    args = ap.parse_args(argv)
    docs_dir = os.path.dirname(os.path.abspath(args.out))
    os.makedirs(os.path.join(docs_dir, "results"), exist_ok=True)
    lines = ["# Results (measured on this project's 2-core CPU machine)", "",
             f"Written by `launch/write_results.py` on "
             f"{datetime.date.today().isoformat()} from the runs below, "
             + (f"code at commit `{args.code_commit}`" if args.code_commit else
                f"at commit `{_git('rev-parse', '--short', 'HEAD')}`; each run names the code "
                "it was trained with (its `code.json`)")
             + ". Re-run it after re-running them (`bash launch/make_results.sh`); "
             "nothing here is typed by hand.", ""]
    def kept(run: str, tag: str) -> str:
        if not args.archive:
            return run
        return archive(run, os.path.join(docs_dir, args.archive, tag))

    def kept_file(path: Optional[str]) -> Optional[str]:
        """A benchmark's markdown, kept beside the runs (read from there if given there)."""
        if not path or not args.archive or not os.path.isfile(path):
            return path
        dst = os.path.join(docs_dir, args.archive, os.path.basename(path))
        if os.path.abspath(path) != os.path.abspath(dst):
            os.makedirs(os.path.dirname(dst), exist_ok=True)
            shutil.copyfile(path, dst)
        return dst

    args.bench, args.bench_sharded, args.bench_eval, args.bench_train, args.bench_friction = (
        kept_file(args.bench), kept_file(args.bench_sharded), kept_file(args.bench_eval),
        kept_file(args.bench_train), kept_file(args.bench_friction))
    lines += run_section(args.quickstart_title, kept(args.quickstart, "quickstart"),
                         "quickstart", docs_dir)
    if args.long:
        lines += run_section("Long CPU run", kept(args.long, "long"), "long", docs_dir)
    for spec in args.also:
        # the tag is up to the first '=', the run directory after the last: a title may hold '='
        tag, _, rest = spec.partition("=")
        title, _, run = rest.rpartition("=")
        if not (tag and title and run):
            ap.error(f"--also: need TAG=TITLE=RUN_DIR, got {spec!r}")
        lines += run_section(title, kept(run, tag), tag, docs_dir)
    for spec in args.ablation:
        title, _, root = spec.rpartition("=")
        if os.path.isdir(root):
            root = kept(root, os.path.basename(os.path.normpath(root)))
        lines += ablation_section(title or "Ablation (paper Table 3)", root)
    for spec in args.compare:
        title, _, rest = spec.rpartition("=")
        if not (title and rest):
            ap.error(f"--compare: need TITLE=RECIPE:RUN[#SEED],..., got {spec!r}")
        lines += compare_section(title, [e.strip() for e in rest.split(",") if e.strip()])
    def bench_section(path, title, caption):
        """A benchmark's markdown under its heading, after the command that printed it."""
        if not path or not os.path.isfile(path):
            return []
        return [f"## {title}", "", caption, "", _read(path).strip(), ""]

    lines += bench_section(args.bench, "Env throughput",
                           "`python bench/env_throughput.py --envs 256 1024 --repeats 3`")
    lines += bench_section(
        args.bench_friction,
        "Joint dry friction: MJX's friction-loss rows against implicit damping",
        "`python bench/friction_model.py` (MuJoCo C, float64: the law of "
        "`env.frictionloss_model = \"damping\"` against the rows, and no friction for scale, on "
        "the same PD-target sine motions)")
    lines += bench_section(
        args.bench_sharded, "Env step over 2 host devices (shard-local resets)",
        "`python bench/sharded_step.py --envs 256 --steps 10 --repeats 3 --episode-s 0.5` (both "
        "paths in one process; the 2 host devices share the machine's 2 cores, so this compares "
        "work per env, not speed-up)")
    lines += bench_section(
        args.bench_eval, "Evaluation wall time",
        "`python bench/eval_time.py --run=RUN --modes mjx:3 mujoco:3 --repeats 2` (each mode a "
        "fresh process: load, build, compile and roll out, as `launch/evaluate.py`; MJX against "
        "MuJoCo C, the CPU scales' default backend)")
    if args.bench_train and os.path.isfile(args.bench_train):
        table = _read(args.bench_train).strip().split("\n\n", 1)[-1]  # the table, not the rows
        lines += ["## Training throughput against brax's PPO", "",
                  "`python bench/train_throughput.py --envs 256 1024 --iters 3 --repeats 2` "
                  "(one PPO iteration of N x 24 env steps with 5 epochs x 4 minibatches, the "
                  "same env and actor / critic sizes in all rows; `mcarl` also trains the "
                  "paper's morphology and env-factor encoders and adaptation module, "
                  "`mcarl-plain` is the same learner without the privileged path (no "
                  "env-factor encoder, no adaptation module: brax's work); each run a fresh "
                  "process; ratio = row / brax `ppo.train` steps/s, compile excluded; "
                  "MFLOP/step = dense-layer arithmetic per env step from the parameter "
                  "shapes, GFLOP/s = that x steps/s)", "",
                  "```", table, "```", ""]
    for spec in args.bench_series:  # the table's first line is the command that made it
        title, _, path = spec.rpartition("=")
        if not (title and path):
            ap.error(f"--bench_series: need TITLE=PATH, got {spec!r}")
        path = kept_file(path)
        if path and os.path.isfile(path):
            lines += [f"## {title}", "", _read(path).strip(), ""]
    if args.notes and os.path.isfile(args.notes):
        lines += [_read(args.notes).strip(), ""]
    with open(args.out, "w") as f:
        f.write("\n".join(lines))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
