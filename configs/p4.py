"""Paper variant P4 (Table 3). Scale after a colon: configs/p4.py:quickstart|long|paper."""
from mcarl import config


def get_config(scale: str = "quickstart"):
    return config.make("p4", scale or "quickstart")
