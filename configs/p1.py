"""Paper variant P1 (Table 3). Scale after a colon: configs/p1.py:quickstart|long|paper."""
from mcarl import config


def get_config(scale: str = "quickstart"):
    return config.make("p1", scale or "quickstart")
