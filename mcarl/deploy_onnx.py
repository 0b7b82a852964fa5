"""The deploy bundle's policy network as an ONNX graph, for a robot's C++ / ONNX Runtime loop.

    python launch/export.py --run=runs/quickstart --robot=go2 --out=deploy/go2 --onnx
    python -m mcarl.deploy_onnx deploy/go2            # (re)write deploy/go2/policy.onnx, check it

``write(bundle_dir)`` reads a bundle (mcarl/deploy.py: ``policy.json`` + ``weights.npz``) and
writes ``policy.onnx`` beside it: the stateless part of the controller's ``step``, i.e. the
normaliser, the adaptation module, the morphology encoder (its output is a constant of the
bundle: the robot's fixed vectors) and the actor, then the action clip and the PD target.
The carry stays in the robot's loop, exactly as ``deploy.step`` keeps it:

* inputs (float32, a batch axis ``N`` first, 1 on a robot):
  ``state`` [N, 45]: ``deploy.state_obs`` (the scaled, clipped sensor readings and the last
  action); ``history`` [N, H, 45]: the last H states, oldest first, the current one last
  (``deploy.step``: H copies of the first state after ``reset``, then shifted by one per
  step); ``clock`` [N, 4]: sin(2 pi ((phase + offset_i) mod 1)), only if the bundle's policy
  has a gait clock (``policy.json`` ``observation.clock``).
* outputs: ``action`` [N, 12] (clipped at +-``clip_actions``; with the manifest's
  ``control.action_filter`` alpha < 1 then alpha * clipped + (1 - alpha) * the last action
  read from ``state``'s last-action entries, as ``deploy.step``; feed it back as the next
  state's last action) and ``q_target`` [N, 12] = ``q_default + action_scale_per_joint *
  action`` (rad), the PD target.

The graph is built from the bundle, not from the JAX policy, so it is the same function as the
NumPy controller by construction, and ``check`` measures that: it replays the bundle's
``check.npz`` through the NumPy controller, feeds the same states, histories and clocks to
ONNX Runtime and compares the actions and PD targets with the JAX policy's recorded ones
(``deploy.CHECK_ATOL``). ``write`` refuses to leave a graph that fails it. Needs the ``onnx``
extra (``pip install -e ".[onnx]"``: onnx to build, onnxruntime to check); a robot's computer
needs only an ONNX runtime.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tempfile
from typing import Any, Dict, List, Sequence

import numpy as np

from mcarl import deploy

ONNX_FILE = "policy.onnx"
OPSET = 17
INPUTS = ("state", "history", "clock")
OUTPUTS = ("action", "q_target")


def _need(module: str):
    try:
        return __import__(module)
    except ImportError:
        raise ImportError(f"deploy_onnx: the package {module!r} is missing; install the extra: "
                          "pip install -e \".[onnx]\"") from None


def require() -> None:
    """ImportError naming the missing package (onnx, onnxruntime) and the extra to install."""
    _need("onnx")
    _need("onnxruntime")


class _Graph:
    """A tiny builder: named float32 initialisers and nodes, fresh value names."""

    def __init__(self, helper, numpy_helper):
        self.h, self.nh = helper, numpy_helper
        self.nodes: List[Any] = []
        self.inits: List[Any] = []
        self._n = 0

    def name(self, base: str) -> str:
        self._n += 1
        return f"{base}_{self._n}"

    def const(self, base: str, value, dtype=np.float32) -> str:
        n = self.name(base)
        self.inits.append(self.nh.from_array(np.asarray(value, dtype), n))
        return n

    def op(self, kind: str, inputs: Sequence[str], base: str = None, out: str = None,
           **attrs) -> str:
        out = out or self.name(base or kind.lower())
        self.nodes.append(self.h.make_node(kind, list(inputs), [out], **attrs))
        return out

    def act(self, name: str, x: str) -> str:
        if name == "elu":
            return self.op("Elu", [x], alpha=1.0)
        if name == "relu":
            return self.op("Relu", [x])
        if name == "tanh":
            return self.op("Tanh", [x])
        if name == "silu":
            return self.op("Mul", [x, self.op("Sigmoid", [x])])
        raise ValueError(f"{deploy.MANIFEST}: network.activation {name!r}: allowed values are "
                         "('elu', 'relu', 'tanh', 'silu')")

    def mlp(self, layers, x: str, act: str, prefix: str, activate_final=False) -> str:
        for i, (w, b) in enumerate(layers):
            x = self.op("Add", [self.op("MatMul", [x, self.const(f"{prefix}{i}_W", w)]),
                                self.const(f"{prefix}{i}_b", b)])
            if i < len(layers) - 1 or activate_final:
                x = self.act(act, x)
        return x

    def normed(self, bundle: deploy.Bundle, k: str, x: str) -> str:
        """``deploy._normed``: clip((x - mean) / std, +-clip) where the part has statistics."""
        if k not in bundle.norm:
            return x
        mean, std = bundle.norm[k]
        clip = float(bundle.manifest["normalizer"]["clip"])
        y = self.op("Div", [self.op("Sub", [x, self.const(f"{k}_mean", mean)]),
                            self.const(f"{k}_std", std)])
        return self.op("Clip", [y, self.const("lo", -clip), self.const("hi", clip)])


def build(bundle: deploy.Bundle):
    """The ONNX ModelProto of a loaded bundle's policy (see the module docstring)."""
    onnx = _need("onnx")
    from onnx import TensorProto, helper, numpy_helper

    man = bundle.manifest
    net, obs = man["network"], man["observation"]
    H, S = bundle.history_len, deploy.STATE_SIZE
    clock = obs.get("clock")
    g = _Graph(helper, numpy_helper)
    ins = [helper.make_tensor_value_info("state", TensorProto.FLOAT, ["N", S]),
           helper.make_tensor_value_info("history", TensorProto.FLOAT, ["N", H, S])]
    parts = [g.normed(bundle, "state", "state")]
    if clock:
        n_clock = len(clock["offsets"])
        ins.append(helper.make_tensor_value_info("clock", TensorProto.FLOAT, ["N", n_clock]))
        parts.append(g.normed(bundle, "clock", "clock"))
    if net["use_latent"]:
        h = g.normed(bundle, "history", "history")
        h = g.op("Reshape", [h, g.const("flat", [-1, H * S], np.int64)])
        parts.append(g.mlp(bundle.layers["adapt"], h, net["activation"], "adapt"))
    if bundle.z_fixed is not None:
        z = np.asarray(bundle.z_fixed, np.float32).reshape(1, -1)
        batch = g.op("Slice", [g.op("Shape", ["state"]), g.const("s0", [0], np.int64),
                               g.const("s1", [1], np.int64)])
        shape = g.op("Concat", [batch, g.const("zdim", [z.shape[1]], np.int64)], axis=0)
        parts.append(g.op("Expand", [g.const("z_fixed", z), shape]))
    x = g.op("Concat", parts, axis=-1) if len(parts) > 1 else parts[0]
    mu = g.mlp(bundle.layers["actor"], x, net["activation"], "actor")
    ca = float(man["control"]["clip_actions"])
    alpha = float(man["control"].get("action_filter", 1.0))
    if alpha < 1.0:  # the low-pass on the state's last action (deploy.step)
        lo, hi = obs["state_layout"]["last_action"]
        last = g.op("Slice", ["state", g.const("la0", [lo], np.int64),
                              g.const("la1", [hi], np.int64), g.const("lax", [1], np.int64)])
        a = g.op("Clip", [mu, g.const("alo", -ca), g.const("ahi", ca)])
        a = g.op("Add", [g.op("Mul", [a, g.const("alpha", alpha)]),
                         g.op("Mul", [last, g.const("one_minus_alpha", 1.0 - alpha)])],
                 out="action")
    else:
        a = g.op("Clip", [mu, g.const("alo", -ca), g.const("ahi", ca)], out="action")
    g.op("Add", [g.const("q_default", bundle.q_default),
                 g.op("Mul", [a, g.const("scale", bundle.scale)])], out="q_target")
    outs = [helper.make_tensor_value_info(k, TensorProto.FLOAT, ["N", 12]) for k in OUTPUTS]
    graph = helper.make_graph(g.nodes, "mcarl_policy", ins, outs, initializer=g.inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)],
                              producer_name="mcarl")
    model.doc_string = (f"mcarl deployed (student) policy for {man.get('robot')}: inputs "
                        f"{[i.name for i in ins]}, outputs {list(OUTPUTS)}; mcarl/deploy_onnx.py")
    onnx.checker.check_model(model)
    return model


