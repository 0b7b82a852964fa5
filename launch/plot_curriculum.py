"""Draw curriculum bin weights over (vx, wz) (summed over vy) at a few points of a run.

    # run a curriculum on the synthetic landscape (mcarl.curriculum.synthetic) and plot it
    python launch/plot_curriculum.py --kind hacl --updates 100 --out runs/curriculum_hacl.png
    # plot weights saved by a training run (or by --save-npz): an .npz with
    #   weights [T, B], n_bins [3], max_low [3], max_high [3], optional steps [T]
    python launch/plot_curriculum.py --npz runs/x/curriculum.npz --out runs/x/curriculum.png

Panels: the weight map after each chosen update (each on its own colour scale), then (synthetic runs) the landscape's true
score (r_lin + r_ang) / 2 and, for HACL, its final predicted score, both averaged over vy.
"""
from __future__ import annotations

import argparse
import os

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def vx_wz_map(values: np.ndarray, n_bins, reduce: str = "sum") -> np.ndarray:
    """[B] values in bin-id order (C order over vx, vy, wz) -> [n_vx, n_wz] over vy."""
    cube = np.asarray(values).reshape(tuple(n_bins))
    return cube.sum(axis=1) if reduce == "sum" else cube.mean(axis=1)


def run_synthetic(kind: str, updates: int, envs: int, seed: int) -> dict:
    import jax
    import jax.numpy as jnp

    from mcarl.curriculum import bin_centers, default_config, hacl, make_curriculum, synthetic

    cfg = default_config(kind)
    cur = make_curriculum(cfg)
    state, w_hist = jax.jit(lambda k: synthetic.run(cur, k, updates, envs))(jax.random.key(seed))
    r_lin, r_ang = synthetic.bump_rewards(jnp.asarray(bin_centers(cfg)))
    out = dict(
        weights=np.asarray(w_hist), steps=np.arange(1, updates + 1),
        n_bins=np.asarray(cur.grid.n_bins), max_low=cur.grid.low, max_high=cur.grid.high,
        true_score=0.5 * (np.asarray(r_lin) + np.asarray(r_ang)),
        command_range=np.asarray(cur.command_range(state)))
    if kind == "hacl":
        out["pred_score"] = np.asarray(hacl.predictions(state)).mean(axis=-1)
    return out


def plot(data: dict, points, out_path: str, title: str) -> None:
    n_bins = tuple(int(n) for n in data["n_bins"])
    lo, hi = np.asarray(data["max_low"]), np.asarray(data["max_high"])
    extent = (lo[2], hi[2], lo[0], hi[0])  # x axis: wz, y axis: vx
    weights = np.asarray(data["weights"])
    steps = np.asarray(data.get("steps", np.arange(1, len(weights) + 1)))
    extra = [k for k in ("true_score", "pred_score") if k in data]
    n = len(points) + len(extra)
    fig, axes = plt.subplots(1, n, figsize=(3.1 * n, 3.6), squeeze=False)
    axes = axes[0]
    for ax, i in zip(axes, points):
        m = vx_wz_map(weights[i], n_bins)
        im = ax.imshow(m, origin="lower", extent=extent, aspect="auto", cmap="viridis",
                       vmin=0, vmax=max(m.max(), 1e-12))
        ax.set_title(f"p(vx, wz), update {int(steps[i])}\n{int((m > 0).sum())} cells open, "
                     f"max {m.max():.3f}", fontsize=9)
        ax.set_xlabel("wz [rad/s]")
        fig.colorbar(im, ax=ax, fraction=0.046)
    axes[0].set_ylabel("vx [m/s]")
    names = {"true_score": "true (r_lin + r_ang) / 2", "pred_score": "HACL predicted score"}
    for ax, key in zip(axes[len(points):], extra):
        im2 = ax.imshow(vx_wz_map(data[key], n_bins, "mean"), origin="lower", extent=extent,
                        aspect="auto", cmap="magma", vmin=0, vmax=1)
        ax.set_title(names[key] + "\n(mean over vy)", fontsize=9)
        ax.set_xlabel("wz [rad/s]")
        if key == "pred_score":
            final_open = vx_wz_map(weights[-1], n_bins) > 0
            ax.contour(final_open.astype(float), levels=[0.5], colors="cyan", linewidths=0.8,
                       extent=extent, origin="lower")
    if extra:
        fig.colorbar(im2, ax=axes[-1], fraction=0.046)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    os.makedirs(os.path.dirname(os.path.abspath(out_path)), exist_ok=True)
    fig.savefig(out_path, dpi=110)
    plt.close(fig)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--kind", default="hacl", choices=("hacl", "grid", "range", "uniform"))
    ap.add_argument("--updates", type=int, default=100)
    ap.add_argument("--envs", type=int, default=4096)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--npz", default=None, help="plot saved weights instead of running")
    ap.add_argument("--save-npz", default=None, help="also save the synthetic run's arrays")
    ap.add_argument("--points", type=int, nargs="+", default=None,
                    help="0-based update indices to draw (default: 4 spread over the run)")
    ap.add_argument("--out", default="runs/curriculum.png")
    args = ap.parse_args(argv)

    if args.npz:
        data = dict(np.load(args.npz))
        title = f"curriculum weights from {os.path.basename(args.npz)}"
    else:
        data = run_synthetic(args.kind, args.updates, args.envs, args.seed)
        rng = data["command_range"]
        title = (f"{args.kind} on the synthetic landscape, {args.envs} envs; final range "
                 f"vx [{rng[0, 0]:.1f}, {rng[0, 1]:.1f}], wz [{rng[2, 0]:.1f}, {rng[2, 1]:.1f}]")
        if args.save_npz:
            np.savez(args.save_npz, **data)
    t = len(data["weights"])
    points = args.points or sorted({0, t // 8, t // 3, t - 1})
    if any(not 0 <= p < t for p in points):
        raise ValueError(f"--points must lie in [0, {t - 1}], got {points}")
    plot(data, points, args.out, title)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
