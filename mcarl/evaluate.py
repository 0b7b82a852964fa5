"""Zero-shot transfer evaluation: the paper's Table 3 ("PPO Variants") for a trained run.

    from mcarl import evaluate
    res = evaluate.evaluate("runs/p3_quickstart")          # writes runs/p3_quickstart/eval/
    print(res.markdown)

Protocol
--------
The run's deterministic student policy (``mcarl.load_policy``) drives each robot of
``config.eval.robots`` (default Go1, Go2, Mini Cheetah, A1) in fixed-robot mode: the robot's own
MJCF and its true morphology / control vector as the policy's ``morph`` / ``ctrl`` input. The
evaluation env has full-body collisions (``collisions="all"``: trunk, hips, thighs and calves
collide with the floor, not only the feet) whatever the training config had (``collisions=``
argument; recorded in ``eval.json``). For every forward speed ``v`` of ``config.eval.speeds``
(default 0.0 -- standing, the drift check at zero command -- then 0.5 to 4.0 m/s in 0.5 m/s
steps; 6.0 at the paper scale), ``num_envs`` envs get the command (v, 0, 0) for ``seconds``; all
robots run through ONE compiled rollout (``api.rollout_robots``: a single-robot program with the
robot's model numbers as arguments, called per robot; every robot's envs get the same key and
commands). The speeds go ``speeds_per_call`` at a time (config ``eval.speeds_per_call``, default
3; 0 = all in one call) through that one program, in the order given, and the sweep **stops
after the first call in which every robot has reached a failing command** (fall rate >=
``max_fall_rate`` at some v > 0): commands above every robot's limit are not simulated, so
the sweep ends at 4 m/s or soon after the first command with >= 50 % falls, whichever comes
first (``sweep.csv`` then has no rows for the speeds left out). Every env resets from the key
it has in the one-call sweep (``split(key, S * n)``, sliced per call), so the rows a chunked
sweep computes are the one-call sweep's rows. Env-factor randomisation and observation noise
are off (nominal friction, payload, motor strength, ...) unless ``noisy=True``; the initial
joint-angle noise of the config stays, so the envs differ.

Action latency (config ``eval.latency``; ``launch/evaluate.py --latency``): None (default)
leaves the env's own latency factor -- its nominal value (0 clipped into the factor's range:
0 ms for the training range 0-20 ms) without ``noisy``, the training range with it; a whole
number of physics steps (a multiple of ``sim_dt``, 0 up to one policy step) runs every env of
the sweep that late, by the env's rule (the previous PD target held for ``latency / sim_dt``
physics steps of each policy step, ``envs.factors.latency_substeps``): in MJX the factor's
range is pinned to ``(latency, latency)``, in MuJoCo C it is ``sim2sim.evaluate(latency=...)``,
the same rule (tests/test_sim2sim.py compares the two at 10 ms). The default 0 ms is the
training range's edge; a robot's own loop delay (a few ms to ~20 ms) is read with this. The
student path only: pinning the range would move the teacher's normalised privileged latency.
The output goes to ``<run>/eval_latency_<ms>ms`` (``eval_dir_name``).

Backends (config ``eval.backend``; ``launch/evaluate.py --backend``)
-------------------------------------------------------------------
* ``mjx`` (the paper and test scales): the rollouts above, in the training env (MJX, float32):
  one compiled program for every robot -- the fast path on an accelerator, and the only one
  with ``noisy=True``. On 2 CPU cores the program compiles in ~30-40 s and simulates ~5k env
  steps/s.
* ``mujoco`` (the CPU scales, quickstart and long): the same sweep in MuJoCo C
  (``mcarl.sim2sim.evaluate``: float64, the model's own solver, the PD law at every physics
  step) on the same MJCF the MJX env builds (``mujoco_models``: the robot's project model,
  ``collisions``, the env's frictionloss flag and ``sim_dt``), the deterministic student
  jitted once and applied to the whole batch of robots x speeds x envs per policy step. No
  physics compile and ~5x MJX's CPU throughput (``bench/eval_time.py``). Env ``j`` of every
  (robot, speed) starts from the default pose plus the ``init.joint_noise`` draw ``j`` of
  ``seed`` (sim2sim's initial state), and a fall is the base below the env's
  ``termination.min_base_height`` above the floor, tilted beyond its ``max_tilt``, a geom of
  its ``termination.contact_bodies`` (trunk, hips) below the floor (the env's geometric test,
  ``sim2sim.evaluate(contact_bodies=...)``) or a non-finite action. Measured on runs/qs14 (36
  robot x speed rows): at the 17 where no env fell in either backend, speeds within 0.024 m/s
  of the MJX backend's; Table 3 cells within 0.022 m/s and the same first failing command per
  robot; where episodes fall the speeds differ by up to 0.28 m/s and fall rates by 1 env in
  16 (a fall comes at another time). The contact test moved the falling rows closer (A1 at
  2.5 m/s: 0.284 -> 0.456 m/s against MJX's 0.442; Go1 at 3-4 m/s: 0.004-0.009 -> 0.000, as
  MJX) and left the rows without falls unchanged. Wall time 20.3 s against 150.6 s in MJX on
  2 cores (bench/eval_time.py; 17.6 s before the contact test).

Per env (``dt`` = policy step, ``t0 = round(settle_seconds / dt)``), with the env's *valid*
steps = steps ``t >= t0`` before its first episode end (a contiguous window ``t0 .. t1``):

* forward speed ``v_env`` = mean over its valid steps of the base's forward velocity in the body
  frame (``Trajectory.base_lin_vel[..., 0]``, m/s);
* tracking error ``e_env`` = mean over its valid steps of ``|v_x - v|``;
* lateral drift ``vy_env`` = mean over its valid steps of the body-frame lateral velocity
  (``base_lin_vel[..., 1]``, m/s, + = left);
* yaw-rate error ``ew_env`` = mean over its valid steps of ``|w_z - cmd_wz|`` (body-frame yaw
  rate ``base_ang_vel[..., 2]``, rad/s; ``cmd_wz`` = 0 in this sweep);
* heading change ``dpsi_env`` = world-frame yaw of the base (from the quaternion ``qpos[3:7]``,
  ``psi = atan2(2 (w z + x y), 1 - 2 (y^2 + z^2))``, unwrapped over time) at ``t1`` minus at
  ``t0``, in degrees (+ = turned left);
* an env that fell before ``t0`` has no valid step and counts as standing still: 0 m/s, 0 m/s
  drift, 0 deg, errors ``|v|`` and ``|cmd_wz|``;
* fell = the env terminated (a ``termination.contact_bodies`` floor contact, tilt or low base)
  at any time in the ``seconds`` (time-outs cannot happen: the episode is made longer than the
  evaluation);
* smoothness over its valid steps (``sim2sim.smoothness``, both backends, None where they span
  less than ``sim2sim.SMOOTH_MIN_S``): the PD-target rate (RMS change of the 12 joint targets
  per policy step, rad; MJX: the targets of the env's applied actions, ``smooth_targets``) and
  the vibration (share of the joint-velocity power above ``sim2sim.VIBRATION_HZ``);
* torque saturation over the same window (MuJoCo C backend only, ``sim2sim.torque_saturation``):
  the share of the valid time its most saturated motor sat at a bound of its torque limit,
  counted per physics step, and that motor's joint.

Per (robot, speed) (``sweep.csv``): mean +- std over envs of ``v_env`` and ``vy_env``
(population std), mean ``e_env``, mean ``ew_env``, mean +- std ``dpsi_env``, fall rate =
fraction of envs that fell, mean PD-target rate, vibration and torque saturation over the envs
that have them, and the saturated joint of the env with the largest saturation (None where no
motor reached its limit, and in MJX).

"Mean forward speed" of Table 3 (the paper does not define it; ``DEFINITION``): the policy's
limit. Going through the commanded speeds ``v > 0`` in increasing order (the 0.0 standing command
never counts), the cell is the mean +- std forward speed at the **highest command before the first
command whose fall rate is >= ``max_fall_rate``** (50 %); commands above that first failing one do
not count even if fewer envs fell there. A robot whose lowest command already fails gets
0.0 +- 0.0 (the paper's A1 / Mini Cheetah zeros).

Files (in ``<run>/eval/`` unless ``out_dir``; ``eval_dir_name`` gives the other defaults, e.g.
``eval_mjx`` for the backend that is not the run's ``config.eval.backend``): ``sweep.csv`` (one
row per robot and speed), ``table.csv`` (one row per robot: the Table 3 entry), ``table.md``
(the Table 3 markdown, its definition, then the sweep table: vx, vy, yaw-rate error, heading
change and fall rate per robot and command), ``eval.json`` (settings, definition, every
number; written last, each file atomically). A default dir holding an evaluation made with
other settings is not replaced unless asked (``evaluate(overwrite=True)``).
"""
from __future__ import annotations

