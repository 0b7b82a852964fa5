"""Paper variant P2 (Table 3). Scale after a colon: configs/p2.py:quickstart|long|paper."""
from mcarl import config


def get_config(scale: str = "quickstart"):
    return config.make("p2", scale or "quickstart")
