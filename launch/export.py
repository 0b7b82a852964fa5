"""Export a trained run's deployed policy for one robot as a NumPy deploy bundle (mcarl/export.py).

    python launch/export.py --run=runs/quickstart --robot=go2 --out=deploy/go2
    python deploy/go2/controller.py --check deploy/go2    # on the robot's computer: NumPy only
    python launch/sim2sim.py --bundle=deploy/go2          # the bundle itself in MuJoCo C
    python launch/export.py --run=runs/quickstart --robot=go2 --out=deploy/go2 --onnx
                                                          # + policy.onnx (ONNX Runtime, C++)

The bundle (``policy.json``, ``weights.npz``, ``check.npz``, ``controller.py``) holds the
student path, the observation layout and normaliser, the PD law and gains, the joint order and
limits, what training randomised and the command cells the run's curriculum had opened by
the checkpoint; mcarl/deploy.py documents the control loop. The export replays a MuJoCo C
rollout's sensor readings through the NumPy controller and refuses to write a bundle whose
actions or PD targets differ from the JAX policy's. Before a robot: ``launch/sim2sim.py`` on a vendor model
of it (with ``--latency`` and ``--obs_noise`` at the robot's own figures) and
``bench/robustness.py``.
"""
import json
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from absl import app, flags  # noqa: E402

_RUN = flags.DEFINE_string("run", None, "run dir (or checkpoint step dir) of the policy")
_SEED = flags.DEFINE_integer("seed", 0, "seed of a num_seeds > 1 run")
_STEP = flags.DEFINE_integer("step", None, "checkpoint step (default: the newest)")
_ROBOT = flags.DEFINE_enum("robot", "go1", ["go1", "go2", "a1", "mini_cheetah"],
                           "the robot the bundle is for (its default pose, gains, limits and "
                           "the morphology / control vectors the policy observes)")
_OUT = flags.DEFINE_string("out", None, "bundle directory (default: <run>/deploy_<robot>)")
_OVERWRITE = flags.DEFINE_bool("overwrite", False, "replace an existing bundle at --out")
_ONNX = flags.DEFINE_bool("onnx", False, "also write policy.onnx (the policy network as an ONNX "
                          "graph, checked in ONNX Runtime; mcarl/deploy_onnx.py; needs the "
                          "onnx extra: pip install -e \".[onnx]\")")


def main(argv):
    del argv
    from mcarl._quiet import quiet_logs

    quiet_logs()
    import mcarl
    from mcarl import api, export

    if not _RUN.value:
        raise app.UsageError("--run is required")
    run_dir, _, _ = api.resolve_checkpoint(_RUN.value)
    out = _OUT.value or os.path.join(run_dir or _RUN.value, f"deploy_{_ROBOT.value}")
    if os.path.exists(out) and not _OVERWRITE.value:  # before anything is loaded
        raise app.UsageError(f"--out {out} exists (pass --overwrite to replace it)")
    if _ONNX.value:
        from mcarl import deploy_onnx
        try:
            deploy_onnx.require()
        except ImportError as e:
            raise app.UsageError(str(e)) from None
    policy = mcarl.load_policy(_RUN.value, seed=_SEED.value, step=_STEP.value)
    cells = export.curriculum_cells(_RUN.value, seed=_SEED.value, step=policy.step)
    source = dict(run=os.path.abspath(_RUN.value), seed=_SEED.value)
    code = os.path.join(run_dir or "", "code.json")
    if run_dir and os.path.isfile(code):
        with open(code) as f:
            starts = json.load(f)
        if starts:  # the code of the run's last start (the one that wrote the checkpoint)
            source.update(commit=starts[-1].get("commit"), dirty=starts[-1].get("dirty"))
    man = export.export_policy(policy, _ROBOT.value, out, source=source,
                               commands_trained=cells, overwrite=_OVERWRITE.value,
                               onnx=_ONNX.value)
    c, box = man["check"], man["commands_trained"]
    print(f"wrote {out}: {_ROBOT.value}, checkpoint {policy.step}, the policy step "
          f"{man['dt']} s, history {man['observation']['history_len']}")
    if box:
        print(f"commands trained: {len(box['cell_centers'])} curriculum cells in vx "
              f"{box['low'][0]:.2f}..{box['high'][0]:.2f} m/s, vy {box['low'][1]:.2f}.."
              f"{box['high'][1]:.2f} m/s, wz {box['low'][2]:.2f}..{box['high'][2]:.2f} rad/s "
              "(deploy.clamp_command keeps a command inside the cells)")
    print(f"check: the NumPy controller against the JAX policy on {c['steps']} MuJoCo C policy "
          f"steps: max |action, PD target difference| {c['max_abs_error']:.1e}")
    print(f"on the robot: python {os.path.join(out, 'controller.py')} --check {out}")
    if man.get("onnx"):
        o = man["onnx"]
        print(f"ONNX: {os.path.join(out, o['file'])} (inputs {', '.join(o['inputs'])}; outputs "
              f"{', '.join(o['outputs'])}), in ONNX Runtime against the JAX policy: max "
              f"|difference| {o['check']['max_abs_error']:.1e}; python -m mcarl.deploy_onnx "
              f"--check {out}")
    print(f"the bundle in MuJoCo C: python launch/sim2sim.py --bundle={out} [--mjcf=<your "
          f"model>]; python bench/robustness.py --bundle={out}")


if __name__ == "__main__":
    app.run(main)
