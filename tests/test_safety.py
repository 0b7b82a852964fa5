"""A training run that cannot silently go bad (mcarl/run.py, mcarl/checkpoint.py, validation).

* every numeric config field is checked against its domain before anything compiles (cheap:
  ``mcfg.validate`` only);
* a NaN in the parameters or metrics stops the run with ``run.NonFiniteError`` naming the first
  bad iteration, and the bad state is never checkpointed;
* a corrupt newest checkpoint is skipped with a warning on resume (and on ``load_policy``);
* a ``launch/train.py`` process killed with SIGKILL mid-run resumes to completion.

The in-process runs share one compiled test-scale trainer (single seed, 4 iterations).
"""
import csv
import os
import signal
import subprocess
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mcarl import checkpoint as ckpt
from mcarl import config as mcfg
from mcarl import run

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
pytestmark = pytest.mark.filterwarnings("ignore:os.fork:RuntimeWarning")
# a failed array read leaves orbax's other pending reads to call back into its closed asyncio
# loop ("Event loop is closed", unraisable): harmless noise of the corruption tests
_IGNORE_CLOSED_LOOP = pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")


# --------------------------------------------------------------------------------------------
# Domain validation (no compile)

INF, NAN = float("inf"), float("nan")
BAD_FIELDS = [
    # counts >= 1 (ppo.num_envs = 0 was a ZeroDivisionError in mcfg.ppo_config)
    ("ppo.num_envs", 0, "num_envs"),
    ("ppo.rollout_length", 0, "rollout_length"),
    ("ppo.num_epochs", 0, "num_epochs"),
    ("ppo.num_minibatches", 0, "num_minibatches"),
    ("ppo.num_devices", 0, "num_devices"),
    ("num_seeds", 0, "num_seeds"),
    ("total_env_steps", 0, "total_env_steps"),
    ("run.checkpoint_every", 0, r"run\.checkpoint_every"),
    ("run.log_every", 0, r"run\.log_every"),
    ("run.keep_checkpoints", 0, r"run\.keep_checkpoints"),
    ("run.iterations_per_call", 0, r"run\.iterations_per_call"),
    ("network.latent_dim", 0, "latent_dim"),
    ("network.actor_hidden", (32, 0), "actor_hidden"),
    ("env.decimation", 0, "decimation"),
    ("env.history_len", 0, "history_len"),
    ("env.command.bins", (0, 1, 1), r"command\.bins\[vx\]"),
    ("curriculum.n_bins", (6, 0, 6), "n_bins"),
    ("curriculum.hacl.hidden", 0, r"hacl\.hidden"),
    ("curriculum.hacl.replay_len", 0, r"hacl\.replay_len"),
    ("eval.num_envs", 0, r"eval\.num_envs"),
    # divisibility
    ("ppo.rollout_length", 7, "rollout_length.*num_minibatches"),
    ("ppo.num_devices", 64, "num_devices"),
    # rates > 0 and PPO hyperparameter domains
    ("ppo.hparams.learning_rate", -1.0, r"ppo\.hparams\.learning_rate.*\(0, inf\)"),
    ("ppo.hparams.learning_rate", 0.0, r"ppo\.hparams\.learning_rate"),
    ("ppo.hparams.learning_rate", NAN, r"ppo\.hparams\.learning_rate.*finite"),
    ("ppo.hparams.adapt_learning_rate", 0.0, r"ppo\.hparams\.adapt_learning_rate"),
    ("ppo.hparams.clip_eps", 0.0, r"ppo\.hparams\.clip_eps"),
    ("ppo.hparams.value_clip_eps", -0.2, r"ppo\.hparams\.value_clip_eps"),
    ("ppo.hparams.desired_kl", 0.0, r"ppo\.hparams\.desired_kl"),
    ("ppo.hparams.gamma", 0.0, r"ppo\.hparams\.gamma.*\(0, 1\]"),
    ("ppo.hparams.gamma", 1.01, r"ppo\.hparams\.gamma"),
    ("ppo.hparams.gae_lambda", 1.5, r"ppo\.hparams\.gae_lambda"),
    ("ppo.hparams.gae_lambda", 0.0, r"ppo\.hparams\.gae_lambda"),
    ("ppo.hparams.entropy_coef", -0.01, r"ppo\.hparams\.entropy_coef.*\[0, inf\)"),
    ("ppo.hparams.value_coef", -1.0, r"ppo\.hparams\.value_coef"),
    ("ppo.hparams.latent_reg_coef", -0.1, r"ppo\.hparams\.latent_reg_coef"),
    ("ppo.max_grad_norm", 0.0, "max_grad_norm"),
    ("ppo.lr_factor", 0.5, "lr_factor"),
    ("ppo.lr_min", 0.0, "lr_min"),
    ("ppo.lr_max", 1e-6, "lr_max"),
    ("ppo.norm_std_min", 0.0, "norm_std_min"),
    ("ppo.norm_clip", 0.0, "norm_clip"),
    ("ppo.max_std", (1.0, INF), "max_std"),
    ("ppo.max_std", (1.0, 0.0), "max_std"),
    ("network.actor_out_scale", 0.0, r"network\.actor_out_scale"),
    ("network.init_log_std", NAN, r"network\.init_log_std"),
    ("env.sim_dt", 0.0, "sim_dt"),
    ("env.sim_dt", NAN, "sim_dt"),
    ("env.episode_length_s", 0.01, "episode_length_s"),  # < one policy step (0.02 s)
    ("env.clip_actions", 0.0, "clip_actions"),
    ("env.obs.clip", 0.0, r"obs\.clip"),
    ("env.obs.lin_vel_scale", NAN, r"obs\.lin_vel_scale"),
    ("env.obs.command_scale", (2.0, 0.0, 0.25), r"obs\.command_scale\[1\]"),
    ("env.obs.noise_level", -1.0, r"obs\.noise_level"),
    ("env.obs.noise_dof_vel", -0.1, r"obs\.noise_dof_vel"),
    ("env.gait.sigma", 0.0, r"gait\.sigma"),
    ("env.gait.frequency", -1.0, r"gait\.frequency"),
    ("env.rewards.tracking_sigma", 0.0, r"rewards\.tracking_sigma"),
    ("env.rewards.energy_eps", 0.0, r"rewards\.energy_eps"),
    ("env.rewards.max_contact_force", 0.0, r"rewards\.max_contact_force"),
    ("env.rewards.min_command", -0.1, r"rewards\.min_command"),
    ("env.rewards.dof_vel_max", (30.0, 0.0, 20.0), r"rewards\.dof_vel_max\[1\]"),
    ("env.rewards.scales.energy", NAN, r"rewards\.scales\.energy"),
    ("env.termination.min_base_height", -1.0, r"termination\.min_base_height"),
    ("env.termination.max_tilt", 4.0, r"termination\.max_tilt"),
    ("env.init.joint_noise", -0.1, r"init\.joint_noise"),
    ("env.command.resample_s", -1.0, r"command\.resample_s"),
    ("env.factors.friction", (0.0, 1.0), r"factors\.friction"),
    ("env.factors.motor_strength", (0.0, 1.0), r"factors\.motor_strength"),
    ("env.factors.payload", (-1.0, INF), r"factors\.payload"),
    ("curriculum.hacl.lr", 0.0, r"hacl\.lr"),
    ("curriculum.hacl.lr", NAN, r"hacl\.lr"),
    ("curriculum.hacl.lr", INF, r"hacl\.lr"),
    ("curriculum.hacl.alpha", -0.2, r"hacl\.alpha"),
    ("curriculum.vx_max", (-INF, 6.0), "vx_max"),
    ("eval.seconds", 0.0, r"eval\.seconds"),
    ("eval.settle_seconds", 100.0, r"eval\.settle_seconds"),
    ("eval.speeds", (0.0, NAN), r"eval\.speeds"),
    # probabilities in [0, 1]
    ("ppo.student_rollout_frac", 1.5, "student_rollout_frac"),
    ("ppo.student_rollout_frac", 0.01, "student_rollout_frac.*rounds to 0"),  # of 8 envs
    ("env.factors.restitution", (0.0, 1.5), r"factors\.restitution"),
    ("env.factors.contact_softness", (0.0, 2.0), r"factors\.contact_softness"),
    ("env.gait.duty", 1.0, r"gait\.duty"),
    ("env.rewards.soft_dof_pos_limit", 1.5, r"rewards\.soft_dof_pos_limit"),
    ("curriculum.hacl.lin_threshold", 1.5, r"hacl\.lin_threshold"),
    ("curriculum.grid.step", 0.0, r"grid\.step"),
    ("eval.max_fall_rate", 1.5, "max_fall_rate"),
    ("eval.speeds_per_call", -1, r"eval\.speeds_per_call"),
    ("env.command.zero_prob", 1.5, r"command\.zero_prob"),
]


