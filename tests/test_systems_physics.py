"""MJX physics of the generated and edited models: standing, and agreement with MuJoCo C.

* Stand: every robot, from its "home" key under its default PD (ctrl = default pose), 2 s of
  MJX: trunk height stays within [0.65, 1.0] x the home height and settles (last 0.5 s moves
  < 1 cm: MuJoCo's soft friction lets the stance creep slowly, see mjcf.SimOptions), the trunk stays upright (body z . world z > 0.97), no joint leaves its range.
  Measured (iterations 4 / ls 8): final heights go1 0.267 (home 0.322), go2 0.241 (0.322),
  a1 0.251 (0.302), mini_cheetah 0.247 (0.285); upright >= 0.993.
* MJX vs C: edited System (apply) stepped 50 times by mjx.step vs the MjModel compiled from
  to_mjcf(robot, morph, ctrl) stepped by mujoco.mj_step, same start (home pose 1 mm low so the
  front feet are unambiguously in contact). Tolerance 1e-4 on qpos (float32 vs float64;
  measured ~1e-6). The same rollout on the stale edit (constants not recomputed) is off by
  ~1e-2.
"""
import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from mcarl import systems as S
from mcarl.systems import edit

STEPS = 400  # 2 s at dt 0.005


def _rollout(sys, qpos, ctrl):
    d = mjx.make_data(sys).replace(qpos=qpos, ctrl=ctrl)

    def body(d, _):
        d = mjx.step(sys, d)
        return d, d.qpos

    return jax.lax.scan(body, d, None, length=STEPS)[1]


ROLLOUT = jax.jit(_rollout)


@pytest.fixture(scope="module")
def bases():
    return {r: (S.load_system(r), S.load_mj_model(r)) for r in S.ROBOTS}


@pytest.mark.parametrize("robot", S.ROBOTS)
def test_stands_under_default_pd(bases, robot):
    sys, mj = bases[robot]
    q = np.asarray(ROLLOUT(sys, jnp.asarray(mj.key_qpos[0], jnp.float32),
                           jnp.asarray(mj.key_ctrl[0], jnp.float32)))
    h0 = mj.key_qpos[0, 2]
    z = q[:, 2]
    up = 1 - 2 * (q[:, 4] ** 2 + q[:, 5] ** 2)
    rng = mj.jnt_range[1:]
    viol = np.maximum(rng[:, 0] - q[:, 7:], q[:, 7:] - rng[:, 1]).max()
    print(f"\n{robot}: home {h0:.4f} final {z[-1]:.4f} min {z.min():.4f} upright {up.min():.4f}")
    assert np.all(np.isfinite(q))
    assert 0.65 * h0 < z.min() and z.max() < h0 + 1e-3
    # settled up to the slow soft-contact stance creep (Go2: 5.6 mm in the last 0.5 s)
    assert abs(z[-1] - z[-100]) < 1e-2
    assert up.min() > 0.97
    assert viol < 0.0


@pytest.mark.parametrize("robot", ["go1", "mini_cheetah"])
def test_edited_physics_matches_mujoco_c(robot):
    # without the joints' dry friction: its stick / slip switches amplify float32 round-off
    # (MJX vs C differ by 1e-4-1e-3 rad after a few steps with it, by ~1e-7 without), which
    # would hide what this test measures, the derived constants of the edit
    sys0 = S.load_system(robot, frictionloss=False)
    r = S.ranges("paper")
    errs, stale_errs = [], []
    editor = jax.jit(edit.make_editor(sys0))  # one compile; eager, the edit's ops run one by one
    for seed in (1, 2):
        m, c = S.sample(jax.random.PRNGKey(seed), r)
        sys = editor(m, c)
        # committed, as the jitted editor's outputs: one compile of ROLLOUT for both
        stale = jax.device_put(edit.apply(sys0, m, c, recompute=False), jax.devices()[0])
        mj = S.load_mj_model(robot, np.asarray(m, np.float64), np.asarray(c, np.float64),
                             frictionloss=False)
        q0 = mj.key_qpos[0].copy()
        q0[2] -= 1e-3
        ctrl = mj.key_ctrl[0]
        q = np.asarray(ROLLOUT(sys, jnp.asarray(q0, jnp.float32), jnp.asarray(ctrl, jnp.float32)))
        qs = np.asarray(ROLLOUT(stale, jnp.asarray(q0, jnp.float32), jnp.asarray(ctrl, jnp.float32)))
        d = mujoco.MjData(mj)
        d.qpos[:] = q0
        d.ctrl[:] = ctrl
        for _ in range(50):
            mujoco.mj_step(mj, d)
        errs.append(np.abs(q[49] - d.qpos).max())
        stale_errs.append(np.abs(qs[49] - d.qpos).max())
    print(f"\n{robot}: |qpos_mjx - qpos_C| after 50 steps {errs}; stale constants {stale_errs}")
    assert max(errs) < 1e-4
    assert min(stale_errs) > 10 * max(errs)
