"""Each reward term against a value computed by hand on a crafted state (no env compile)."""
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mcarl.envs import rewards as rw


def close(a, b, tol=1e-6):
    np.testing.assert_allclose(np.asarray(a, np.float64), b, rtol=tol, atol=tol)


def test_tracking():
    # v_xy = (1.0, 0.2), cmd = (0.5, -0.1): err = 0.25 + 0.09 = 0.34
    close(rw.tracking_lin_vel(jnp.array([1.0, 0.2]), jnp.array([0.5, -0.1]), 0.25),
          math.exp(-0.34 / 0.25))
    # w_z = 0.3, cmd 1.0: err 0.49
    close(rw.tracking_ang_vel(jnp.float32(0.3), jnp.float32(1.0), 0.25), math.exp(-0.49 / 0.25))
    close(rw.tracking_lin_vel(jnp.array([0.7, 0.0]), jnp.array([0.7, 0.0]), 0.25), 1.0)


def test_fine_tracking_terms_use_their_own_sigma():
    """The *_fine terms are the paper's kernels at rewards.tracking_sigma_fine: hand values at
    the small errors the paper's sigma barely sees (v 0.1 m/s, w 0.05 rad/s off)."""
    q = {"v_base": jnp.array([1.4, 0.0, 0.0]), "w_base": jnp.array([0.0, 0.0, 0.05]),
         "cmd": jnp.array([1.5, 0.0, 0.0])}
    params = dict(tracking_sigma=0.25, tracking_sigma_fine=0.02)
    out = rw.all_terms(q, params, active=("tracking_lin_vel", "tracking_ang_vel",
                                          "tracking_lin_vel_fine", "tracking_ang_vel_fine"))
    close(out["tracking_lin_vel"], math.exp(-0.01 / 0.25))       # 0.961
    close(out["tracking_lin_vel_fine"], math.exp(-0.01 / 0.02))  # 0.607
    close(out["tracking_ang_vel"], math.exp(-0.0025 / 0.25))     # 0.990
    close(out["tracking_ang_vel_fine"], math.exp(-0.0025 / 0.02))  # 0.882


def test_feet_air_time():
    air = jnp.array([0.7, 0.3, 0.02, 1.0])
    first = jnp.array([1.0, 1.0, 0.0, 0.0])
    # feet 0, 1 land: (0.7 - 0.5) + (0.3 - 0.5) = 0
    close(rw.feet_air_time(air, first, jnp.array([1.0, 0.0])), 0.0)
    # feet 0, 3 land: (0.7 - 0.5) + (1.0 - 0.5) = 0.7; feet not landing do not count
    first = jnp.array([1.0, 0.0, 0.0, 1.0])
    close(rw.feet_air_time(air, first, jnp.array([1.0, 0.0])), 0.2 + 0.5)
    # command below 0.1 m/s: no reward
    close(rw.feet_air_time(air, first, jnp.array([0.05, 0.05])), 0.0)


def test_energy_terms():
    tau = jnp.array([1.0, -2.0, 3.0] + [0.0] * 9)
    qd = jnp.array([2.0, 1.0, -1.0] + [5.0] * 9)
    p = 1 * 2 - 2 * 1 - 3 * 1  # = -3
    close(rw.energy(tau, qd), p)
    v = jnp.array([0.3, 0.4])  # |v| 0.5
    close(rw.energy_efficiency(tau, qd, v, 0.02, 1e-3), abs(p / (0.5 * 0.02 + 1e-3)), 1e-5)


def test_base_motion_terms():
    close(rw.lin_vel_z(jnp.float32(-0.5)), 0.25)
    close(rw.ang_vel_xy(jnp.array([0.3, -0.4])), 0.25)
    close(rw.orientation(jnp.array([0.1, 0.2])), 0.05)
    close(rw.base_height(jnp.float32(0.30), jnp.float32(0.34)), 0.0016, 1e-5)


def test_joint_terms():
    tau = jnp.arange(12.0)
    close(rw.torques(tau), sum(i * i for i in range(12)))
    qd = jnp.full(12, 2.0)
    close(rw.dof_vel(qd), 48.0)
    close(rw.dof_acc(qd, jnp.full(12, 1.0), 0.02), 12 * (1.0 / 0.02) ** 2, 1e-5)
    a, la = jnp.full(12, 0.5), jnp.zeros(12)
    close(rw.action_rate(a, la), 12 * 0.25)