import copy
import csv
import dataclasses
import io
import json
import os
from typing import Any, Dict, List, Optional, Sequence, Tuple

import jax
import numpy as np

from mcarl.analysis import (RESPONSE_COMMANDS, RESPONSE_MAX_FALL, response_text,
                            speed_response)
from mcarl.envs.config import COLLISIONS  # one list: the env config's

ROBOT_NAMES = {"go1": "Go1", "go2": "Go2", "a1": "A1", "mini_cheetah": "Mini Cheetah"}
INPUT_NAMES = {"state": "state", "state+id": "state + ID (1 vec)", "state+morph": "state + morph",
               "state+morph+ctrl": "state + morph + ctrl", "state+ctrl": "state + ctrl"}
CURRICULUM_NAMES = {"hacl": "HACL", "grid": "Non-History", "range": "Non-History (range)",
                    "uniform": "Uniform"}
DEFINITION = ("mean forward speed = mean +- std over envs of each env's mean body-frame forward "
              "velocity after settle_seconds and before its first fall, at the highest commanded "
              "speed v > 0 below the first command (in increasing order; the 0.0 standing "
              "command excluded) whose fall rate is >= max_fall_rate; commands above that first "
              "failing one do not count; 0 +- 0 if the lowest command already fails")
BACKENDS = ("mjx", "mujoco")
BACKEND_NAMES = {"mjx": "MJX", "mujoco": "MuJoCo C"}
SWEEP_FIELDS = ("robot", "cmd_vx", "speed_mean", "speed_std", "tracking_error", "vy_mean",
                "vy_std", "yaw_rate_error", "heading_change_deg", "heading_change_std_deg",
                "fall_rate", "time_to_fall_s", "fall_causes", "num_envs", "target_rate",
                "vibration", "torque_saturation", "saturated_joint")
TABLE_FIELDS = ("variant", "inputs", "curriculum", "train_robot", "robot", "speed_mean",
                "speed_std", "at_cmd_vx", "fall_rate", "first_fail_cmd_vx", "max_speed_mean")


@dataclasses.dataclass(frozen=True)
class Settings:
    robots: tuple
    speeds: tuple
    num_envs: int
    seconds: float
    settle_seconds: float
    noisy: bool = False
    max_fall_rate: float = 0.5
    collisions: str = "all"  # the evaluation env's collisions (env config ``collisions``)
    # speeds per compiled call; the sweep stops after the call in which every robot failed
    # (module doc); 0 = every speed in one call, no early stop
    speeds_per_call: int = 0
    # gain (1/s) of an operator's heading loop on the yaw-rate command (api.rollout
    # heading_hold, sim2sim.heading_hold_commands); None = the policy alone
    heading_hold: Optional[float] = None
    # action latency (s) of every env (module doc, "Action latency"); None = the env's own
    # latency factor (0 without noisy, its training range with it)
    latency: Optional[float] = None
    # the simulator of the rollouts (module doc, "Backends"): "mjx" (the training env, one
    # compiled program) or "mujoco" (MuJoCo C through mcarl.sim2sim on the same MJCF)
    backend: str = "mjx"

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
        if isinstance(self.speeds_per_call, bool) or not isinstance(
                self.speeds_per_call, int) or self.speeds_per_call < 0:
            raise ValueError(f"eval.speeds_per_call: must be an int >= 0 (0 = all speeds in one "
                             f"call), got {self.speeds_per_call!r}")
        if self.collisions not in COLLISIONS:
            raise ValueError(f"collisions: {self.collisions!r}; allowed {COLLISIONS}")
        if self.backend not in BACKENDS:
            raise ValueError(f"eval.backend: {self.backend!r}; allowed {BACKENDS}")
        if self.backend == "mujoco" and self.noisy:
            raise ValueError("eval.backend: 'mujoco' simulates the nominal model without "
                             "observation noise or env-factor randomisation; noisy=True needs "
                             "backend='mjx' (launch/evaluate.py --backend=mjx)")
        h = self.heading_hold
        if h is not None and (isinstance(h, bool) or not isinstance(h, (int, float))
                              or not (np.isfinite(h) and h > 0)):
            raise ValueError(f"eval.heading_hold: must be None or a gain > 0 (1/s), got {h!r}")
        lat = self.latency
        if lat is not None and (isinstance(lat, bool) or not isinstance(lat, (int, float))
                                or not (np.isfinite(lat) and lat >= 0)):
            raise ValueError(f"eval.latency: must be None or a number of seconds >= 0 (up to "
                             f"one policy step), got {lat!r}")
        return self

    def check_latency(self, env_config) -> "Settings":
        """``latency`` against ``env_config``: at most one policy step (decimation x sim_dt:
        the env holds a stale target for at most that) and a whole number of physics steps
        (the env holds whole steps: 2.5 ms at 5 ms steps would run as 0 ms)."""
        if self.latency is not None:
            dt, n = float(env_config.sim_dt), int(env_config.decimation)
            step = n * dt
            allowed = ", ".join(f"{k * dt:g}" for k in range(n + 1))
            if self.latency > step + 1e-9:
                raise ValueError(f"eval.latency: {self.latency!r} s is more than one policy "
                                 f"step ({step:g} s = decimation {n} x sim_dt {dt:g}); "
                                 f"allowed {allowed} s")
            if abs(self.latency / dt - round(self.latency / dt)) > 1e-6:
                raise ValueError(f"eval.latency: {self.latency!r} s is not a whole number of "
                                 f"physics steps (sim_dt {dt:g} s); allowed {allowed} s")
        return self


