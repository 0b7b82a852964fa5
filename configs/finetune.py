"""Fine-tune a trained run (mcarl.config.finetune; a warm start, mcarl/run.py "Warm start").

    python launch/train.py --config=configs/finetune.py --workdir=runs/long_ft \
        --config.run.init_from=runs/long/p3
    python launch/train.py --config=configs/finetune.py:p3,quickstart ...   # another scale

Variant and scale after a colon (default p3 at ``long``): those of the run it starts from, so
that the networks match.
"""
from mcarl import config


def get_config(arg: str = "p3,long"):
    variant, _, scale = (arg or "p3,long").partition(",")
    return config.finetune(config.make(variant or "p3", scale or "long"))
