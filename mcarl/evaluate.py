"""Zero-shot transfer evaluation: the paper's Table 3 ("PPO Variants") for a trained run.

    from mcarl import evaluate
    res = evaluate.evaluate("runs/p3_quickstart")          # writes runs/p3_quickstart/eval/
    print(res.markdown)

Protocol
--------
The run's deterministic student policy (``mcarl.load_policy``) drives each robot of
``config.eval.robots`` (default Go1, Go2, Mini Cheetah, A1) in fixed-robot mode: the robot's own
MJCF and its true morphology / control vector as the policy's ``morph`` / ``ctrl`` input. For
every forward speed ``v`` of ``config.eval.speeds`` (a sweep up to the maximum), ``num_envs``
envs get the command (v, 0, 0) for ``seconds``; all speeds of one robot run in one jitted
rollout. Env-factor randomisation and observation noise are off (nominal friction, payload,
motor strength, ...) unless ``noisy=True``; the initial joint-angle noise of the config stays,
so the envs differ.

Per env (``dt`` = policy step, ``t0 = round(settle_seconds / dt)``), with the env's *valid*
steps = steps ``t >= t0`` before its first episode end:

* forward speed ``v_env`` = mean over its valid steps of the base's forward velocity in the body
  frame (``Trajectory.base_lin_vel[..., 0]``, m/s); an env that fell before ``t0`` has no valid
  step and counts as 0 m/s;
* tracking error ``e_env`` = mean over its valid steps of ``|v_x - v|`` (``v`` when none);
* fell = the env terminated (trunk/thigh contact, tilt or low base) at any time in the
  ``seconds`` (time-outs cannot happen: the episode is made longer than the evaluation).

Per (robot, speed): mean +- std over envs of ``v_env`` (population std), mean ``e_env``, fall
rate = fraction of envs that fell.

"Mean forward speed" of Table 3 (the paper does not define it): the mean +- std forward speed
at the **highest commanded speed whose fall rate is below ``max_fall_rate`` (50 %)**; a robot
with no such speed gets 0.0 +- 0.0 (the paper's A1 / Mini Cheetah zeros). The full sweep is
written too (``sweep.csv``).

Files (in ``<run>/eval/`` unless ``out_dir``): ``sweep.csv`` (one row per robot and speed),
``table.csv`` (one row per robot: the Table 3 entry), ``table.md`` (Table 3 markdown),
``eval.json`` (settings, definition, every number).
"""
from __future__ import annotations

import csv
import dataclasses
import json
import os
from typing import Any, Dict, List, Optional, Sequence

import jax
import numpy as np

ROBOT_NAMES = {"go1": "Go1", "go2": "Go2", "a1": "A1", "mini_cheetah": "Mini Cheetah"}
INPUT_NAMES = {"state": "state", "state+id": "state + ID (1 vec)", "state+morph": "state + morph",
               "state+morph+ctrl": "state + morph + ctrl", "state+ctrl": "state + ctrl"}
CURRICULUM_NAMES = {"hacl": "HACL", "grid": "Non-History", "range": "Non-History (range)",
                    "uniform": "Uniform"}
DEFINITION = ("mean forward speed = mean +- std over envs of each env's mean body-frame forward "
              "velocity after settle_seconds and before its first fall, at the highest commanded "
              "speed whose fall rate is below max_fall_rate (0 +- 0 if none)")
SWEEP_FIELDS = ("robot", "cmd_vx", "speed_mean", "speed_std", "tracking_error", "fall_rate",
                "num_envs")
TABLE_FIELDS = ("variant", "inputs", "curriculum", "train_robot", "robot", "speed_mean",
                "speed_std", "at_cmd_vx", "fall_rate", "max_speed_mean")