def settings_from_config(config, **overrides) -> Settings:
    """Settings from ``config.eval`` with keyword overrides (None = keep).

    ``collisions`` is not read from the config (evaluation uses full-body collisions, whatever
    the training env had): default "all", or the override.
    """
    e = config.eval
    kw = dict(robots=tuple(e.robots), speeds=tuple(float(v) for v in e.speeds),
              num_envs=int(e.num_envs), seconds=float(e.seconds),
              settle_seconds=float(e.settle_seconds))
    if "max_fall_rate" in e:  # configs older than these fields lack them
        kw["max_fall_rate"] = float(e.max_fall_rate)
    if "speeds_per_call" in e:
        kw["speeds_per_call"] = e.speeds_per_call  # validate() checks it is an int
    if e.get("heading_hold") is not None:
        kw["heading_hold"] = e.heading_hold
    if e.get("latency") is not None:
        kw["latency"] = e.latency
    if "backend" in e:  # runs trained before the field existed evaluate in MJX
        kw["backend"] = e.backend
    for k, v in overrides.items():
        if v is not None:
            kw[k] = tuple(v) if k in ("robots", "speeds") else v
    if "speeds" in kw:
        kw["speeds"] = tuple(float(v) for v in kw["speeds"])
    return Settings(**kw).validate()


# --------------------------------------------------------------------------------------------
# Statistics (NumPy; the rollout's arrays in, per-env numbers out)


def yaw_of_quat(quat, xp=np):
    """World-frame yaw (rad, in (-pi, pi]) of unit quaternions ``[..., 4]`` = (w, x, y, z): the
    heading of the body x axis projected on the ground plane. ``xp``: numpy (float64) or
    ``jax.numpy`` (traced, in the input's dtype)."""
    q = np.asarray(quat, np.float64) if xp is np else quat
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return xp.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def valid_steps(dones, dt: float, settle_seconds: float):
    """[T, N] bool: step t >= round(settle_seconds / dt) and before the env's first episode end
    (the state of a step with ``dones`` set already belongs to the next episode)."""
    dones = np.asarray(dones) > 0
    t0 = int(round(settle_seconds / dt))
    before_end = np.cumsum(dones, axis=0) == 0
    return before_end & (np.arange(dones.shape[0])[:, None] >= t0)


def per_env_stats(vx, dones, terminated, cmd_vx, dt: float, settle_seconds: float, *,
                  vy=None, wz=None, cmd_wz=None, quat=None) -> Dict[str, np.ndarray]:
    """Per-env statistics of one rollout (see the module docstring).

    vx, dones, terminated: [T, N]; cmd_vx: [N]; optional vy, wz (body frame): [T, N]; cmd_wz:
    [N] (default 0); quat: [T, N, 4] base orientation (w, x, y, z). Returns a dict of [N]
    arrays: ``speed``, ``error``, ``fell`` (bool), ``fall_time`` (s: (the first terminated
    step + 1) x dt, NaN if the env did not fall), ``valid_steps`` and, for the inputs given,
    ``vy``, ``yaw_rate_error``, ``heading_change_deg``.
    """
    vx = np.asarray(vx, np.float64)
    terminated = np.asarray(terminated) > 0
    cmd_vx = np.asarray(cmd_vx, np.float64)
    N = vx.shape[1]
    valid = valid_steps(dones, dt, settle_seconds)
    n = valid.sum(0)
    has = n > 0
    safe = np.maximum(n, 1)

    def mean_valid(x):
        return (np.where(valid, x, 0.0)).sum(0) / safe

    fell = terminated.any(0)
    out = dict(speed=np.where(has, mean_valid(vx), 0.0),
               error=np.where(has, mean_valid(np.abs(vx - cmd_vx[None])), np.abs(cmd_vx)),
               fell=fell, fall_time=np.where(fell, (np.argmax(terminated, 0) + 1) * dt, np.nan),
               valid_steps=n)
    if vy is not None:
        out["vy"] = np.where(has, mean_valid(np.asarray(vy, np.float64)), 0.0)
    if wz is not None:
        cw = np.zeros(N) if cmd_wz is None else np.asarray(cmd_wz, np.float64)
        out["yaw_rate_error"] = np.where(
            has, mean_valid(np.abs(np.asarray(wz, np.float64) - cw[None])), np.abs(cw))
    if quat is not None:
        # unwrap over the whole time axis: the valid window is contiguous and comes before any
        # reset, so the jump of a reset never lies inside it (non-finite states, which only
        # follow an episode end, are zeroed so they cannot spread through the unwrap)
        yaw = np.unwrap(np.nan_to_num(yaw_of_quat(quat), nan=0.0, posinf=0.0, neginf=0.0),
                        axis=0)
        first = np.argmax(valid, axis=0)
        last = valid.shape[0] - 1 - np.argmax(valid[::-1], axis=0)
        cols = np.arange(N)
        dpsi = yaw[last, cols] - yaw[first, cols]
        out["heading_change_deg"] = np.where(has, np.degrees(dpsi), 0.0)
    return out


