"""Export a trained policy for a robot: a deploy bundle the NumPy controller (mcarl/deploy.py) runs.

    import mcarl
    from mcarl import export
    policy = mcarl.load_policy("runs/quickstart")
    export.export_policy(policy, "go2", "deploy/go2")      # or: python launch/export.py

A bundle is one robot's deployed (student) policy, everything its controller needs and nothing
that needs JAX, MuJoCo or this package (mcarl/deploy.py describes the files and the control
loop). What ``export_policy`` does:

1. Checks the arguments (robot name, the student path) before anything is built.
2. Builds the project's model of the robot (``sim2sim.prepare_model``: its true morphology
   and control vectors, or the ``morph`` / ``ctrl`` given) and takes the policy's fixed
   inputs for it -- the morph / ctrl vectors normalised with the training preset, the robot
   id -- from ``sim2sim.initial_obs``, the deployment path's own observation.
3. Writes the student path's layers (adaptation module, morph encoder, actor; the critic and
   the teacher's encoder are left out) and the observation normaliser (mean, and std =
   max(sqrt(var), std_min)) to ``weights.npz``, and the manifest ``policy.json``: joints
   (order, default pose, action scale, torque and angle limits), the PD law and its gains,
   the observation layout, scales and clip, the gait clock, the normaliser's clip, the
   network's structure, the morph / ctrl vectors (with their units), what training
   randomised (env factors, latency, sensor noise) and, if given, the command cells the
   curriculum had opened (``curriculum_cells``).
4. Records ``check.npz`` with ``sim2sim.trace``: the sensor readings of a MuJoCo C rollout of
   the JAX policy (2 s per command: standing, 0.5 and 1.0 m/s, and 0.3 m/s forward with 0.1
   m/s sideways and a 0.5 rad/s turn) and the actions and PD targets it chose from them.
5. Loads the written bundle with the NumPy controller and replays check.npz through it; a
   bundle whose actions or PD targets differ from the JAX policy's by more than
   ``deploy.CHECK_ATOL`` is not written (ValueError). The bundle is written to a temporary
   sibling directory and renamed into place (a previous bundle there is moved aside first and
   put back if the rename fails).
"""
from __future__ import annotations

import datetime
import json
import math
import os
import shutil
import tempfile
from typing import Any, Dict, Optional, Sequence

import numpy as np

from mcarl import deploy

CHECK_COMMANDS = ((0.0, 0.0, 0.0), (0.5, 0.0, 0.0), (1.0, 0.0, 0.0), (0.3, 0.1, 0.5))
CHECK_SECONDS = 2.0


def _dense_layers(tree, who: str):
    """[(kernel, bias), ...] of a flax MLP's params, in layer order."""
    node = tree["params"] if "params" in tree else tree
    if "MLP_0" in node:
        node = node["MLP_0"]
    names = sorted((k for k in node if k.startswith("Dense_")), key=lambda k: int(k[6:]))
    if not names:
        raise ValueError(f"export: no Dense layers in the {who} params ({sorted(node)})")
    return [(np.asarray(node[k]["kernel"], np.float32), np.asarray(node[k]["bias"], np.float32))
            for k in names]


def _check_args(policy, robot: str, out_dir: str, overwrite: bool) -> None:
    from mcarl.envs.config import ROBOTS

    if robot not in ROBOTS:
        raise ValueError(f"export: robot {robot!r}: allowed values are {ROBOTS}")
    if not (hasattr(policy, "spec") and hasattr(policy, "params")):
        raise ValueError(f"export: policy must be a mcarl Policy (mcarl.load_policy); got "
                         f"{type(policy).__name__}")
    if policy.spec.path != "student":
        raise ValueError(f"export: policy path {policy.spec.path!r}: only the deployable "
                         "'student' path can be exported (it reads no privileged input)")
    if not out_dir:
        raise ValueError("export: out_dir must be a directory path")
    if os.path.exists(out_dir) and not overwrite:
        raise ValueError(f"export: {out_dir} exists (pass overwrite=True / --overwrite to "
                         "replace it)")
    if os.path.exists(out_dir) and not os.path.isdir(out_dir):
        raise ValueError(f"export: {out_dir} exists and is not a directory; not replaced")
    if os.path.isdir(out_dir) and not os.path.isfile(os.path.join(out_dir, deploy.MANIFEST)) \
            and os.listdir(out_dir):
        raise ValueError(f"export: {out_dir} exists and is not a deploy bundle; not replaced")


