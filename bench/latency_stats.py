"""Latency summaries shared by the benchmarks: p50 / p99 / mean of a sample, in milliseconds."""

from __future__ import annotations

import numpy as np


def percentiles(values: list[float]) -> dict[str, float | int | None]:
    """p50 / p99 / mean (milliseconds, 0.01) and the sample size; None when empty."""
    if not values:
        return {"p50": None, "p99": None, "mean": None, "n": 0}
    arr = np.asarray(values, dtype=np.float64)
    return {
        "p50": round(float(np.percentile(arr, 50)), 2),
        "p99": round(float(np.percentile(arr, 99)), 2),
        "mean": round(float(arr.mean()), 2),
        "n": int(arr.size),
    }
