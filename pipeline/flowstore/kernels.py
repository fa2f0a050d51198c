"""Compiled kernel of the flow store's writer (kept apart so that readers never import numba)."""

import numba
import numpy as np


@numba.njit(cache=True, nogil=True)
def to_fixed(values, inverse_scale, limit, out):  # pragma: no cover - compiled
    """out = clip(rint(values * inverse_scale), -limit, limit) in one pass (numpy needs four)."""
    for i in range(values.size):
        out[i] = min(max(np.rint(values[i] * inverse_scale), -limit), limit)