def _check_rollout(check_commands, check_seconds) -> None:
    c = np.asarray(check_commands, np.float64)
    if c.ndim != 2 or c.shape[1] != 3 or len(c) == 0 or not np.all(np.isfinite(c)):
        raise ValueError(f"export: check_commands must be a non-empty list of finite (vx, vy, "
                         f"wz), got {check_commands!r}")
    if not (isinstance(check_seconds, (int, float)) and math.isfinite(check_seconds)
            and check_seconds >= 0.02):
        raise ValueError(f"export: check_seconds must be a finite number >= one policy step "
                         f"(0.02 s), got {check_seconds!r}")


def _cells(commands_trained) -> Optional[Dict[str, Any]]:
    """The manifest's ``commands_trained`` from dict(cell_centers=[K, 3], cell_width=[3])."""
    if commands_trained is None:
        return None
    try:
        centers = np.asarray(commands_trained["cell_centers"], np.float64)
        width = np.asarray(commands_trained["cell_width"], np.float64)
    except (KeyError, TypeError, ValueError):
        raise ValueError("export: commands_trained must be dict(cell_centers=[K, 3], "
                         f"cell_width=[3]) (curriculum cells), got {commands_trained!r}") from None
    if (centers.ndim != 2 or centers.shape[1:] != (3,) or len(centers) == 0
            or width.shape != (3,) or not np.all(np.isfinite(centers))
            or not np.all(np.isfinite(width)) or np.any(width < 0)):
        raise ValueError(f"export: commands_trained: cell_centers must be [K >= 1, 3] and "
                         f"cell_width [3] >= 0, all finite; got shapes {centers.shape}, "
                         f"{width.shape}")
    return dict(cell_centers=centers.tolist(), cell_width=width.tolist(),
                low=(centers - width / 2).min(axis=0).tolist(),
                high=(centers + width / 2).max(axis=0).tolist(),
                axes=["vx (m/s)", "vy (m/s)", "wz (rad/s)"],
                meaning="the command cells the curriculum had opened by the checkpoint "
                        "(low / high: their bounding box, which may hold cells never opened); "
                        "deploy.clamp_command moves a command into the nearest open cell")


def curriculum_cells(run: str, *, seed: int = 0, step: Optional[int] = None
                     ) -> Optional[Dict[str, Any]]:
    """``commands_trained`` of a run's checkpoint: the open cells of its curriculum carry
    (``api.load_curriculum``); None for a curriculum without cells."""
    from mcarl import api

    cur, cstate, _ = api.load_curriculum(run, seed=seed, step=step)
    grid = getattr(cur, "grid", None)
    if grid is None:
        return None
    open_ = np.asarray(cstate.open, bool)
    return dict(cell_centers=grid.centers()[open_], cell_width=grid.width)


