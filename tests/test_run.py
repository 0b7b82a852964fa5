"""The training run (mcarl/run.py): logging, checkpoints of the whole TrainState, resume.

A run interrupted after 2 iterations and resumed from its checkpoint must produce exactly the
parameters (and env/curriculum state) of an uninterrupted 3-iteration run: on the joystick env
with HACL, the shared tiny run of tests/test_api.py as the uninterrupted one (same config, so
the same compiled programs); and with two seeds vmapped in one program, so the seed axis goes
through checkpoint and resume too, on the toy env (``_toy_build``: run.py's seed handling does
not depend on the env, and the toy trainer compiles in a fraction of the joystick's).
"""
import collections
import csv
import json
import os

import jax
import ml_collections
import numpy as np
import pytest

from mcarl import checkpoint as ckpt
from mcarl import config as mcfg
from mcarl import run

from test_api import tiny_run  # noqa: E402  (the shared 3-iteration joystick run)


def _config():
    """The tiny run's config (p3, test scale, 3 iterations), a checkpoint every iteration (the
    run section does not enter the compiled trainer: the same programs)."""
    c = mcfg.make("p3", "test")
    c.run.checkpoint_every = 1
    return c


def _seeds_config():
    c = _config()
    c.num_seeds = 2
    return c


def _toy_build(config):
    """mcfg.build with the toy env and a uniform command sampler in place of the joystick
    env and HACL (neither is built); the config's PPO settings and hyperparameters as they
    are."""
    from mcarl.envs.toy import ToyJoystickEnv, UniformCurriculum

    mcfg.validate(config)
    return (ToyJoystickEnv(history_len=config.env.history_len), UniformCurriculum(),
            mcfg.ppo_config(config), mcfg.hparams(config))


# the toy trainers' memo (run._TRAINERS while the toy build is on): a toy trainer memoised under
# a joystick config's key must not reach a later joystick run of this process
_TOY_TRAINERS: "collections.OrderedDict[str, tuple]" = collections.OrderedDict()


def _use_toy(mp):
    mp.setattr(mcfg, "build", _toy_build)
    mp.setattr(run, "_TRAINERS", _TOY_TRAINERS)


@pytest.fixture
def toy(monkeypatch):
    _use_toy(monkeypatch)


@pytest.fixture(scope="module")
def uninterrupted():
    out = tiny_run()
    assert out["iterations"] == 3 and mcfg.make("p3", "test").num_seeds == 1
    return out


@pytest.fixture(scope="module")
def uninterrupted_seeds(tmp_path_factory):
    with pytest.MonkeyPatch.context() as mp:
        _use_toy(mp)
        wd = str(tmp_path_factory.mktemp("full_seeds"))
        return run.train(_seeds_config(), wd, progress=False)


def _code_and_host(wd):
    """each start records the code it ran (the checkout's commit; None outside git) and the
    host it ran on (CPU, cores, library versions, XLA_FLAGS)"""
    with open(os.path.join(wd, "code.json")) as f:
        starts = json.load(f)
    assert len(starts) == 2 and starts[0]["commit"] == starts[1]["commit"] == run._code_record()[
        "commit"]
    host = starts[1]["host"]
    assert host["versions"]["jax"] == jax.__version__ and host["cores"] >= 1
    assert host["xla_flags"] == os.environ.get("XLA_FLAGS", "") and host["devices"]


def _assert_same_leaves(a, b):
    la, lb = jax.tree.leaves(a), jax.tree.leaves(b)
    assert len(la) == len(lb) > 0
    for x, y in zip(la, lb):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def _interrupt_and_resume(config, uninterrupted, wd):
    """2 iterations, then ``resume`` to the end (3): the resumed TrainState; checks the
    iteration counts, one compiled iteration for every state, the CSV rows (one per seed and
    iteration, continuing the first) and the code / host records of both starts."""
    part = run.train(config, wd, max_iterations=2, progress=False)
    assert part["iterations"] == 2
    resumed = run.train(config, wd, resume=True, progress=False)
    assert resumed["iterations"] == 3 == uninterrupted["iterations"]
    # fresh, restored (orbax: committed arrays) and iterated states share one compiled
    # iteration (before the run put them on one placement, a resume compiled it twice more)
    assert run.make_trainer(config)[5]._cache_size() == 1
    with open(os.path.join(wd, "metrics.csv")) as f:
        rows = list(csv.DictReader(f))
    assert [(int(r["iteration"]), int(r["seed"])) for r in rows] == [
        (i, s) for i in (1, 2, 3) for s in range(config.num_seeds)]
    _code_and_host(wd)
    return resumed["state"]