@dataclasses.dataclass(frozen=True)
class Settings:
    robots: tuple
    speeds: tuple
    num_envs: int
    seconds: float
    settle_seconds: float
    noisy: bool = False
    max_fall_rate: float = 0.5

    def validate(self) -> "Settings":
        from mcarl.envs.config import ROBOTS

        if not self.robots:
            raise ValueError("eval.robots: need at least one robot")
        for r in self.robots:
            if r not in ROBOTS:
                raise ValueError(f"eval.robots: unknown robot {r!r}; allowed {ROBOTS}")
        if not self.speeds or not all(np.isfinite(v) for v in self.speeds):
            raise ValueError(f"eval.speeds: need finite speeds, got {self.speeds!r}")
        if isinstance(self.num_envs, bool) or not isinstance(self.num_envs, int) or \
                self.num_envs < 1:
            raise ValueError(f"eval.num_envs: must be an int >= 1, got {self.num_envs!r}")
        if not self.seconds > 0:
            raise ValueError(f"eval.seconds: must be > 0, got {self.seconds!r}")
        if not 0 <= self.settle_seconds < self.seconds:
            raise ValueError(f"eval.settle_seconds: must be in [0, seconds={self.seconds}), got "
                             f"{self.settle_seconds!r}")
        if not 0 < self.max_fall_rate <= 1:
            raise ValueError(f"max_fall_rate: must be in (0, 1], got {self.max_fall_rate!r}")
        return self


def settings_from_config(config, **overrides) -> Settings:
    """Settings from ``config.eval`` with keyword overrides (None = keep)."""
    e = config.eval
    kw = dict(robots=tuple(e.robots), speeds=tuple(float(v) for v in e.speeds),
              num_envs=int(e.num_envs), seconds=float(e.seconds),
              settle_seconds=float(e.settle_seconds))
    if "max_fall_rate" in e:  # configs older than this field lack it
        kw["max_fall_rate"] = float(e.max_fall_rate)
    for k, v in overrides.items():
        if v is not None:
            kw[k] = tuple(v) if k in ("robots", "speeds") else v
    if "speeds" in kw:
        kw["speeds"] = tuple(float(v) for v in kw["speeds"])
    return Settings(**kw).validate()


# --------------------------------------------------------------------------------------------
# Statistics (NumPy; the rollout's arrays in, per-env numbers out)


def per_env_stats(vx, dones, terminated, cmd_vx, dt: float, settle_seconds: float):
    """Per-env forward speed, tracking error and fall flag (see the module docstring).

    vx, dones, terminated: [T, N]; cmd_vx: [N]. Returns (speed[N], error[N], fell[N] bool,
    valid_steps[N]).
    """
    vx = np.asarray(vx, np.float64)
    dones = np.asarray(dones) > 0
    terminated = np.asarray(terminated) > 0
    cmd_vx = np.asarray(cmd_vx, np.float64)
    T = vx.shape[0]
    t0 = int(round(settle_seconds / dt))
    before_end = np.cumsum(dones, axis=0) == 0  # state of step t is still the first episode
    valid = before_end & (np.arange(T)[:, None] >= t0)
    n = valid.sum(0)
    safe = np.maximum(n, 1)
    speed = np.where(n > 0, (vx * valid).sum(0) / safe, 0.0)
    err = np.where(n > 0, (np.abs(vx - cmd_vx[None]) * valid).sum(0) / safe, np.abs(cmd_vx))
    fell = terminated.any(0)
    return speed, err, fell, n


def sweep_rows(robot: str, speeds: Sequence[float], speed, err, fell) -> List[Dict[str, Any]]:
    """One row per commanded speed from per-env arrays laid out speed-major ([S * n])."""
    S = len(speeds)
    n = len(speed) // S
    rows = []
    for i, v in enumerate(speeds):
        sl = slice(i * n, (i + 1) * n)
        rows.append(dict(robot=robot, cmd_vx=float(v), speed_mean=float(np.mean(speed[sl])),
                         speed_std=float(np.std(speed[sl])),
                         tracking_error=float(np.mean(err[sl])),
                         fall_rate=float(np.mean(fell[sl])), num_envs=n))
    return rows


