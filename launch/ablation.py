"""The paper's Table 3 ablation (P0-P5) with seeds, unattended and resumable.

    python launch/ablation.py --root=runs/ablation                        # all six, 2 seeds each
    python launch/ablation.py --root=runs/ablation --variants=p0,p3       # a subset
    python launch/ablation.py --root=runs/ablation_paper --variants=p0,p3 \
        --override=env.morph_preset=paper                                 # Table 1's ranges
    python launch/ablation.py --root=runs/ablation --table_only           # re-write the table

For every variant, in order, each step skipped when its output is already there (so the command
can be killed and re-run at any point and continues where it stopped):

1. train ``configs/<variant>.py:<scale>`` with ``--config.num_seeds=S`` (the S seeds in one
   compiled program) into ``<root>/<variant>``; an interrupted run is resumed from its newest
   checkpoint (``launch/train.py --resume``); ``train_done.json`` marks a finished one;
2. evaluate every seed's deployed student in the project's evaluation (``mcarl.evaluate``,
   full-body collisions; ``--eval_backend``, one for every variant: MJX by default, as the
   tables made so far, or MuJoCo C) into ``<root>/<variant>/eval_seed<s>/``, and at each
   action latency of ``--eval_latencies`` (seconds; ``mcarl.evaluate``'s ``latency``) into
   ``<root>/<variant>/eval_latency_<ms>ms_seed<s>/``;
3. run every seed through the MuJoCo C sim-to-sim robustness grid (``bench/robustness.py``,
   the ``--grid_cells`` subset) into ``<root>/<variant>/robustness_seed<s>/``; a grid that
   lacks a cell asked for (e.g. one added to the bench since) is made again with its own cells
   and the new ones;
4. write ``<root>/table.md`` (and ``table.json``): the Table 3 cells (mean +- std over seeds of
   the per-seed cell, in the paper's format, the paper's row beside ours), the grid's walking
   summary per variant, and the fall rates.

``launch/write_results.py --ablation=<root>`` puts the table into docs/results.md.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from typing import Dict, List, Optional

HERE = os.path.dirname(os.path.abspath(__file__))
REPO = os.path.dirname(HERE)
VARIANTS = ("p0", "p1", "p2", "p3", "p4", "p5")
TABLE_ORDER = ("p3", "p0", "p4", "p5", "p1", "p2")  # the full method first, then its ablations
ROBOT_ORDER = ("go1", "go2", "mini_cheetah", "a1")  # the paper's column order
ROBOT_TITLES = {"go1": "Go1 (Train)", "go2": "Go2", "mini_cheetah": "Mini Cheetah", "a1": "A1"}
# Paper, Table 3 (tab:robot-comparison): mean forward speed (m/s) +- std per robot.
PAPER_TABLE3 = {
    "p0": ("state", "HACL", ((5.91, 0.1), (1.36, 0.2), (0.0, 0.0), (0.0, 0.0))),
    "p1": ("state + ID", "Non-History", ((6.05, 0.13), (3.42, 0.15), (0.36, 0.2), (0.0, 0.0))),
    "p2": ("state + morph", "Non-History", ((5.25, 0.15), (2.87, 0.7), (1.02, 0.2), (0.34, 0.1))),
    "p3": ("state + morph", "HACL", ((5.98, 0.2), (3.43, 0.2), (1.47, 0.46), (0.5, 0.27))),
    "p4": ("state + morph + ctrl", "HACL", ((6.0, 0.18), (3.47, 0.1), (0.5, 0.45), (0.35, 0.1))),
    "p5": ("state + ctrl", "HACL", ((5.71, 0.1), (3.4, 0.25), (1.18, 0.5), (0.3, 0.2))),
}
DEFAULT_GRID_CELLS = "nominal,vendor_feet,hardware,hardest,push_1.0"
GRID_SPEEDS = (0.5, 1.0, 1.5)
# mcarl.evaluate.BACKEND_NAMES, here so that this script and write_results.py import no jax
BACKEND_NAMES = {"mjx": "MJX", "mujoco": "MuJoCo C"}


def _log(msg: str) -> None:
    print(f"[ablation {time.strftime('%H:%M:%S')}] {msg}", flush=True)


def _run(cmd: List[str]) -> None:
    _log(" ".join(cmd))
    subprocess.run(cmd, cwd=REPO, check=True)


# ----------------------------------------------------------------------------------- steps
def train_cmd(variant: str, wd: str, args) -> List[str]:
    """launch/train.py's command line of a variant."""
    cmd = [sys.executable, os.path.join(HERE, "train.py"),
           f"--config={os.path.join(REPO, 'configs', variant + '.py')}:{args.scale}",
           f"--workdir={wd}", f"--config.num_seeds={args.num_seeds}",
           f"--config.seed={args.seed}"]
    if args.total_env_steps:
        cmd.append(f"--config.total_env_steps={args.total_env_steps}")
    return cmd + [f"--config.{o}" for o in args.override]


