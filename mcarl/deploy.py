"""The deployed policy without JAX: a NumPy controller for a robot's computer, read from a bundle.

``mcarl.export.export_policy`` (CLI ``launch/export.py``) writes a *bundle* directory for one
robot: ``policy.json`` (the manifest below), ``weights.npz`` (the student path's layers and
the observation normaliser), ``check.npz`` (sensor readings and the actions the JAX policy took
on them in a MuJoCo C rollout) and ``controller.py`` (a copy of this file); with ``--onnx``
also ``policy.onnx``, the same network as an ONNX graph (mcarl/deploy_onnx.py). This module
imports only NumPy and the standard library, so the bundle runs wherever NumPy does::

    import controller as mc                      # or: from mcarl import deploy as mc
    b = mc.load("deploy/go2")
    s = mc.reset(b)
    # every 0.02 s (b.dt), from the robot's sensors:
    s, action, q_target = mc.step(b, s, gyro, mc.projected_gravity(quat_wxyz), q, qd,
                                  command=(vx, vy, wz))
    # the motor drivers' PD law, at their own rate, towards q_target:
    tau = mc.pd_torque(b, q, qd, q_target)

    python deploy/go2/controller.py --check deploy/go2   # the robot's NumPy reproduces the
                                                         # actions of the JAX policy

Inputs of ``step`` (float arrays; the policy's joint order and sign conventions, which the
manifest's ``joints`` spell out)
-------------------------------------------------------------------------------------------
* ``gyro`` (3): base angular velocity in the base frame (rad/s; x forward, y left, z up), an
  IMU's gyroscope.
* ``gravity`` (3): the unit gravity direction in the base frame ((0, 0, -1) level), from the
  IMU's orientation estimate: ``projected_gravity(quat)`` for a (w, x, y, z) base-to-world
  quaternion.
* ``q``, ``qd`` (12): joint angles (rad) and velocities (rad/s), FR, FL, RR, RL x (hip, thigh,
  calf), Unitree conventions (abduction +x; thigh and knee about +y, knee negative in stance).
* ``command`` (3): forward and lateral speed (m/s) and yaw rate (rad/s) in the base frame. The
  manifest's ``commands_trained`` lists the command cells the curriculum had opened by the
  checkpoint (centres and width; ``low`` / ``high`` is only their bounding box):
  ``clamp_command`` moves a command to the nearest point of those cells (not applied unless
  called).

Outputs: ``action`` (12: the actor's output clipped at +-``clip_actions``, then with the
manifest's ``control.action_filter`` alpha < 1 the low-pass alpha * clipped + (1 - alpha) *
the previous step's ``action``, 0 after ``reset``, as training applied it) and ``q_target`` =
``q_default + action_scale * (hip_scale on hips) * action`` (rad), the PD position target to
hold until the next policy step. Training applied it through ``tau = clip(Kp ms (q_target -
q) - Kd ms qd, +-tau_max)`` at every physics step (``sim_dt``; ``pd_torque``; gains, motor
strength ``ms`` and limits in the manifest's ``control``), the new target reaching the motors
``training.latency_s`` after the observation (the previous target held for
round(latency / sim_dt) physics steps of each policy step, drawn per episode in that range):
a robot's loop delay should lie inside it.

Safety (the operator's, not the policy's): training clamped neither the action (its
``clip_actions`` is 100, no clip in practice) nor ``q_target``; MuJoCo's joint limits stopped
the joints. The manifest's per-joint ``lower`` / ``upper`` are the model's ranges (one per
joint type, the same on every leg): clamp ``q_target`` to the robot's own limits and keep the
torque limits in the motor drivers. Training started every episode standing at ``q_default``
at rest (small joint noise): call ``reset`` and start the loop from that pose. The gait clock
(``observation.clock``: ``frequency`` in Hz, one phase ``offset`` per foot in FR, FL, RR, RL
order) starts at phase 0 at ``reset``.

What ``step`` computes (the env's observation functions, mcarl/envs/observations.py, and the
student path of mcarl/networks/modules.py)
-------------------------------------------------------------------------------------------
``state`` (45) = [gyro * ang_vel_scale, gravity, command * command_scale, (q - q_default) *
dof_pos_scale, qd * dof_vel_scale, previous action], clipped at +-``obs_clip``; the history
(H x 45, oldest first) is H copies of the first state after ``reset`` and then shifts by one
per step; the gait clock (if the policy has one) is sin(2 pi ((phase + offset_i) mod 1)) with
the phase advancing by ``frequency * dt`` per step from 0. The normaliser (``clip((x - mean) /
std, +-norm_clip)``) is applied to the parts it has statistics for; then ``l = adapt(flatten
(history))``, ``z = morph_enc(fixed vectors)``, ``action = actor([state, clock, l, z])``,
every layer ``x W + b`` with the manifest's activation between layers (and after the morph
encoder's last). Everything is float32, as in training; ``check`` measures the difference to
the JAX policy on the bundle's recorded inputs (a few 1e-7 on a desktop CPU).

The carry (``ControllerState``) is an immutable NamedTuple: ``step`` returns a new one.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
from typing import Any, Dict, List, NamedTuple, Sequence, Tuple

import numpy as np

FORMAT = "mcarl-deploy/1"
MANIFEST, WEIGHTS, CHECK = "policy.json", "weights.npz", "check.npz"
STATE_SIZE = 45
CHECK_ATOL = 1e-4  # action units and rad (the PD target); float32 round-off is ~1e-6
SENSORS = ("gyro", "gravity", "q", "qd", "command")
_SHAPES = {"gyro": (3,), "gravity": (3,), "q": (12,), "qd": (12,), "command": (3,)}


def _act(name: str):
    f = {"elu": lambda x: np.where(x > 0, x, np.expm1(np.minimum(x, 0))),
         "relu": lambda x: np.maximum(x, 0),
         "tanh": np.tanh,
         "silu": lambda x: x / (1 + np.exp(-x))}
    if name not in f:
        raise ValueError(f"{MANIFEST}: network.activation {name!r}: allowed values are "
                         f"{tuple(f)}")
    return f[name]


class Bundle(NamedTuple):
    """A loaded bundle: the manifest and the float32 arrays ``step`` uses."""

    manifest: Dict[str, Any]
    layers: Dict[str, List[Tuple[np.ndarray, np.ndarray]]]  # "adapt", "morph_enc", "actor"
    norm: Dict[str, Tuple[np.ndarray, np.ndarray]]  # part -> (mean, std)
    z_fixed: Any           # [...] the concatenated encoder / morph-latent input (None: none)
    q_default: np.ndarray  # (12,)
    scale: np.ndarray      # (12,) rad per action unit
    obs_scale: np.ndarray  # (45,) multiplies the raw state entries (1 for gravity / action)
    dt: float

    @property
    def history_len(self) -> int:
        return int(self.manifest["observation"]["history_len"])


class ControllerState(NamedTuple):
    """The controller's carry between policy steps."""

    history: np.ndarray      # (H, 45) float32, oldest first
    last_action: np.ndarray  # (12,) float32
    phase: np.float32        # gait clock phase in [0, 1)
    started: bool            # False until the first step (which fills the history)