def sweep_rows(robot: str, speeds: Sequence[float], stats: Dict[str, np.ndarray]
               ) -> List[Dict[str, Any]]:
    """One row per commanded speed from ``per_env_stats`` arrays laid out speed-major ([S * n]).

    Columns whose statistic is missing from ``stats`` are None. ``time_to_fall_s``: the mean
    ``fall_time`` of the envs that fell (None if none fell); ``fall_causes``: with a
    ``fall_cause`` entry (names or None per env; the MuJoCo C backend's, sim2sim's
    FALL_CAUSES), e.g. "contact 12, tilt 4" ("" if none fell).
    """
    S = len(speeds)
    n = len(stats["speed"]) // S
    rows = []
    for i, v in enumerate(speeds):
        sl = slice(i * n, (i + 1) * n)

        def agg(key, fn):
            return float(fn(stats[key][sl])) if key in stats else None

        def known_mean(key):  # the envs with a value (smoothness: None on short windows)
            xs = [x for x in stats.get(key, [])[sl] if x is not None and np.isfinite(x)]
            return float(np.mean(xs)) if xs else None

        rows.append(dict(robot=robot, cmd_vx=float(v), speed_mean=agg("speed", np.mean),
                         speed_std=agg("speed", np.std),
                         tracking_error=agg("error", np.mean),
                         vy_mean=agg("vy", np.mean), vy_std=agg("vy", np.std),
                         yaw_rate_error=agg("yaw_rate_error", np.mean),
                         heading_change_deg=agg("heading_change_deg", np.mean),
                         heading_change_std_deg=agg("heading_change_deg", np.std),
                         fall_rate=agg("fell", np.mean),
                         time_to_fall_s=_mean_fall_time(stats, sl),
                         fall_causes=_causes(stats, sl), num_envs=n,
                         target_rate=known_mean("target_rate"),
                         vibration=known_mean("vibration"),
                         torque_saturation=known_mean("torque_saturation"),
                         saturated_joint=_worst_joint(stats, sl)))
    return rows


def _worst_joint(stats, sl) -> Optional[str]:
    """The saturated joint (``stats["saturated_joint"]``) of the env with the largest torque
    saturation in ``sl``; None without those statistics or where no motor reached its limit."""
    if "torque_saturation" not in stats or "saturated_joint" not in stats:
        return None
    share = np.asarray(stats["torque_saturation"][sl], np.float64)
    if not np.isfinite(share).any():
        return None
    return stats["saturated_joint"][sl][int(np.nanargmax(share))]


def _mean_fall_time(stats, sl) -> Optional[float]:
    if "fall_time" not in stats:
        return None
    fell = np.asarray(stats["fell"][sl], bool)
    return float(np.mean(np.asarray(stats["fall_time"][sl], float)[fell])) if fell.any() else None


def _causes(stats, sl) -> Optional[str]:
    if "fall_cause" not in stats:
        return None
    from mcarl.sim2sim import causes_text

    names = [c for c in list(stats["fall_cause"])[sl] if c]
    return causes_text({k: names.count(k) for k in names}) if names else ""


def headline(rows: Sequence[Dict[str, Any]], max_fall_rate: float = 0.5) -> Dict[str, Any]:
    """The Table 3 entry of one robot's sweep rows (see the module docstring): the last command
    ``v > 0`` (increasing order) before the first one with ``fall_rate >= max_fall_rate``."""
    fwd = sorted((r for r in rows if r["cmd_vx"] > 0), key=lambda r: r["cmd_vx"])
    ok: List[Dict[str, Any]] = []
    fail = None
    for r in fwd:
        if r["fall_rate"] >= max_fall_rate:
            fail = r
            break
        ok.append(r)
    first_fail = None if fail is None else fail["cmd_vx"]
    if not ok:
        return dict(speed_mean=0.0, speed_std=0.0, at_cmd_vx=None,
                    fall_rate=None if fail is None else float(fail["fall_rate"]),
                    first_fail_cmd_vx=first_fail, max_speed_mean=0.0)
    best = ok[-1]
    return dict(speed_mean=best["speed_mean"], speed_std=best["speed_std"],
                at_cmd_vx=best["cmd_vx"], fall_rate=best["fall_rate"],
                first_fail_cmd_vx=first_fail,
                max_speed_mean=float(max(r["speed_mean"] for r in ok)))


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


def eval_env_config(robot: str, base_env, settings: Settings):
    """The env config of the evaluation rollouts of ``robot``: ``api.env_config_for`` of the
    base env config (a run's ``config.env``; None = env defaults) with ``settings.collisions``
    and an episode longer than the evaluation; with ``settings.latency`` set, the latency
    factor's range pinned to it (nominal factors are clipped into their ranges)."""
    from mcarl import api
    from mcarl.envs import config as ecfg

    base = ecfg.default_config() if base_env is None else copy.deepcopy(base_env)
    base.collisions = settings.collisions
    if settings.latency is not None:
        settings.check_latency(base)
        base.factors.latency = (float(settings.latency), float(settings.latency))
    dt = float(base.sim_dt * base.decimation)
    return api.env_config_for(robot, base, noisy=settings.noisy,
                              episode_seconds=settings.seconds + 2 * dt)


def _commands(speeds: Sequence[float], n: int) -> np.ndarray:
    """[S * n, 3] commands, speed-major: n envs per commanded forward speed."""
    cmd = np.zeros((len(speeds) * n, 3), np.float32)
    cmd[:, 0] = np.repeat(np.asarray(speeds, np.float32), n)
    return cmd


def failed(rows: Sequence[Dict[str, Any]], max_fall_rate: float) -> bool:
    """Whether a robot's sweep rows hold a failing command (v > 0, fall rate >= the limit)."""
    return any(r["cmd_vx"] > 0 and r["fall_rate"] >= max_fall_rate for r in rows)


def speeds_per_call(settings: Settings) -> int:
    """The number of speeds in each call of the sweep (0 in the settings = all of them)."""
    return min(settings.speeds_per_call or len(settings.speeds), len(settings.speeds))


def sweep_in_calls(settings: Settings, run_call) -> List[Dict[str, Any]]:
    """The sweep, ``settings.speeds_per_call`` speeds per call of ``run_call(speeds, index)``
    (-> {robot: rows of those speeds}), stopping after the first call that leaves every robot
    with a failing command (module doc). A short last call is padded with its last speed, so
    every call has one shape (one compile); the padded rows are dropped. Rows robot-major."""
    speeds = tuple(settings.speeds)
    per = speeds_per_call(settings)
    out = {r: [] for r in settings.robots}
    for i, start in enumerate(range(0, len(speeds), per)):
        chunk = speeds[start:start + per]
        got = run_call(chunk + (chunk[-1],) * (per - len(chunk)), i)
        for r in settings.robots:
            out[r] += got[r][:len(chunk)]
        if all(failed(out[r], settings.max_fall_rate) for r in settings.robots):
            break
    return [row for r in settings.robots for row in out[r]]


