"""Tests for mcarl.checkpoint: round trips against the saved values, retention, atomicity under a
killed process, and a bit-identical resume of a jitted, vmapped training loop."""
import os
import signal
import subprocess
import sys
import textwrap
import time

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from mcarl import checkpoint

# subprocess (fork + exec) with JAX loaded: JAX warns about os.fork; exec follows at once
pytestmark = pytest.mark.filterwarnings("ignore:os.fork:RuntimeWarning")

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@flax.struct.dataclass
class Carry:
    params: dict
    opt_state: optax.OptState
    key: jax.Array  # typed key, one per seed
    raw_key: jax.Array  # legacy uint32[2] key
    step: jax.Array
    lr: jax.Array  # weak-typed scalar


TX = optax.adam(0.05)
TARGET = jnp.array([1.0, -2.0, 0.5])


def init_carry(key):
    """One seed's carry; vmapped over seeds below."""
    k1, k2, k3 = jax.random.split(key, 3)
    params = {
        "w": jax.random.normal(k1, (3,)),
        "b": {"bias": jnp.zeros((2,), jnp.bfloat16)},
    }
    return Carry(params, TX.init(params), k2, jax.random.key_data(k3), jnp.int32(0), 0.1)


N_TRACES = {"n": 0}


def sgd_step(c: Carry) -> Carry:
    """Noisy quadratic: loss = |w - target|^2 + <noise, w>, noise drawn from the carried key."""
    N_TRACES["n"] += 1
    key, sub = jax.random.split(c.key)
    raw, raw_sub = jax.random.split(c.raw_key)
    noise = jax.random.normal(sub, (3,)) + 0.1 * jax.random.uniform(raw_sub, (3,))

    def loss(p):
        return jnp.sum((p["w"] - TARGET) ** 2) + jnp.dot(noise, p["w"]) + jnp.sum(
            p["b"]["bias"].astype(jnp.float32) ** 2
        )

    grads = jax.grad(loss)(c.params)
    updates, opt_state = TX.update(grads, c.opt_state, c.params)
    updates = jax.tree.map(lambda u: (u * c.lr * 10).astype(u.dtype), updates)
    return c.replace(
        params=optax.apply_updates(c.params, updates),
        opt_state=opt_state,
        key=key,
        raw_key=raw,
        step=c.step + 1,
    )


STEP = jax.jit(jax.vmap(sgd_step))
N_SEEDS = 3


def init_batched(seed=0):
    return jax.vmap(init_carry)(jax.random.split(jax.random.key(seed), N_SEEDS))


def leaves_equal(a, b):
    """Bit-identical, same dtype, same weak type, same Python type, same structure."""
    assert jax.tree.structure(a) == jax.tree.structure(b)
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
        assert type(x) is type(y), (type(x), type(y))
        if isinstance(x, (int, float)):
            assert x == y
            continue
        assert x.dtype == y.dtype and x.shape == y.shape
        assert getattr(x, "weak_type", None) == getattr(y, "weak_type", None)
        if jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key):
            assert jax.random.key_impl(x) == jax.random.key_impl(y)
            x, y = jax.random.key_data(x), jax.random.key_data(y)
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y), strict=True)


def test_round_trip_nested_pytree(tmp_path):
    state = {
        "carry": STEP(STEP(init_batched(0))),  # batched seed axis, non-trivial adam moments
        "counters": {"iteration": 7, "wall": 12.5},
        "obs_norm": np.arange(6, dtype=np.float64).reshape(2, 3),
        "history": [jnp.ones((2, 2), jnp.float16), jnp.asarray(3)],
    }
    assert state["carry"].key.shape == (N_SEEDS,)
    config = {"env": {"n_envs": 4, "robots": ("go1", "a1")}, "lr": 3e-4, "seed": np.int64(2)}
    with checkpoint.open_manager(tmp_path / "ck", keep=2) as mgr:
        assert checkpoint.save(mgr, 5, state, {"config": config})

    # fresh manager; concrete template with different values (another seed), then abstract one
    mgr = checkpoint.make_manager(tmp_path / "ck", keep=2)
    template = {
        "carry": init_batched(123),
        "counters": {"iteration": 0, "wall": 0.0},
        "obs_norm": np.zeros((2, 3)),
        "history": [jnp.zeros((2, 2), jnp.float16), jnp.asarray(0)],
    }
    restored, meta = checkpoint.restore(mgr, like=template)
    leaves_equal(restored, state)
    assert isinstance(restored["carry"], Carry)
    assert meta["config"] == {"env": {"n_envs": 4, "robots": ["go1", "a1"]}, "lr": 3e-4, "seed": 2}
    assert meta["step"] == 5 and abs(meta["saved_unix_time"] - time.time()) < 600

    abstract = jax.eval_shape(lambda: template)
    restored_abs, _ = checkpoint.restore(mgr, like=abstract, step=5)
    assert jax.tree.structure(restored_abs) == jax.tree.structure(state)
    for x, y in zip(jax.tree.leaves(restored_abs), jax.tree.leaves(state)):
        np.testing.assert_array_equal(
            np.asarray(jax.random.key_data(x) if checkpoint._is_key(x) else x),
            np.asarray(jax.random.key_data(y) if checkpoint._is_key(y) else y),
        )
    # raw restore (no template): the stored tree as dicts of arrays
    raw, _ = checkpoint.restore(mgr)
    np.testing.assert_array_equal(raw["carry"]["params"]["w"], state["carry"].params["w"])
    assert checkpoint.restore_metadata(mgr)["config"]["lr"] == 3e-4
    checkpoint.close(mgr)