def validate(variants, args) -> None:
    """Every variant's config with its overrides, checked by launch/train.py --validate_only
    before anything trains, with each --eval_latencies value (a latency longer than the
    policy step or not a whole number of physics steps fails here, naming eval.latency, not
    after hours of training), and each variant's workdir as ``train`` will launch it: a
    variant with checkpoints resumes, so its config (the overrides) must be the one it was
    started with (run.check_resume_config; the eval section is free) -- also for a variant
    already trained, whose cells would otherwise be tabled under a command that did not train
    it. One launch per variant and latency, each a few seconds (an import of jax)."""
    for v in variants:
        wd = os.path.join(args.root, v)
        resume = ["--resume"] if os.path.isdir(os.path.join(wd, "checkpoints")) else []
        for lat in parse_latencies(args.eval_latencies) or [None]:
            extra = [] if lat is None else [f"--config.eval.latency={lat!r}"]
            _run(train_cmd(v, wd, args) + resume + extra + ["--validate_only"])


def train(variant: str, wd: str, args) -> None:
    done = os.path.join(wd, "train_done.json")
    if os.path.exists(done):
        return
    cmd = train_cmd(variant, wd, args)
    ck = os.path.join(wd, "checkpoints")
    resumed_from = 0  # the newest checkpoint a resumed invocation starts from
    if os.path.isdir(ck):
        cmd.append("--resume")
        resumed_from = max([int(d) for d in os.listdir(ck) if d.isdigit()], default=0)
    t0 = time.time()
    _run(cmd)
    with open(done, "w") as f:
        # train_s: this invocation's time only (a killed earlier invocation's time is lost)
        json.dump(dict(variant=variant, train_s=round(time.time() - t0, 1), command=cmd,
                       resumed_from=resumed_from), f)


def latency_dir(latency: float, seed: int) -> str:
    """``mcarl.evaluate.eval_dir_name("student", latency=latency, seed=seed)`` without importing
    jax (tests/test_ablation.py checks the two agree)."""
    return f"eval_latency_{round(float(latency) * 1000.0, 6):g}ms_seed{int(seed)}"


def parse_latencies(text: str) -> List[float]:
    """``--eval_latencies``: comma separated seconds, each >= 0 ('' = none)."""
    out = []
    for v in (x.strip() for x in text.split(",")):
        if not v:
            continue
        try:
            lat = float(v)
        except ValueError:
            lat = float("nan")
        if not lat >= 0 or lat == float("inf"):
            raise ValueError(f"--eval_latencies: {v!r} is not a number of seconds >= 0 "
                             "(e.g. --eval_latencies=0.01,0.02)")
        out.append(lat)
    return out


def evaluate(variant: str, wd: str, args) -> None:
    for s in range(args.num_seeds):
        for lat in [None] + parse_latencies(getattr(args, "eval_latencies", "")):
            out = os.path.join(wd, f"eval_seed{s}" if lat is None else latency_dir(lat, s))
            if os.path.exists(os.path.join(out, "eval.json")):
                continue
            _run([sys.executable, "-c",
                  "import sys; from mcarl import evaluate as ev; "
                  "lat = None if sys.argv[5] == 'none' else float(sys.argv[5]); "
                  "ev.evaluate(sys.argv[1], seed=int(sys.argv[2]), out_dir=sys.argv[3], "
                  "backend=sys.argv[4], latency=lat)",
                  wd, str(s), out, args.eval_backend, "none" if lat is None else repr(lat)])


