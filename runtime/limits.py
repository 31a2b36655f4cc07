"""Output conditioning: rate limit, then absolute limits, in place."""

from __future__ import annotations

import numpy as np


class OutputLimiter:
    """Clamp ``u`` to ``|u - u_prev| <= du_max`` and then to ``[u_min, u_max]`` (units of u).

    The absolute limits win over the rate limit, so an operating point outside the limits is
    pulled inside at once rather than at the rate limit.
    """

    def __init__(self, u_min: np.ndarray, u_max: np.ndarray, du_max: np.ndarray):
        self._u_min, self._u_max, self._du_max = np.array(u_min), np.array(u_max), np.array(du_max)
        self._lo = np.zeros_like(self._u_min)
        self._hi = np.zeros_like(self._u_min)

    def apply(self, u_raw: np.ndarray, u_prev: np.ndarray, out: np.ndarray) -> np.ndarray:
        np.subtract(u_prev, self._du_max, out=self._lo)
        np.add(u_prev, self._du_max, out=self._hi)
        # np.clip's Python wrapper costs more than the ufuncs it stands for; same result (NaN
        # stays NaN) since lo <= hi and u_min < u_max.
        np.maximum(u_raw, self._lo, out=out)
        np.minimum(out, self._hi, out=out)
        np.maximum(out, self._u_min, out=out)
        np.minimum(out, self._u_max, out=out)
        return out
