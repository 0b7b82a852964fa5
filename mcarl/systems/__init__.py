"""Robots as data -> MJCF -> MjModel -> brax System; morphology/control vectors; the pure edit.

Public API (see docs/systems.md):
  ROBOTS, get_spec, RobotSpec, LEGS, JOINTS
  to_mjcf, load_mj_model, load_system, SimOptions
  morphology: MORPH_FIELDS, CTRL_FIELDS, Ranges, make_ranges, ranges, robot_vectors, sample,
              normalise, outside_preset
  edit: apply, make_editor, home_qpos
"""
from mcarl._quiet import import_mjx

import_mjx()  # before the modules below import it: no "Failed to import warp" lines

from mcarl.systems import edit, morphology, rules, specs  # noqa: E402, F401
from mcarl.systems.edit import apply, home_qpos, make_editor  # noqa: E402, F401
from mcarl.systems.mjcf import SimOptions, load_mj_model, load_system, to_mjcf  # noqa: E402, F401
from mcarl.systems.morphology import (  # noqa: E402, F401
    CTRL_FIELDS, MORPH_FIELDS, PRESETS, Ranges, make_ranges, normalise, outside_preset, ranges,
    robot_vectors, sample,
)
from mcarl.systems.specs import (  # noqa: E402, F401
    JOINTS, LEG_SIGNS, LEGS, ROBOTS, RobotSpec, get_spec)
