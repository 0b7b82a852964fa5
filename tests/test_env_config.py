"""Config validation, command sampler and pure observation helpers (no env compile)."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mcarl.envs import commands, default_config, observations as obs, validate
from mcarl.envs import factors


@pytest.mark.parametrize("edit, field", [
    (lambda c: setattr(c, "robot", "spot"), "robot"),
    (lambda c: setattr(c, "morph_mode", "sometimes"), "morph_mode"),
    (lambda c: setattr(c, "morph_preset", "wide"), "morph_preset"),
    (lambda c: setattr(c, "decimation", 0), "decimation"),
    (lambda c: setattr(c, "history_len", 0), "history_len"),
    (lambda c: setattr(c.command, "low", (2.0, -1.0, -1.0)), "command.low/high[vx]"),
    (lambda c: setattr(c.factors, "payload", (3.0, -1.0)), "factors.payload"),
    (lambda c: setattr(c.factors, "restitution", (0.0, 1.5)), "factors.restitution"),
    (lambda c: setattr(c.factors, "leg_inertia", (0.0, 2.0)), "factors.leg_inertia"),
    (lambda c: setattr(c.factors, "trunk_inertia", (-1.0, 1.0)), "factors.trunk_inertia"),
    (lambda c: setattr(c.factors, "default_pose", (-0.6, 0.2)), "factors.default_pose"),
    (lambda c: setattr(c.factors, "leg_com", (0.0, 0.2)), "factors.leg_com"),
    (lambda c: setattr(c.factors, "damping_zero_prob", 1.5), "factors.damping_zero_prob"),
    (lambda c: setattr(c, "action_filter", 0.0), "action_filter: must be in"),
    (lambda c: setattr(c, "action_filter", 1.5), "action_filter"),
    (lambda c: setattr(c, "action_filter", float("nan")), "action_filter"),
    (lambda c: setattr(c.termination, "contact_bodies", ("tail",)),
     "termination.contact_bodies"),
    (lambda c: c.rewards.scales.update({"moonwalk": 1.0}), "rewards.scales"),
    (lambda c: setattr(c.rewards, "tracking_sigma", 0.0), "rewards.tracking_sigma"),
    (lambda c: setattr(c.rewards, "tracking_sigma_fine", -1.0), "rewards.tracking_sigma_fine"),
    (lambda c: setattr(c, "frictionloss_model", "tanh"), "frictionloss_model.*rows"),
    (lambda c: setattr(c, "frictionloss_delta", 0.0), "frictionloss_delta"),
    (lambda c: setattr(c.rewards, "negative_sigma", -0.02), "rewards.negative_sigma"),
    (lambda c: setattr(c.terrain, "amplitude", -0.01), "terrain.amplitude"),
    (lambda c: setattr(c.terrain, "amplitude", 0.5), "terrain.amplitude"),
    (lambda c: setattr(c.terrain, "spacing", 0.0), "terrain.spacing"),
    (lambda c: setattr(c.terrain, "flat_half_width", float("nan")), "terrain.flat_half_width"),
    (lambda c: setattr(c.terrain, "flat_half_width", 0.1), "terrain.flat_half_width"),
    (lambda c: setattr(c.terrain, "slope", -5.0), "terrain.slope"),
    (lambda c: setattr(c.terrain, "slope", 40.0), "terrain.slope"),
    # the ji22-style product with the clip of the plain sum (default only_positive = True)
    (lambda c: setattr(c.rewards, "negative_sigma", 0.02), "rewards.only_positive = False"),
])
def test_validate_names_field(edit, field):
    c = default_config()
    validate(c)
    edit(c)
    with pytest.raises(ValueError, match=field.replace("[", r"\[").replace("]", r"\]")):
        validate(c)


def test_env_rejects_bad_config_before_compile():
    from mcarl.envs import JoystickEnv
    c = default_config()
    c.robot = "spot"
    with pytest.raises(ValueError, match="robot"):
        JoystickEnv(c)


def test_uniform_sampler_range_and_bins():
    lo, hi = (-1.0, -0.5, -2.0), (3.0, 0.5, 2.0)
    s = commands.make_uniform_sampler(lo, hi, bins=(4, 2, 2))
    cmd, b = jax.vmap(s)(jax.random.split(jax.random.PRNGKey(0), 4096))
    cmd, b = np.asarray(cmd), np.asarray(b)
    assert cmd.shape == (4096, 3) and b.dtype == np.int32
    assert np.all(cmd >= np.array(lo)) and np.all(cmd <= np.array(hi))
    # bins by hand: vx cell width 1.0, vy 0.5, wz 2.0
    cx = np.clip(np.floor(cmd[:, 0] + 1.0), 0, 3)
    cy = np.clip(np.floor((cmd[:, 1] + 0.5) / 0.5), 0, 1)
    cz = np.clip(np.floor((cmd[:, 2] + 2.0) / 2.0), 0, 1)
    np.testing.assert_array_equal(b, (cx * 4 + cy * 2 + cz).astype(np.int32))
    assert set(np.unique(b)) == set(range(16))
    with pytest.raises(ValueError, match="min > max"):
        commands.make_uniform_sampler((1.0, 0.0, 0.0), (0.0, 1.0, 1.0))


def test_history_helpers():
    o = jnp.arange(45.0)
    h = obs.history_init(o, 3)
    assert h.shape == (3, 45) and np.all(np.asarray(h) == np.asarray(o))
    h2 = obs.history_push(h, o + 100)
    np.testing.assert_array_equal(h2[:2], h[1:])
    np.testing.assert_array_equal(h2[-1], o + 100)


def test_state_obs_layout_and_noise_bounds():
    c = default_config().obs
    w, g, cmd = jnp.array([1.0, 2.0, 3.0]), jnp.array([0.0, 0.0, -1.0]), jnp.array([1.0, 0.5, 2.0])
    qr, qd, la = jnp.full(12, 0.1), jnp.full(12, 10.0), jnp.full(12, -0.3)
    key = jax.random.PRNGKey(1)
    c.add_noise = False
    s = obs.state_obs(w, g, cmd, qr, qd, la, c, obs.noise_amplitudes(c), key)
    assert s.shape == (45,) and "lin_vel" not in obs.STATE_LAYOUT  # not measured on a robot
    L = obs.STATE_LAYOUT
    np.testing.assert_allclose(s[L["ang_vel"]], [0.25, 0.5, 0.75])
    np.testing.assert_allclose(s[L["gravity"]], [0, 0, -1])
    np.testing.assert_allclose(s[L["command"]], [2.0, 1.0, 0.5])
    np.testing.assert_allclose(s[L["dof_pos"]], 0.1, rtol=1e-6)
    np.testing.assert_allclose(s[L["dof_vel"]], 0.5, rtol=1e-6)
    np.testing.assert_allclose(s[L["last_action"]], -0.3, rtol=1e-6)
    c.add_noise = True
    amp = obs.noise_amplitudes(c)
    # legged_gym: noise = noise_scale * noise_level * obs_scale
    np.testing.assert_allclose(amp[L["ang_vel"]], 0.2 * 0.25)
    np.testing.assert_allclose(amp[L["dof_vel"]], 1.5 * 0.05)
    np.testing.assert_allclose(amp[L["gravity"]], 0.05)
    np.testing.assert_allclose(amp[L["dof_pos"]], 0.01)
    assert np.all(amp[L["command"]] == 0) and np.all(amp[L["last_action"]] == 0)
    noisy = jax.vmap(lambda k: obs.state_obs(w, g, cmd, qr, qd, la, c, amp, k))(
        jax.random.split(key, 2000))
    dev = np.abs(np.asarray(noisy) - np.asarray(s))
    assert np.all(dev <= amp + 1e-6)
    assert np.all(dev.max(0)[amp > 0] > 0.9 * amp[amp > 0])


def test_privileged_normalisation():
    r = factors.ranges_from_config(default_config().factors)
    f = {"friction": jnp.float32(r["friction"][1]), "restitution": jnp.float32(r["restitution"][0]),
         "payload": jnp.float32(1.0), "com_displacement": jnp.array([0.0, 0.1, -0.1]),
         "motor_strength": jnp.full(12, 1.0), "damping": jnp.array([0.0, 1.0, 2.0]),
         "frictionloss": jnp.array([2.0, 0.0, 1.0]), "armature": jnp.array([0.3, 2.5, 1.4]),
         "latency": jnp.float32(0.01), "contact_softness": jnp.float32(1.0)}
    v = jnp.array([0.5, -0.25, 0.1])
    p = np.asarray(obs.privileged_obs(f, r, v, 2.0))
    L = obs.PRIVILEGED_LAYOUT
    assert p.shape == (32,) and obs.PRIVILEGED_SIZE == 32
    np.testing.assert_allclose(p[:3], [1.0, -1.0, 0.0], atol=1e-6)  # payload 1 in [-1, 3] -> 0
    np.testing.assert_allclose(p[3:6], [0.0, 1.0, -1.0], atol=1e-6)
    np.testing.assert_allclose(p[L["motor_strength"]], 0.0, atol=1e-6)
    # joint model scales: damping / frictionloss in [0, 2], armature in [0.3, 2.5]
    np.testing.assert_allclose(p[L["damping"]], [-1.0, 0.0, 1.0], atol=1e-6)
    np.testing.assert_allclose(p[L["frictionloss"]], [1.0, -1.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(p[L["armature"]], [-1.0, 1.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(p[L["latency"]], [0.0], atol=1e-6)  # 10 ms in [0, 20] ms
    np.testing.assert_allclose(p[L["contact_softness"]], [1.0], atol=1e-6)
    np.testing.assert_allclose(p[L["lin_vel"]], [1.0, -0.5, 0.2], atol=1e-6)


def test_restitution_mapping():
    # e = exp(-zeta pi / sqrt(1 - zeta^2)) inverts the mapping
    for e in (0.05, 0.3, 0.5, 0.9):
        z = float(factors.restitution_to_dampratio(e))
        np.testing.assert_allclose(np.exp(-z * np.pi / np.sqrt(1 - z * z)), e, rtol=1e-4)
    assert float(factors.restitution_to_dampratio(0.0)) == 1.0


def test_pushes_on_at_the_cpu_run_scales_only():
    """Pushes are trained at the quickstart and long scales (mcarl/config.py: _cpu_pushes), not
    in the paper's recipe, the test scale or the env's own default."""
    from mcarl import config as mcfg

    for variant in mcfg.VARIANTS:
        for scale, on in (("quickstart", True), ("long", True), ("paper", False),
                          ("test", False)):
            c = mcfg.make(variant, scale)
            assert (c.env.push.interval_s, c.env.push.max_vel_xy) == (
                (10.0, 1.0) if on else (0.0, 1.0)), (variant, scale)
    assert default_config().push.interval_s == 0.0


def test_evaluation_backend_per_scale_and_for_older_runs():
    """The CPU scales evaluate in MuJoCo C, the paper and test scales in MJX; a run written
    before eval.backend existed reads as MJX (what it was evaluated in), not today's default;
    evaluation env configs have no training pushes."""
    from mcarl import api
    from mcarl import config as mcfg

    assert {s: mcfg.make("p3", s).eval.backend for s in ("quickstart", "long", "paper", "test")} \
        == {"quickstart": "mujoco", "long": "mujoco", "paper": "mjx", "test": "mjx"}
    d = api._jsonable(mcfg.make("p3", "quickstart").to_dict())
    assert api.config_from_dict(d).eval.backend == "mujoco"
    del d["eval"]["backend"]
    assert api.config_from_dict(d).eval.backend == "mjx"
    qs = mcfg.make("p3", "quickstart")
    assert qs.env.push.interval_s > 0
    assert api.env_config_for("go2", qs.env).push.interval_s == 0.0
    assert api.env_config_for("go2", qs.env, noisy=True).push.interval_s == qs.env.push.interval_s
    qs.env.terrain.amplitude = 0.04  # a run trained on uneven ground is evaluated on the floor
    qs.env.terrain.slope = 10.0      # ... and one trained on ramps on the level floor
    assert api.env_config_for("go2", qs.env).terrain.amplitude == 0.0
    assert api.env_config_for("go2", qs.env).terrain.slope == 0.0


def test_damping_zero_prob_zeroes_whole_episodes_and_nothing_else():
    """``factors.damping_zero_prob`` of the episodes draw damping scales 0 on all three joint
    types; every other draw (and the damping of the other episodes) is that of p = 0."""
    r = factors.ranges_from_config(default_config().factors)
    r["damping"] = (0.5, 2.0)  # never 0 by itself
    keys = jax.random.split(jax.random.PRNGKey(5), 2000)
    base = jax.vmap(lambda k: factors.sample(k, r))(keys)
    assert jax.tree_util.tree_all(jax.tree_util.tree_map(
        lambda a, b: bool(jnp.all(a == b)), base,
        jax.vmap(lambda k: factors.sample(k, r, 0.0))(keys)))
    p = 0.3
    got = jax.vmap(lambda k: factors.sample(k, r, p))(keys)
    d = np.asarray(got["damping"])
    zero = np.all(d == 0, axis=1)
    assert np.all(zero | np.all(d >= 0.5, axis=1))  # whole episodes, never one joint type
    n = len(keys)
    assert abs(zero.mean() - p) < 4 * np.sqrt(p * (1 - p) / n), zero.mean()
    np.testing.assert_array_equal(d[~zero], np.asarray(base["damping"])[~zero])
    for name in factors.NAMES:
        if name != "damping":
            np.testing.assert_array_equal(np.asarray(got[name]), np.asarray(base[name]))
    ones = jax.vmap(lambda k: factors.sample(k, r, 1.0))(keys[:50])
    assert float(jnp.abs(ones["damping"]).max()) == 0.0
