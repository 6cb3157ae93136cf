"""Which rows of a long log to draw: few enough for a light page, with every peak kept.

Plotting 18 000 rows per trace makes a report heavy and slow to open, and plain sub-sampling
hides exactly what a reader looks for (the lowest clearance, the largest error). The rows kept
here are the first and last of each bucket of consecutive rows and, in each bucket, the rows of
the minimum and maximum of every series given (the M4 scheme of Jugel et al. 2014), so a line
drawn through them has the same envelope as one through every row. Metrics never use this.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray


def display_rows(series: Sequence[ArrayLike], max_points: int = 4000) -> NDArray[np.int64]:
    """Sorted row indices (K,), K <= max_points, keeping each bucket's first, last, min and max rows.

    ``series``: 1-D arrays of equal length T (NaN ignored). All rows when T <= max_points.
    """
    arrays = [np.asarray(s, float) for s in series]
    n = arrays[0].shape[0] if arrays else 0
    if any(a.shape != (n,) for a in arrays):
        raise ValueError("display_rows: series must be 1-D and of equal length")
    if n <= max_points:
        return np.arange(n, dtype=np.int64)
    per_bucket = 2 + 2 * len(arrays)
    buckets = max(1, max_points // per_bucket)
    size = -(-n // buckets)
    starts = np.arange(0, n, size)
    ends = np.minimum(starts + size, n) - 1
    picks = [starts, ends]
    pad = starts.size * size - n
    for a in arrays:
        lo = np.where(np.isnan(a), np.inf, a)
        hi = np.where(np.isnan(a), -np.inf, a)
        lo = np.concatenate((lo, np.full(pad, np.inf))).reshape(-1, size)
        hi = np.concatenate((hi, np.full(pad, -np.inf))).reshape(-1, size)
        picks.append(starts + np.argmin(lo, axis=1))
        picks.append(starts + np.argmax(hi, axis=1))
    return np.unique(np.clip(np.concatenate(picks), 0, n - 1)).astype(np.int64)
