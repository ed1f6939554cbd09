"""The Ray engine, end to end, each checks file re-run in a loopback-only network namespace.

Run just these with ``python -m pytest -q tests/cluster`` (root, or where ``unshare --net`` is permitted,
with the `cluster` extra installed); they skip, saying why, elsewhere. Each takes about a minute or two.
"""

from __future__ import annotations

import pytest
from namespace import run_in_loopback_namespace

pytestmark = [pytest.mark.ray, pytest.mark.slow, pytest.mark.data]


def test_serve_engine_ray_two_replicas() -> None:
    """`placerec serve --engine ray --replicas 2`: ingest and localize real frames, both replicas answer,
    answers equal the plain server's on the same map (serve_checks.py)."""
    run_in_loopback_namespace("serve_checks.py", timeout_s=420)


def test_batch_engine_ray_equals_plain_and_resumes() -> None:
    """`placerec batch --engine ray` equals the plain batch and resumes after a kill (batch_checks.py)."""
    run_in_loopback_namespace("batch_checks.py", timeout_s=420)