def test_limit_terms():
    lo, hi = jnp.full(12, -1.0), jnp.full(12, 1.0)
    q = jnp.zeros(12).at[0].set(-1.5).at[1].set(1.2)
    close(rw.dof_pos_limits(q, lo, hi), 0.5 + 0.2, 1e-6)
    slo, shi = rw.soft_limits(jnp.array([0.0]), jnp.array([2.0]), 0.9)
    close(slo, 0.1)
    close(shi, 1.9)
    qd = jnp.zeros(12).at[0].set(-31.0).at[1].set(30.5).at[2].set(40.0)
    close(rw.dof_vel_limits(qd, jnp.full(12, 30.0)), 1.0 + 0.5 + 1.0)
    tau = jnp.zeros(12).at[3].set(-25.0).at[4].set(20.0)
    close(rw.torque_limits(tau, jnp.full(12, 23.7)), 1.3, 1e-5)


def test_stand_still():
    q, q0 = jnp.full(12, 0.1), jnp.zeros(12)
    close(rw.stand_still(q, q0, jnp.array([0.05, 0.0, 0.0])), 1.2, 1e-6)
    close(rw.stand_still(q, q0, jnp.array([0.05, -0.05, 0.05])), 1.2, 1e-6)
    close(rw.stand_still(q, q0, jnp.array([0.5, 0.0, 0.0])), 0.0)
    close(rw.stand_still(q, q0, jnp.array([0.0, -0.3, 0.0])), 0.0)
    # turning in place is a command: the pose is not held (legged_gym's xy-only gate would)
    close(rw.stand_still(q, q0, jnp.array([0.0, 0.0, 0.5])), 0.0)
    close(rw.stand_still(q, q0, jnp.array([0.0, 0.0, -0.5])), 0.0)


def test_contact_terms():
    f = jnp.array([[0.0, 0.0, 50.0], [30.0, 40.0, 5.0], [0.0, 0.0, 150.0], [0.0, 0.0, 0.0]])
    # foot 1: |F_xy| = 50 > 5 * 5 = 25 -> stumble
    close(rw.stumble(f), 1.0)
    close(rw.stumble(f.at[1].set(jnp.array([3.0, 4.0, 5.0]))), 0.0)
    # ||F|| over 100: foot 2 (150 -> 50)
    close(rw.feet_contact_forces(f, 100.0), 50.0, 1e-5)
    close(rw.collision(jnp.array([True, False, True])), 2.0)


def test_termination_survival():
    T, F = jnp.bool_(True), jnp.bool_(False)
    close(rw.termination(T, F), 1.0)   # failure
    close(rw.termination(T, T), 0.0)   # time-out
    close(rw.termination(F, F), 0.0)
    close(rw.survival(T, F), 0.0)
    close(rw.survival(T, T), 1.0)
    close(rw.survival(F, F), 1.0)


def test_combine_dt_clip_and_termination_after_clip():
    terms = {k: jnp.float32(0.0) for k in rw.TERMS}
    scales = {k: 0.0 for k in rw.TERMS}
    terms.update(tracking_lin_vel=jnp.float32(0.5), torques=jnp.float32(100.0),
                 termination=jnp.float32(1.0))
    scales.update(tracking_lin_vel=3.0, torques=-0.02, termination=-10.0)
    dt = 0.02
    # sum before clip: 3*0.02*0.5 - 0.02*0.02*100 = 0.03 - 0.04 = -0.01 -> clipped to 0
    total, scaled = rw.combine(terms, scales, dt, only_positive=True)
    close(scaled["tracking_lin_vel"], 0.03, 1e-6)
    close(scaled["torques"], -0.04, 1e-6)
    close(total, 0.0 + (-10.0 * 0.02), 1e-6)
    total, _ = rw.combine(terms, scales, dt, only_positive=False)
    close(total, -0.01 - 0.2, 1e-6)