def _layers(w, prefix: str) -> List[Tuple[np.ndarray, np.ndarray]]:
    out, i = [], 0
    while f"{prefix}/{i}/kernel" in w:
        out.append((np.asarray(w[f"{prefix}/{i}/kernel"], np.float32),
                    np.asarray(w[f"{prefix}/{i}/bias"], np.float32)))
        i += 1
    return out


def load(path: str) -> Bundle:
    """Read a bundle directory (``policy.json`` + ``weights.npz``); ValueError on a bundle of
    another format or with missing arrays."""
    mpath = os.path.join(path, MANIFEST)
    if not os.path.isfile(mpath):
        raise ValueError(f"{path}: no {MANIFEST} (not an mcarl deploy bundle; make one with "
                         "launch/export.py)")
    with open(mpath) as f:
        man = json.load(f)
    if man.get("format") != FORMAT:
        raise ValueError(f"{mpath}: format {man.get('format')!r}; this controller reads "
                         f"{FORMAT!r}")
    try:
        net, obs, ctl = man["network"], man["observation"], man["control"]
        for sec, keys in (("network", ("activation", "use_latent", "encoder_parts")),
                          ("observation", ("history_len", "clip", "scales", "normalized_parts")),
                          ("control", ("q_default", "action_scale_per_joint", "clip_actions",
                                       "kp", "kd", "motor_strength",
                                       "torque_limits_per_joint")),
                          ("normalizer", ("clip",))):
            for k in keys:
                _ = man[sec][k]
        _ = man["dt"]
    except (KeyError, TypeError) as err:
        raise ValueError(f"{mpath}: the manifest lacks {err}") from None
    wpath = os.path.join(path, WEIGHTS)
    if not os.path.isfile(wpath):
        raise ValueError(f"{path}: no {WEIGHTS}")
    with np.load(wpath) as w:
        want = ([f"norm/{k}/{x}" for k in obs["normalized_parts"] for x in ("mean", "std")]
                + [f"fixed/{k}" for k in net["encoder_parts"]])
        missing = [k for k in want if k not in w]
        if missing:
            raise ValueError(f"{wpath}: missing arrays {missing}")
        layers = {k: _layers(w, k) for k in ("adapt", "morph_enc", "actor")}
        norm = {k: (np.asarray(w[f"norm/{k}/mean"], np.float32),
                    np.asarray(w[f"norm/{k}/std"], np.float32))
                for k in obs["normalized_parts"]}
        fixed = {k: np.asarray(w[f"fixed/{k}"], np.float32) for k in net["encoder_parts"]}
    if not layers["actor"]:
        raise ValueError(f"{path}/{WEIGHTS}: no actor layers")
    if net["use_latent"] and not layers["adapt"]:
        raise ValueError(f"{path}/{WEIGHTS}: the policy reads a latent but has no adapt layers")
    if net["encoder_parts"] and not layers["morph_enc"]:
        raise ValueError(f"{path}/{WEIGHTS}: encoder parts {net['encoder_parts']} but no "
                         "morph_enc layers")
    clip = float(man["normalizer"]["clip"])
    act = _act(net["activation"])
    z_fixed = None
    if net["encoder_parts"]:
        x = np.concatenate([_normed(norm, clip, k, fixed[k]).reshape(-1)
                            for k in net["encoder_parts"]])
        z_fixed = _mlp(layers["morph_enc"], x, act, activate_final=True)
    sc = obs["scales"]
    obs_scale = np.concatenate([
        np.full(3, sc["ang_vel"]), np.ones(3), np.asarray(sc["command"]),
        np.full(12, sc["dof_pos"]), np.full(12, sc["dof_vel"]), np.ones(12)]).astype(np.float32)
    return Bundle(manifest=man, layers=layers, norm=norm, z_fixed=z_fixed,
                  q_default=np.asarray(ctl["q_default"], np.float32),
                  scale=np.asarray(ctl["action_scale_per_joint"], np.float32),
                  obs_scale=obs_scale, dt=float(man["dt"]))