def test_keep_last_k_interval_and_latest(tmp_path):
    with checkpoint.open_manager(tmp_path, keep=2, save_interval_steps=2) as mgr:
        assert checkpoint.latest_step(mgr) is None
        saved = [checkpoint.save(mgr, s, {"x": jnp.full((4,), float(s))}) for s in range(7)]
        assert saved == [True, False, True, False, True, False, True]
        assert checkpoint.save(mgr, 7, {"x": jnp.full((4,), 7.0)}, force=True)
        assert not checkpoint.save(mgr, 7, {"x": jnp.zeros(4)}, force=True)  # never overwrite
        assert checkpoint.all_steps(mgr) == [6, 7]
    on_disk = sorted(int(p.name) for p in tmp_path.iterdir() if p.name.isdigit())
    assert on_disk == [6, 7]
    mgr = checkpoint.make_manager(tmp_path, keep=2)
    assert checkpoint.latest_step(mgr) == 7
    like = {"x": jnp.zeros(4)}
    np.testing.assert_array_equal(checkpoint.restore(mgr, like)[0]["x"], np.full(4, 7.0))
    np.testing.assert_array_equal(checkpoint.restore(mgr, like, step=6)[0]["x"], np.full(4, 6.0))
    with pytest.raises(ValueError, match=r"step 4 has no checkpoint.*\[6, 7\]"):
        checkpoint.restore(mgr, like, step=4)
    checkpoint.close(mgr)


def test_bad_input(tmp_path):
    with pytest.raises(ValueError, match="keep"):
        checkpoint.make_manager(tmp_path, keep=0)
    with pytest.raises(ValueError, match="save_interval_steps"):
        checkpoint.make_manager(tmp_path, save_interval_steps=1.5)
    with checkpoint.open_manager(tmp_path / "a") as mgr:
        with pytest.raises(FileNotFoundError, match="no checkpoint"):
            checkpoint.restore(mgr, {"x": jnp.zeros(2)})
        with pytest.raises(ValueError, match="step"):
            checkpoint.save(mgr, -1, {"x": jnp.zeros(2)})
        with pytest.raises(TypeError, match=r"metadata\['f'\]"):
            checkpoint.save(mgr, 0, {"x": jnp.zeros(2)}, {"f": object()})
        checkpoint.save(mgr, 1, {"x": jnp.zeros(2), "k": jax.random.key(0)})
        with pytest.raises(ValueError, match="'x' has shape"):
            checkpoint.restore(mgr, {"x": jnp.zeros(3), "k": jax.random.key(0)})
        with pytest.raises(ValueError, match="'x' has dtype bfloat16"):
            checkpoint.restore(mgr, {"x": jnp.zeros(2, jnp.bfloat16), "k": jax.random.key(0)})
        with pytest.raises(ValueError, match=r"only in the template: \['y'\]"):
            checkpoint.restore(mgr, {"x": jnp.zeros(2), "k": jax.random.key(0), "y": 1})
        with pytest.raises(ValueError, match="'k' has shape"):  # rbg keys hold 4 words
            checkpoint.restore(mgr, {"x": jnp.zeros(2), "k": jax.random.key(0, impl="rbg")})


def test_save_then_free_buffers(tmp_path):
    """save() returns after copying to host: the caller may donate/free the buffers at once."""
    x = jnp.arange(100_000.0)
    expected = np.asarray(x).copy()
    with checkpoint.open_manager(tmp_path) as mgr:
        checkpoint.save(mgr, 0, {"x": x})
        x.delete()  # what a donating train step does to the state's buffers
        y = jnp.zeros(100_000)  # likely reuses the freed memory
        checkpoint.wait(mgr)
        np.testing.assert_array_equal(checkpoint.restore(mgr, {"x": y})[0]["x"], expected)


