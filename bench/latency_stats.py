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


#: The stages the issue-7 latency target adds up: decode + preprocess + embed + search + rerank.
TARGET_STAGES: tuple[str, ...] = ("decode", "preprocess", "embed", "search", "rerank")


def target_stage_sums(timings: list[dict[str, float]]) -> list[float]:
    """Per request, the sum of its TARGET_STAGES timings (ms); a request missing one is left out."""
    return [sum(t[s] for s in TARGET_STAGES) for t in timings if all(s in t for s in TARGET_STAGES)]
