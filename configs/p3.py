"""Paper variant P3 (Table 3). Scale after a colon: configs/p3.py:quickstart|long|paper."""
from mcarl import config


def get_config(scale: str = "quickstart"):
    return config.make("p3", scale or "quickstart")
