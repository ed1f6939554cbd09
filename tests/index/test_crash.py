"""Crash safety with real processes: writers SIGKILLed at random moments (see `crash_harness`)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pytest
from crash_harness import run_experiment

# 200 kills take ~60 s on the loaded 2-core development machine; the budget bounds a slower one, where
# the test still demands at least MIN_KILLS.
TARGET_KILLS = 200
MIN_KILLS = 100
BUDGET_S = 150.0


@pytest.mark.slow
def test_writer_killed_at_random_moments_never_loses_or_tears_a_batch(
    tmp_path: Path, record_property: Callable[[str, object], None]
) -> None:
    report = run_experiment(tmp_path / "store", min_kills=TARGET_KILLS, budget_s=BUDGET_S)
    print(report.summary())
    for name in ("kills", "self_kills", "acked_batches", "acked_frame_writes", "final_frames"):
        record_property(name, getattr(report, name))
    record_property("losses", len(report.failures))
    assert not report.failures, "\n".join(report.failures)
    assert report.kills >= MIN_KILLS, report.summary()
    assert report.acked_batches > 0 and report.final_frames > 0, report.summary()