def _set(c, field, value):
    *parents, last = field.split(".")
    for p in parents:
        c = c[p]
    c[last] = value


@pytest.mark.parametrize("field, value, match", BAD_FIELDS,
                         ids=[f"{f}={v!r}" for f, v, _ in BAD_FIELDS])
def test_bad_field_fails_validation_naming_it(field, value, match):
    c = mcfg.make("p2" if field.startswith("curriculum.grid") else "p3", "test")
    mcfg.validate(c)
    _set(c, field, value)
    with pytest.raises(ValueError, match=match):
        mcfg.validate(c)


def test_divisibility_with_iterations_per_call():
    c = mcfg.make("p3", "test")  # 3 iterations, log / checkpoint every 1
    c.run.iterations_per_call = 2
    with pytest.raises(ValueError, match=r"run\.log_every.*multiple of run\.iterations_per_call"):
        mcfg.validate(c)
    c.run.log_every = c.run.checkpoint_every = 2
    with pytest.raises(ValueError, match=r"run\.iterations_per_call.*divide.*3"):
        mcfg.validate(c)
    c.total_env_steps = 8 * 8 * 4
    mcfg.validate(c)


def test_domain_edges_are_allowed():
    c = mcfg.make("p3", "test")
    for field, value in [("ppo.hparams.gamma", 1.0), ("ppo.hparams.gae_lambda", 1.0),
                         ("ppo.hparams.entropy_coef", 0.0), ("ppo.hparams.latent_reg_coef", 0.0),
                         ("ppo.student_rollout_frac", 0.0), ("ppo.lr_factor", 1.0),
                         ("env.obs.noise_level", 0.0), ("env.rewards.base_height_target", -1.0),
                         ("eval.max_fall_rate", 1.0), ("ppo.max_grad_norm", INF)]:
        _set(c, field, value)
    mcfg.validate(c)
    for scale in mcfg.SCALES:  # every shipped variant x scale stays valid
        for variant in mcfg.VARIANTS:
            mcfg.validate(mcfg.make(variant, scale))