def smooth_targets(actions, dones, robot: str, env_config) -> np.ndarray:
    """[T, N, 12] PD targets (up to the constant default pose) of an MJX rollout's policy
    outputs ``actions``: clipped, low-passed as the env applies them (``action_filter``,
    restarting at 0 after each ``dones``) and scaled by the robot's action scales (hip scale on
    the hips; its true control vector, the fixed-robot evaluation's)."""
    from mcarl import sim2sim
    from mcarl.systems import morphology

    ca = float(env_config.clip_actions)
    alpha = float(env_config.get("action_filter", 1.0))
    a = np.clip(np.asarray(actions, np.float32), -ca, ca)
    if alpha < 1.0:
        out, prev = np.empty_like(a), np.zeros_like(a[0])
        restart = np.asarray(dones) > 0
        for t in range(len(a)):
            out[t] = prev = sim2sim.low_pass(a[t], prev, alpha)
            prev = np.where(restart[t][:, None], np.float32(0.0), prev)
        a = out
    scale = sim2sim.action_scales(morphology.robot_vectors(robot)[1][None])[0]
    return a * scale.astype(np.float32)


def _robot_rows(robot, traj, cmd, speeds, settings: Settings, env_config=None
                ) -> List[Dict[str, Any]]:
    """Sweep rows of one robot's MJX rollout; with its eval ``env_config`` also the
    smoothness (``smooth_targets``, ``sim2sim.smoothness``)."""
    from mcarl import sim2sim

    vel, wz, quat, dones, term = jax.device_get(
        (traj.base_lin_vel[..., :2], traj.base_ang_vel[..., 2], traj.qpos[..., 3:7],
         traj.dones, traj.terminated))
    stats = per_env_stats(vel[..., 0], dones, term, cmd[:, 0], traj.dt,
                          settings.settle_seconds, vy=vel[..., 1], wz=wz, cmd_wz=cmd[:, 2],
                          quat=quat)
    if env_config is None:
        return sweep_rows(robot, speeds, stats)
    actions, qvel = jax.device_get((traj.actions, traj.qvel[..., 6:18]))
    # the valid window of per_env_stats (valid_steps): t0 .. t0 + its count
    t0 = int(round(settings.settle_seconds / traj.dt))
    stats["target_rate"], stats["vibration"] = sim2sim.smoothness(
        smooth_targets(actions, dones, robot, env_config), np.asarray(qvel, np.float64), t0,
        t0 + np.asarray(stats["valid_steps"]), traj.dt)
    return sweep_rows(robot, speeds, stats)


def evaluate_policy(policy, settings: Settings, *, key=None, env_config=None,
                    per_robot: bool = False) -> List[Dict[str, Any]]:
    """Sweep rows of ``policy`` (a ``Policy`` or None = zero actions) on every robot.

    All robots run through one compiled program (``api.rollout_robots``: the single-robot
    rollout with the robot's model numbers as arguments, each env on its robot's own model);
    every robot's envs get the same key and commands. The speeds go
    ``settings.speeds_per_call`` at a time, until every robot has failed (``sweep_in_calls``).
    ``per_robot=True``: the former path, one ``api.rollout`` (one compile) per robot, with the
    model numbers as compile-time constants -- the same numbers up to float round-off, which
    an unstable gait amplifies over a long rollout (a 1e-7 rad change of the initial joint
    angles moves the per-robot path's numbers as much).
    """
    from mcarl import api

    settings.validate()
    env0 = env_config if env_config is not None else (
        policy.config.env if policy is not None else None)
    if env0 is not None:
        settings.check_latency(env0)  # before any model is built or compiled
    if settings.backend == "mujoco":
        if per_robot:
            raise ValueError("per_robot: the one-program / per-robot choice is MJX's; "
                             "backend='mujoco' runs every robot in one MuJoCo C batch")
        return _evaluate_mujoco(policy, settings, key=key, env_config=env_config)
    key = jax.random.PRNGKey(0) if key is None else key
    n = settings.num_envs
    base_env = env_config if env_config is not None else (
        policy.config.env if policy is not None else None)
    cfgs = {robot: eval_env_config(robot, base_env, settings) for robot in settings.robots}
    c0 = cfgs[settings.robots[0]]
    dt = float(c0.sim_dt * c0.decimation)
    steps = max(1, int(round(settings.seconds / dt)))

    # env j of speed i resets from the same key whatever the calls: the keys of the one-call
    # sweep (split(key, S * n)), sliced per call (a padded last call repeats its last rows)
    env_keys = jax.random.split(key, len(settings.speeds) * n)
    per = speeds_per_call(settings)

    def run_call(speeds, index):
        cmd = _commands(speeds, n)
        rows = np.minimum(np.arange(index * per * n, (index * per + len(speeds)) * n),
                          len(env_keys) - 1)
        k = env_keys[rows]
        if per_robot:
            trajs = {robot: api.rollout(policy, robot, commands=cmd, num_envs=len(cmd),
                                        steps=steps, key=k, env_config=cfgs[robot],
                                        noisy=settings.noisy, obs_keys=(),
                                        heading_hold=settings.heading_hold)
                     for robot in settings.robots}
        else:
            trajs = api.rollout_robots(policy, settings.robots, commands=cmd,
                                       num_envs=len(cmd), steps=steps, key=k, env_config=c0,
                                       noisy=settings.noisy, obs_keys=(),
                                       heading_hold=settings.heading_hold)
        return {robot: _robot_rows(robot, trajs[robot], cmd, speeds, settings, cfgs[robot])
                for robot in settings.robots}

    return sweep_in_calls(settings, run_call)


def nominal_latency(env_config) -> float:
    """The latency (s) the env applies with its factors nominal: 0 clipped into the factor's
    range (the MuJoCo C backend's latency when ``settings.latency`` is None)."""
    lo, hi = (float(v) for v in env_config.factors.latency)
    return float(min(max(0.0, lo), hi))