def _normed(norm, clip: float, k: str, x) -> np.ndarray:
    """The normaliser on part ``k`` (unchanged if it has no statistics): clip((x - mean) /
    std, +-clip), float32."""
    if k not in norm:
        return x
    mean, std = norm[k]
    return np.clip((x - mean) / std, -clip, clip).astype(np.float32)


def _mlp(layers, x, act, activate_final=False):
    x = np.asarray(x, np.float32)
    for i, (w, b) in enumerate(layers):
        x = (x @ w + b).astype(np.float32)
        if i < len(layers) - 1 or activate_final:
            x = act(x).astype(np.float32)
    return x


def reset(bundle: Bundle) -> ControllerState:
    """The carry before the first step (a new episode: robot standing, phase 0)."""
    return ControllerState(history=np.zeros((bundle.history_len, STATE_SIZE), np.float32),
                           last_action=np.zeros(12, np.float32), phase=np.float32(0.0),
                           started=False)


def _sensor(name: str, x) -> np.ndarray:
    a = np.asarray(x, np.float64)
    if a.shape != _SHAPES[name]:
        raise ValueError(f"step: {name} must have shape {_SHAPES[name]}, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"step: {name} is not finite: {a.tolist()}")
    return a.astype(np.float32)


def state_obs(bundle: Bundle, gyro, gravity, q, qd, command, last_action) -> np.ndarray:
    """The 45-D ``state`` observation (before normalisation)."""
    raw = np.concatenate([_sensor("gyro", gyro), _sensor("gravity", gravity),
                          _sensor("command", command),
                          _sensor("q", q) - bundle.q_default, _sensor("qd", qd),
                          np.asarray(last_action, np.float32)])
    clip = float(bundle.manifest["observation"]["clip"])
    return np.clip(raw * bundle.obs_scale, -clip, clip).astype(np.float32)


def step(bundle: Bundle, state: ControllerState, gyro, gravity, q, qd, command
         ) -> Tuple[ControllerState, np.ndarray, np.ndarray]:
    """One policy step: (new carry, action (12), PD target q_target (12, rad)). ValueError on
    a sensor of the wrong shape or not finite, or a non-finite action (hold the last target
    and stop the robot then)."""
    man = bundle.manifest
    net, obs_m = man["network"], man["observation"]
    act = _act(net["activation"])
    s = state_obs(bundle, gyro, gravity, q, qd, command, state.last_action)
    if state.started:
        hist = np.concatenate([state.history[1:], s[None]], axis=0)
    else:
        hist = np.broadcast_to(s, state.history.shape).astype(np.float32)
    clip = float(man["normalizer"]["clip"])

    def normed(k, x):
        return _normed(bundle.norm, clip, k, x)

    parts = [normed("state", s)]
    clock = obs_m.get("clock")
    if clock:
        ph = np.mod(state.phase + np.asarray(clock["offsets"], np.float32), np.float32(1.0))
        parts.append(normed("clock", np.sin(np.float32(2.0 * np.pi) * ph).astype(np.float32)))
    if net["use_latent"]:
        parts.append(_mlp(bundle.layers["adapt"], normed("history", hist).reshape(-1), act))
    if bundle.z_fixed is not None:
        parts.append(bundle.z_fixed)
    mu = _mlp(bundle.layers["actor"], np.concatenate(parts), act)
    if not np.all(np.isfinite(mu)):
        raise ValueError(f"step: the policy's action is not finite: {mu.tolist()}")
    ca = float(man["control"]["clip_actions"])
    a = np.clip(mu, -ca, ca).astype(np.float32)
    alpha = float(man["control"].get("action_filter", 1.0))  # bundles before it: none
    if alpha < 1.0:
        a = (np.float32(alpha) * a + np.float32(1.0 - alpha) * state.last_action
             ).astype(np.float32)
    q_target = (bundle.q_default + bundle.scale * a).astype(np.float32)
    dphase = np.float32(float(clock["frequency"]) * bundle.dt) if clock else np.float32(0.0)
    new = ControllerState(history=hist, last_action=a,
                          phase=np.float32(np.mod(state.phase + dphase, np.float32(1.0))),
                          started=True)
    return new, a, q_target


def projected_gravity(quat_wxyz) -> np.ndarray:
    """Unit gravity in the base frame, R^T (0, 0, -1), of a (w, x, y, z) base-to-world
    quaternion (normalised here)."""
    w, x, y, z = np.asarray(quat_wxyz, np.float64) / np.linalg.norm(quat_wxyz)
    # minus the third row of R (body -> world)
    return -np.array([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)])


