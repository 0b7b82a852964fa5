"""The morphology-conditioned joystick env (brax Env API on MJX) and its pure parts.

  JoystickEnv(config=None, command_sampler=None)   joystick.py
  default_config(), validate(config)              config.py
  make_uniform_sampler(low, high, bins)           commands.py
  rewards (one pure function per term)            rewards.py
  observations (layout, history), factors, contacts, sysbatch
"""
from mcarl.envs import commands, config, contacts, factors, observations, rewards, sysbatch  # noqa: F401
from mcarl.envs.commands import make_uniform_sampler  # noqa: F401
from mcarl.envs.config import default_config, validate  # noqa: F401
from mcarl.envs.joystick import JoystickEnv  # noqa: F401
from mcarl.envs.observations import PRIVILEGED_LAYOUT, STATE_LAYOUT  # noqa: F401