def mujoco_models(settings: Settings, env_config) -> list:
    """The MuJoCo C models of the ``mujoco`` backend, one per robot: the project's MJCF of the
    robot exactly as the MJX evaluation env builds it (``settings.collisions``, the env
    config's joint frictionloss flag and physics timestep ``sim_dt``, the MJCF's solver
    options), with the spec's PD actuators (``sim2sim.prepare_model``)."""
    from mcarl import sim2sim

    return [sim2sim.prepare_model(robot, collisions=settings.collisions,
                                  frictionloss=bool(env_config.get("frictionloss", True)),
                                  options=dict(timestep=float(env_config.sim_dt)))
            for robot in settings.robots]


def mujoco_fall_tests(env_config) -> Dict[str, Any]:
    """``sim2sim.evaluate``'s fall arguments from the env's termination: its height and tilt
    thresholds and its trunk / hip floor contact."""
    term = env_config.termination
    return dict(min_height=float(term.min_base_height),
                max_tilt_deg=float(np.degrees(term.max_tilt)),
                contact_bodies=tuple(term.contact_bodies))


def default_threads() -> int:
    """MuJoCo C worker threads: the CPUs this process may use."""
    return max(1, len(os.sched_getaffinity(0)))


def _evaluate_mujoco(policy, settings: Settings, *, key=None, env_config=None,
                     threads: Optional[int] = None) -> List[Dict[str, Any]]:
    """Sweep rows of the ``mujoco`` backend: every robot x speed x env in one MuJoCo C batch
    per call of ``sweep_in_calls`` (``sim2sim.evaluate``: float64, PD at every physics step,
    the deterministic student applied once per policy step to the whole batch). Env ``j`` of
    every (robot, speed) starts from the same joint-noise draw (``seed``, from ``key``), so a
    chunked sweep's rows are the one-call sweep's rows."""
    from mcarl import sim2sim

    if policy is None:
        raise ValueError("backend='mujoco' needs a policy (the zero-action baseline runs in MJX)")
    base_env = env_config if env_config is not None else policy.config.env
    models = mujoco_models(settings, base_env)
    seed = 0 if key is None else int(jax.random.randint(key, (), 0, 2 ** 31 - 1))
    fall = mujoco_fall_tests(base_env)
    keys = ("speed", "error", "fell", "vy", "yaw_rate_error", "heading_change_deg")
    # the statistics of the valid window: None (NaN here) where it is too short
    window_keys = ("target_rate", "vibration", "torque_saturation")

    def run_call(speeds, index):
        res = sim2sim.evaluate(policy, models, commands=list(speeds),
                               num_envs=settings.num_envs, seconds=settings.seconds,
                               settle_seconds=settings.settle_seconds, seed=seed,
                               threads=threads or default_threads(),
                               heading_hold=settings.heading_hold,
                               latency=(nominal_latency(base_env) if settings.latency is None
                                        else settings.latency), **fall)
        out = {}
        for robot, r in zip(settings.robots, res):
            stats = {k: np.concatenate([np.asarray(c.per_env[k]) for c in r.commands])
                     for k in keys}
            for k in window_keys:
                stats[k] = np.concatenate([np.asarray(c.per_env.get(k, [None] * c.num_envs),
                                                      float) for c in r.commands])
            stats["fall_time"] = np.array([np.nan if t is None else t for c in r.commands
                                           for t in c.per_env["fall_time_s"]])
            stats["fall_cause"] = [x for c in r.commands for x in c.per_env["fall_cause"]]
            stats["saturated_joint"] = [x for c in r.commands
                                        for x in c.per_env.get("saturated_joint",
                                                               [None] * c.num_envs)]
            out[robot] = sweep_rows(robot, speeds, stats)
        return out

    return sweep_in_calls(settings, run_call)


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


def _num(v, fmt: str) -> str:
    return "-" if v is None else format(v, fmt)


def _pm(row, mean: str, std: str, fmt: str) -> str:
    """"mean ± std" of a row ("-" if it lacks the mean)."""
    if row.get(mean) is None:
        return "-"
    return f"{row[mean]:{fmt}} ± {_num(row.get(std), fmt.lstrip('+'))}"


def sweep_markdown(sweep: Sequence[Dict[str, Any]], robots: Optional[Sequence[str]] = None
                   ) -> str:
    """The sweep as markdown: one line per robot and command (vx, vy, yaw-rate error, heading
    change, fall rate; then time to fall, fall causes, vibration (the share of the joint-
    velocity power above 10 Hz) and torque saturation (the share of the time the most saturated
    motor held its limit, with the joint of the worst env), where a row has them: sweeps
    written before those columns keep their old table). Cells of statistics a row lacks (older
    sweep.csv files) are "-"."""
    robots = list(dict.fromkeys(r["robot"] for r in sweep)) if robots is None else robots
    heads = ["Robot", "cmd vx (m/s)", "vx (m/s)", "vy (m/s)", "yaw-rate error (rad/s)",
             "heading change (deg)", "fall rate"]
    with_ttf = any(r.get("time_to_fall_s") is not None for r in sweep)
    with_causes = any(r.get("fall_causes") for r in sweep)
    with_vib = any(r.get("vibration") is not None for r in sweep)
    with_sat = any(r.get("torque_saturation") is not None for r in sweep)
    heads += (["time to fall (s)"] * with_ttf + ["fall causes"] * with_causes
              + ["vibration"] * with_vib
              + ["torque at limit (worst motor; worst env's joint)"] * with_sat)
    lines = ["| " + " | ".join(heads) + " |", "|" + "|".join("---" for _ in heads) + "|"]
    for rb in robots:
        for r in sorted((r for r in sweep if r["robot"] == rb), key=lambda r: r["cmd_vx"]):
            cells = [ROBOT_NAMES.get(rb, rb), f"{r['cmd_vx']:.2f}",
                     _pm(r, "speed_mean", "speed_std", ".2f"),
                     _pm(r, "vy_mean", "vy_std", "+.2f"),
                     _num(r.get("yaw_rate_error"), ".2f"),
                     _pm(r, "heading_change_deg", "heading_change_std_deg", "+.1f"),
                     _num(r.get("fall_rate"), ".2f")]
            cells += [_num(r.get("time_to_fall_s"), ".2f")] * with_ttf
            cells += [r.get("fall_causes") or "-"] * with_causes
            cells += [_num(r.get("vibration"), ".2f")] * with_vib
            cells += [_saturation_cell(r)] * with_sat
            lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _saturation_cell(row) -> str:
    """The cell "0.37 (FL_calf_joint)": the torque saturation (mean over envs of each env's
    most saturated motor) and the joint of the env with the most ("-": none measured)."""
    sat = row.get("torque_saturation")
    if sat is None:
        return "-"
    joint = row.get("saturated_joint")
    return f"{sat:.2f}" + (f" ({joint})" if joint else "")