def headline(rows: Sequence[Dict[str, Any]], max_fall_rate: float = 0.5) -> Dict[str, Any]:
    """The Table 3 entry of one robot's sweep rows (see the module docstring)."""
    ok = [r for r in rows if r["fall_rate"] < max_fall_rate]
    max_speed = max((r["speed_mean"] for r in ok), default=0.0)
    if not ok:
        return dict(speed_mean=0.0, speed_std=0.0, at_cmd_vx=None,
                    fall_rate=float(min(r["fall_rate"] for r in rows)), max_speed_mean=0.0)
    best = max(ok, key=lambda r: r["cmd_vx"])
    return dict(speed_mean=best["speed_mean"], speed_std=best["speed_std"],
                at_cmd_vx=best["cmd_vx"], fall_rate=best["fall_rate"],
                max_speed_mean=float(max_speed))


# --------------------------------------------------------------------------------------------
# Running


@dataclasses.dataclass
class EvalResult:
    sweep: List[Dict[str, Any]]  # SWEEP_FIELDS rows
    table: List[Dict[str, Any]]  # TABLE_FIELDS rows, one per robot
    settings: Settings
    markdown: str = ""
    out_dir: Optional[str] = None
    meta: Dict[str, Any] = dataclasses.field(default_factory=dict)

    def speed(self, robot: str) -> float:
        return next(r["speed_mean"] for r in self.table if r["robot"] == robot)


def evaluate_policy(policy, settings: Settings, *, key=None, env_config=None
                    ) -> List[Dict[str, Any]]:
    """Sweep rows of ``policy`` (a ``Policy`` or None = zero actions) on every robot."""
    from mcarl import api

    settings.validate()
    key = jax.random.PRNGKey(0) if key is None else key
    S, n = len(settings.speeds), settings.num_envs
    cmd = np.zeros((S * n, 3), np.float32)
    cmd[:, 0] = np.repeat(np.asarray(settings.speeds, np.float32), n)
    base_env = env_config if env_config is not None else (
        policy.config.env if policy is not None else None)
    rows: List[Dict[str, Any]] = []
    for robot in settings.robots:
        dt = 0.02 if base_env is None else float(base_env.sim_dt * base_env.decimation)
        steps = max(1, int(round(settings.seconds / dt)))
        env_cfg = api.env_config_for(robot, base_env, noisy=settings.noisy,
                                     episode_seconds=settings.seconds + 2 * dt)
        traj = api.rollout(policy, robot, commands=cmd, num_envs=S * n, steps=steps, key=key,
                           env_config=env_cfg, noisy=settings.noisy, obs_keys=())
        vx, dones, term = jax.device_get(
            (traj.base_lin_vel[..., 0], traj.dones, traj.terminated))
        speed, err, fell, _ = per_env_stats(vx, dones, term, cmd[:, 0], traj.dt,
                                            settings.settle_seconds)
        rows += sweep_rows(robot, settings.speeds, speed, err, fell)
    return rows


def table_rows(sweep, settings: Settings, *, variant="", inputs="", curriculum="",
               train_robot="") -> List[Dict[str, Any]]:
    out = []
    for robot in settings.robots:
        h = headline([r for r in sweep if r["robot"] == robot], settings.max_fall_rate)
        out.append(dict(variant=variant, inputs=inputs, curriculum=curriculum,
                        train_robot=train_robot, robot=robot, **h))
    return out