def grid(variant: str, wd: str, args) -> None:
    if not args.grid_cells:
        return
    want = [c.strip() for c in args.grid_cells.split(",")]
    for s in range(args.num_seeds):
        out = os.path.join(wd, f"robustness_seed{s}")
        path = os.path.join(out, "grid.json")
        cells = want
        if os.path.exists(path):
            try:
                with open(path) as f:
                    have = list(json.load(f)["cells"])
            except (ValueError, KeyError):  # a grid cut off mid-write: made again
                have = []
            if have and all(c in have for c in want):
                continue
            # cells asked for that the grid lacks (added since): the grid again, one batch, with
            # the cells it had too (deterministic on this machine: they came out the same for
            # runs/mix05's 19 cells, docs/results_notes.md)
            cells = have + [c for c in want if c not in have]
            print(f"[ablation] {path} lacks {[c for c in want if c not in have]}: re-run")
        _run([sys.executable, os.path.join(REPO, "bench", "robustness.py"), f"--run={wd}",
              f"--train_seed={s}", f"--out={out}", f"--cells={','.join(cells)}"])


# ----------------------------------------------------------------------------------- table
def _mean_std(xs: List[float]):
    import numpy as np

    a = np.asarray(xs, float)
    return float(a.mean()), float(a.std()) if len(a) > 1 else 0.0


def collect(root: str, variants) -> Dict[str, dict]:
    """Per variant: per-seed Table 3 cells, fall rates and grid summaries found on disk."""
    out = {}
    for v in variants:
        wd = os.path.join(root, v)
        seeds = sorted(int(d[len("eval_seed"):]) for d in (os.listdir(wd) if os.path.isdir(wd)
                                                           else []) if d.startswith("eval_seed")
                       and os.path.exists(os.path.join(wd, d, "eval.json")))
        rec = dict(seeds=seeds, cells={r: [] for r in ROBOT_ORDER},
                   best={r: [] for r in ROBOT_ORDER},
                   falls={r: [] for r in ROBOT_ORDER}, grid={})
        for s in seeds:
            with open(os.path.join(wd, f"eval_seed{s}", "eval.json")) as f:
                ev = json.load(f)
            rec.setdefault("backends", []).append(ev.get("backend", "mjx"))
            table = {row["robot"]: row for row in ev["table"]}
            for r in ROBOT_ORDER:
                if r in table:
                    rec["cells"][r].append(float(table[r]["speed_mean"]))
                    if table[r].get("max_speed_mean") is not None:
                        rec["best"][r].append(float(table[r]["max_speed_mean"]))
            sweep = ev["sweep"]
            for r in ROBOT_ORDER:
                fr = [float(x["fall_rate"]) for x in sweep if x["robot"] == r
                      and any(abs(float(x["cmd_vx"]) - v_) < 1e-6 for v_ in GRID_SPEEDS)]
                if fr:
                    rec["falls"][r].append(max(fr))
            gpath = os.path.join(wd, f"robustness_seed{s}", "grid.json")
            if os.path.exists(gpath):
                with open(gpath) as f:
                    g = json.load(f)
                for cell, c in g["cells"].items():
                    for r, res in c["robots"].items():
                        walk = [cc for cc in res["commands"]
                                if any(abs(cc["command"][0] - v_) < 1e-6 for v_ in GRID_SPEEDS)]
                        ok = sum(1 for cc in walk if cc["fall_rate"] <= 0.05 and
                                 cc["speed_mean"] >= 0.85 * cc["command"][0])
                        fall = max((cc["fall_rate"] for cc in walk), default=float("nan"))
                        rec["grid"].setdefault(cell, {}).setdefault(r, []).append((ok, fall))
        tpath = os.path.join(wd, "train_done.json")
        td = json.load(open(tpath)) if os.path.exists(tpath) else {}
        rec["train_s"], rec["resumed_from"] = td.get("train_s"), td.get("resumed_from", 0)
        out[v] = rec
    return out