def pd_torque(bundle: Bundle, q, qd, q_target) -> np.ndarray:
    """tau = clip(Kp ms (q_target - q) - Kd ms qd, +-tau_max) (N m, 12): the law training
    applied at every physics step."""
    c = bundle.manifest["control"]
    ms = float(c["motor_strength"])
    tau = (float(c["kp"]) * ms * (np.asarray(q_target, np.float64) - np.asarray(q, np.float64))
           - float(c["kd"]) * ms * np.asarray(qd, np.float64))
    lim = np.asarray(c["torque_limits_per_joint"], np.float64)
    return np.clip(tau, -lim, lim)


def clamp_command(bundle: Bundle, command) -> np.ndarray:
    """The nearest command (Euclidean in (vx, vy, wz)) inside the command cells the curriculum
    had opened by the checkpoint (``commands_trained``: the open cells' centres and their
    width; the union of those cells, not their bounding box); unchanged if the bundle has
    none."""
    tr = bundle.manifest.get("commands_trained")
    c = np.asarray(command, np.float64)
    if c.shape != (3,) or not np.all(np.isfinite(c)):
        raise ValueError(f"clamp_command: command must be 3 finite numbers, got {c.tolist()}")
    if not tr:
        return c
    centers = np.asarray(tr["cell_centers"], np.float64)
    half = 0.5 * np.asarray(tr["cell_width"], np.float64)
    inside = np.clip(c, centers - half, centers + half)  # [K, 3]: c clipped into each cell
    return inside[int(np.argmin(np.sum((inside - c) ** 2, axis=1)))]