CHILD = textwrap.dedent(
    """
    import os, sys, time
    import jax, jax.numpy as jnp
    from mcarl import checkpoint
    mode, directory = sys.argv[1], sys.argv[2]

    def state(step):  # values identify the step
        return {"x": jnp.full((256, 1024), float(step)), "key": jax.random.key(step), "n": step}

    mgr = checkpoint.make_manager(directory, keep=3)
    checkpoint.save(mgr, 1, state(1))
    checkpoint.wait(mgr)
    if mode == "die_before_rename":
        from orbax.checkpoint._src.path import atomicity

        finalize = atomicity.AtomicRenameTemporaryPath.finalize

        async def die(self):
            # items (state/, metadata/) are finalized first; at the step directory's own
            # rename everything is written: die instead of renaming
            if not os.path.basename(str(self.get())).startswith("2."):
                return await finalize(self)
            files = [f for _, _, fs in os.walk(str(self.get())) for f in fs]
            assert "metadata" in files and len(files) > 5, files
            os._exit(17)

        atomicity.AtomicRenameTemporaryPath.finalize = die
        checkpoint.save(mgr, 2, state(2))
        checkpoint.wait(mgr)
        os._exit(0)  # not reached
    elif mode == "loop":  # parent sends SIGKILL at some point of this loop
        print("ready", flush=True)
        for step in range(2, 10_000):
            checkpoint.save(mgr, step, state(step))
    """
)


