"""McARL (P3: state + morph, HACL) at the 'quickstart' scale; see mcarl/config.py for the scales."""
from mcarl import config


def get_config(variant: str = "p3"):
    return config.make(variant or "p3", "quickstart")
