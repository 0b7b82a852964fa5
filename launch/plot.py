"""Plots of a run: training curves and (if evaluated) the transfer sweep, as PNG.

    python launch/plot.py --run=runs/p3_quickstart            # -> runs/p3_quickstart/plots/
    python launch/plot.py --run=runs/a --out=/tmp/plots

Writes
* ``training.png``: from ``metrics.csv`` against env steps -- episode return, tracking rewards
  r_lin / r_ang (episode means of exp(-err^2 / sigma), in [0, 1]), episode length, forward speed
  with the curriculum's vx frontier, learning rate, KL, adaptation loss (student MSE), env
  steps per second, value loss; one thin line per seed and their mean (thick) when there are
  several seeds;
* ``eval_sweep.png`` (if ``<run>/eval/sweep.csv`` exists, see launch/evaluate.py): achieved vs
  commanded forward speed per robot (mean +- std over envs), the fall rate and, where the sweep
  has them, the lateral drift vy and the heading change;
* ``morph_distance.png``: the D_weighted matrix of the four robots (mcarl/analysis.py).
"""
import csv
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from absl import app, flags  # noqa: E402

_RUN = flags.DEFINE_string("run", None, "run directory (holds metrics.csv)")
_OUT = flags.DEFINE_string("out", None, "output directory (default <run>/plots)")

# (title, [(column, label)], y label); panels whose columns are all missing are skipped
PANELS = [
    ("episode return", [("episode_return", "return")], ""),
    ("tracking rewards", [("r_lin", "r_lin"), ("r_ang", "r_ang")], "episode mean, [0, 1]"),
    ("episode length", [("episode_length", "length")], "steps"),
    ("forward speed", [("env/forward_speed", "vx (m/s)"), ("curriculum/vx_max", "cmd vx max")],
     "m/s"),
    ("learning rate", [("learning_rate", "lr")], ""),
    ("KL(old || new)", [("kl", "kl")], ""),
    ("adaptation loss", [("adaptation_loss", "MSE(l_t, e_t)"),
                         ("teacher_latent_var", "var(e_t)")], ""),
    ("throughput", [("env_steps_per_s", "env steps / s")], ""),
    ("value loss", [("value_loss", "value loss")], ""),
]
LOG_Y = {"learning rate", "KL(old || new)", "adaptation loss", "value loss"}


def read_metrics(path):
    """{column: float array} and the seed array of a metrics.csv."""
    with open(path) as f:
        rows = list(csv.DictReader(f))
    if not rows:
        raise ValueError(f"{path}: no rows")
    cols = {}
    for k in rows[0]:
        try:
            cols[k] = np.array([float(r[k]) if r[k] != "" else np.nan for r in rows])
        except ValueError:
            continue
    return cols