def _replay(bundle: deploy.Bundle, path: str, atol: float):
    """The NumPy controller on the bundle's check.npz: the graph's inputs at every step, the
    JAX policy's recorded actions and PD targets, and the NumPy controller's own check."""
    own = deploy.check(path, atol)  # also the record's validation: ValueError naming it
    with np.load(os.path.join(path, deploy.CHECK)) as c:
        rec = {k: np.asarray(c[k]) for k in deploy.SENSORS + ("action", "q_target")}
    clock = bundle.manifest["observation"].get("clock")
    feeds: Dict[str, list] = {k: [] for k in INPUTS}
    E, T = rec["action"].shape[:2]
    for e in range(E):
        s = deploy.reset(bundle)
        for t in range(T):
            sensors = [rec[k][e, t] for k in deploy.SENSORS]
            if clock:
                ph = np.mod(s.phase + np.asarray(clock["offsets"], np.float32), np.float32(1))
                feeds["clock"].append(np.sin(np.float32(2 * np.pi) * ph).astype(np.float32))
            s, _, _ = deploy.step(bundle, s, *sensors)
            feeds["state"].append(s.history[-1])  # the step's state is its history's last
            feeds["history"].append(s.history)
    feeds = {k: np.stack(v).astype(np.float32) for k, v in feeds.items() if v}
    want = {k: rec[k].reshape(E * T, 12) for k in OUTPUTS}
    return feeds, want, own