# --------------------------------------------------------------------------------------------
# In-process runs (one compiled trainer for the module)

N_IT = 4
_MAKE_TRAINER = run.make_trainer  # the real one (tests monkeypatch run.make_trainer)


def _config(log_every=1, checkpoint_every=1):
    c = mcfg.make("p3", "test")
    c.total_env_steps = 8 * 8 * N_IT
    c.run.log_every = log_every
    c.run.checkpoint_every = checkpoint_every
    c.run.keep_checkpoints = 3
    return c


def _faulty_make_trainer(fault):
    """``run.make_trainer`` whose step applies ``fault(iteration, ts, m) -> (ts, m)``.

    The ``run`` section does not enter the compiled trainer, so the base config's trainer
    (memoised in run._TRAINERS) serves every cadence used here: one compile for the module.
    """
    real = _MAKE_TRAINER
    base = _config()

    def make(config):
        trainer, env, curriculum, hparams, init, step = real(base)

        def faulty_step(ts):
            ts, m = step(ts)
            return fault(int(ts.iteration), ts, m)

        return trainer, env, curriculum, hparams, init, faulty_step

    return make


def _nan_params_from(k):
    def fault(it, ts, m):
        if it >= k:
            ts = ts.replace(params=jax.tree.map(lambda x: x * jnp.nan, ts.params))
        return ts, m
    return fault


def _csv_iterations(workdir):
    with open(os.path.join(workdir, "metrics.csv")) as f:
        return [int(r["iteration"]) for r in csv.DictReader(f)]