def test_resume_matches_uninterrupted(uninterrupted, tmp_path):
    a = uninterrupted["state"]
    b = _interrupt_and_resume(_config(), uninterrupted, str(tmp_path))
    _assert_same_leaves(a.params, b.params)
    np.testing.assert_array_equal(np.asarray(a.env_state.pipeline_state.qpos),
                                  np.asarray(b.env_state.pipeline_state.qpos))
    _assert_same_leaves(a.curriculum_state, b.curriculum_state)  # the HACL carry, LSTM included


def test_resume_matches_uninterrupted_two_seeds(uninterrupted_seeds, toy, tmp_path):
    """The same with two seeds in one program (toy env): every leaf of both seeds' states."""
    a = uninterrupted_seeds["state"]
    b = _interrupt_and_resume(_seeds_config(), uninterrupted_seeds, str(tmp_path))
    assert jax.tree.leaves(a.params)[0].shape[0] == 2
    _assert_same_leaves(a, b)


def test_seeds_differ_and_metrics_logged(uninterrupted_seeds):
    st = uninterrupted_seeds["state"]
    p = jax.tree.leaves(st.params)[0]
    assert p.shape[0] == 2 and not np.allclose(np.asarray(p[0]), np.asarray(p[1]))
    h = uninterrupted_seeds["history"]
    assert [r["iteration"] for r in h] == [1, 2, 3]
    assert np.all(np.isfinite(h[-1]["loss"])) and h[-1]["loss"].shape == (2,)
    assert os.path.isdir(os.path.join(uninterrupted_seeds["workdir"], "tb", "seed1"))


def test_trainer_memo_key_leaves_out_what_the_programs_do_not_read():
    """The run / eval sections and, without an exploration-std schedule, total_env_steps do
    not enter the compiled trainer: one memo entry (tests/test_safety.py and the SIGKILL
    subprocess train the tiny run's programs for 4 and 16 iterations); with ppo.max_std the
    iteration count is in the schedule, so another length is another trainer."""
    a, b = _config(), _config()
    b.total_env_steps *= 5
    b.run.log_every, b.eval.seconds = 3, 9.0
    assert run._trainer_key(a) == run._trainer_key(b)
    a.ppo.max_std = b.ppo.max_std = (1.0, 0.2)
    assert run._trainer_key(a) != run._trainer_key(b)
    c = _config()  # iterations scanned in one call: another program
    c.run.iterations_per_call = 3
    assert run._trainer_key(c) != run._trainer_key(_config())


def test_invalid_config_fails_before_compile():
    c = _config()
    c.env.robot = "spot"
    with pytest.raises(ValueError, match="robot"):
        run.train(c, "/tmp/never_used_mcarl", progress=False)
    c = _config()
    c.ppo.rollout_length = 7  # not divisible by num_minibatches = 2
    with pytest.raises(ValueError, match="rollout_length"):
        mcfg.validate(c)
    c = _config()
    c.num_seeds = 0
    with pytest.raises(ValueError, match="num_seeds"):
        mcfg.validate(c)
    c = _config()
    c.env.command.resample_s = 2.0  # command segments: the curriculum's events (allowed)
    mcfg.validate(c)
    c.env.command.resample_s = 0.01  # shorter than a policy step (0.02 s)
    with pytest.raises(ValueError, match=r"command\.resample_s: 0 \(off\) or at least one "
                                         r"policy step \(0\.02 s\), got 0\.01"):
        mcfg.validate(c)


