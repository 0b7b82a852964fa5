"""Paper variant P0 (Table 3). Scale after a colon: configs/p0.py:quickstart|long|paper."""
from mcarl import config


def get_config(scale: str = "quickstart"):
    return config.make("p0", scale or "quickstart")
