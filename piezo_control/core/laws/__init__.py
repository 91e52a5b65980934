"""The feed-forward's and the feedback's laws, each registered by name (see laws/base.py)."""
from .base import CONTROLLERS, INVERSES, PREFILTERS, Controller, Inverse, PerRowBatch, Prefilter
from . import adaptive_control, controllers, inverses, prefilters, state_space  # noqa: F401  (register the built-in laws)

__all__ = ["CONTROLLERS", "INVERSES", "PREFILTERS", "Controller", "Inverse", "PerRowBatch", "Prefilter"]