def test_resumed_csv_drops_rows_after_the_checkpoint(tmp_path):
    """A run killed after logging iterations its last checkpoint does not hold: on resume from
    that checkpoint those rows (and a torn last line) are dropped, so the resumed run's rows
    follow without duplicates. No compile: the logger alone."""
    path = tmp_path / "metrics.csv"
    path.write_text("iteration,seed,env_steps,wall_s,loss\n"
                    "1,0,64.0,1.0,0.5\n2,0,128.0,2.0,0.4\n3,0,192.0,3.0,0.3\n4,0,25")
    logger = run._Logger(str(tmp_path), num_seeds=1, resume=True, start=2)
    # wall_s goes on from the last row kept (2.0 s), not from 0
    assert logger.wall_offset == 2.0
    logger.write(3, 192.0, 1.5, {"loss": np.asarray(0.25)})  # 1.5 s into this process
    logger.close()
    with open(path) as f:
        rows = list(csv.DictReader(f))
    assert [(r["iteration"], r["loss"]) for r in rows] == [("1", "0.5"), ("2", "0.4"),
                                                           ("3", "0.25")]
    assert [float(r["wall_s"]) for r in rows] == [1.0, 2.0, 3.5]
    # a fresh (not resumed) run starts its clock at 0
    assert run._Logger(str(tmp_path), num_seeds=1, resume=False).wall_offset == 0.0


def test_resume_refuses_another_recipe(tmp_path):
    """Resuming a run under a config that trains differently (here: pushes switched on, another
    seed) fails before anything compiles, naming each field with both values; run / eval fields
    may change, and a workdir without checkpoints is a fresh start."""
    wd = str(tmp_path)
    c = _config()
    with open(os.path.join(wd, "config.json"), "w") as f:
        json.dump(ckpt.to_jsonable(c.to_dict()), f)
    run.check_resume_config(_config(), wd)  # no checkpoints yet: nothing to continue
    os.makedirs(os.path.join(wd, "checkpoints", "7"))
    other = _config()
    other.env.push.interval_s = 10.0
    other.seed = 5
    other.run.log_every = 3
    other.eval.seconds = 9.0
    with pytest.raises(ValueError) as e:
        run.train(other, wd, resume=True, progress=False)
    msg = str(e.value)
    assert "env.push.interval_s: started with 0.0, now 10.0" in msg
    assert "seed: started with 0, now 5" in msg
    assert "run." not in msg and "eval." not in msg
    same = _config()
    same.run.log_every = 3
    run.check_resume_config(same, wd)


def test_fresh_run_refuses_a_workdir_with_checkpoints(tmp_path):
    """A fresh run into a workdir holding an earlier run's checkpoints would skip its saves at
    every existing step and leave the earlier policy as the newest checkpoint: refused before
    anything compiles; ``overwrite`` moves the earlier run aside (nothing deleted)."""
    wd = str(tmp_path)
    os.makedirs(os.path.join(wd, "checkpoints", "25"))
    with open(os.path.join(wd, "metrics.csv"), "w") as f:
        f.write("iteration\n25\n")
    with pytest.raises(ValueError, match=r"already holds checkpoints .*steps 25\.\.25.*--resume"
                       r".*--overwrite"):
        run.train(_config(), wd, progress=False)
    with pytest.raises(ValueError, match="choose one"):
        run.prepare_workdir(_config(), wd, resume=True, overwrite=True)
    moved = run.prepare_workdir(_config(), wd, overwrite=True)
    assert os.path.dirname(moved) == os.path.join(wd, ".replaced")
    assert sorted(os.listdir(wd)) == [".replaced"]
    assert sorted(os.listdir(moved)) == ["checkpoints", "metrics.csv"]
    assert os.listdir(os.path.join(moved, "checkpoints")) == ["25"]
    assert run.prepare_workdir(_config(), wd) is None  # nothing left to refuse