def plot_training(metrics_csv, path):
    m = read_metrics(metrics_csv)
    seeds = np.unique(m["seed"]).astype(int)
    panels = [p for p in PANELS if any(c in m for c, _ in p[1])]
    ncol = 3
    nrow = int(np.ceil(len(panels) / ncol))
    fig, axes = plt.subplots(nrow, ncol, figsize=(4.2 * ncol, 3.0 * nrow), squeeze=False)
    x_all = m["env_steps"]
    for ax, (title, cols, ylabel) in zip(axes.flat, panels):
        for ci, (col, label) in enumerate(cols):
            if col not in m:
                continue
            color = f"C{ci}"
            ys = []
            for s in seeds:
                sel = m["seed"] == s
                x, y = x_all[sel], m[col][sel]
                ys.append(y)
                if len(seeds) > 1:
                    ax.plot(x, y, color=color, alpha=0.3, lw=0.8)
            n = min(len(y) for y in ys)
            mean = np.nanmean(np.stack([y[:n] for y in ys]), 0)
            x0 = x_all[m["seed"] == seeds[0]][:n]
            ax.plot(x0, mean, color=color, lw=2.0 if len(seeds) > 1 else 1.5,
                    label=label + (" (mean)" if len(seeds) > 1 else ""), marker="." if n < 20
                    else None)
        if title in LOG_Y:
            vals = np.concatenate([m[c][np.isfinite(m[c])] for c, _ in cols if c in m])
            if len(vals) and np.all(vals > 0):
                ax.set_yscale("log")
        ax.set_title(title)
        ax.set_xlabel("env steps")
        if ylabel:
            ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    for ax in list(axes.flat)[len(panels):]:
        ax.axis("off")
    fig.suptitle(f"{os.path.basename(os.path.dirname(os.path.abspath(metrics_csv)))}: "
                 f"{len(seeds)} seed(s), {int(np.nanmax(x_all)):,} env steps", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_sweep(sweep_csv, path):
    from mcarl import evaluate as ev

    rows = ev.read_csv(sweep_csv)
    robots = list(dict.fromkeys(r["robot"] for r in rows))
    # lateral drift and heading change: sweep.csv files written before these columns lack them
    drift = all(r.get("vy_mean") is not None for r in rows)
    nrow = 2 if drift else 1
    fig, axes = plt.subplots(nrow, 2, figsize=(10, 4 * nrow), squeeze=False)
    axes = axes.ravel()
    a1, a2 = axes[0], axes[1]
    fig.suptitle("transfer sweep: per env after the settle time, mean ± std over envs",
                 fontsize=10)
    vmax = max(r["cmd_vx"] for r in rows)
    a1.plot([0, vmax], [0, vmax], "k--", lw=0.8, label="perfect tracking")
    for i, rb in enumerate(robots):
        rs = sorted([r for r in rows if r["robot"] == rb], key=lambda r: r["cmd_vx"])
        v = [r["cmd_vx"] for r in rs]
        name = ev.ROBOT_NAMES.get(rb, rb)
        a1.errorbar(v, [r["speed_mean"] for r in rs], yerr=[r["speed_std"] for r in rs],
                    marker="o", capsize=3, color=f"C{i}", label=name)
        a2.plot(v, [r["fall_rate"] for r in rs], marker="o", color=f"C{i}", label=name)
        if drift:
            axes[2].errorbar(v, [r["vy_mean"] for r in rs], yerr=[r["vy_std"] for r in rs],
                             marker="o", capsize=3, color=f"C{i}", label=name)
            axes[3].errorbar(v, [r["heading_change_deg"] for r in rs],
                             yerr=[r["heading_change_std_deg"] or 0.0 for r in rs],
                             marker="o", capsize=3, color=f"C{i}", label=name)
    a1.set_ylabel("achieved speed (m/s), mean ± std")
    a2.axhline(0.5, color="k", ls=":", lw=0.8)
    a2.set_ylim(-0.05, 1.05)
    a2.set_ylabel("fall rate")
    if drift:
        axes[2].axhline(0.0, color="k", ls="--", lw=0.8)
        axes[2].set_ylabel("lateral drift vy (m/s, body frame, + left)")
        axes[3].axhline(0.0, color="k", ls="--", lw=0.8)
        axes[3].set_ylabel("heading change (deg, + left)")
    for ax in axes:
        ax.set_xlabel("commanded forward speed (m/s)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_distance(path, weights=None):
    from mcarl import analysis

    robots = analysis.DEFAULT_ROBOTS
    d = analysis.robot_distances(robots, weights=weights)
    return analysis.plot_heatmap(d, robots, robots, path, title="morphology distance D_weighted",
                                 cbar="D_weighted")


def make_plots(run, out=None):
    out = out or os.path.join(run, "plots")
    os.makedirs(out, exist_ok=True)
    made = []
    metrics = os.path.join(run, "metrics.csv")
    if os.path.isfile(metrics):
        made.append(plot_training(metrics, os.path.join(out, "training.png")))
    sweep = os.path.join(run, "eval", "sweep.csv")
    if not os.path.isfile(sweep):  # a num_seeds > 1 run: seed 0's evaluation
        sweep = os.path.join(run, "eval_seed0", "sweep.csv")
    if os.path.isfile(sweep):
        made.append(plot_sweep(sweep, os.path.join(out, "eval_sweep.png")))
    made.append(plot_distance(os.path.join(out, "morph_distance.png")))
    return made


def main(argv):
    del argv
    if not _RUN.value:
        raise app.UsageError("--run is required")
    for p in make_plots(_RUN.value, _OUT.value):
        print(p)


if __name__ == "__main__":
    app.run(main)