def _steps(workdir):
    mgr = ckpt.make_manager(os.path.join(workdir, "checkpoints"), read_only=True)
    try:
        return ckpt.all_steps(mgr)
    finally:
        ckpt.close(mgr)


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The uninterrupted 4-iteration run (checkpoints 2, 3, 4 kept)."""
    wd = str(tmp_path_factory.mktemp("reference"))
    out = run.train(_config(), wd, progress=False)
    assert out["iterations"] == N_IT and _steps(wd) == [2, 3, 4]
    return out


def test_nan_params_stop_run_and_keep_last_good_checkpoint(reference, tmp_path, monkeypatch):
    """NaN parameters from iteration 3 on, logs / checkpoints every 2: the host sees it at 4,
    the error names 3, nothing of 3 or 4 is logged or saved; resuming continues from 2."""
    wd = str(tmp_path)
    monkeypatch.setattr(run, "make_trainer", _faulty_make_trainer(_nan_params_from(3)))
    cfg = _config(log_every=2, checkpoint_every=2)
    with pytest.raises(run.NonFiniteError, match=r"non-finite at iteration 3 \(seen at "
                       r"iteration 4\).*params \[.*\].*newest checkpoint is step 2") as e:
        run.train(cfg, wd, progress=False)
    assert (e.value.iteration, e.value.detected_at, e.value.last_checkpoint) == (3, 4, 2)
    assert _steps(wd) == [2]
    assert _csv_iterations(wd) == [2]
    mgr = ckpt.make_manager(os.path.join(wd, "checkpoints"), read_only=True)
    raw, meta = ckpt.restore(mgr)
    ckpt.close(mgr)
    assert meta["step"] == 2
    assert all(np.all(np.isfinite(x)) for x in jax.tree.leaves(raw["params"]))
    # without the fault the resumed run completes from the last good checkpoint
    monkeypatch.setattr(run, "make_trainer", _faulty_make_trainer(lambda it, ts, m: (ts, m)))
    out = run.train(cfg, wd, resume=True, progress=False)
    assert out["iterations"] == N_IT and _steps(wd) == [2, 4] and _csv_iterations(wd) == [2, 4]
    for x, y in zip(jax.tree.leaves(out["state"].params),
                    jax.tree.leaves(reference["state"].params)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def test_nan_metric_stops_run(tmp_path, monkeypatch):
    def fault(it, ts, m):
        return ts, (dict(m, loss=m["loss"] * jnp.nan) if it == 2 else m)

    monkeypatch.setattr(run, "make_trainer", _faulty_make_trainer(fault))
    with pytest.raises(run.NonFiniteError, match=r"iteration 2 .*metrics \[\"\['loss'\]\"\]"):
        run.train(_config(), str(tmp_path), progress=False)
    assert _steps(str(tmp_path)) == [1] and _csv_iterations(str(tmp_path)) == [1]


def _corrupt_step(step_dir):
    """Truncate every array data file of a saved step to half its size (a copy cut short)."""
    data = [os.path.join(d, f) for d, _, fs in os.walk(os.path.join(step_dir, "state"))
            for f in fs if os.path.basename(d) == "d"]
    assert data, step_dir
    for path in data:
        with open(path, "r+b") as f:
            f.truncate(os.path.getsize(path) // 2)


@_IGNORE_CLOSED_LOOP
def test_corrupt_newest_checkpoint_falls_back(reference, tmp_path, caplog):
    """Corrupt step 4 of a finished run: a partial (policy) restore and the resume warn naming
    it and use step 3; the resumed run re-computes iteration 4 bit for bit and saves it again."""
    wd = str(tmp_path)
    run.train(_config(), wd, progress=False)
    bad = os.path.join(wd, "checkpoints", "4")
    _corrupt_step(bad)
    # what a policy load reads (mcarl.api.load_policy: checkpoint.restore_partial)
    mgr = ckpt.make_manager(os.path.join(wd, "checkpoints"), read_only=True)
    with caplog.at_level("WARNING", logger="mcarl.checkpoint"):
        parts, meta = ckpt.restore_partial(mgr, {"params": reference["state"].params})
    ckpt.close(mgr)
    assert meta["step"] == 3
    assert any(bad in r.getMessage() for r in caplog.records)
    caplog.clear()
    with caplog.at_level("WARNING", logger="mcarl.checkpoint"):
        out = run.train(_config(), wd, resume=True, progress=False)
    msgs = [r.getMessage() for r in caplog.records]
    assert any(bad in m and "falling back to step 3" in m for m in msgs), msgs
    assert out["iterations"] == N_IT
    for x, y in zip(jax.tree.leaves(out["state"].params),
                    jax.tree.leaves(reference["state"].params)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    assert os.path.isdir(os.path.join(wd, "checkpoints", ckpt.UNREADABLE, "4"))
    assert _steps(wd) == [2, 3, 4]  # 4 saved again, readable
    mgr = ckpt.make_manager(os.path.join(wd, "checkpoints"), read_only=True)
    assert ckpt.restore_newest(mgr).step == 4
    ckpt.close(mgr)
    assert _csv_iterations(wd) == [1, 2, 3, 4]
    # every checkpoint unreadable: a clear error listing each path tried
    for s in (2, 3, 4):
        _corrupt_step(os.path.join(wd, "checkpoints", str(s)))
    with pytest.raises(ckpt.UnreadableCheckpointError, match="none of the 3 checkpoints") as e:
        run.train(_config(), wd, resume=True, progress=False)
    for s in (2, 3, 4):
        assert os.path.join(wd, "checkpoints", str(s)) in str(e.value)


def _older_code_make_trainer(term):
    """``run.make_trainer`` as if the code had no reward term ``term`` yet: its train state
    lacks the term's episode sum and metrics (the leaves a new term adds to the env state).
    The real step runs in between on the full state (the same compiled program)."""
    real = _MAKE_TRAINER
    base = _config()

    def make(config):
        trainer, env, curriculum, hparams, init, step = real(base)
        full = jax.eval_shape(init, run._keys(base))

        def strip(ts):
            es = ts.env_state
            info = dict(es.info, ep_sums={k: v for k, v in es.info["ep_sums"].items()
                                          if k != term})
            metrics = {k: v for k, v in es.metrics.items() if term not in k}
            return ts.replace(env_state=es.replace(info=info, metrics=metrics))

        def unstrip(ts):
            es, fes = ts.env_state, full.env_state
            # committed like the rest of the state, so the step's compiled program is reused
            where = es.info["ep_sums"]["feet_phase"].sharding

            def zeros(v):
                return jax.device_put(jnp.zeros(v.shape, v.dtype), where)

            info = dict(es.info, ep_sums=dict(es.info["ep_sums"],
                                              **{term: zeros(fes.info["ep_sums"][term])}))
            metrics = dict(es.metrics, **{k: zeros(v) for k, v in fes.metrics.items()
                                          if term in k})
            return ts.replace(env_state=es.replace(info=info, metrics=metrics))

        def older_step(ts):
            ts, m = step(unstrip(ts))
            return strip(ts), m

        return trainer, env, curriculum, hparams, lambda keys: strip(init(keys)), older_step

    return make


def test_resume_fills_logging_accumulators_the_checkpoint_lacks(reference, tmp_path,
                                                                 monkeypatch, capsys):
    """A run checkpointed by code without the ``feet_phase_error`` term, resumed by code with
    it: the term's episode sum and metrics start at 0 (named in the output), everything else
    comes from the checkpoint, and the run ends bit-identical in its parameters to the
    uninterrupted one (the accumulators feed only the logs). A missing leaf outside them
    still fails the template check."""
    wd = str(tmp_path)
    term = "feet_phase_error"
    monkeypatch.setattr(run, "make_trainer", _older_code_make_trainer(term))
    run.train(_config(), wd, progress=False, max_iterations=2)
    mgr = ckpt.make_manager(os.path.join(wd, "checkpoints"), read_only=True)
    stored = {ckpt._path_str(p) for p, _ in jax.tree_util.tree_flatten_with_path(
        ckpt.restore(mgr)[0])[0]}
    ckpt.close(mgr)
    assert not any(term in n for n in stored) and "env_state.info.ep_sums.feet_phase" in stored
    monkeypatch.setattr(run, "make_trainer", _MAKE_TRAINER)
    capsys.readouterr()
    out = run.train(_config(), wd, resume=True, progress=False)
    said = capsys.readouterr().out
    assert "lacks 3 logging accumulator(s)" in said, said
    assert f"env_state.info.ep_sums.{term}" in said and f"env_state.metrics.{term}" in said
    assert out["iterations"] == N_IT
    for x, y in zip(jax.tree.leaves(out["state"].params),
                    jax.tree.leaves(reference["state"].params)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    # outside the accumulators nothing is filled: the curriculum's tracking sums, a template
    # with a leaf no checkpoint has
    assert not run._resume_fillable("env_state.info.ep_sums.raw_lin")
    mgr = ckpt.make_manager(os.path.join(wd, "checkpoints"), read_only=True)
    like = out["state"].replace(hparams={"extra": jnp.zeros(()), "hp": out["state"].hparams})
    with pytest.raises(ckpt.TemplateMismatchError, match="hparams.extra"):
        ckpt.restore_newest(mgr, like=like, fill=run._resume_fillable)
    ckpt.close(mgr)


# --------------------------------------------------------------------------------------------
# SIGKILL of a launch/train.py process, then --resume

KILL_IT, KILL_CKPT = 16, 4  # iterations, checkpoint period of the subprocess run (~0.3 s an
# iteration: after the kill at iteration 5 or later the run has >= 3 s left, polled every 20 ms)


def _launch(workdir, *extra):
    """Start launch/train.py on the p3 test scale; stdout / stderr go to files."""
    env = dict(os.environ, PYTHONPATH=REPO + os.pathsep + os.environ.get("PYTHONPATH", ""),
               JAX_PLATFORMS="cpu",
               # the run's persistent compilation cache (tests/conftest.py) comes with
               # os.environ: the resumed process loads the compiled trainer
               )
    n = len([f for f in os.listdir(workdir) if f.startswith("out")])
    out = open(os.path.join(workdir, f"out{n}.txt"), "w")
    err = open(os.path.join(workdir, f"err{n}.txt"), "w")
    cmd = [sys.executable, os.path.join(REPO, "launch", "train.py"),
           f"--config={os.path.join(REPO, 'configs', 'p3.py')}:test",
           f"--config.total_env_steps={8 * 8 * KILL_IT}",
           f"--config.run.checkpoint_every={KILL_CKPT}", "--config.run.log_every=1",
           f"--workdir={workdir}", *extra]
    return subprocess.Popen(cmd, cwd=REPO, env=env, stdout=out, stderr=err), n


def _csv_iterations_so_far(workdir):
    """Iterations of the complete rows of a metrics.csv that is being written."""
    try:
        with open(os.path.join(workdir, "metrics.csv")) as f:
            lines = f.read().split("\n")[1:-1]  # header; the last line may be torn
    except FileNotFoundError:
        return []
    return [int(line.split(",", 1)[0]) for line in lines if line]


def _read(workdir, name):
    with open(os.path.join(workdir, name)) as f:
        return f.read()


def test_sigkill_mid_run_then_resume(tmp_path):
    """SIGKILL once a checkpoint exists and metrics.csv has run ahead of it (rows the resumed
    run must not duplicate), then ``--resume`` to the end."""
    wd = str(tmp_path)
    ck = os.path.join(wd, "checkpoints")
    proc, n = _launch(wd)
    seen = None
    deadline = time.time() + 300
    while time.time() < deadline and proc.poll() is None:
        steps = [int(s) for s in os.listdir(ck) if s.isdigit()] if os.path.isdir(ck) else []
        rows = _csv_iterations_so_far(wd) if steps else []
        if steps and rows and rows[-1] > max(steps):
            seen = (max(steps), rows[-1])
            break
        time.sleep(0.02)
    assert proc.poll() is None, "the run ended before it could be killed:\n" + _read(
        wd, f"err{n}.txt")[-3000:]
    proc.send_signal(signal.SIGKILL)
    assert proc.wait(timeout=60) == -signal.SIGKILL
    assert seen is not None, "no checkpoint within the deadline"
    killed_steps = _steps(wd)
    killed_rows = _csv_iterations(wd)
    assert 0 < killed_steps[-1] < KILL_IT and killed_steps[-1] % KILL_CKPT == 0

    proc, n = _launch(wd, "--resume")
    assert proc.wait(timeout=420) == 0, _read(wd, f"err{n}.txt")[-3000:]
    assert f"trained {KILL_IT} iterations" in _read(wd, f"out{n}.txt")
    # metrics.csv: the killed run's rows after its last checkpoint were dropped, so each
    # iteration appears exactly once
    rows = _csv_iterations(wd)
    assert rows == list(range(1, KILL_IT + 1)), (seen, killed_steps, killed_rows, rows)
    # wall_s goes on from the last row kept instead of restarting at 0 in the resumed process
    with open(os.path.join(wd, "metrics.csv")) as f:
        wall = [float(r["wall_s"]) for r in csv.DictReader(f)]
    assert all(b >= a for a, b in zip(wall, wall[1:])), wall
    mgr = ckpt.make_manager(ck, read_only=True)
    raw, meta = ckpt.restore(mgr)
    ckpt.close(mgr)
    assert meta["step"] == KILL_IT and int(raw["iteration"]) == KILL_IT
    assert all(np.all(np.isfinite(x)) for x in jax.tree.leaves(raw["params"]))
    assert not [p for p in os.listdir(ck) if "tmp" in p]
