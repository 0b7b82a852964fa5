"""Morphology distance (paper "Morphology Distance analysis", eq. normalized distance) and the
transfer-loss analysis built on it.

    D_weighted(i, j) = sqrt( sum_k w_k ( (z_k(i) - mu_k) / sigma_k - (z_k(j) - mu_k) / sigma_k )^2 )

over the k = 1..14 components of the morphology vector (``mcarl.systems.MORPH_FIELDS``: 3
lengths, 5 masses, 6 joint limits). ``mu_k`` / ``sigma_k`` are the mean and the *population*
standard deviation (ddof = 0; the paper does not say which) of component k over a reference set
of robots -- by default the four robots' true vectors (``morphology.robot_vectors``). ``w_k``
defaults to 1 (the paper gives no weights). ``mu`` cancels in the difference, so D is the
weighted Euclidean distance of the z-scored vectors. A component with sigma_k = 0 over the
reference set (all robots equal) carries no information and contributes 0.

Transfer loss (the paper's Fig. "Transfer loss and the distance correlation"): for a policy
trained on robot i and tested on robot j, ``loss = speed(i) - speed(j)`` (m/s) or the ratio
``speed(j) / speed(i)`` (``transfer_points``), plotted against D(i, j).

Speed response (``speed_response``): the least-squares slope of a robot's forward speed over
the commanded speeds it walks (fall rate <= 5 %) in an evaluation sweep: 1 = the speed follows
the command, 0 = one gait whatever the command (such a gait at ~0.5 m/s meets every 0.5 m/s
target of a grid). NumPy only, no JAX: launch/write_results.py uses it too.
"""
from __future__ import annotations

from typing import Any, Dict, List, Optional, Sequence, Tuple

import numpy as np

DEFAULT_ROBOTS = ("go1", "go2", "mini_cheetah", "a1")
RESPONSE_COMMANDS = (0.5, 1.0, 1.5)  # m/s: the evaluation targets' commands (issues 10, 11)
RESPONSE_MAX_FALL = 0.05


def speed_response(sweep: Sequence[Dict[str, Any]], robot: str,
                   commands: Sequence[float] = RESPONSE_COMMANDS,
                   max_fall: float = RESPONSE_MAX_FALL) -> Optional[float]:
    """Slope of ``speed_mean`` over ``cmd_vx`` (least squares) of ``robot``'s sweep rows at
    ``commands`` with ``fall_rate <= max_fall``; None with fewer than two such rows."""
    pts = [(float(r["cmd_vx"]), float(r["speed_mean"])) for r in sweep
           if r["robot"] == robot and float(r["cmd_vx"]) in commands
           and float(r["fall_rate"]) <= max_fall]
    if len(pts) < 2:
        return None
    x, y = np.array(pts).T
    return float(np.polyfit(x, y, 1)[0])


def response_text(v: Optional[float]) -> str:
    """A speed response as printed: '0.57', '-' for None (round first: no '-0.00')."""
    return "-" if v is None else f"{round(v, 2) + 0.0:.2f}"


def robot_matrix(robots: Sequence[str] = DEFAULT_ROBOTS) -> np.ndarray:
    """[R, 14] true morphology vectors of ``robots``."""
    from mcarl.systems import morphology

    return np.stack([morphology.robot_vectors(r)[0] for r in robots])