def test_resume_compares_fields_added_since_with_their_defaults(tmp_path):
    """A run started before a field existed resumes: the saved config is read as load_policy
    reads it (the variant's and scale's defaults fill what it lacks), and a field the code no
    longer has is not compared; a changed value of an added field is still named."""
    wd = str(tmp_path)
    saved = ckpt.to_jsonable(_config().to_dict())
    del saved["env"]["push"]["max_vel_xy"]  # "added since"
    saved["ppo"]["num_iterations"] = 7  # "removed since"
    with open(os.path.join(wd, "config.json"), "w") as f:
        json.dump(saved, f)
    os.makedirs(os.path.join(wd, "checkpoints", "3"))
    run.check_resume_config(_config(), wd)
    other = _config()
    other.env.push.max_vel_xy = 0.25
    with pytest.raises(ValueError, match=r"env.push.max_vel_xy: started with 1.0, now 0.25"):
        run.check_resume_config(other, wd)


def test_overwrite_moves_any_earlier_run_aside(tmp_path):
    """--overwrite moves what the workdir holds even without checkpoints (a run killed before
    its first save leaves metrics and TensorBoard events), and twice in one second too."""
    wd = str(tmp_path)
    first = []
    for _ in range(2):
        with open(os.path.join(wd, "metrics.csv"), "w") as f:
            f.write("iteration\n1\n")
        first.append(run.prepare_workdir(_config(), wd, overwrite=True))
    assert first[0] != first[1] and all(os.listdir(m) == ["metrics.csv"] for m in first)
    assert run.prepare_workdir(_config(), wd, overwrite=True) is None  # empty: nothing to move


def test_warm_start_carries_the_policy_and_the_curriculum_only(uninterrupted, tmp_path):
    """``run.init_from``: a fresh run starts from another run's params, observation normaliser
    and (``run.init_curriculum``) curriculum carry; its optimiser, adaptive lr, env states, rng
    and counters are a fresh run's. Then it trains (the tiny run's compiled programs)."""
    src, a = uninterrupted["workdir"], uninterrupted["state"]
    c = _config()
    fresh = run.make_trainer(c)[4](run._keys(c))  # the tiny run's compiled init
    c.run.init_from = src
    b = run.train(c, str(tmp_path / "warm"), max_iterations=0, progress=False)["state"]
    _assert_same_leaves(a.params, b.params)
    _assert_same_leaves(a.normalizer, b.normalizer)
    _assert_same_leaves(a.curriculum_state, b.curriculum_state)  # the HACL carry
    assert not np.array_equal(np.asarray(jax.tree.leaves(a.params)[0]),
                              np.asarray(jax.tree.leaves(fresh.params)[0]))
    for name in ("opt_state", "adapt_opt_state", "rng", "iteration", "env_steps"):
        _assert_same_leaves(getattr(fresh, name), getattr(b, name))
    np.testing.assert_array_equal(np.asarray(fresh.env_state.pipeline_state.qpos),
                                  np.asarray(b.env_state.pipeline_state.qpos))
    c.run.init_curriculum = False
    b = run.train(c, str(tmp_path / "policy_only"), max_iterations=0, progress=False)["state"]
    _assert_same_leaves(a.params, b.params)
    _assert_same_leaves(fresh.curriculum_state, b.curriculum_state)
    c.run.init_curriculum = True
    wd = str(tmp_path / "trained")
    out = run.train(c, wd, max_iterations=1, progress=False)
    assert out["iterations"] == 1 and int(out["state"].iteration) == 1
    assert all(np.isfinite(np.asarray(x)).all() for x in jax.tree.leaves(out["state"].params))
    with open(os.path.join(wd, "config.json")) as f:
        assert json.load(f)["run"]["init_from"] == src  # the provenance of the warm start