def response_markdown(sweep: Sequence[Dict[str, Any]]) -> str:
    """One line: each robot's speed response (``mcarl.analysis.speed_response``) in a sweep."""
    robots = list(dict.fromkeys(r["robot"] for r in sweep))
    vals = [(ROBOT_NAMES.get(rb, rb), speed_response(sweep, rb)) for rb in robots]
    return ("Speed response (least-squares slope of vx over the "
            + " / ".join(f"{v:g}" for v in RESPONSE_COMMANDS) + " m/s commands walked with <= "
            f"{RESPONSE_MAX_FALL:.0%} falls; 1 = the speed follows the command, 0 = one gait "
            "whatever the command): "
            + ", ".join(f"{n} {response_text(v)}" for n, v in vals) + ".\n")


def report_markdown(table3_md: str, sweeps: Sequence[Tuple[str, Sequence[Dict[str, Any]]]]
                    ) -> str:
    """table.md: the Table 3 markdown, its definition, then one sweep table per (title, rows)
    (the title is left out when there is one sweep), each followed by its speed response."""
    parts = [table3_md, f"\n{DEFINITION}.\n"]
    for title, rows in sweeps:
        if not rows:
            continue
        head = "Sweep" if len(sweeps) == 1 else f"Sweep: {title}"
        parts.append(f"\n### {head}\n\n" + sweep_markdown(rows) + "\n"
                     + response_markdown(rows))
    return "".join(parts)


def _write_text(path, text: str) -> None:
    """Write ``text`` to ``path`` atomically (a temporary file renamed over it): a fault leaves
    the old file or the new one, never half of one."""
    tmp = f"{path}.tmp{os.getpid()}"
    with open(tmp, "w", newline="") as f:
        f.write(text)
    os.replace(tmp, path)


def _write_csv(path, rows, fields):
    buf = io.StringIO()
    w = csv.DictWriter(buf, fields, extrasaction="ignore")
    w.writeheader()
    for r in rows:
        w.writerow({k: ("" if r.get(k) is None else r.get(k)) for k in fields})
    _write_text(path, buf.getvalue())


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
HOLD_SUFFIX = "_heading_hold"  # <run>/eval_heading_hold: the evaluation with a heading loop


def eval_dir_name(policy_path: str, heading_hold=None, latency=None, seed=None,
                  backend=None) -> str:
    """The default output dir name (in the run dir) of an evaluation: ``eval``, then
    ``_heading_hold`` with a heading loop, ``_latency_<ms>ms`` with a latency set, ``_<backend>``
    when the simulator is not the run's own ``config.eval.backend`` (``backend``; None = the
    run's own: ``backend_part``) and ``_seed<s>`` for one seed of a ``num_seeds > 1`` run
    (``seed``; None for a one-seed run), e.g. ``eval_latency_10ms``,
    ``eval_heading_hold_latency_15ms``, ``eval_mjx`` (MJX on a CPU-scale run, whose default is
    MuJoCo C), ``eval_seed1`` (the name launch/ablation.py gives its per-seed evaluations)."""
    out = EVAL_DIRS[policy_path] + ("" if heading_hold is None else HOLD_SUFFIX)
    if latency is not None:
        out += f"_latency_{round(float(latency) * 1000.0, 6):g}ms"
    if backend is not None:
        if backend not in BACKENDS:
            raise ValueError(f"eval.backend: {backend!r}; allowed {BACKENDS}")
        out += f"_{backend}"
    if seed is not None:
        out += f"_seed{int(seed)}"
    return out


def run_backend(config) -> str:
    """The simulator a run evaluates in by default: its ``config.eval.backend`` (runs trained
    before the field existed: MJX, as ``settings_from_config``)."""
    e = config.get("eval") or {}
    return str(e.get("backend") or "mjx")


def backend_part(config, backend: str, policy_path: str = "student") -> Optional[str]:
    """``backend`` where it is not the run's own (``run_backend``), else None: the backend part
    of the default dir names, so an MJX evaluation of a run that evaluates in MuJoCo C (README:
    ``--backend=mjx``) does not replace its ``eval/``. None on the teacher path, which exists in
    MJX only."""
    if policy_path != "student" or backend == run_backend(config):
        return None
    return backend


def seed_part(config, seed: int) -> Optional[int]:
    """``seed`` for a config that trains several seeds in one program (``num_seeds > 1``),
    else None: the seed part of the default output dir names."""
    return int(seed) if int(config.get("num_seeds", 1) or 1) > 1 else None


def _run_dir_and_config(run: str):
    """(the dir a run's default outputs go to, its ``config.json`` as a dict or {})."""
    from mcarl import api

    run_dir, _, _ = api.resolve_checkpoint(run)
    base = run_dir if run_dir is not None else os.path.abspath(run)
    path = os.path.join(base, "config.json")
    if not os.path.isfile(path):
        return base, {}
    with open(path) as f:
        return base, json.load(f)


def default_eval_dir(run: str, policy_path: str = "student", seed: int = 0,
                     heading_hold=None, latency=None, backend=None, noisy: bool = False,
                     per_robot: bool = False) -> str:
    """The dir ``evaluate(run, ...)`` writes by default, without evaluating (e.g. to reuse its
    files): ``heading_hold`` / ``latency`` / ``backend`` None take the run's ``config.eval``
    values, and ``noisy`` / ``per_robot`` / the teacher path mean MJX, as ``evaluate`` does."""
    base, cfg = _run_dir_and_config(run)
    e = cfg.get("eval") or {}
    hold = heading_hold if heading_hold is not None else e.get("heading_hold")
    lat = latency if latency is not None else e.get("latency")
    be = _backend_asked(backend, policy_path, noisy, per_robot) or run_backend(cfg)
    return os.path.join(base, eval_dir_name(policy_path, hold, lat, seed_part(cfg, seed),
                                            backend_part(cfg, be, policy_path)))


def _backend_asked(backend, policy_path: str, noisy, per_robot) -> Optional[str]:
    """The backend an evaluation was asked for: ``backend``, or MJX where what only the MJX
    path has (the teacher path, ``noisy``, ``per_robot``) is asked for without one; None =
    the run's ``config.eval.backend``."""
    if backend is None and (policy_path != "student" or noisy or per_robot):
        return "mjx"
    return backend


