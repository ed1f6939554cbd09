"""`placerec batch` on a Parquet query table: the same answers as the same frames as a dataset folder or as
REST frame JSON, and a clear error for a table that does not follow the schema."""

from __future__ import annotations

import base64
import json
import subprocess
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from grpc_harness import ADMIN, placerec_cli, quiet_env

from proto.placerec.v1 import placerec_pb2 as pb
from service.cli.batch_inputs import PARQUET_SCHEMA, QueryFrame, from_source
from service.grpc.client import connect
from service.grpc.frame_messages import frame_to_proto

STRIDE, QUERIES = 40, 3  # fr1/rpy frames 0, 40, 80


def _run_batch(url: str, *args: str) -> subprocess.CompletedProcess:
    cmd = [*placerec_cli(), "batch", "--url", url, "--no-progress", "--json", *args]
    env = quiet_env() | {"PLACEREC_API_KEY": ADMIN}
    return subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=300)


def _row(query: QueryFrame) -> dict:
    f = query.frame
    fx, fy, cx, cy = f.intrinsics
    return {
        "frame_id": f.frame_id,
        "color": f.color,
        "depth": f.depth,
        "depth_scale": f.depth_scale,
        "fx": fx,
        "fy": fy,
        "cx": cx,
        "cy": cy,
        "width": None,
        "height": None,
        "pose": None if query.known_pose is None else list(query.known_pose),
        "timestamp": f.timestamp,
    }


def _json(query: QueryFrame) -> dict:
    f = query.frame
    fx, fy, cx, cy = f.intrinsics
    return {
        "frame_id": f.frame_id,
        "color": base64.b64encode(f.color).decode(),
        "depth": base64.b64encode(f.depth).decode(),
        "depth_scale": f.depth_scale,
        "intrinsics": {"fx": fx, "fy": fy, "cx": cx, "cy": cy},
        "pose": list(query.known_pose),
        "timestamp": f.timestamp,
    }


def _answers(path: Path) -> list[dict]:
    lines = [json.loads(line) for line in path.read_text().splitlines()]
    for line in lines:
        line.pop("timing_ms", None)
    return lines


def _assert_same(a: list[dict], b: list[dict]) -> None:
    assert len(a) == len(b)
    for x, y in zip(a, b, strict=True):
        assert (x["index"], x["frame_id"], x["status"]) == (y["index"], y["frame_id"], y["status"])
        assert x["known_pose"] == pytest.approx(y["known_pose"], abs=1e-12)
        assert [m["frame_id"] for m in x["matches"]] == [m["frame_id"] for m in y["matches"]]
        assert [m["score"] for m in x["matches"]] == pytest.approx(
            [m["score"] for m in y["matches"]], abs=1e-5
        )
        assert (x["pose"] is None) == (y["pose"] is None)
        if x["pose"] is not None:
            assert x["pose"] == pytest.approx(y["pose"], abs=1e-6)


