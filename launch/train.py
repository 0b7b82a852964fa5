"""Train a McARL policy.

    python launch/train.py --config=configs/quickstart.py
    python launch/train.py --config=configs/p3.py:long --config.env.robot=go2 \
        --config.ppo.num_envs=512 --workdir=runs/p3_go2
    python launch/train.py --config=configs/p3.py --workdir=runs/p3 --resume   # continue a run
    python launch/train.py --config=configs/p3.py --workdir=runs/p3 --overwrite  # start over
    python launch/train.py --config=configs/p3.py:long --config.ppo.num_envs=7 --validate_only
    python launch/train.py --config=configs/finetune.py --workdir=runs/p3_ft \
        --config.run.init_from=runs/p3_long  # fine-tune a trained run (a warm start)

Writes ``<workdir>/config.json``, ``metrics.csv``, TensorBoard events under ``tb/`` and orbax
checkpoints of the whole train state under ``checkpoints/``. Invalid configs fail before any
compile with a message naming the field (``--validate_only``: only that check and the
workdir's -- a fresh start over an earlier run's checkpoints, or a ``--resume`` with another
config, is refused as the launch would refuse it -- nothing built or written). See mcarl/run.py.
"""
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from absl import app, flags  # noqa: E402
from ml_collections import config_flags  # noqa: E402

_CONFIG = config_flags.DEFINE_config_file("config", "configs/quickstart.py", "experiment config")
_WORKDIR = flags.DEFINE_string("workdir", None, "run directory (default: config.run.workdir)")
_RESUME = flags.DEFINE_bool("resume", False, "continue from the newest checkpoint in workdir")
_OVERWRITE = flags.DEFINE_bool("overwrite", False, "move an earlier run in workdir to "
                                "<workdir>/.replaced/<time>/ and start over")
_MAX_IT = flags.DEFINE_integer("max_iterations", None, "stop after this many iterations")
_VALIDATE = flags.DEFINE_bool("validate_only", False, "check the config (with its overrides) "
                              "and the workdir (with --resume / --overwrite) as a launch "
                              "would and exit: nothing is built or written")


def main(argv):
    del argv
    from absl import logging

    logging.set_verbosity(logging.WARNING)  # orbax logs every checkpoint step at INFO
    from mcarl import run

    if _VALIDATE.value:
        from mcarl import config as mcfg

        config = _CONFIG.value
        mcfg.validate(config)  # raises ValueError naming the field
        workdir = os.path.abspath(_WORKDIR.value or config.run.workdir)
        # the workdir as this launch would find it (a resume's config against the saved one)
        what = run.check_workdir(config, workdir, resume=_RESUME.value,
                                 overwrite=_OVERWRITE.value)
        said = {"fresh": "a fresh start", "resume": "resumes with this config",
                "overwrite": "the earlier run would be moved aside"}[what]
        if config.run.init_from and what != "resume":
            said += f", warm-started from {config.run.init_from}"
        print(f"config valid: variant {config.variant}, scale {config.scale}; {workdir}: {said}")
        return

    out = run.train(_CONFIG.value, _WORKDIR.value, resume=_RESUME.value,
                    overwrite=_OVERWRITE.value, max_iterations=_MAX_IT.value)
    print(f"trained {out['iterations']} iterations in {out['wall_s']:.0f} s -> {out['workdir']}")


if __name__ == "__main__":
    app.run(main)
