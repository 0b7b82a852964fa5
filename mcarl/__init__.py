"""mcarl: JAX-native Morphology-Control-Aware RL for quadruped locomotion.

The public API is exported lazily (``import mcarl`` imports nothing heavy)::

    mcarl.load_policy(path, seed=0)      # run dir / checkpoint step dir -> Policy
    mcarl.load_curriculum(path, seed=0)  # -> (curriculum, its stored carry, step)
    mcarl.rollout(policy, robot="go2", commands=[1.0, 0, 0], num_envs=4, steps=200)
    mcarl.make_env("go2")                # JoystickEnv (fixed robot) / from a config
    mcarl.make_train(ppo_config, env, curriculum)   # mcarl.ppo.make_train
    mcarl.sim2sim(policy, robot="go2", mjcf=None)   # MuJoCo C sim-to-sim (mcarl/sim2sim.py)
    mcarl.export_policy(policy, "go2", "deploy/go2")  # NumPy deploy bundle (mcarl/export.py)

See mcarl/api.py.
"""
_API = ("load_policy", "load_curriculum", "rollout", "make_env", "make_train", "Policy",
        "Trajectory", "sim2sim", "export_policy")

__all__ = list(_API)


def __getattr__(name):
    if name == "sim2sim":  # the module itself: calling it calls mcarl.sim2sim.sim2sim
        import mcarl.sim2sim as module

        return module
    if name == "export_policy":
        from mcarl.export import export_policy

        return export_policy
    if name in _API:
        from mcarl import api

        return getattr(api, name)
    raise AttributeError(f"module 'mcarl' has no attribute {name!r}")


def __dir__():
    return sorted(list(globals()) + list(_API))
