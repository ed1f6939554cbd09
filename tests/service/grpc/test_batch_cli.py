"""`placerec batch` end to end: a process streaming queries to the real server, JSON lines out, exit codes."""

from __future__ import annotations

import base64
import json
import subprocess
from pathlib import Path

import pytest
from grpc_harness import ADMIN, corner_depth_png, corner_frame, intrinsics_for, placerec_cli, quiet_env

from proto.placerec.v1 import placerec_pb2 as pb
from service.grpc.client import connect


@pytest.fixture(scope="module")
def batch_map(grpc_server) -> str:
    """Map "batch" with three corner frames."""
    with connect(grpc_server.grpc_url, ADMIN) as c:
        c.stub.CreateMap(pb.CreateMapRequest(map_id="batch"), metadata=c.metadata, timeout=30)
        frames = [corner_frame(f"b{i}", shift=0.15 * i) for i in range(3)]
        reply = c.stub.IngestFrames(
            iter([pb.IngestFramesRequest(map_id="batch", frames=frames)]), metadata=c.metadata, timeout=120
        )
        assert reply.stored_count == 3
    return "batch"


def _run_batch(grpc_server, *args: str) -> subprocess.CompletedProcess:
    cmd = [*placerec_cli(), "batch", "--url", grpc_server.grpc_url, "--no-progress", "--json", *args]
    env = quiet_env() | {"PLACEREC_API_KEY": ADMIN}
    return subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=300)


def _frame_json(frame_id: str, shift: float, depth: bytes | None = None) -> dict:
    fx, fy, cx, cy = intrinsics_for(80, 60)
    depth = corner_depth_png(shift=shift) if depth is None else depth
    return {
        "frame_id": frame_id,
        "depth": base64.b64encode(depth).decode(),
        "depth_scale": 1000.0,
        "intrinsics": {"fx": fx, "fy": fy, "cx": cx, "cy": cy},
        "pose": corner_frame(shift=shift).pose[:],
    }


def _lines(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines()]


@pytest.mark.slow
def test_batch_of_a_frame_file_writes_results_in_input_order(grpc_server, batch_map, tmp_path: Path) -> None:
    queries = tmp_path / "queries.jsonl"
    frames = [_frame_json(f"q{i}", 0.05 * i) for i in range(5)]
    queries.write_text("".join(json.dumps(f) + "\n" for f in frames))
    out = tmp_path / "results.jsonl"
    done = _run_batch(grpc_server, "--map", batch_map, str(queries), "--out", str(out), "--top-k", "2")
    assert done.returncode == 0, done.stderr
    summary = json.loads(done.stdout)
    assert summary["ok"] and summary["queries"] == summary["answered"] == 5 and summary["errors"] == 0
    assert summary["localized"] + summary["not_localized"] == 5
    assert summary["queries_per_s"] > 0 and summary["server_ms_p50"] > 0
    lines = _lines(out)
    assert [(line["index"], line["frame_id"]) for line in lines] == [(i, f"q{i}") for i in range(5)]
    for line, frame in zip(lines, frames, strict=True):
        assert line["status"] in ("LOCALIZED", "NOT_LOCALIZED")
        assert 1 <= len(line["matches"]) <= 2
        assert {m["frame_id"] for m in line["matches"]} <= {"b0", "b1", "b2"}
        assert line["known_pose"] == pytest.approx(frame["pose"])
        assert "total" in line["timing_ms"]


@pytest.mark.slow
def test_a_bad_query_is_reported_on_its_line_and_exit_code_1(grpc_server, batch_map, tmp_path: Path) -> None:
    folder = tmp_path / "queries"
    folder.mkdir()
    (folder / "a.json").write_text(json.dumps({"frames": [_frame_json("good0", 0.0)]}))
    (folder / "b.jsonl").write_text(
        json.dumps(_frame_json("broken", 0.0, depth=b"not a png"))
        + "\n"
        + json.dumps(_frame_json("good1", 0.1))
        + "\n"
    )
    out = tmp_path / "out" / "results.jsonl"
    done = _run_batch(grpc_server, "--map", batch_map, str(folder), "--out", str(out))
    assert done.returncode == 1, done.stderr
    summary = json.loads(done.stdout)
    assert (summary["answered"], summary["errors"], summary["ok"]) == (3, 1, False)
    lines = _lines(out)
    assert [line["frame_id"] for line in lines] == ["good0", "broken", "good1"]
    assert lines[1]["error"]["code"] == "INVALID_ARGUMENT" and lines[1]["error"]["field"] == "depth"
    assert "error" not in lines[0] and "error" not in lines[2]


@pytest.mark.slow
def test_unknown_map_exits_3_and_unreadable_input_exits_2(grpc_server, batch_map, tmp_path: Path) -> None:
    queries = tmp_path / "q.jsonl"
    queries.write_text(json.dumps(_frame_json("q", 0.0)) + "\n")
    done = _run_batch(grpc_server, "--map", "no-such-map", str(queries), "--out", str(tmp_path / "r.jsonl"))
    assert done.returncode == 3, done.stderr
    assert json.loads(done.stdout)["code"] == "NOT_FOUND"
    bad = tmp_path / "bad.jsonl"
    bad.write_text("{not json\n")
    done = _run_batch(grpc_server, "--map", batch_map, str(bad), "--out", str(tmp_path / "r2.jsonl"))
    assert done.returncode == 2, done.stderr
    assert "bad.jsonl:1" in json.loads(done.stdout)["error"]


@pytest.mark.data
@pytest.mark.slow
def test_batch_of_a_dataset_folder(grpc_server, batch_map, shared_data: Path, tmp_path: Path) -> None:
    sequence = shared_data / "tum" / "rgbd_dataset_freiburg1_xyz_first10"
    out = tmp_path / "tum.jsonl"
    done = _run_batch(
        grpc_server, "--map", batch_map, "--source", "tum", str(sequence), "--stride", "3", "--out", str(out)
    )
    assert done.returncode == 0, done.stderr
    summary = json.loads(done.stdout)
    assert summary["queries"] == summary["answered"] == 4  # frames 0, 3, 6, 9 of 10
    lines = _lines(out)
    assert [line["index"] for line in lines] == [0, 1, 2, 3]
    assert all(line["frame_id"].startswith("depth/") and len(line["known_pose"]) == 16 for line in lines)