def _run_child(mode, directory, kill_after=None):
    env = dict(os.environ, PYTHONPATH=REPO + os.pathsep + os.environ.get("PYTHONPATH", ""))
    env["JAX_PLATFORMS"] = "cpu"
    proc = subprocess.Popen(
        [sys.executable, "-c", CHILD, mode, str(directory)],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    if kill_after is None:
        _, err = proc.communicate(timeout=120)
        return proc.returncode, err
    assert proc.stdout.readline().strip() == "ready", proc.stderr.read()
    time.sleep(kill_after)
    proc.send_signal(signal.SIGKILL)
    proc.communicate(timeout=30)
    return proc.returncode, ""


def _check_recoverable(directory):
    """Every step listed restores to its own values; returns the latest step."""
    mgr = checkpoint.make_manager(directory, keep=3)  # cleans leftover tmp dirs and trash
    latest = checkpoint.latest_step(mgr)
    like = {"x": jnp.zeros((256, 1024)), "key": jax.random.key(0), "n": 0}
    for step in checkpoint.all_steps(mgr):
        restored, meta = checkpoint.restore(mgr, like, step=step)
        assert meta["step"] == step and restored["n"] == step
        np.testing.assert_array_equal(restored["x"], np.full((256, 1024), float(step)))
        np.testing.assert_array_equal(
            jax.random.key_data(restored["key"]), jax.random.key_data(jax.random.key(step))
        )
    restored, _ = checkpoint.restore(mgr, like)
    assert restored["n"] == latest
    checkpoint.close(mgr)
    assert not [p for p in os.listdir(directory) if "tmp" in p]
    trash = os.path.join(directory, checkpoint.TRASH)
    assert not os.path.isdir(trash) or not os.listdir(trash)
    return latest


def test_interrupted_save_keeps_previous_checkpoint(tmp_path):
    """Kill the saving process after all data of step 2 is written but before the rename."""
    rc, err = _run_child("die_before_rename", tmp_path)
    assert rc == 17, err[-3000:]
    names = os.listdir(tmp_path)
    assert "1" in names and "2" not in names
    tmp = [n for n in names if n.startswith("2.orbax-checkpoint-tmp")]
    assert tmp, names  # orbax wrote step 2 into a tmp directory ...
    assert _check_recoverable(tmp_path) == 1  # ... which is never taken for a checkpoint


def test_sigkill_during_save_loop(tmp_path):
    """SIGKILL at an arbitrary moment of a save loop: the latest step on disk is complete."""
    rc, _ = _run_child("loop", tmp_path, kill_after=1.5)
    assert rc == -signal.SIGKILL
    assert _check_recoverable(tmp_path) >= 1


def test_resume_is_bit_identical(tmp_path):
    """10 jitted steps vs 4 steps + checkpoint + fresh manager + restore + 6 steps."""
    n_total, n_first = 10, 4
    step_fn = jax.jit(jax.vmap(lambda c: sgd_step(c)))  # a fresh jit cache for the trace count
    N_TRACES["n"] = 0
    ref = init_batched(0)
    for _ in range(n_total):
        ref = step_fn(ref)

    state = init_batched(0)
    with checkpoint.open_manager(tmp_path, keep=2) as mgr:
        for it in range(n_first):
            state = step_fn(state)
            checkpoint.save(mgr, it + 1, state, {"iteration": it + 1})
    del state  # the "crash"

    mgr = checkpoint.make_manager(tmp_path, keep=2)
    start = checkpoint.latest_step(mgr)
    assert start == n_first
    template = init_batched(0)
    state, meta = checkpoint.restore(mgr, like=template)
    assert meta["iteration"] == n_first
    for it in range(start, n_total):
        state = step_fn(state)
        checkpoint.save(mgr, it + 1, state)
    checkpoint.close(mgr)

    leaves_equal(state, ref)
    assert int(state.step[0]) == n_total
    # the restored carry had the template's exact signature: no retrace after the resume
    assert N_TRACES["n"] == 1, N_TRACES
    # the run actually learned something (the test is not vacuous)
    assert float(jnp.mean(jnp.abs(ref.params["w"] - TARGET))) < float(
        jnp.mean(jnp.abs(template.params["w"] - TARGET))
    )


def test_zero_size_leaves_round_trip(tmp_path):
    """orbax cannot store zero-size arrays (mjx Data.act of a model without actuator state):
    they are left out and re-created from the template on restore."""
    state = {"act": jnp.zeros((4, 0), jnp.float32), "qpos": jnp.arange(6.0).reshape(2, 3),
             "nested": {"empty_int": jnp.zeros((0,), jnp.int32), "k": jax.random.PRNGKey(3)}}
    mgr = checkpoint.make_manager(tmp_path / "ck", keep=2, async_save=False)
    assert checkpoint.save(mgr, 1, state)
    checkpoint.wait(mgr)
    got, _ = checkpoint.restore(mgr, like=state)
    assert got["act"].shape == (4, 0) and got["act"].dtype == jnp.float32
    assert got["nested"]["empty_int"].shape == (0,) and got["nested"]["empty_int"].dtype == jnp.int32
    np.testing.assert_array_equal(np.asarray(got["qpos"]), np.asarray(state["qpos"]))
    np.testing.assert_array_equal(np.asarray(got["nested"]["k"]), np.asarray(state["nested"]["k"]))
    checkpoint.close(mgr)


def test_fill_takes_missing_accumulators_from_the_template(tmp_path):
    """restore_newest(fill=...): template leaves the checkpoint lacks and ``fill`` accepts come
    from the template (zeros for an abstract one) and are named; the stored leaves are read;
    a lacking leaf ``fill`` refuses still fails the template check."""
    saved = {"metrics": {"a": jnp.full((2,), 1.0)}, "w": jnp.arange(3.0)}
    mgr = checkpoint.make_manager(tmp_path / "ck", keep=2, async_save=False)
    assert checkpoint.save(mgr, 1, saved)
    checkpoint.wait(mgr)
    like = {"metrics": {"a": jnp.zeros((2,)), "b": jnp.full((2,), 7.0)}, "w": jnp.zeros(3)}
    in_metrics = lambda name: name.startswith("metrics.")  # noqa: E731
    got = checkpoint.restore_newest(mgr, like, fill=in_metrics)
    assert got.filled == ("metrics.b",)
    np.testing.assert_array_equal(got.state["metrics"]["a"], np.full(2, 1.0))
    np.testing.assert_array_equal(got.state["metrics"]["b"], np.full(2, 7.0))
    np.testing.assert_array_equal(got.state["w"], np.arange(3.0))
    abstract = jax.eval_shape(lambda: like)
    got = checkpoint.restore_newest(mgr, abstract, fill=in_metrics)
    np.testing.assert_array_equal(got.state["metrics"]["b"], np.zeros(2))
    assert got.state["metrics"]["b"].dtype == jnp.float32
    with pytest.raises(checkpoint.TemplateMismatchError, match="metrics.b"):
        checkpoint.restore_newest(mgr, like)  # no fill: as before
    with pytest.raises(checkpoint.TemplateMismatchError, match="v"):
        checkpoint.restore_newest(mgr, dict(like, v=jnp.zeros(1)), fill=in_metrics)
    checkpoint.close(mgr)


def _corrupt_step(step_dir):
    """Truncate every array data file of a saved step to half its size (a copy cut short)."""
    data = [os.path.join(d, f) for d, _, fs in os.walk(os.path.join(step_dir, "state"))
            for f in fs if os.sep + "d" + os.sep in os.path.join(d, f) + os.sep]
    assert data, step_dir
    for path in data:
        with open(path, "r+b") as f:
            f.truncate(os.path.getsize(path) // 2)


def _three_steps(directory):
    with checkpoint.open_manager(directory, keep=3) as mgr:
        for s in (1, 2, 3):
            checkpoint.save(mgr, s, {"x": jnp.full((64,), float(s)), "n": s}, {"tag": s})


# A failed read of one array leaves orbax's other pending tensorstore reads to call back into
# the asyncio loop it has already closed ("Event loop is closed", unraisable): harmless noise.
_IGNORE_CLOSED_LOOP = pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")


@_IGNORE_CLOSED_LOOP
def test_unreadable_newest_falls_back_with_warning(tmp_path, caplog):
    """A listed but corrupt newest step: restore(step=None) warns naming its path and returns
    the previous one; an explicit step is never replaced; quarantine lets it be saved again."""
    _three_steps(tmp_path)
    _corrupt_step(tmp_path / "3")
    like = {"x": jnp.zeros(64), "n": 0}
    mgr = checkpoint.make_manager(tmp_path, keep=3)
    assert checkpoint.latest_step(mgr) == 3  # still listed: the rename made it "complete"
    with caplog.at_level("WARNING", logger="mcarl.checkpoint"):
        state, meta = checkpoint.restore(mgr, like)
    assert meta["step"] == 2 and state["n"] == 2
    np.testing.assert_array_equal(state["x"], np.full(64, 2.0))
    assert any(str(tmp_path / "3") in r.getMessage() and "step 2" in r.getMessage()
               for r in caplog.records), [r.getMessage() for r in caplog.records]
    got = checkpoint.restore_newest(mgr, like)
    assert got.step == 2 and [s for s, _, _ in got.unreadable] == [3]
    assert got.unreadable[0][1] == str(tmp_path / "3")
    with pytest.raises(Exception):  # an explicit step is read or fails
        checkpoint.restore(mgr, like, step=3)
    # a template mismatch is not corruption: raised at once, no fallback
    with pytest.raises(checkpoint.TemplateMismatchError, match="'x' has shape"):
        checkpoint.restore(mgr, {"x": jnp.zeros(3), "n": 0})
    # a failing check rejects a step like a read error
    def reject_two(s):
        if s["n"] == 2:
            raise ValueError("bad values")
    got = checkpoint.restore_newest(mgr, like, check=reject_two)
    assert got.step == 1 and [s for s, _, _ in got.unreadable] == [3, 2]
    assert "bad values" in got.unreadable[1][2]
    # quarantine: moved aside (kept), no longer listed, the step can be saved again
    dest = checkpoint.quarantine(mgr, 3)
    assert dest == str(tmp_path / checkpoint.UNREADABLE / "3") and os.path.isdir(dest)
    assert checkpoint.all_steps(mgr) == [1, 2]
    assert checkpoint.save(mgr, 3, {"x": jnp.full((64,), 30.0), "n": 3})
    checkpoint.wait(mgr)
    np.testing.assert_array_equal(checkpoint.restore(mgr, like)[0]["x"], np.full(64, 30.0))
    checkpoint.close(mgr)
    mgr = checkpoint.make_manager(tmp_path, keep=3)  # a fresh manager does not list it either
    assert checkpoint.all_steps(mgr) == [1, 2, 3]
    checkpoint.close(mgr)


@_IGNORE_CLOSED_LOOP
def test_no_readable_checkpoint_lists_paths(tmp_path):
    _three_steps(tmp_path)
    for s in (1, 2, 3):
        _corrupt_step(tmp_path / str(s))
    with open(tmp_path / "3" / "metadata" / "metadata", "wb") as f:
        f.write(b"\xff\xfe not json")
    mgr = checkpoint.make_manager(tmp_path, read_only=True)
    with pytest.raises(checkpoint.UnreadableCheckpointError) as e:
        checkpoint.restore(mgr, {"x": jnp.zeros(64), "n": 0})
    msg = str(e.value)
    assert "none of the 3 checkpoints" in msg
    for s in (1, 2, 3):
        assert str(tmp_path / str(s)) in msg
    assert [s for s, _, _ in e.value.tried] == [3, 2, 1]
    # metadata alone: step 3's JSON is garbage, step 2's is intact
    assert checkpoint.restore_metadata(mgr)["tag"] == 2
    with pytest.raises(Exception):
        checkpoint.restore_metadata(mgr, step=3)
    with pytest.raises(ValueError, match="read-only"):
        checkpoint.quarantine(mgr, 3)
    checkpoint.close(mgr)