def table_markdown(data: Dict[str, dict], *, title: str = "") -> str:
    lines = []
    if title:
        lines += [title, ""]
    heads = ["Variant", "Inputs", "Curriculum", "seeds"] + [ROBOT_TITLES[r] for r in ROBOT_ORDER]
    used = sorted({b for rec in data.values() for b in rec.get("backends", [])}) or ["mjx"]
    where = (f"the project's {BACKEND_NAMES[used[0]]} evaluation" if len(used) == 1 else
             "the project's evaluation, in " + " and ".join(BACKEND_NAMES[b] for b in used) +
             " (mixed: compare within one backend)")
    lines += ["Table 3 cell (m/s, mean ± std over seeds of each seed's cell; paper's value "
              "in brackets). A cell is the mean forward speed at the highest command before "
              "the first one with >= 50 % falls (mcarl/evaluate.py), deterministic student "
              f"policy, {where} with full-body collisions.", "",
              "| " + " | ".join(heads) + " |", "|" + "---|" * len(heads)]
    for v, rec in data.items():
        inputs, cur, paper = PAPER_TABLE3[v]
        row = [v.upper(), inputs, cur, str(len(rec["seeds"]))]
        for i, r in enumerate(ROBOT_ORDER):
            xs = rec["cells"][r]
            pm, ps = paper[i]
            if xs:
                m, s = _mean_std(xs)
                m = m if round(m, 2) != 0 else 0.0  # no "-0.00"
                row.append(f"{m:.2f} ± {s:.2f} [{pm:g} ± {ps:g}]")
            else:
                row.append(f"pending [{pm:g} ± {ps:g}]")
        lines.append("| " + " | ".join(row) + " |")
    if any(rec.get("best", {}).get(r) for rec in data.values() for r in ROBOT_ORDER):
        # the cell is the speed at the highest command that does not fail, which is low for a
        # policy that stands safely at commands it cannot walk: the fastest it walked as well
        lines += ["", "Fastest mean forward speed over the commands before the first failing "
                  "one (m/s, mean ± std over seeds; evaluate.py's max_speed_mean):", "",
                  "| Variant | " + " | ".join(ROBOT_TITLES[r] for r in ROBOT_ORDER) + " |",
                  "|---|" + "---|" * len(ROBOT_ORDER)]
        for v, rec in data.items():
            cells = []
            for r in ROBOT_ORDER:
                xs = rec.get("best", {}).get(r, [])
                cells.append("{:.2f} ± {:.2f}".format(*_mean_std(xs)) if xs else "pending")
            lines.append(f"| {v.upper()} | " + " | ".join(cells) + " |")
    lines += ["", "Worst fall rate at 0.5 / 1.0 / 1.5 m/s per robot (mean over seeds):", "",
              "| Variant | " + " | ".join(ROBOT_TITLES[r] for r in ROBOT_ORDER) + " |",
              "|---|" + "---|" * len(ROBOT_ORDER)]
    for v, rec in data.items():
        cells = []
        for r in ROBOT_ORDER:
            xs = rec["falls"][r]
            cells.append(f"{_mean_std(xs)[0]:.0%}" if xs else "pending")
        lines.append(f"| {v.upper()} | " + " | ".join(cells) + " |")
    cells_seen = sorted({c for rec in data.values() for c in rec["grid"]})
    if cells_seen:
        lines += ["", "MuJoCo C sim-to-sim grid (bench/robustness.py): commands of 0.5 / 1.0 / "
                  "1.5 m/s walked (>= 85 % of the command, <= 5 % falls), of 3, mean over seeds; "
                  "worst fall rate in brackets.", "",
                  "| Variant | cell | " + " | ".join(ROBOT_TITLES[r] for r in ROBOT_ORDER) + " |",
                  "|---|---|" + "---|" * len(ROBOT_ORDER)]
        for v, rec in data.items():
            for cell in cells_seen:
                if cell not in rec["grid"]:
                    continue
                cs = []
                for r in ROBOT_ORDER:
                    xs = rec["grid"][cell].get(r, [])
                    if not xs:
                        cs.append("-")
                        continue
                    ok = _mean_std([x[0] for x in xs])[0]
                    fall = _mean_std([x[1] for x in xs])[0]
                    cs.append(f"{ok:.1f} ({fall:.0%})")
                lines.append(f"| {v.upper()} | {cell} | " + " | ".join(cs) + " |")
    times = [(v, rec["train_s"], rec["resumed_from"]) for v, rec in data.items()
             if rec["train_s"]]
    if times:
        lines += ["", "Training wall time (all seeds in one program): " + ", ".join(
            f"{v.upper()} {t / 60:.0f} min"
            + (f" (from iteration {r}, resumed; the earlier time is not counted)" if r else "")
            for v, t, r in times) + "."]
    return "\n".join(lines) + "\n"