def table3_markdown(tables: Sequence[Sequence[Dict[str, Any]]], robots: Sequence[str]) -> str:
    """Table 3 markdown: one line per run (its table rows), columns per robot "mean +- std".

    With one training robot for all runs its column is labelled "(Train)"; otherwise a
    "Train robot" column is added.
    """
    trains = {t[0]["train_robot"] for t in tables if t}
    same = len(trains) == 1
    heads = ["Variant", "Inputs", "Curriculum"] + ([] if same else ["Train robot"])
    for r in robots:
        name = ROBOT_NAMES.get(r, r)
        heads.append(f"{name} (Train)" if same and r in trains else name)
    lines = ["| " + " | ".join(heads) + " |", "|" + "|".join("---" for _ in heads) + "|"]
    for t in tables:
        by = {row["robot"]: row for row in t}
        first = t[0]
        cells = [first["variant"].upper(), first["inputs"], first["curriculum"]]
        if not same:
            cells.append(ROBOT_NAMES.get(first["train_robot"], first["train_robot"]))
        for r in robots:
            row = by.get(r)
            cells.append("-" if row is None else
                         f"{row['speed_mean']:.2f} ± {row['speed_std']:.2f}")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _write_csv(path, rows, fields):
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fields, extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow({k: ("" if r.get(k) is None else r.get(k)) for k in fields})


def read_csv(path) -> List[Dict[str, Any]]:
    """Rows of a sweep.csv / table.csv with numbers as floats (empty cells -> None)."""
    out = []
    with open(path) as f:
        for r in csv.DictReader(f):
            row = {}
            for k, v in r.items():
                if v == "":
                    row[k] = None
                    continue
                try:
                    row[k] = float(v)
                except ValueError:
                    row[k] = v
            out.append(row)
    return out


# output dir of an evaluation inside its run dir, per policy path
EVAL_DIRS = {"student": "eval", "teacher": "eval_teacher"}


def evaluate(run: str, *, seed: int = 0, step: Optional[int] = None,
             out_dir: Optional[str] = None, key=None, write: bool = True,
             policy_path: str = "student", **overrides) -> EvalResult:
    """Evaluate a run dir (or checkpoint step dir) and write its eval files.

    ``overrides``: robots, speeds, num_envs, seconds, settle_seconds, noisy, max_fall_rate
    (None = the run's ``config.eval`` value). ``policy_path="teacher"``: the training-time
    actor on privileged env factors (a simulation-only diagnostic; written to
    ``<run>/eval_teacher`` by default).
    """
    from mcarl import api

    policy = api.load_policy(run, seed=seed, step=step, policy_path=policy_path)
    config = policy.config
    settings = settings_from_config(config, **overrides)
    sweep = evaluate_policy(policy, settings, key=key)
    table = table_rows(sweep, settings, variant=str(config.variant),
                       inputs=INPUT_NAMES.get(config.network.input_set,
                                              config.network.input_set),
                       curriculum=CURRICULUM_NAMES.get(config.curriculum.kind,
                                                       config.curriculum.kind),
                       train_robot=str(config.env.robot))
    md = table3_markdown([table], settings.robots)
    run_dir, _, _ = api.resolve_checkpoint(run)
    meta = dict(run=os.path.abspath(run), checkpoint_step=policy.step, seed=seed,
                policy_path=policy_path,
                variant=config.variant, train_robot=config.env.robot,
                settings=dataclasses.asdict(settings), definition=DEFINITION)
    res = EvalResult(sweep=sweep, table=table, settings=settings, markdown=md, meta=meta)
    if write:
        if out_dir is None:
            base = run_dir if run_dir is not None else os.path.abspath(run)
            out_dir = os.path.join(base, EVAL_DIRS[policy_path])
        os.makedirs(out_dir, exist_ok=True)
        _write_csv(os.path.join(out_dir, "sweep.csv"), sweep, SWEEP_FIELDS)
        _write_csv(os.path.join(out_dir, "table.csv"), table, TABLE_FIELDS)
        with open(os.path.join(out_dir, "table.md"), "w") as f:
            f.write(md + f"\n{DEFINITION}.\n")
        with open(os.path.join(out_dir, "eval.json"), "w") as f:
            json.dump(dict(meta, sweep=sweep, table=table), f, indent=1)
        res.out_dir = out_dir
    return res