def check(path: str, atol: float = CHECK_ATOL) -> Dict[str, Any]:
    """Replay the bundle's recorded sensor readings (``check.npz``) through ``step`` and compare
    with the JAX policy's actions on them: dict(max_abs_error, steps, atol, ok)."""
    b = load(path)
    cpath = os.path.join(path, CHECK)
    if not os.path.isfile(cpath):
        raise ValueError(f"{path}: no {CHECK}")
    with np.load(cpath) as c:
        missing = [k for k in SENSORS + ("action", "q_target") if k not in c]
        if missing:
            raise ValueError(f"{cpath}: missing arrays {missing}")
        rec = {k: np.asarray(c[k]) for k in SENSORS + ("action", "q_target")}
    E, T = rec["action"].shape[:2] if rec["action"].ndim == 3 else (0, 0)
    for k, v in rec.items():
        want = (E, T) + (_SHAPES[k] if k in _SHAPES else (12,))
        if v.shape != want or E * T == 0:
            raise ValueError(f"{cpath}: {k} has shape {v.shape}, expected {want} with at "
                             "least one step")
    err = 0.0
    for e in range(E):  # one rollout per recorded command
        s = reset(b)
        for t in range(T):
            s, a, q_target = step(b, s, *(rec[k][e, t] for k in SENSORS))
            d = np.concatenate([np.abs(a - rec["action"][e, t]),
                                np.abs(q_target - rec["q_target"][e, t])])
            err = float("nan") if not np.all(np.isfinite(d)) else max(err, float(d.max()))
            if not math.isfinite(err):  # a record that is not finite: a failed check
                break
        if not math.isfinite(err):
            break
    ok = bool(math.isfinite(err) and err <= atol)
    return dict(max_abs_error=err, steps=E * T, atol=float(atol), ok=ok)


def main(argv: Sequence[str] = None) -> int:
    p = argparse.ArgumentParser(description="mcarl deploy bundle: NumPy policy controller")
    p.add_argument("--check", metavar="BUNDLE", help="replay the bundle's check.npz and compare "
                   "with the JAX policy's actions (exit 1 if they differ by more than --atol)")
    p.add_argument("--atol", type=float, default=CHECK_ATOL)
    args = p.parse_args(argv)
    if not args.check:
        p.print_help()
        return 2
    r = check(args.check, args.atol)
    verdict = "ok" if r["ok"] else "FAILED"
    print(f"{args.check}: {r['steps']} policy steps, max |action, PD target - JAX's| = "
          f"{r['max_abs_error']:.2e} (tolerance {r['atol']:.0e}): {verdict}")
    return 0 if r["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