def export_policy(policy, robot: str, out_dir: str, *, morph=None, ctrl=None,
                  commands_trained: Optional[Dict[str, Sequence[float]]] = None,
                  source: Optional[Dict[str, Any]] = None,
                  check_commands=CHECK_COMMANDS, check_seconds: float = CHECK_SECONDS,
                  overwrite: bool = False, onnx: bool = False) -> Dict[str, Any]:
    """Write the deploy bundle of ``policy`` on ``robot`` to ``out_dir``; returns the manifest
    (with ``check``: the NumPy controller's largest action difference to the JAX policy).
    ``onnx``: also ``policy.onnx`` (mcarl/deploy_onnx.py), checked in ONNX Runtime on the
    same record (the manifest's ``onnx`` entry); needs the ``onnx`` extra."""
    from mcarl import api, sim2sim
    from mcarl.envs import observations as obslib
    from mcarl.systems import morphology

    _check_args(policy, robot, out_dir, overwrite)
    _check_rollout(check_commands, check_seconds)
    if onnx:  # before anything is built: a missing extra is an ImportError naming it
        from mcarl import deploy_onnx
        deploy_onnx.require()
    box = _cells(commands_trained)
    io = sim2sim._PolicyIO(policy)  # the deployment path's view of the training config
    cfg = io.cfg
    mm = sim2sim.prepare_model(robot, morph=morph, ctrl=ctrl)
    obs0 = sim2sim.initial_obs(policy, mm)
    spec, net = policy.spec, policy.spec.network
    used = tuple(spec.used_keys)

    arrays = {}
    params = policy.params
    use_latent = bool(net.use_privileged)
    if use_latent:
        for i, (w, b) in enumerate(_dense_layers(params["adapt"]["adapt"], "adaptation")):
            arrays[f"adapt/{i}/kernel"], arrays[f"adapt/{i}/bias"] = w, b
    parts = tuple(net.encoder_parts)
    if parts:
        for i, (w, b) in enumerate(_dense_layers(params["policy"]["morph_enc"], "morph enc")):
            arrays[f"morph_enc/{i}/kernel"], arrays[f"morph_enc/{i}/bias"] = w, b
        for k in parts:
            arrays[f"fixed/{k}"] = np.asarray(obs0[k], np.float32)
    for i, (w, b) in enumerate(_dense_layers(params["policy"]["actor"], "actor")):
        arrays[f"actor/{i}/kernel"], arrays[f"actor/{i}/bias"] = w, b
    normed = [k for k in used if k in policy.normalizer.mean]
    for k in normed:
        var = np.asarray(policy.normalizer.var[k], np.float32)
        arrays[f"norm/{k}/mean"] = np.asarray(policy.normalizer.mean[k], np.float32)
        arrays[f"norm/{k}/std"] = np.maximum(np.sqrt(var), np.float32(spec.norm_std_min))

    cv = mm.ctrl
    scale = sim2sim.action_scales(cv)
    taus = [float(cv[5 + k % 3]) for k in range(12)]
    mv = mm.morph
    limits = [(float(mv[8 + 2 * (k % 3)]), float(mv[9 + 2 * (k % 3)])) for k in range(12)]
    ob = cfg.obs
    lvl = float(ob.noise_level) if ob.add_noise else 0.0
    man = dict(
        format=deploy.FORMAT, robot=robot,
        created=datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        source=dict(source or {}, checkpoint_step=int(policy.step)),
        dt=io.dt, sim_dt=float(cfg.sim_dt), decimation=int(cfg.decimation),
        joints=[dict(name=n, index=k, q_default=float(mm.q_default[k]),
                     action_scale=float(scale[k]), torque_limit=taus[k],
                     lower=limits[k][0], upper=limits[k][1])
                for k, n in enumerate(sim2sim.LEG_JOINTS)],
        conventions="joint order FR, FL, RR, RL x (hip, thigh, calf); Unitree signs: "
                    "abduction about +x, thigh and knee about +y, knee negative in stance; "
                    "base frame x forward, y left, z up",
        control=dict(
            kp=float(cv[0]), kd=float(cv[1]), motor_strength=float(cv[4]),
            clip_actions=io.clip_actions, action_filter=io.action_filter,
            q_default=[float(x) for x in mm.q_default],
            action_scale_per_joint=[float(x) for x in scale], torque_limits_per_joint=taus,
            pd_law="tau = clip(kp * motor_strength * (q_target - q) - kd * motor_strength * "
                   "qd, -torque_limit, torque_limit), at every physics step (sim_dt)"),
        observation=dict(
            history_len=io.history_len, clip=float(ob.clip),
            scales=dict(ang_vel=float(ob.ang_vel_scale),
                        command=[float(x) for x in ob.command_scale],
                        dof_pos=float(ob.dof_pos_scale), dof_vel=float(ob.dof_vel_scale)),
            state_layout={k: [s.start, s.stop] for k, s in obslib.STATE_LAYOUT.items()},
            clock=(dict(frequency=io.gait_frequency,
                        offsets=[float(o) for o in cfg.gait.offsets])
                   if "clock" in used else None),
            normalized_parts=normed),
        normalizer=dict(std_min=float(spec.norm_std_min), clip=float(spec.norm_clip)),
        network=dict(input_set=net.input_set, activation=net.activation,
                     use_latent=use_latent, encoder_parts=list(parts),
                     actor_hidden=list(net.actor_hidden), adapt_hidden=list(net.adapt_hidden),
                     morph_layers=list(net.morph_layers), latent_dim=int(net.latent_dim)),
        vectors=dict(preset=str(cfg.morph_preset),
                     morph={f: float(x) for f, x in zip(morphology.MORPH_FIELDS, mv)},
                     morph_units=dict(zip(morphology.MORPH_FIELDS, morphology.MORPH_UNITS)),
                     ctrl={f: float(x) for f, x in zip(morphology.CTRL_FIELDS, cv)},
                     ctrl_units=dict(zip(morphology.CTRL_FIELDS, morphology.CTRL_UNITS))),
        training=dict(
            # the range drawn per episode; without randomisation the nominal value (no
            # latency, clipped into the range: factors.nominal)
            latency_s=([float(x) for x in cfg.factors.latency] if cfg.factors.randomize
                       else [float(cfg.factors.latency[0])] * 2),
            factors_randomized=bool(cfg.factors.randomize),
            init_joint_noise=float(cfg.init.joint_noise),  # rad, uniform around q_default
            sensor_noise_half_width=dict(
                ang_vel_rad_s=float(ob.noise_ang_vel) * lvl,
                gravity=float(ob.noise_gravity) * lvl,
                dof_pos_rad=float(ob.noise_dof_pos) * lvl,
                dof_vel_rad_s=float(ob.noise_dof_vel) * lvl),
            env_factors=api._jsonable(cfg.factors.to_dict())),
        commands_trained=box)

    rec = sim2sim.trace(policy, mm, check_commands, seconds=check_seconds, joint_noise=0.0)
    parent = os.path.dirname(os.path.abspath(out_dir))
    os.makedirs(parent, exist_ok=True)
    tmp = tempfile.mkdtemp(prefix=".export-", dir=parent)
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o777 & ~umask)  # a plain directory's mode, not mkdtemp's 0700
    try:
        np.savez(os.path.join(tmp, deploy.WEIGHTS), **arrays)
        np.savez(os.path.join(tmp, deploy.CHECK), **rec)
        shutil.copyfile(deploy.__file__, os.path.join(tmp, "controller.py"))
        with open(os.path.join(tmp, deploy.MANIFEST), "w") as f:
            json.dump(man, f, indent=1)
        res = deploy.check(tmp)
        if not res["ok"]:
            raise ValueError(f"export: the NumPy controller's actions or PD targets differ from "
                             f"the JAX "
                             f"policy's by {res['max_abs_error']:.2e} (> {res['atol']:.0e}); "
                             "no bundle written")
        man["check"] = dict(res, commands=[list(map(float, c)) for c in check_commands],
                            seconds=float(check_seconds))
        with open(os.path.join(tmp, deploy.MANIFEST), "w") as f:
            json.dump(man, f, indent=1)
        if onnx:
            man["onnx"] = deploy_onnx.write(tmp)  # ValueError (nothing written) if it fails
        old = None
        if os.path.exists(out_dir):  # the previous bundle goes only once the new one is in
            old = tempfile.mkdtemp(prefix=".replaced-", dir=parent)
            os.rename(out_dir, os.path.join(old, "bundle"))
        try:
            os.rename(tmp, out_dir)
        except OSError:
            if old is not None:  # put the previous bundle back
                os.rename(os.path.join(old, "bundle"), out_dir)
            raise
        finally:
            if old is not None:
                shutil.rmtree(old, ignore_errors=True)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return man