def test_combine_ji22_style_scales_the_pay_by_the_costs():
    """negative_sigma > 0 (walk-these-ways only_positive_rewards_ji22_style): P exp(N / sigma),
    P / N the sums of the positive- / negative-scale terms, termination added after; where the
    clip gives 0 (costs exceed the pay) the product still ranks a smaller cost higher."""
    terms = {k: jnp.float32(0.0) for k in rw.TERMS}
    scales = {k: 0.0 for k in rw.TERMS}
    terms.update(tracking_lin_vel=jnp.float32(0.5), tracking_ang_vel=jnp.float32(0.8),
                 torques=jnp.float32(100.0), feet_phase_error=jnp.float32(0.25),
                 termination=jnp.float32(1.0))
    scales.update(tracking_lin_vel=3.0, tracking_ang_vel=1.5, torques=-0.02,
                  feet_phase_error=-4.0, termination=-10.0)
    dt = 0.02
    pos = dt * (3.0 * 0.5 + 1.5 * 0.8)                # 0.054
    neg = dt * (-0.02 * 100.0 - 4.0 * 0.25)           # -0.06
    total, scaled = rw.combine(terms, scales, dt, only_positive=False, negative_sigma=0.02)
    close(total, pos * math.exp(neg / 0.02) - 10.0 * dt, 1e-6)
    close(scaled["feet_phase_error"], -0.02, 1e-6)     # the per-term rewards stay additive
    clipped, _ = rw.combine(terms, scales, dt, only_positive=True)
    close(clipped, 0.0 - 10.0 * dt, 1e-6)              # pos + neg < 0: clipped to 0
    terms["torques"] = jnp.float32(50.0)               # half the torque cost: more reward
    better, _ = rw.combine(terms, scales, dt, only_positive=False, negative_sigma=0.02)
    assert float(better) > float(total)
    # a positive-scale term with a negative value (legged_gym's air time: sum (t_air - 0.5) at
    # touchdown) is a cost in this env: it joins N, not P
    terms.update(torques=jnp.float32(100.0), feet_air_time=jnp.float32(-0.3))
    scales["feet_air_time"] = 1.0
    total, _ = rw.combine(terms, scales, dt, only_positive=False, negative_sigma=0.02)
    close(total, pos * math.exp((neg - 0.3 * dt) / 0.02) - 10.0 * dt, 1e-6)


def test_feet_phase():
    z = jnp.array([0.0, 0.05, 0.0, 0.02])
    zt = jnp.array([0.0, 0.08, 0.0, 0.08])
    close(rw.feet_phase(z, zt, 0.01), np.exp(-(0.03**2 + 0.06**2) / 0.01), 1e-6)
    close(rw.feet_phase(zt, zt, 0.01), 1.0, 1e-7)
    close(rw.feet_phase_error(z, zt, 0.01), 1.0 - np.exp(-(0.03**2 + 0.06**2) / 0.01), 1e-6)
    close(rw.feet_phase_error(zt, zt, 0.01), 0.0, 1e-7)


def test_heading_integrates_the_yaw_rate_error_with_a_clip():
    # a constant 0.05 rad/s bias for 8 s at 50 Hz: 0.4 rad (23 deg), which the per-step
    # tracking kernel barely sees (0.99) and the heading kernel does (0.04)
    err = jnp.float32(0.0)
    for _ in range(400):
        err = rw.heading_error_update(err, jnp.float32(0.55), jnp.float32(0.5), 0.02, 0.5)
    close(err, 0.4, 1e-4)
    assert float(rw.tracking_ang_vel(0.55, 0.5, 0.25)) > 0.99
    close(rw.heading(err, 0.05), np.exp(-0.16 / 0.05), 1e-5)
    close(rw.heading(jnp.float32(0.0), 0.05), 1.0, 1e-7)
    # the clip: a robot turning the wrong way stays at -clip, and recovers at once
    for _ in range(100):
        err = rw.heading_error_update(err, jnp.float32(-1.0), jnp.float32(0.0), 0.02, 0.5)
    close(err, -0.5, 1e-7)
    close(rw.heading_error_update(err, jnp.float32(1.0), jnp.float32(0.0), 0.02, 0.5), -0.48,
          1e-6)


