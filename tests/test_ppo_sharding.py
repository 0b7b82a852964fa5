"""Data parallel PPO: 2 (forced host) CPU devices give the same result as 1 device, and the
joystick env's compacted-reset step runs shard-local over the mesh (no vmap(step) fallback).

Runs in a subprocess because the device count is fixed when JAX initialises
(XLA_FLAGS=--xla_force_host_platform_device_count=2). The device count is part of JAX's
persistent-cache key (the same jitted function gets another key in a 2-device process), so
nothing compiled here is shared with the other test modules: the programs are kept small.
"""
import json
import os
import subprocess
import sys
import textwrap

SCRIPT = textwrap.dedent("""
    import json, os
    import jax, jax.numpy as jnp, numpy as np
    from mcarl.envs.toy import ToyJoystickEnv, UniformCurriculum
    from mcarl.networks import NetworkConfig
    from mcarl.ppo import PPOConfig, batched_step, make_train
    assert jax.device_count() == 2, jax.devices()
    net = NetworkConfig(actor_hidden=(32, 32), critic_hidden=(32, 32), morph_layers=(16, 8),
                        env_encoder_hidden=(16,), adapt_hidden=(16,))
    env = ToyJoystickEnv(history_len=4)
    cur = UniformCurriculum()
    out = {}
    runs = {}
    for d in (1, 2):
        cfg = PPOConfig(num_envs=16, rollout_length=8, num_epochs=2, num_minibatches=2,
                        num_devices=d, network=net)
        tr = make_train(cfg, env, cur)
        ts = tr.init(jax.random.PRNGKey(0))
        # the learner's env step: batch_step, under shard_map on 2 devices
        # (the jitted iteration's own trace: the calls below reuse it)
        out[f"shard_map_{d}"] = "shard_map" in str(tr.train_iteration.trace(ts).jaxpr)
        for _ in range(3):
            ts, m = tr.train_iteration(ts)
        x = ts.env_state.obs["state"]
        out[f"devices_{d}"] = len(x.sharding.device_set)
        out[f"shard_rows_{d}"] = sorted({s.data.shape[0] for s in x.addressable_shards})
        runs[d] = (jax.device_get(ts.params), jax.device_get(m), jax.device_get(x))
    (p1, m1, x1), (p2, m2, x2) = runs[1], runs[2]
    diffs = jax.tree.leaves(jax.tree.map(lambda a, b: float(np.max(np.abs(a - b))), p1, p2))
    out["max_param_diff"] = max(diffs)
    out["max_param_abs"] = max(jax.tree.leaves(jax.tree.map(lambda a: float(np.max(np.abs(a))), p1)))
    out["obs_diff"] = float(np.max(np.abs(x1 - x2)))
    out["reward"] = [float(m1["reward_per_step"]), float(m2["reward_per_step"])]
    out["lr"] = [float(m1["learning_rate"]), float(m2["learning_rate"])]

    # the joystick env over a 2-device mesh: batched_step is batch_step under shard_map, and each
    # env's trajectory (short episodes: resets on several steps) equals the 1-device batch_step's
    from jax.sharding import Mesh, NamedSharding, PartitionSpec as P
    from mcarl.envs import JoystickEnv, default_config
    ecfg = default_config()
    ecfg.episode_length_s = 3 * 0.02
    ecfg.history_len = 4
    # the robot's own morphology (per-env System leaves: the env factors, drawn per episode):
    # no morphology edit in the resets, 40 % less to compile for each of the two steps; the
    # edit's batched resets are tests/test_env.py's (batch_step equals vmap(step))
    ecfg.morph_mode = "fixed"
    jenv = JoystickEnv(ecfg)
    mesh = Mesh(jax.devices()[:2], ("env",))
    n = 8
    s0 = jax.jit(jax.vmap(jenv.reset))(jax.random.split(jax.random.PRNGKey(0), n))
    acts = 0.3 * jax.random.normal(jax.random.PRNGKey(1), (7, n, 12))
    sharded = jax.jit(batched_step(jenv, mesh))
    local = jax.jit(batched_step(jenv))
    # empty leaves come out of the sharded step replicated: put them so, or the second call
    # compiles the step again
    sa = jax.device_put(s0, jax.tree.map(
        lambda x: NamedSharding(mesh, P("env") if x.size else P()), s0))
    # the jaxpr of the program the loop below runs (jit's trace cache: traced once)
    a0 = jax.device_put(acts[0], NamedSharding(mesh, P("env")))
    out["shard_map"] = "shard_map" in str(sharded.trace(sa, a0).jaxpr)
    sb = jax.device_put(s0, jax.devices()[0])  # committed, as its outputs: one compile
    dones = 0.0
    for a in acts:
        sa = sharded(sa, jax.device_put(a, NamedSharding(mesh, P("env"))))
        sb = local(sb, a)
        dones += float(sb.done.sum())
    out["env_devices"] = len(sa.obs["state"].sharding.device_set)
    out["env_dones"] = dones
    def as_np(x):  # typed PRNG keys -> their uint32 data
        if jnp.issubdtype(x.dtype, jax.dtypes.prng_key):
            x = jax.random.key_data(x)
        return np.asarray(x)
    la, lb = [as_np(x) for x in jax.tree.leaves(sa)], [as_np(x) for x in jax.tree.leaves(sb)]
    out["env_exact_equal"] = all(np.array_equal(x, y) for x, y in zip(la, lb)
                                 if not np.issubdtype(x.dtype, np.floating))
    out["env_diff"] = max(float(np.max(np.abs(x.astype(np.float64) - y.astype(np.float64))))
                          for x, y in zip(la, lb) if np.issubdtype(x.dtype, np.floating) and x.size)
    print("RESULT " + json.dumps(out))
""")


def test_two_devices_match_one_device():
    flags = (os.environ.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=2")
    env = dict(os.environ, XLA_FLAGS=flags.strip(),
               JAX_PLATFORMS="cpu")
    proc = subprocess.run([sys.executable, "-c", SCRIPT], env=env, capture_output=True, text=True,
                          timeout=600, cwd=os.path.dirname(os.path.dirname(__file__)))
    assert proc.returncode == 0, proc.stderr[-4000:]
    line = [ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT ")][-1]
    res = json.loads(line[len("RESULT "):])
    assert not res["shard_map_1"] and res["shard_map_2"]  # the learner's env step, 2 devices
    assert res["devices_1"] == 1 and res["devices_2"] == 2
    assert res["shard_rows_1"] == [16] and res["shard_rows_2"] == [8]  # env axis split 8 + 8
    assert res["max_param_diff"] < 1e-4 * max(1.0, res["max_param_abs"]), res
    assert res["obs_diff"] < 1e-4, res
    assert abs(res["reward"][0] - res["reward"][1]) < 1e-4, res
    assert abs(res["lr"][0] - res["lr"][1]) < 1e-9, res
    # joystick env: shard-local compacted resets, same trajectories as on one device
    assert res["shard_map"] and res["env_devices"] == 2, res
    assert res["env_dones"] >= 8, res  # resets happened (3-step episodes, 7 steps, 8 envs)
    assert res["env_diff"] < 1e-5 and res["env_exact_equal"], res  # floats; ints/bools/keys