def write_table(root: str, variants, args=None) -> str:
    data = collect(root, variants)
    desc = ""
    if args is not None:
        # as typed from the current directory where it is below it; args.root: the root the
        # table was made for (write_results re-makes it from an archived copy elsewhere)
        typed = getattr(args, "root", None) or root
        lats = parse_latencies(getattr(args, "eval_latencies", ""))
        rel = os.path.relpath(typed)
        shown = typed if rel.startswith("..") else rel
        desc = (f"`python launch/ablation.py --root={shown} --variants={','.join(variants)} "
                f"--scale={args.scale} --num_seeds={args.num_seeds}"
                + (f" --seed={args.seed}" if getattr(args, "seed", 0) else "")
                + (f" --total_env_steps={args.total_env_steps}" if args.total_env_steps else "")
                + (f" --grid_cells={args.grid_cells}"
                   if getattr(args, "grid_cells", DEFAULT_GRID_CELLS) != DEFAULT_GRID_CELLS
                   else "")
                + "".join(f" --override={o}" for o in args.override)
                + (" --eval_latencies=" + ",".join(f"{x:g}" for x in lats) if lats else "")
                + (f" --eval_backend={args.eval_backend}"
                   if getattr(args, "eval_backend", "mjx") != "mjx" else "") + "`")
    md = table_markdown(data, title=desc)
    with open(os.path.join(root, "table.md"), "w") as f:
        f.write(md)
    with open(os.path.join(root, "table.json"), "w") as f:
        json.dump(dict(variants=list(variants), data=data,
                       args=None if args is None else vars(args)), f, indent=1)
    return md


def main(argv: Optional[List[str]] = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--root", default="runs/ablation")
    ap.add_argument("--variants", default=",".join(("p0", "p3", "p4", "p5", "p1", "p2")),
                    help=f"comma separated, in the order to run; allowed {VARIANTS}")
    ap.add_argument("--scale", default="quickstart", choices=("quickstart", "long", "paper"))
    ap.add_argument("--num_seeds", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0, help="base seed (config.seed)")
    ap.add_argument("--total_env_steps", type=int, default=0, help="0: the scale's")
    ap.add_argument("--override", action="append", default=[],
                    help="extra config field, e.g. env.morph_preset=paper (repeatable)")
    ap.add_argument("--grid_cells", default=DEFAULT_GRID_CELLS,
                    help="bench/robustness.py cells per seed ('' = skip the grid)")
    ap.add_argument("--eval_backend", default="mjx", choices=("mjx", "mujoco"),
                    help="the evaluation's simulator, one for every variant so the table "
                         "compares like with like (MJX: the runs/ablation2 table's)")
    ap.add_argument("--eval_latencies", default="",
                    help="also evaluate every seed at these action latencies (s, comma "
                         "separated, e.g. 0.01,0.02) into <variant>/eval_latency_<ms>ms_seed<s>")
    ap.add_argument("--table_only", action="store_true")
    args = ap.parse_args(argv)
    variants = [v.strip() for v in args.variants.split(",") if v.strip()]
    bad = [v for v in variants if v not in VARIANTS]
    if bad:
        ap.error(f"--variants: unknown {bad}; allowed {VARIANTS}")
    if args.num_seeds < 1:
        ap.error(f"--num_seeds={args.num_seeds}: must be >= 1")
    try:
        parse_latencies(args.eval_latencies)
    except ValueError as err:
        ap.error(str(err))
    # the steps run in the repository root (cwd=REPO): a relative root is the caller's
    args.root = os.path.abspath(args.root)
    os.makedirs(args.root, exist_ok=True)
    # the table holds every variant of the root: those asked for now, in their order, then
    # those trained by earlier invocations (a resumed table keeps its finished rows)
    in_table = variants + [v for v in TABLE_ORDER if v not in variants
                           and os.path.isdir(os.path.join(args.root, v))]
    if not args.table_only:
        validate(variants, args)
        for v in variants:
            wd = os.path.join(args.root, v)
            train(v, wd, args)
            evaluate(v, wd, args)
            grid(v, wd, args)
            print(write_table(args.root, in_table, args), flush=True)
    print(write_table(args.root, in_table, args))
    _log(f"wrote {args.root}/table.md")


if __name__ == "__main__":
    main()
