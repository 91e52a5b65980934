"""Small numeric helpers shared by the cores' per-sample paths."""
from __future__ import annotations

import numpy as np


def is_scalar(x) -> bool:
    """True for one sample (a Python or numpy scalar), False for a (B,) batch.

    ``np.ndim`` alone costs ~1–2 µs a call; the isinstance check first keeps the per-sample path of the
    lock-step graph cheap (float and np.float64 both pass it).
    """
    return isinstance(x, (float, int)) or np.ndim(x) == 0
