"""Paper variant P5 (Table 3). Scale after a colon: configs/p5.py:quickstart|long|paper."""
from mcarl import config


def get_config(scale: str = "quickstart"):
    return config.make("p5", scale or "quickstart")
