"""The programmatic API (mcarl/api.py): rollout and load_policy.

* ``rollout(None, ...)`` (zero actions): shapes, determinism for a key, no recompiles, the
  commanded command in the observations at every step, the body-frame velocity against MuJoCo's
  quaternion rotation, the README example, the morphology edit (the robot's true vector
  reproduces its own MJCF; a heavier trunk sags), clear errors before any compile.
* ``load_policy`` on a checkpoint of a real 3-iteration training run reproduces the trainer's
  ``deploy_policy`` actions on the final TrainState (run dir and step dir), jits and vmaps.

The tiny training run is shared with tests/test_evaluate.py and tests/test_sim2sim.py: this
process's run through ``tiny_run()``, its directory across xdist workers through
``tiny_workdir()``.
"""
import atexit
import functools
import os
import re
import shutil
import tempfile
import textwrap

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

import mcarl
from mcarl import api
from mcarl.systems import morphology

N, T = 2, 50  # the README example's shapes: its rollout shares the fixture's compiled function
CMD_SCALE = np.array([2.0, 2.0, 0.25])  # env default obs.command_scale (legged_gym)


@functools.lru_cache(maxsize=None)
def tiny_run():
    """A real training run: p3 at the test scale, 3 iterations, checkpoint every iteration."""
    from mcarl import config as mcfg
    from mcarl import run

    workdir = tempfile.mkdtemp(prefix="mcarl_tiny_run_")
    atexit.register(shutil.rmtree, workdir, ignore_errors=True)
    return run.train(mcfg.make("p3", "test"), workdir, progress=False)