def test_drift_integrates_the_velocity_error_per_component():
    err = jnp.zeros(2)
    for _ in range(100):  # creeping 0.15 m/s forward and 0.3 m/s sideways for 2 s at zero command
        err = rw.drift_error_update(err, jnp.array([0.15, 0.3]), jnp.zeros(2), 0.02, 0.5)
    np.testing.assert_allclose(err, [0.3, 0.5], atol=1e-5)  # y clipped
    close(rw.drift(err, 0.05), np.exp(-(0.09 + 0.25) / 0.05), 1e-5)
    close(rw.drift(jnp.zeros(2), 0.05), 1.0, 1e-7)


def test_all_terms_keys_and_jit_vmap():
    n = 3
    key = jax.random.PRNGKey(0)
    q = {
        "v_base": jnp.ones((n, 3)), "w_base": jnp.ones((n, 3)), "gravity": jnp.ones((n, 3)),
        "cmd": jnp.ones((n, 3)), "height": jnp.ones(n), "height_target": jnp.ones(n),
        "tau": jax.random.normal(key, (n, 12)), "qdot": jnp.ones((n, 12)),
        "last_qdot": jnp.zeros((n, 12)), "q": jnp.ones((n, 12)), "q_default": jnp.zeros((n, 12)),
        "q_low": -jnp.ones((n, 12)), "q_high": jnp.ones((n, 12)), "qdot_max": jnp.ones((n, 12)),
        "tau_max": jnp.ones((n, 12)), "action": jnp.ones((n, 12)), "last_action": jnp.zeros((n, 12)),
        "air_time": jnp.ones((n, 4)), "first_contact": jnp.ones((n, 4)),
        "foot_forces": jnp.ones((n, 4, 3)), "collision_contact": jnp.zeros((n, 8), bool),
        "reset": jnp.zeros(n, bool), "timeout": jnp.zeros(n, bool),
        "foot_z": jnp.zeros((n, 4)), "foot_z_target": jnp.zeros((n, 4)),
        "heading_error": 0.1 * jnp.ones(n), "drift_error": 0.1 * jnp.ones((n, 2)),
    }
    params = dict(tracking_sigma=0.25, tracking_sigma_fine=0.02, dt=0.02, energy_eps=1e-3,
                  feet_air_time_target=0.5, min_command=0.1, max_contact_force=100.0,
                  gait_sigma=0.01, heading_sigma=0.05, drift_sigma=0.05)
    out = jax.jit(jax.vmap(lambda x: rw.all_terms(x, params)))(q)
    assert set(out) == set(rw.TERMS)
    for k, v in out.items():
        assert v.shape == (n,), k
        assert np.all(np.isfinite(np.asarray(v))), k

    # zero-scale terms are left out of the program; the totals do not change
    scales = {k: 0.0 for k in rw.TERMS}
    scales.update(torques=-0.02, stumble=-1.0, termination=-10.0, feet_phase=2.0)
    active = rw.active_terms(scales)
    assert set(active) == {"tracking_lin_vel", "tracking_ang_vel", "torques", "stumble",
                           "termination", "feet_phase"}
    some = jax.jit(jax.vmap(lambda x: rw.all_terms(x, params, active)))(q)
    assert set(some) == set(active)
    for k in active:
        np.testing.assert_array_equal(some[k], out[k])
    full = jax.vmap(lambda t: rw.combine(t, scales, 0.02, True))(out)
    part = jax.vmap(lambda t: rw.combine(t, scales, 0.02, True))(some)
    for a, b in zip(jax.tree.leaves(full), jax.tree.leaves(part)):
        np.testing.assert_allclose(a, b, rtol=0, atol=0)
    with pytest.raises(KeyError, match="torques"):
        rw.combine({k: v for k, v in some.items() if k != "torques"}, scales, 0.02, True)
    n_full = len(jax.make_jaxpr(jax.vmap(lambda x: rw.all_terms(x, params)))(q).jaxpr.eqns)
    n_some = len(jax.make_jaxpr(jax.vmap(lambda x: rw.all_terms(x, params, active)))(q).jaxpr.eqns)
    assert n_some < n_full / 2, (n_some, n_full)
