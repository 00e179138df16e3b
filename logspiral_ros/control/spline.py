"""Fast scalar evaluation of a scipy ``CubicSpline`` (the control loop's hot path).

``CubicSpline.__call__`` costs ~8 us per scalar call (array wrapping, dispatch); the
controller evaluates ~20 per step. Here one call is a bisection plus Horner's rule on the
same piecewise coefficients, so the values equal scipy's to rounding. Pure module.
"""
from __future__ import annotations

from bisect import bisect_right

import numpy as np
from scipy.interpolate import CubicSpline


class FastSpline:
    """Value and first two derivatives of a cubic spline at one point.

    Outside the breakpoints the end polynomials are extended (as scipy's default)."""

    def __init__(self, spline: CubicSpline) -> None:
        self.breaks = [float(b) for b in spline.x]
        c = np.asarray(spline.c, dtype=float)      # (4, intervals, *value_shape), c[0]: d^3
        self.scalar = c.ndim == 2
        rows = np.moveaxis(c, 1, 0)               # (intervals, 4, *value_shape)
        self.rows = [tuple(float(v) for v in r) for r in rows] if self.scalar else list(rows)
        self.last = len(self.rows) - 1

    def __call__(self, x: float, nu: int = 0):
        i = min(max(bisect_right(self.breaks, x) - 1, 0), self.last)
        d = x - self.breaks[i]
        c3, c2, c1, c0 = self.rows[i]
        if nu == 0:
            return ((c3 * d + c2) * d + c1) * d + c0
        if nu == 1:
            return (3.0 * c3 * d + 2.0 * c2) * d + c1
        if nu == 2:
            return 6.0 * c3 * d + 2.0 * c2
        raise ValueError(f'nu: must be 0, 1 or 2, got {nu!r}')