def tiny_workdir() -> str:
    """The tiny run's directory, trained once per test session for all xdist workers.

    Modules that need only the directory (evaluate, sim2sim: ``load_policy`` reads the
    checkpoint) take it from here: the first worker to ask trains it (``tiny_run``, or reuses
    its own) and copies it into the session's cache directory (tests/conftest.py); the other
    workers wait on the lock and read the copy instead of tracing and running the trainer
    again. Without a per-session directory (``MCARL_JAX_CACHE`` set): this process's run.
    """
    import fcntl

    base = os.environ.get("MCARL_TEST_RUN_CACHE")
    if not base or not os.path.isdir(base):
        return tiny_run()["workdir"]
    shared = os.path.join(base, "tiny_run")
    with open(shared + ".lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # released when the file closes
        if not os.path.isfile(os.path.join(shared, "config.json")):
            tmp = shared + f".tmp{os.getpid()}"
            shutil.copytree(tiny_run()["workdir"], tmp)
            os.rename(tmp, shared)  # complete or absent
    return shared


def _commands():
    t = np.arange(T, dtype=np.float32)[:, None]
    i = np.arange(N, dtype=np.float32)[None, :]
    return np.stack([0.02 * t * (i + 1), -0.01 * t + 0.1 * i, 0.03 * t - 0.2 * i], -1)


@pytest.fixture(scope="module")
def zero_go2():
    cmds = _commands()
    traj = api.rollout(None, robot="go2", commands=cmds, num_envs=N, steps=T,
                       key=jax.random.PRNGKey(0))
    return cmds, jax.device_get(traj)


def test_rollout_shapes(zero_go2):
    cmds, tr = zero_go2
    assert tr.qpos0.shape == (N, 19)
    assert tr.qpos.shape == (T, N, 19) and tr.qvel.shape == (T, N, 18)
    assert tr.base_lin_vel.shape == (T, N, 3) and tr.base_ang_vel.shape == (T, N, 3)
    assert tr.actions.shape == (T, N, 12) and not np.any(tr.actions)
    assert tr.rewards.shape == tr.dones.shape == tr.terminated.shape == (T, N)
    np.testing.assert_array_equal(tr.commands, cmds)
    assert set(tr.obs) == set(api.DEFAULT_OBS_KEYS)
    assert tr.obs["state"].shape == (T, N, 45)
    m, c = morphology.robot_vectors("go2")
    np.testing.assert_allclose(tr.morph, np.tile(m, (N, 1)), rtol=1e-6)
    np.testing.assert_allclose(tr.ctrl, np.tile(c, (N, 1)), rtol=1e-6)
    np.testing.assert_array_equal(tr.obs["robot_id"][0], np.tile([0, 1.0, 0, 0], (N, 1)))
    assert tr.robot == "go2" and tr.dt == pytest.approx(0.02)
    for leaf in jax.tree.leaves(tr):
        assert np.all(np.isfinite(leaf))
    # PD to the default pose holds the robot up: no fall, trunk well above the floor
    assert not np.any(tr.terminated) and np.all(tr.qpos[:, :, 2] > 0.2)


def test_rollout_deterministic_no_recompile(zero_go2):
    cmds, tr = zero_go2
    again = jax.device_get(api.rollout(None, robot="go2", commands=cmds, num_envs=N, steps=T,
                                       key=jax.random.PRNGKey(0)))
    for a, b in zip(jax.tree.leaves(tr), jax.tree.leaves(again)):
        np.testing.assert_array_equal(a, b)
    other = jax.device_get(api.rollout(None, robot="go2", commands=cmds, num_envs=N, steps=T,
                                       key=jax.random.PRNGKey(1)))
    assert not np.allclose(other.qpos0[:, 7:], tr.qpos0[:, 7:])  # init joint noise per key
    cfg = api.env_config_for("go2")
    fn = api._rollout_fn(api.json.dumps(api._jsonable(cfg.to_dict()), sort_keys=True), N, T,
                         False, None, api.DEFAULT_OBS_KEYS, None)
    assert fn._cache_size() == 1  # three calls (two keys, new commands), one compile


def test_commands_appear_in_observations(zero_go2):
    cmds, tr = zero_go2
    np.testing.assert_allclose(tr.obs["state"][:, :, 6:9], cmds * CMD_SCALE, rtol=1e-6,
                               atol=1e-7)


def test_base_lin_vel_is_body_frame(zero_go2):
    _, tr = zero_go2
    R = np.zeros(9)
    for t in (0, T // 2, T - 1):
        for i in range(N):
            mujoco.mju_quat2Mat(R, tr.qpos[t, i, 3:7].astype(np.float64))
            v = R.reshape(3, 3).T @ tr.qvel[t, i, 0:3]
            np.testing.assert_allclose(tr.base_lin_vel[t, i], v, atol=1e-5)
            np.testing.assert_allclose(tr.base_ang_vel[t, i], tr.qvel[t, i, 3:6])


def test_readme_example(zero_go2, capsys):
    # the first code block of the module docstring (what the README shows)
    code = textwrap.dedent(api.__doc__.split("\n\n", 1)[1].split("and with a trained")[0])
    assert "mcarl.rollout(None" in code
    exec(compile(code, "README", "exec"), {})
    out = capsys.readouterr().out.split()
    assert out[0:3] == ["(50,", "2,", "19)"] and np.isfinite(float(out[3]))


def test_morphology_edit():
    m, c = morphology.robot_vectors("go2")
    own = jax.device_get(api.rollout(None, "go2", commands=[0.5, 0, 0], num_envs=N, steps=T,
                                     key=jax.random.PRNGKey(0)))
    same = jax.device_get(api.rollout(None, "go2", morph=m, ctrl=c, commands=[0.5, 0, 0],
                                      num_envs=N, steps=T, key=jax.random.PRNGKey(0)))
    # the edit with the robot's true vectors reproduces its own MJCF model (up to the float32
    # round-off of the recomputed constants, which the joints' dry friction amplifies: ~1e-3)
    np.testing.assert_allclose(same.qpos, own.qpos, atol=5e-3)
    heavy_m = np.array(m)
    heavy_m[morphology.MORPH_INDEX["base_mass"]] += 4.0
    heavy = jax.device_get(api.rollout(None, "go2", morph=heavy_m, commands=[0.5, 0, 0],
                                       num_envs=N, steps=T, key=jax.random.PRNGKey(0)))
    np.testing.assert_allclose(heavy.morph[0], heavy_m, rtol=1e-6)
    r = morphology.ranges("paper")
    want = np.asarray(morphology.normalise(heavy_m, r.morph_low, r.morph_high))
    np.testing.assert_allclose(heavy.obs["morph"][0, 0], want, rtol=1e-5, atol=1e-6)
    # same PD gains, 4 kg more trunk: it sags lower (mean height over 0.2-0.6 s, before any
    # episode end)
    assert not np.any(heavy.dones[:30]) and not np.any(own.dones)
    assert np.all(heavy.qpos[10:30, :, 2].mean(0) < own.qpos[10:30, :, 2].mean(0) - 0.01)


def test_rollout_bad_input():
    with pytest.raises(ValueError, match="robot"):
        api.rollout(None, "spot")
    with pytest.raises(ValueError, match="commands"):
        api.rollout(None, "go1", commands=np.zeros((3, 2)), num_envs=2, steps=5)
    with pytest.raises(ValueError, match="morph"):
        api.rollout(None, "go1", morph=np.zeros(13))
    with pytest.raises(ValueError, match="num_envs"):
        api.rollout(None, "go1", num_envs=0)
    with pytest.raises(ValueError, match="policy"):
        api.rollout("runs/x", "go1")


# ------------------------------------------------------------------------------ load_policy
@pytest.fixture(scope="module")
def trained():
    return tiny_run()


def test_load_policy_matches_deploy_policy(trained):
    ts, trainer = trained["state"], trained["trainer"]
    obs = ts.env_state.obs
    want = np.asarray(trainer.deploy_policy(ts)(obs))
    assert np.std(want) > 0
    wd = trained["workdir"]
    pol = mcarl.load_policy(wd)
    assert pol.step == 3 and pol.config.variant == "p3"
    np.testing.assert_allclose(np.asarray(pol.apply(obs)), want, rtol=1e-6, atol=1e-7)
    # a step dir, the newest one: the same policy
    step_dir = os.path.join(wd, "checkpoints", "3")
    pol3 = mcarl.load_policy(step_dir)
    np.testing.assert_array_equal(np.asarray(pol3.apply(obs)), np.asarray(pol.apply(obs)))
    # privileged obs is not read (student path); perturbing it changes nothing
    obs2 = dict(obs, privileged=obs["privileged"] + 1.0)
    np.testing.assert_array_equal(np.asarray(pol.apply(obs2)), np.asarray(pol.apply(obs)))
    # jit + vmap over the env axis give the same actions
    jitted = jax.jit(lambda p, o: p.apply(o))(pol, obs)
    np.testing.assert_allclose(np.asarray(jitted), want, rtol=1e-5, atol=1e-6)
    vm = jax.vmap(pol.apply)(obs)
    np.testing.assert_allclose(np.asarray(vm), want, rtol=1e-5, atol=1e-6)
    # an older checkpoint is a different policy
    pol1 = mcarl.load_policy(wd, step=1)
    assert pol1.step == 1
    assert not np.allclose(np.asarray(pol1.apply(obs)), want)


def test_teacher_policy_path(trained):
    """policy_path="teacher": the training-time actor mean on the privileged env factors."""
    from mcarl.networks import normalize

    ts, trainer = trained["state"], trained["trainer"]
    obs = ts.env_state.obs
    pol = mcarl.load_policy(trained["workdir"], policy_path="teacher")
    assert "privileged" in pol.spec.used_keys
    sel = {k: obs[k] for k in pol.spec.used_keys}
    nobs = normalize(ts.normalizer, sel, trainer.config.norm_std_min, trainer.config.norm_clip)
    want = np.asarray(trainer.networks.actor(ts.params, nobs)[0])
    np.testing.assert_allclose(np.asarray(pol.apply(obs)), want, rtol=1e-5, atol=1e-6)
    student = np.asarray(mcarl.load_policy(trained["workdir"]).apply(obs))
    assert not np.allclose(student, want)
    obs2 = dict(obs, privileged=obs["privileged"] + 1.0)
    assert not np.allclose(np.asarray(pol.apply(obs2)), want)
    with pytest.raises(ValueError, match="policy_path"):
        mcarl.load_policy(trained["workdir"], policy_path="oracle")


def test_load_policy_errors(trained, tmp_path):
    with pytest.raises(FileNotFoundError):
        mcarl.load_policy(str(tmp_path / "nothing"))
    with pytest.raises(FileNotFoundError, match="neither"):
        mcarl.load_policy(str(tmp_path))
    with pytest.raises(ValueError, match="num_seeds"):
        mcarl.load_policy(trained["workdir"], seed=1)


def test_lazy_exports():
    import subprocess
    import sys

    code = ("import sys, mcarl; assert 'jax' not in sys.modules; "
            "assert callable(mcarl.rollout) and callable(mcarl.load_policy); "
            "assert callable(mcarl.make_env) and callable(mcarl.make_train)")
    subprocess.run([sys.executable, "-c", code], check=True)
    assert re.search("lazily", mcarl.__doc__)


def _two_seed_run(trained, other, dst):
    """A num_seeds = 2 run in ``dst``: the trained config, one checkpoint (step 3) holding the
    trained TrainState stacked with ``other``."""
    import json

    from mcarl import checkpoint as ckpt

    both = jax.tree.map(lambda a, b: jnp.stack([a, b]), trained["state"], other)
    with open(os.path.join(trained["workdir"], "config.json")) as f:
        cfg = json.load(f)
    cfg["num_seeds"] = 2
    with open(os.path.join(dst, "config.json"), "w") as f:
        json.dump(cfg, f)
    with ckpt.open_manager(os.path.join(dst, "checkpoints")) as mgr:
        ckpt.save(mgr, 3, both, {"config": cfg})


def test_load_policy_picks_seed(trained, tmp_path):
    """A num_seeds = 2 checkpoint (the trained state stacked with a changed copy): ``seed``
    picks the matching slice."""
    ts, trainer = trained["state"], trained["trainer"]
    ts2 = ts.replace(params=jax.tree.map(lambda x: 0.5 * x, ts.params))
    _two_seed_run(trained, ts2, tmp_path)
    obs = ts.env_state.obs
    for seed, state in ((0, ts), (1, ts2)):
        pol = mcarl.load_policy(str(tmp_path), seed=seed)
        np.testing.assert_allclose(np.asarray(pol.apply(obs)),
                                   np.asarray(trainer.deploy_policy(state)(obs)),
                                   rtol=1e-6, atol=1e-7)
    with pytest.raises(ValueError, match="seed"):
        mcarl.load_policy(str(tmp_path), seed=2)


def test_load_curriculum_is_the_trained_carry(trained, tmp_path):
    """load_curriculum: the curriculum carry of the final TrainState, leaf for leaf (the HACL
    model included), with the run's curriculum; an older step is the older carry; a stacked
    num_seeds = 2 checkpoint gives each seed's slice."""
    ts = trained["state"]
    cur, cs, step = mcarl.load_curriculum(trained["workdir"])
    assert step == 3 and cur.kind == "hacl"
    want = jax.tree.leaves(ts.curriculum_state)
    got = jax.tree.leaves(cs)
    assert len(got) == len(want) and all(isinstance(g, np.ndarray) for g in got)
    for g, w in zip(got, want):
        np.testing.assert_array_equal(g, np.asarray(w))
    assert cs.open.shape == (cur.grid.size,) and cs.open.any()
    _, cs1, step1 = mcarl.load_curriculum(trained["workdir"], step=1)
    assert step1 == 1 and int(cs1.step) < int(cs.step)
    # two seeds: the stored carry and a copy with other weights
    cstate2 = ts.curriculum_state.replace(weights=ts.curriculum_state.weights[::-1])
    _two_seed_run(trained, ts.replace(curriculum_state=cstate2), tmp_path)
    for seed, c in ((0, ts.curriculum_state), (1, cstate2)):
        np.testing.assert_array_equal(mcarl.load_curriculum(str(tmp_path), seed=seed)[1].weights,
                                      np.asarray(c.weights))
    with pytest.raises(ValueError, match="load_curriculum: seed=2"):
        mcarl.load_curriculum(str(tmp_path), seed=2)


# ------------------------------------------------------- policy spec, reading only the policy
def test_policy_spec_from_config_matches_trainer(trained):
    """The spec ``load_policy`` derives from config.json (checkpoints without a saved spec)
    equals the one of the training run's trainer and env, for both policy paths."""
    cfg = api.read_config(trained["workdir"])
    trainer, env = trained["trainer"], trained["env"]
    js = api.policy_spec_json(cfg)
    assert js == api.policy_spec_json(cfg, trainer, env)
    assert sorted(js["norm_keys"]) == sorted(trained["state"].normalizer.mean)
    for path in api.POLICY_PATHS:
        assert api._spec_of(js, path) == api._policy_spec(trainer, env, path)


def test_obs_sizes_without_env(trained):
    """``_obs_sizes`` (no env built) = the observation shapes of ``env.reset``, with and
    without the gait clock."""
    from mcarl.envs import JoystickEnv

    env = trained["env"]
    cfgs = [env.cfg, api.copy.deepcopy(env.cfg)]
    cfgs[1].gait.frequency = 0.0 if env.cfg.gait.frequency > 0 else 2.0
    cfgs[1].history_len = int(env.cfg.history_len) + 3
    for c, e in zip(cfgs, (env, None)):
        e = e or JoystickEnv(c)
        st = jax.eval_shape(e.reset, jax.random.PRNGKey(0))
        assert api._obs_sizes(c) == {k: tuple(v.shape) for k, v in st.obs.items()}
    assert ("clock" in api._obs_sizes(cfgs[0])) != ("clock" in api._obs_sizes(cfgs[1]))


def test_load_policy_reads_only_the_policy(trained, tmp_path, monkeypatch):
    """No env or trainer is built, and only params + normaliser are read: a checkpoint whose
    other TrainState entries have another layout (as after a change of the curriculum carry)
    loads; a policy spec in the checkpoint metadata is used (else config.json's)."""
    import json

    from mcarl import checkpoint as ckpt
    from mcarl import run
    from mcarl.envs import JoystickEnv

    ts, trainer = trained["state"], trained["trainer"]
    with open(os.path.join(trained["workdir"], "config.json")) as f:
        cfg = json.load(f)
    with open(tmp_path / "config.json", "w") as f:
        json.dump(cfg, f)
    spec = api.policy_spec_json(api.read_config(trained["workdir"]))
    state = dict(params=ts.params, normalizer=ts.normalizer, env_steps=ts.env_steps,
                 curriculum_state={"an_old_layout": jnp.zeros(3)})
    with ckpt.open_manager(tmp_path / "checkpoints") as mgr:
        ckpt.save(mgr, 2, state, {"config": cfg})  # no spec: derived from config.json
        ckpt.save(mgr, 3, state, {"config": cfg, api.POLICY_SPEC_KEY: spec})
        ckpt.save(mgr, 4, state, {"config": cfg, api.POLICY_SPEC_KEY: dict(spec, norm_clip=0.5)})

    def boom(*a, **k):
        raise AssertionError("load_policy built an env or a trainer")

    monkeypatch.setattr(JoystickEnv, "__init__", boom)
    monkeypatch.setattr(run, "make_trainer", boom)
    obs = ts.env_state.obs
    want = np.asarray(trainer.deploy_policy(ts)(obs))
    for step in (2, 3):
        pol = mcarl.load_policy(str(tmp_path), step=step)
        assert pol.step == step and pol.spec == api._policy_spec(trainer, trained["env"])
        np.testing.assert_allclose(np.asarray(pol.apply(obs)), want, rtol=1e-6, atol=1e-7)
    assert mcarl.load_policy(str(tmp_path)).spec.norm_clip == 0.5  # the saved spec counts
    # a spec whose networks do not fit the stored params: orbax is never asked to cast
    with ckpt.open_manager(tmp_path / "checkpoints") as mgr:
        hidden = list(spec["network"]["actor_hidden"])
        bad = dict(spec, network=dict(spec["network"], actor_hidden=[hidden[0] + 1] + hidden[1:]))
        ckpt.save(mgr, 5, state, {"config": cfg, api.POLICY_SPEC_KEY: bad})
    with pytest.raises(ValueError, match="shape"):
        mcarl.load_policy(str(tmp_path), step=5)


def _same(a, b, path=""):
    """Recursive equality of env attributes (arrays, pytrees, models, configs)."""
    import dataclasses as dc

    import ml_collections

    if isinstance(a, ml_collections.ConfigDict):
        assert a.to_dict() == b.to_dict(), path
    elif isinstance(a, mujoco.MjModel):
        for name in dir(a):
            x = getattr(a, name, None)
            if isinstance(x, np.ndarray):
                np.testing.assert_array_equal(x, getattr(b, name), err_msg=f"{path}.{name}")
    elif isinstance(a, (jax.Array, np.ndarray)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b), err_msg=path)
    elif isinstance(a, dict):
        assert set(a) == set(b), path
        for k in a:
            _same(a[k], b[k], f"{path}[{k!r}]")
    elif isinstance(a, (tuple, list)):
        assert len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b)):
            _same(x, y, f"{path}[{i}]")
    elif dc.is_dataclass(a) and not isinstance(a, type):
        for f in dc.fields(a):
            _same(getattr(a, f.name), getattr(b, f.name), f"{path}.{f.name}")
    elif hasattr(a, "_asdict"):
        _same(a._asdict(), b._asdict(), path)
    elif type(a).__name__ == "SysBatch":
        assert a.names == b.names, path
        _same(a.base, b.base, f"{path}.base")
    elif callable(a):  # the command sampler: a closure over the (equal) config
        assert type(a) is type(b), path
    else:
        assert a == b, path


def test_robot_env_equals_the_robots_own_env():
    """``rollout_robots`` draws each robot's episodes with ``_robot_env`` (the first robot's env
    with the robot-specific attributes rebuilt): every attribute equals a JoystickEnv built for
    that robot (a new robot-specific attribute of the env would fail here)."""
    from mcarl.envs import JoystickEnv

    template = JoystickEnv(api.env_config_for("go1"))
    for robot in ("mini_cheetah", "a1"):
        cfg = api.env_config_for(robot)
        own, light = JoystickEnv(cfg), api._robot_env(template, cfg)
        assert set(vars(own)) == set(vars(light))
        for k in vars(own):
            _same(getattr(own, k), getattr(light, k), k)
    with pytest.raises(ValueError, match="differ only in robot"):
        api._robot_env(template, api.env_config_for("a1", noisy=True))
