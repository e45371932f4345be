"""Small numpy helpers for the planner's hot paths."""

from __future__ import annotations

import numpy as np

__all__ = ["unique"]


def unique(a) -> np.ndarray:
    """``np.unique(a)`` (the sorted distinct values, flattened), without its first call
    importing ``numpy.ma`` (which ``np.unique`` asks whether ``a`` is masked; 10-20 ms of a
    fresh process's plan). The same sort and the same comparison, hence the same array; an
    array with NaN goes to ``np.unique`` itself (its NaN rule)."""
    ar = np.array(a).ravel()  # a copy: sorted in place below
    if ar.dtype.kind in "fc" and ar.size and np.isnan(ar).any():
        return np.unique(ar)
    ar.sort()
    mask = np.empty(ar.shape, dtype=bool)
    mask[:1] = True
    np.not_equal(ar[1:], ar[:-1], out=mask[1:])
    return ar[mask]