def seed_of_run(run: str, seed: int) -> Optional[int]:
    """``seed`` where the run at ``run`` (a run dir or checkpoint path) trained several seeds in
    one program (its ``config.json`` has ``num_seeds > 1``), else None: the seed part of the
    default output dirs, so that evaluating seed 1 does not overwrite seed 0's files."""
    return seed_part(_run_dir_and_config(run)[1], seed)


def evaluate(run: str, *, seed: int = 0, step: Optional[int] = None,
             out_dir: Optional[str] = None, key=None, write: bool = True,
             policy_path: str = "student", collisions: str = "all", per_robot: bool = False,
             overwrite: bool = False, **overrides) -> EvalResult:
    """Evaluate a run dir (or checkpoint step dir) and write its eval files.

    ``overrides``: robots, speeds, num_envs, seconds, settle_seconds, noisy, max_fall_rate,
    speeds_per_call, heading_hold, latency, backend
    (None = the run's ``config.eval`` value; the teacher path, ``noisy=True`` and
    ``per_robot`` exist in MJX only, so without a ``backend`` they evaluate there).
    Files go to ``out_dir``, by default ``<run>/eval/`` or the name ``eval_dir_name`` gives a
    heading loop, a latency, the other backend than the run's ``config.eval.backend``
    (``eval_mjx``) or one seed of a ``num_seeds > 1`` run (launch/ablation.py's seed dirs).
    A default dir already holding an evaluation with other settings (``replaced_settings``:
    robots, speeds, envs, seconds, noise, ...) is not replaced: that fails before anything is
    rolled out, naming the fields, unless ``overwrite`` (an evaluation with the same settings,
    e.g. of a newer checkpoint, replaces the old one).
    ``collisions``: the evaluation env's collisions, "all" (full body, default) or "feet",
    whatever the run trained with.
    ``policy_path="teacher"``: the training-time actor on privileged env factors (a
    simulation-only diagnostic; written to ``<run>/eval_teacher`` by default).
    ``per_robot=True``: one compile per robot (the former path; see ``evaluate_policy``).
    """
    from mcarl import api

    policy = api.load_policy(run, seed=seed, step=step, policy_path=policy_path)
    config = policy.config
    overrides["backend"] = _backend_asked(overrides.get("backend"), policy_path,
                                          overrides.get("noisy"), per_robot)
    settings = settings_from_config(config, collisions=collisions, **overrides)
    if policy_path != "student" and settings.latency is not None:
        raise ValueError("eval.latency: the student path only; the teacher reads the latency "
                         "factor normalised by its range, which the pinned range would move "
                         "(evaluate the teacher without a latency)")
    if policy_path != "student" and settings.backend != "mjx":
        raise ValueError(f"policy_path={policy_path!r} reads the env's privileged factors: "
                         "it needs backend='mjx' (launch/evaluate.py --backend=mjx)")
    run_dir, _, _ = api.resolve_checkpoint(run)
    meta = dict(run=os.path.abspath(run), checkpoint_step=policy.step, seed=seed,
                policy_path=policy_path,
                rollout=("mujoco_batch" if settings.backend == "mujoco" else
                         "per_robot" if per_robot else "one_program"),
                backend=settings.backend,
                variant=config.variant, train_robot=config.env.robot,
                train_collisions=str(config.env.get("collisions", "feet")),
                settings=dataclasses.asdict(settings), definition=DEFINITION)
    if write and out_dir is None:
        base = run_dir if run_dir is not None else os.path.abspath(run)
        out_dir = os.path.join(base, eval_dir_name(
            policy_path, settings.heading_hold, settings.latency, seed_part(config, seed),
            backend_part(config, settings.backend, policy_path)))
        diffs = {} if overwrite else replaced_settings(out_dir, meta)
        if diffs:
            said = "; ".join(f"{k}: {old!r} there, {new!r} now" for k, (old, new) in
                             diffs.items())
            raise ValueError(
                f"{out_dir} holds an evaluation with other settings ({said}); it is not "
                "replaced: write elsewhere (launch/evaluate.py --out=DIR, evaluate(out_dir=)) "
                "or replace it (--overwrite, evaluate(overwrite=True))")
    sweep = evaluate_policy(policy, settings, key=key, per_robot=per_robot)
    table = table_rows(sweep, settings, variant=str(config.variant),
                       inputs=INPUT_NAMES.get(config.network.input_set,
                                              config.network.input_set),
                       curriculum=CURRICULUM_NAMES.get(config.curriculum.kind,
                                                       config.curriculum.kind),
                       train_robot=str(config.env.robot))
    md = report_markdown(table3_markdown([table], settings.robots), [("", sweep)])
    res = EvalResult(sweep=sweep, table=table, settings=settings, markdown=md, meta=meta)
    if write:
        os.makedirs(out_dir, exist_ok=True)
        # eval.json last: a dir whose eval.json is there holds a whole evaluation
        _write_csv(os.path.join(out_dir, "sweep.csv"), sweep, SWEEP_FIELDS)
        _write_csv(os.path.join(out_dir, "table.csv"), table, TABLE_FIELDS)
        _write_text(os.path.join(out_dir, "table.md"), md)
        _write_text(os.path.join(out_dir, "eval.json"),
                    json.dumps(dict(meta, sweep=sweep, table=table), indent=1))
        res.out_dir = out_dir
    return res


# what replaced_settings compares besides ``settings``; not the checkpoint step: evaluating a
# newer checkpoint of a run that trained on is what the default dir is for
_SAME_FIELDS = ("policy_path", "seed", "backend")


def replaced_settings(out_dir: str, meta: Dict[str, Any]) -> Dict[str, Tuple[Any, Any]]:
    """Where the evaluation in ``out_dir/eval.json`` was made with other settings than
    ``meta`` (``evaluate``'s record): {field: (there, now)}; {} without one (or with a file cut
    off mid-write, which holds nothing to keep). Fields an older eval.json lacks count as the
    same."""
    path = os.path.join(out_dir, "eval.json")
    try:
        with open(path) as f:
            old = json.load(f)
    except (OSError, ValueError):
        return {}
    new = json.loads(json.dumps(meta))  # tuples as the lists eval.json holds
    diffs = {k: (old[k], new[k]) for k in _SAME_FIELDS if k in old and old[k] != new.get(k)}
    old_s = old.get("settings") or {}
    for k, v in new["settings"].items():
        if k in old_s and old_s[k] != v:
            diffs[f"settings.{k}"] = (old_s[k], v)
    return diffs