def test_warm_start_seeds_and_refusals(uninterrupted, uninterrupted_seeds, toy, tmp_path):
    """Seed mapping (S seeds from S, seed by seed; S seeds from 1, broadcast) on the toy env,
    and the refusals, each naming run.init_from before anything compiles: a path that is no
    run, a source inside the workdir, a seed count that cannot map, another network layout."""
    two = _seeds_config()
    two.run.init_from = uninterrupted_seeds["workdir"]
    b = run.train(two, str(tmp_path / "s2"), max_iterations=0, progress=False)["state"]
    _assert_same_leaves(uninterrupted_seeds["state"].params, b.params)
    one = run.train(_config(), str(tmp_path / "one"), max_iterations=1, progress=False)["state"]
    two.run.init_from = str(tmp_path / "one")
    b = run.train(two, str(tmp_path / "s2b"), max_iterations=0, progress=False)["state"]
    for s in range(2):
        _assert_same_leaves(one.params, jax.tree.map(lambda x: x[s], b.params))
        _assert_same_leaves(one.normalizer, jax.tree.map(lambda x: x[s], b.normalizer))

    def refused(config, match, wd=str(tmp_path / "new"), paths=True):
        if paths:  # what --validate_only runs (the paths and seeds; shapes need the trainer)
            with pytest.raises(ValueError, match=match):
                run.check_workdir(config, wd)
        with pytest.raises(ValueError, match=match):
            run.train(config, wd, progress=False)
        assert not os.path.exists(os.path.join(wd, "checkpoints"))

    c = _config()
    c.run.init_from = str(tmp_path / "no_such_run")
    refused(c, r"run.init_from=.*no_such_run.*is not a directory")
    c.run.init_from = str(tmp_path)
    refused(c, r"run.init_from=.*neither a run directory")
    c.run.init_from = str(tmp_path / "one")
    refused(c, r"run.init_from=.*inside the workdir", wd=str(tmp_path))
    three = _config()
    three.num_seeds = 3
    three.run.init_from = uninterrupted_seeds["workdir"]
    refused(three, r"run.init_from=.*num_seeds=2; a run with num_seeds=3")
    c.run.init_from = uninterrupted["workdir"]  # the joystick run's networks, a toy config
    refused(c, r"run.init_from=.*does not fit this config's params, normalizer, "
            r"curriculum_state.*init_curriculum=False", paths=False)
    c.run = ml_collections.ConfigDict(dict(c.run.to_dict(), init_from=3))  # as a JSON may say
    with pytest.raises(ValueError, match=r"run.init_from: must be a path"):
        mcfg.validate(c)


def test_finetune_config_needs_its_source(uninterrupted, tmp_path):
    """configs/finetune.py (mcarl.config.finetune): the recipe's fields on the source's variant
    and scale; without --config.run.init_from the launch fails naming the field, with it
    --validate_only accepts a warm start (the CLI path of the placeholder)."""
    import importlib.util
    import subprocess
    import sys

    repo = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    spec = importlib.util.spec_from_file_location(
        "finetune_cfg", os.path.join(repo, "configs", "finetune.py"))
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    c = mod.get_config("p4,quickstart")
    base = mcfg.make("p4", "quickstart")
    assert (c.variant, c.scale, c.total_env_steps) == ("p4", "quickstart", 1_000_000)
    assert c.env.action_filter == 0.5 and c.env.rewards.scales.heading == 1.0
    assert c.env.command.zero_prob == 0.25 and base.env.command.zero_prob == 0.0
    assert tuple(c.ppo.max_std) == (base.ppo.max_std[1],) * 2
    assert c.network.to_dict() == base.network.to_dict()  # the source's networks
    with pytest.raises(ValueError, match=r"run.init_from: this config fine-tunes a trained run"):
        mcfg.validate(c)
    c.run.init_from = uninterrupted["workdir"]
    mcfg.validate(c)

    def launch(*extra):
        return subprocess.run(
            [sys.executable, os.path.join(repo, "launch", "train.py"),
             f"--config={os.path.join(repo, 'configs', 'finetune.py')}:p3,test",
             f"--workdir={tmp_path / 'ft'}", "--validate_only", *extra],
            capture_output=True, text=True, timeout=300)

    out = launch()
    assert out.returncode != 0 and "run.init_from: this config fine-tunes" in out.stderr
    out = launch(f"--config.run.init_from={uninterrupted['workdir']}")
    assert out.returncode == 0, out.stderr
    assert "a fresh start, warm-started from" in out.stdout