def check(path: str, atol: float = deploy.CHECK_ATOL) -> Dict[str, Any]:
    """Run ``<path>/policy.onnx`` in ONNX Runtime on the bundle's recorded steps: dict(
    max_abs_error (against the JAX policy's actions and PD targets), steps, atol, ok)."""
    ort = _need("onnxruntime")
    bundle = deploy.load(path)
    fpath = os.path.join(path, ONNX_FILE)
    if not os.path.isfile(fpath):
        raise ValueError(f"{path}: no {ONNX_FILE} (write it with python -m mcarl.deploy_onnx "
                         f"{path})")
    feeds, want, own = _replay(bundle, path, atol)
    sess = ort.InferenceSession(fpath, providers=["CPUExecutionProvider"])
    names = [i.name for i in sess.get_inputs()]
    got = sess.run(list(OUTPUTS), {k: feeds[k] for k in names})
    d = np.concatenate([np.abs(g - want[k]).ravel() for g, k in zip(got, OUTPUTS)])
    err = float(d.max()) if np.all(np.isfinite(d)) else float("nan")
    return dict(max_abs_error=err, steps=int(feeds["state"].shape[0]), atol=float(atol),
                ok=bool(math.isfinite(err) and err <= atol), inputs=names, numpy_check=own)


def write(path: str, atol: float = deploy.CHECK_ATOL) -> Dict[str, Any]:
    """Write ``<path>/policy.onnx`` for the bundle at ``path`` and check it (``check``); a
    graph that fails the check is not left in the bundle (ValueError). Records the result in
    the manifest's ``onnx`` entry and returns it."""
    require()
    onnx = _need("onnx")
    bundle = deploy.load(path)
    model = build(bundle)
    fpath = os.path.join(path, ONNX_FILE)
    fd, tmp = tempfile.mkstemp(prefix=".policy-", suffix=".onnx", dir=path)
    os.close(fd)
    old = fpath + ".old"
    try:
        onnx.save(model, tmp)
        had = os.path.exists(fpath)
        if had:
            os.replace(fpath, old)
        os.replace(tmp, fpath)
        res = check(path, atol)
        own = res["numpy_check"]
        if not (res["ok"] and own["ok"]):
            os.remove(fpath)
            if had:
                os.replace(old, fpath)
            if not own["ok"]:
                raise ValueError(
                    f"{path}: the bundle's NumPy controller itself differs from the JAX "
                    f"policy's recorded actions by {own['max_abs_error']:.2e} (tolerance "
                    f"{atol:.0e}): re-export the bundle; no {ONNX_FILE} written")
            raise ValueError(f"{path}: the ONNX graph's actions differ from the JAX policy's "
                             f"by {res['max_abs_error']:.2e} (tolerance {atol:.0e}); not "
                             "written")
        if had:
            os.remove(old)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)
    mpath = os.path.join(path, deploy.MANIFEST)
    man = dict(bundle.manifest)
    man["onnx"] = dict(file=ONNX_FILE, opset=OPSET, inputs=res["inputs"], outputs=list(OUTPUTS),
                       check=dict(max_abs_error=res["max_abs_error"], steps=res["steps"],
                                  atol=res["atol"]))
    fd, mtmp = tempfile.mkstemp(prefix=".policy-", suffix=".json", dir=path)
    with os.fdopen(fd, "w") as f:
        json.dump(man, f, indent=1)
    os.chmod(mtmp, 0o644)
    os.replace(mtmp, mpath)
    return man["onnx"]


def main(argv: Sequence[str] = None) -> int:
    p = argparse.ArgumentParser(description="write (or --check) a deploy bundle's policy.onnx")
    p.add_argument("bundle")
    p.add_argument("--check", action="store_true", help="only check the existing policy.onnx")
    p.add_argument("--atol", type=float, default=deploy.CHECK_ATOL)
    args = p.parse_args(argv)
    if args.check:
        r = check(args.bundle, args.atol)
        print(f"{args.bundle}/{ONNX_FILE}: {r['steps']} policy steps in ONNX Runtime, max "
              f"|action, PD target - JAX's| = {r['max_abs_error']:.2e} (tolerance "
              f"{r['atol']:.0e}): {'ok' if r['ok'] else 'FAILED'}")
        return 0 if r["ok"] else 1
    r = write(args.bundle, args.atol)
    print(f"wrote {args.bundle}/{ONNX_FILE}: inputs {r['inputs']}, outputs {r['outputs']}; "
          f"ONNX Runtime against the JAX policy on {r['check']['steps']} steps: max "
          f"|difference| {r['check']['max_abs_error']:.2e}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