def zscore_params(reference: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """(mu[14], sigma[14]) over the rows of ``reference`` (population std)."""
    ref = np.asarray(reference, np.float64)
    if ref.ndim != 2 or ref.shape[0] < 2:
        raise ValueError(f"reference: need [R >= 2, K] vectors, got shape {ref.shape}")
    return ref.mean(0), ref.std(0)


def _weights(weights, k: int) -> np.ndarray:
    if weights is None:
        return np.ones(k)
    w = np.asarray(weights, np.float64)
    if w.shape == ():
        w = np.full(k, float(w))
    if w.shape != (k,):
        raise ValueError(f"weights: need {k} values (one per morphology component), got shape "
                         f"{w.shape}")
    if not np.all(np.isfinite(w)) or np.any(w < 0):
        raise ValueError("weights: must be finite and >= 0")
    return w


def distance_matrix(vectors: np.ndarray, *, weights=None, reference: Optional[np.ndarray] = None
                    ) -> np.ndarray:
    """[R, R] D_weighted between the rows of ``vectors`` ([R, K]).

    ``reference`` (default: ``vectors`` itself) gives mu / sigma.
    """
    v = np.asarray(vectors, np.float64)
    if v.ndim != 2:
        raise ValueError(f"vectors: need [R, K], got shape {v.shape}")
    mu, sigma = zscore_params(v if reference is None else reference)
    if mu.shape[0] != v.shape[1]:
        raise ValueError(f"reference has {mu.shape[0]} components, vectors {v.shape[1]}")
    w = _weights(weights, v.shape[1])
    ok = sigma > 0
    z = np.where(ok, (v - mu) / np.where(ok, sigma, 1.0), 0.0)
    d2 = (w * (z[:, None, :] - z[None, :, :]) ** 2).sum(-1)
    return np.sqrt(d2)


def robot_distances(robots: Sequence[str] = DEFAULT_ROBOTS, *, weights=None,
                    reference_robots: Optional[Sequence[str]] = None) -> np.ndarray:
    """[R, R] D_weighted between robots' true morphology vectors (mu / sigma over
    ``reference_robots``, default the four robots)."""
    ref = robot_matrix(DEFAULT_ROBOTS if reference_robots is None else reference_robots)
    return distance_matrix(robot_matrix(robots), weights=weights, reference=ref)


def distance_markdown(robots: Sequence[str], d: np.ndarray) -> str:
    from mcarl.evaluate import ROBOT_NAMES

    names = [ROBOT_NAMES.get(r, r) for r in robots]
    lines = ["| D_weighted | " + " | ".join(names) + " |",
             "|---|" + "|".join("---" for _ in names) + "|"]
    for i, n in enumerate(names):
        lines.append(f"| {n} | " + " | ".join(f"{d[i, j]:.2f}" for j in range(len(names))) + " |")
    return "\n".join(lines) + "\n"


# --------------------------------------------------------------------------------------------
# Transfer loss vs distance


def transfer_points(tables: Sequence[Sequence[Dict[str, Any]]], *, weights=None
                    ) -> List[Dict[str, Any]]:
    """Per (train robot i, test robot j != i) of every run's table rows (``mcarl.evaluate``):
    distance D(i, j), speeds, loss = speed(i) - speed(j) and ratio speed(j) / speed(i)."""
    pts = []
    for t in tables:
        by = {r["robot"]: r for r in t}
        if not t:
            continue
        train = t[0]["train_robot"]
        if train not in by:
            continue
        robots = list(by)
        idx = {r: k for k, r in enumerate(robots)}
        ref_robots = sorted(set(DEFAULT_ROBOTS) | set(robots))
        d = robot_distances(robots, weights=weights, reference_robots=ref_robots)
        s_train = float(by[train]["speed_mean"])
        for r in robots:
            if r == train:
                continue
            s = float(by[r]["speed_mean"])
            pts.append(dict(variant=t[0].get("variant", ""), train_robot=train, robot=r,
                            distance=float(d[idx[train], idx[r]]), speed_train=s_train,
                            speed=s, loss=s_train - s,
                            ratio=(s / s_train) if s_train > 0 else float("nan")))
    return pts


def plot_transfer(points: Sequence[Dict[str, Any]], path: str, *, metric: str = "loss") -> str:
    """Scatter of transfer ``metric`` ("loss" or "ratio") vs morphology distance (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from mcarl.evaluate import ROBOT_NAMES

    if metric not in ("loss", "ratio"):
        raise ValueError(f"metric: {metric!r}; allowed ('loss', 'ratio')")
    fig, ax = plt.subplots(figsize=(5.5, 4))
    groups = sorted({(p["variant"], p["train_robot"]) for p in points})
    for g in groups:
        ps = sorted([p for p in points if (p["variant"], p["train_robot"]) == g],
                    key=lambda p: p["distance"])
        x = [p["distance"] for p in ps]
        y = [p[metric] for p in ps]
        ax.plot(x, y, "o-", label=f"{g[0].upper()} trained on {ROBOT_NAMES.get(g[1], g[1])}")
        for p in ps:
            ax.annotate(ROBOT_NAMES.get(p["robot"], p["robot"]), (p["distance"], p[metric]),
                        textcoords="offset points", xytext=(4, 4), fontsize=8)
    ax.set_xlabel("morphology distance D_weighted(train, test)")
    ax.set_ylabel("transfer loss: v(train) - v(test) (m/s)" if metric == "loss"
                  else "transfer ratio: v(test) / v(train)")
    ax.grid(alpha=0.3)
    if groups:
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def plot_heatmap(matrix: np.ndarray, rows: Sequence[str], cols: Sequence[str], path: str, *,
                 title: str = "", cbar: str = "", fmt: str = "{:.2f}") -> str:
    """Annotated heatmap (train robot x test robot speeds, or the distance matrix) as PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from mcarl.evaluate import ROBOT_NAMES

    m = np.asarray(matrix, np.float64)
    fig, ax = plt.subplots(figsize=(1.3 * len(cols) + 2, 1.0 * len(rows) + 1.6))
    im = ax.imshow(m, cmap="viridis")
    ax.set_xticks(range(len(cols)), [ROBOT_NAMES.get(c, c) for c in cols])
    ax.set_yticks(range(len(rows)), [ROBOT_NAMES.get(r, r) for r in rows])
    lo, hi = np.nanmin(m), np.nanmax(m)
    for i in range(m.shape[0]):
        for j in range(m.shape[1]):
            if np.isfinite(m[i, j]):
                light = hi > lo and (m[i, j] - lo) / (hi - lo) < 0.5
                ax.text(j, i, fmt.format(m[i, j]), ha="center", va="center", fontsize=9,
                        color="white" if light else "black")
    fig.colorbar(im, ax=ax, label=cbar)
    ax.set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
