"""`placerec maps compact`: on-demand history compaction of a store folder, and its bad input."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import numpy as np
import pytest
from server_process import placerec_cli, quiet_env

from index import FrameRecord, HistoryPolicy, Intrinsics, MapConfig, MapStore, OpenOptions

pytestmark = pytest.mark.slow

CONFIG = MapConfig(
    model_fingerprint="cli-test", descriptor_dim=16, num_centres=8, centre_dim=16, max_points=64
)


def _record(frame_id: str, seed: int) -> FrameRecord:
    rng = np.random.default_rng(seed)
    desc = rng.standard_normal(16).astype(np.float32)
    return FrameRecord(
        frame_id=frame_id,
        pose=np.eye(4),
        intrinsics=Intrinsics(525.0, 525.0, 79.5, 59.5, 160, 120),
        model_fingerprint=CONFIG.model_fingerprint,
        descriptor=desc / np.linalg.norm(desc),
        centres=rng.standard_normal((8, 16)).astype(np.float16),
        centre_xyz=rng.uniform(-3, 3, (8, 3)).astype(np.float32),
        points=rng.uniform(-1, 1, (64, 9)).astype(np.float16),
    )


def _run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [*placerec_cli(), "maps", "compact", *args],
        capture_output=True,
        text=True,
        env=quiet_env(),
        timeout=120,
    )


def test_maps_compact_bounds_a_maps_history_and_keeps_its_frames(tmp_path: Path) -> None:
    root = tmp_path / "store"
    store = MapStore(root, options=OpenOptions(history=HistoryPolicy(compact_every=0)))  # no schedule
    store.create_map("m", CONFIG)
    with store.open_map("m") as m:
        m.add_frames([_record(f"f{i}", i) for i in range(10)])
        for i in range(20):
            m.add_frames([_record(f"f{i % 10}", 100 + i)])
        assert len(m.versions()) == 22
        expected = {f: m.get_frame(f) for f in m.frame_ids()}

    done = _run("m", "--store", str(root), "--keep-versions", "3", "--grace-s", "0", "--json")
    assert done.returncode == 0, done.stderr
    (report,) = json.loads(done.stdout)["maps"]
    assert report["map_id"] == "m" and report["versions_kept"] == 3 and report["versions_dropped"] > 0
    assert report["lance_versions_removed"] > 0 and report["bytes_removed"] > 0

    with MapStore(root).open_map("m") as m:
        assert len(m.versions()) == 3
        assert sorted(m.frame_ids()) == sorted(expected)
        for fid, record in expected.items():
            assert np.array_equal(m.get_frame(fid).descriptor, record.descriptor)
        m.verify()

    everything = _run("--store", str(root))  # every map, text output
    assert everything.returncode == 0, everything.stderr
    assert everything.stdout.startswith("m: version ")


def test_maps_compact_bad_input_is_one_line_and_an_exit_code(tmp_path: Path) -> None:
    (tmp_path / "store").mkdir()
    for args, code in (
        (["nope", "--store", str(tmp_path / "store")], 3),
        (["Bad/Name", "--store", str(tmp_path / "store")], 2),
        (["m", "--store", str(tmp_path / "missing")], 2),
    ):
        done = _run(*args)
        assert done.returncode == code, (args, done.stdout, done.stderr)
        assert done.stderr.startswith("error: ") and done.stderr.count("\n") == 1, done.stderr
        assert "Traceback" not in done.stderr
    assert not (tmp_path / "missing").exists()  # nothing created


def test_the_help_states_the_policy_defaults() -> None:
    done = subprocess.run(
        [*placerec_cli(), "maps", "compact", "--help"],
        capture_output=True,
        text=True,
        env=quiet_env({"COLUMNS": "300"}),
        timeout=60,
    )
    assert done.returncode == 0
    policy = HistoryPolicy()
    assert f"(default {policy.keep_versions})" in done.stdout
    assert f"(default {policy.grace_s:g})" in done.stdout