@pytest.mark.data
@pytest.mark.slow
def test_a_parquet_table_answers_as_the_dataset_folder_and_frame_json(
    grpc_server, shared_data: Path, tmp_path: Path
) -> None:
    sequence = shared_data / "tum" / "rgbd_dataset_freiburg1_rpy"
    with connect(grpc_server.grpc_url, ADMIN) as c:  # map "rpy": every 20th of the first 100 frames
        c.stub.CreateMap(pb.CreateMapRequest(map_id="rpy"), metadata=c.metadata, timeout=30)
        frames = []
        for query in from_source("tum", sequence, stride=20, limit=5).frames:
            message = frame_to_proto(query.frame)
            message.pose.extend(query.known_pose)
            frames.append(message)
        reply = c.stub.IngestFrames(
            iter([pb.IngestFramesRequest(map_id="rpy", frames=frames)]), metadata=c.metadata, timeout=300
        )
        assert reply.stored_count == 5
    queries = list(from_source("tum", sequence, stride=STRIDE, limit=QUERIES).frames)
    # Two files, the first with two row groups: rows are read in file, then row group, then row order.
    table = tmp_path / "table"
    table.mkdir()
    pq.write_table(
        pa.Table.from_pylist([_row(q) for q in queries[:2]], schema=PARQUET_SCHEMA),
        table / "a.parquet",
        row_group_size=1,
    )
    pq.write_table(pa.Table.from_pylist([_row(queries[2])], schema=PARQUET_SCHEMA), table / "b.parquet")
    frame_json = tmp_path / "queries.jsonl"
    frame_json.write_text("".join(json.dumps(_json(q)) + "\n" for q in queries))

    outs = {}
    for name, args in {
        "dataset": ["--source", "tum", str(sequence), "--stride", str(STRIDE), "--limit", str(QUERIES)],
        "parquet": [str(table)],
        "json": [str(frame_json)],
    }.items():
        outs[name] = tmp_path / f"{name}.jsonl"
        done = _run_batch(grpc_server.grpc_url, "--map", "rpy", *args, "--out", str(outs[name]))
        assert done.returncode == 0, done.stderr
        summary = json.loads(done.stdout)
        assert summary["queries"] == summary["answered"] == QUERIES and summary["errors"] == 0

    dataset, parquet = _answers(outs["dataset"]), _answers(outs["parquet"])
    assert [line["frame_id"] for line in parquet] == [q.frame.frame_id for q in queries]
    assert any(line["status"] == "LOCALIZED" for line in parquet)  # the queries are frames of the map
    _assert_same(parquet, dataset)
    _assert_same(parquet, _answers(outs["json"]))


def test_a_table_without_a_required_column_or_of_a_wrong_type_exits_2_naming_it(tmp_path: Path) -> None:
    row = {"frame_id": "q", "depth": b"png", "depth_scale": 5000.0, "fx": 1.0, "fy": 1.0, "cx": 0.5}
    missing = tmp_path / "missing.parquet"
    pq.write_table(pa.Table.from_pylist([row]), missing)  # no cy
    wrong = tmp_path / "wrong.parquet"
    pq.write_table(pa.Table.from_pylist([row | {"cy": 0.5, "depth": "base64 text"}]), wrong)
    # The table is checked before the server is contacted: nothing listens on this port.
    for path, expected in (
        (missing, "missing column 'cy'"),
        (wrong, "column 'depth' is string, expected binary"),
    ):
        done = _run_batch("127.0.0.1:9", "--map", "m", str(path), "--out", str(tmp_path / "r.jsonl"))
        assert done.returncode == 2, done.stderr
        error = json.loads(done.stdout)["error"]
        assert str(path) in error and expected in error


def test_the_ray_engine_numbers_table_rows_and_json_frames_in_input_order(tmp_path: Path) -> None:
    """Its read plan (Ray-free): one ref per query, numbered 0.. across files, rows and multi-frame files."""
    from service.cluster.batch_engine import BatchJob, query_refs

    row = {
        "frame_id": "q",
        "depth": b"png",
        "depth_scale": 5000.0,
        "fx": 1.0,
        "fy": 1.0,
        "cx": 0.5,
        "cy": 0.5,
    }
    table = tmp_path / "table"
    table.mkdir()
    pq.write_table(pa.Table.from_pylist([row] * 3), table / "a.parquet", row_group_size=2)
    pq.write_table(pa.Table.from_pylist([row] * 2), table / "b.parquet")
    frames = tmp_path / "frames"
    frames.mkdir()
    (frames / "a.json").write_text(json.dumps({"frames": [{"frame_id": "x"}, {"frame_id": "y"}]}))
    (frames / "b.jsonl").write_text('{"frame_id": "z"}\n\n{"frame_id": "w"}\n')

    def refs(path: Path) -> list[tuple[int, str, int]]:
        job = BatchJob("m", str(path), None, 1, None, 0, 0, True, True)
        return [(r["index"], Path(r["file"]).name, r["at"]) for r in query_refs(job)]

    assert refs(table) == [(0, "a.parquet", 0), (1, "a.parquet", 1), (2, "a.parquet", 2)] + [
        (3, "b.parquet", 0),
        (4, "b.parquet", 1),
    ]
    assert refs(frames) == [(0, "a.json", 0), (1, "a.json", 1), (2, "b.jsonl", 0), (3, "b.jsonl", 19)]
