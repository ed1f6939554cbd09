"""The viewer's server side through the REST app: the trajectory and cloud reads (paging, order, map
coordinates, point budget, auth and map scopes, a commit seen at once), the page and its assets, and
/docs served from the package with no outside URL. The page itself is driven in test_viewer_browser.py.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
from wire_frames import synthetic_frame

ROOT = Path(__file__).resolve().parents[2]
STATIC = ROOT / "service" / "rest" / "static"


def _auth(key: str) -> dict:
    return {"Authorization": f"Bearer {key}"}


def _pose(x: float, yaw: float = 0.0) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    pose = np.eye(4)
    pose[:3, :3] = [[c, 0, s], [0, 1, 0], [-s, 0, c]]
    pose[0, 3] = x
    return pose


def _ingest(client, map_id: str, frames: list[dict], key: str = "admin") -> None:
    assert client.post("/v1/maps", json={"map_id": map_id}, headers=_auth(key)).status_code in (201, 409)
    out = client.post(f"/v1/maps/{map_id}/frames", json={"frames": frames}, headers=_auth(key))
    assert out.status_code == 200 and out.json()["stored"] == len(frames), out.text


def _cloud(response) -> tuple[np.ndarray, np.ndarray]:
    n = int(response.headers["x-point-count"])
    assert response.headers["content-type"] == "application/octet-stream"
    assert len(response.content) == 15 * n
    xyz = np.frombuffer(response.content[: 12 * n], dtype="<f4").reshape(n, 3)
    rgb = np.frombuffer(response.content[12 * n :], dtype=np.uint8).reshape(n, 3)
    return xyz, rgb


@pytest.fixture(scope="module")
def keyed(model_dir: Path, tmp_path_factory: pytest.TempPathFactory):
    """One app for the module (each test its own maps), keys on: admin, a reader of the maps "a-*" only,
    a reader of every map."""
    from fastapi.testclient import TestClient

    from service.rest import create_app
    from service.settings import Settings

    settings = Settings(
        store=tmp_path_factory.mktemp("viewer-store"),
        model_dir=model_dir,
        api_keys=["admin admin", "reader-a read:a-*", "reader-all read:*"],
    )
    with TestClient(create_app(None, settings), raise_server_exceptions=False) as client:
        yield client


def test_trajectory_pages_in_time_order_with_the_stored_poses(keyed) -> None:
    # Ingested out of time order: the trajectory is ordered by timestamp, frames without one last.
    frames = []
    for i, t in enumerate([30.0, 10.0, None, 20.0, 40.0]):
        body = synthetic_frame(i, f"f{i}", _pose(0.5 * i, 0.2 * i))
        if t is not None:
            body["timestamp"] = t
        frames.append(body)
    _ingest(keyed, "a-pages", frames)
    first = keyed.get("/v1/maps/a-pages/trajectory?limit=2", headers=_auth("reader-a"))
    assert first.status_code == 200, first.text
    page = first.json()
    assert page["total"] == 5 and page["offset"] == 0 and page["next_offset"] == 2
    assert page["frame_ids"] == ["f1", "f3"] and page["timestamps"] == [10.0, 20.0]
    walked = page["frame_ids"]
    poses = page["poses"]
    while page["next_offset"] is not None:
        page = keyed.get(
            f"/v1/maps/a-pages/trajectory?offset={page['next_offset']}&limit=2", headers=_auth("reader-a")
        ).json()
        walked += page["frame_ids"]
        poses += page["poses"]
    assert walked == ["f1", "f3", "f0", "f4", "f2"]
    for frame_id, pose in zip(walked, poses, strict=True):
        i = int(frame_id[1:])
        np.testing.assert_allclose(np.reshape(pose, (4, 4)), _pose(0.5 * i, 0.2 * i), atol=1e-12)
    beyond = keyed.get("/v1/maps/a-pages/trajectory?offset=9", headers=_auth("reader-a")).json()
    assert beyond["frame_ids"] == [] and beyond["total"] == 5 and beyond["next_offset"] is None
    for bad in ("limit=0", "limit=10001", "offset=-1"):
        assert keyed.get(f"/v1/maps/a-pages/trajectory?{bad}", headers=_auth("reader-a")).status_code == 422


def test_a_commit_shows_at_once_in_both_reads(keyed) -> None:
    _ingest(keyed, "a-commit", [synthetic_frame(0, "f0")])
    before = keyed.get("/v1/maps/a-commit/trajectory", headers=_auth("reader-a")).json()
    cloud_before = keyed.get("/v1/maps/a-commit/cloud", headers=_auth("reader-a"))
    _ingest(keyed, "a-commit", [synthetic_frame(1, "f1", _pose(3.0))])
    after = keyed.get("/v1/maps/a-commit/trajectory", headers=_auth("reader-a")).json()
    cloud_after = keyed.get("/v1/maps/a-commit/cloud", headers=_auth("reader-a"))
    assert before["total"] == 1 and after["total"] == 2
    assert after["map_version"] > before["map_version"]
    assert int(cloud_after.headers["x-map-version"]) == after["map_version"]
    assert int(cloud_after.headers["x-frames-sampled"]) == 2
    assert int(cloud_after.headers["x-point-count"]) > int(cloud_before.headers["x-point-count"])
    keyed.delete("/v1/maps/a-commit/frames/f0", headers=_auth("admin"))
    assert keyed.get("/v1/maps/a-commit/trajectory", headers=_auth("reader-a")).json()["frame_ids"] == ["f1"]


def test_cloud_is_in_map_coordinates_and_keeps_the_budget(keyed) -> None:
    # The same frame at the origin (map "a-coords") and moved and turned (map "b-coords"): the clouds differ by
    # exactly that pose, point for point.
    pose = _pose(2.0, 0.7)
    pose[1, 3] = -1.0
    _ingest(keyed, "a-coords", [synthetic_frame(3, "f")])
    _ingest(keyed, "b-coords", [synthetic_frame(3, "f", pose)])
    stored = keyed.get("/v1/maps/a-coords/frames/f", headers=_auth("reader-all")).json()["num_points"]
    at_origin, rgb_a = _cloud(keyed.get("/v1/maps/a-coords/cloud", headers=_auth("reader-all")))
    moved, rgb_b = _cloud(keyed.get("/v1/maps/b-coords/cloud", headers=_auth("reader-all")))
    assert len(at_origin) == stored > 100
    np.testing.assert_allclose(moved, at_origin @ pose[:3, :3].T + pose[:3, 3], atol=1e-4)
    assert np.array_equal(rgb_a, rgb_b) and rgb_a.std() > 0
    # The camera looks down +z at a wall 1.5-3 m away (wire_frames.synthetic_depth).
    assert 1.0 < at_origin[:, 2].min() and at_origin[:, 2].max() < 4.5
    small, _ = _cloud(keyed.get("/v1/maps/a-coords/cloud?max_points=7", headers=_auth("reader-all")))
    assert len(small) == 7
    assert (
        small.tolist()
        == _cloud(keyed.get("/v1/maps/a-coords/cloud?max_points=7", headers=_auth("reader-all")))[0].tolist()
    )
    for bad in ("max_points=0", "max_points=500001"):
        assert keyed.get(f"/v1/maps/a-coords/cloud?{bad}", headers=_auth("reader-all")).status_code == 422


def test_reads_honour_keys_and_map_scopes(keyed) -> None:
    _ingest(keyed, "a-scopes", [synthetic_frame(0, "f0")])
    _ingest(keyed, "b-scopes", [synthetic_frame(1, "f1")])
    for path in ("trajectory", "cloud"):
        assert keyed.get(f"/v1/maps/a-scopes/{path}").status_code == 401
        assert keyed.get(f"/v1/maps/a-scopes/{path}", headers=_auth("wrong")).status_code == 401
        assert keyed.get(f"/v1/maps/b-scopes/{path}", headers=_auth("reader-a")).status_code == 403
        assert keyed.get(f"/v1/maps/a-scopes/{path}", headers=_auth("reader-a")).status_code == 200
        assert keyed.get(f"/v1/maps/nope/{path}", headers=_auth("reader-all")).status_code == 404
    # The page holds no data: it loads without a key, and asks for one through the API.
    assert keyed.get("/viewer").status_code == 200


def test_empty_map_reads(keyed) -> None:
    assert keyed.post("/v1/maps", json={"map_id": "a-empty"}, headers=_auth("admin")).status_code == 201
    page = keyed.get("/v1/maps/a-empty/trajectory", headers=_auth("reader-a")).json()
    assert page["total"] == 0 and page["frame_ids"] == [] and page["next_offset"] is None
    cloud = keyed.get("/v1/maps/a-empty/cloud", headers=_auth("reader-a"))
    assert cloud.status_code == 200 and cloud.content == b"" and cloud.headers["x-point-count"] == "0"


def test_page_docs_and_assets_come_from_this_server(keyed) -> None:
    # The page, its assets and /docs need no key.
    page = keyed.get("/viewer")
    assert page.headers["content-type"].startswith("text/html")
    docs = keyed.get("/docs")
    assert docs.status_code == 200
    for html in (page.text, docs.text):
        assert not re.search(r"(src|href)=[\"']?(https?:)?//", html), html
        for asset in re.findall(r"(?:src|href)=\"(/static/[^\"]+)\"", html):
            assert keyed.get(asset).status_code == 200, asset
    assert "/static/swagger-ui/swagger-ui-bundle.js" in docs.text
    assert "/static/viewer/viewer.js" in page.text
    # ReDoc is not offered (see service/rest/api_docs.py).
    assert keyed.get("/redoc", headers=_auth("admin")).status_code == 404
    spec = keyed.get("/openapi.json").json()
    assert {"/v1/maps/{map_id}/trajectory", "/v1/maps/{map_id}/cloud"} <= set(spec["paths"])
    cloud_200 = spec["paths"]["/v1/maps/{map_id}/cloud"]["get"]["responses"]["200"]
    assert set(cloud_200["content"]) == {"application/octet-stream"}
    assert "/viewer" not in spec["paths"] and "/docs" not in spec["paths"]


def test_the_package_ships_every_static_file() -> None:
    # What an installed (non-editable) package carries: the package-data globs of pyproject.toml.
    tomllib = pytest.importorskip("tomllib")
    config = tomllib.loads((ROOT / "pyproject.toml").read_text())
    globs = config["tool"]["setuptools"]["package-data"]["service.rest"]
    base = ROOT / "service" / "rest"
    shipped = {p for g in globs for p in base.glob(g) if p.is_file()}
    present = {p for p in STATIC.rglob("*") if p.is_file()}
    assert present and present == shipped
    assert {"LICENSE", "NOTICE"} <= {p.name for p in (STATIC / "swagger-ui").iterdir()}


def _line_map(store, name: str, count: int, first: int = 0) -> list:
    """Records of `count` frames at x = first.. (metres, 1 apart, timed in that order), each storing 50
    grey points at its camera centre; map `name` created in `store` if it is not there."""
    from index import FrameRecord, Intrinsics, MapConfig

    if name not in store.list_maps():
        store.create_map(
            name,
            MapConfig(model_fingerprint="test", descriptor_dim=8, num_centres=4, centre_dim=4, max_points=50),
        )
    rng = np.random.default_rng(first)
    records = []
    for i in range(first, first + count):
        descriptor = rng.standard_normal(8).astype(np.float32)
        points = np.zeros((50, 9), dtype=np.float16)
        points[:, 6:9] = 0.5
        records.append(
            FrameRecord(
                frame_id=f"f{i:04d}",
                pose=_pose(float(i)),
                intrinsics=Intrinsics(500.0, 500.0, 320.0, 240.0, 640, 480),
                model_fingerprint="test",
                descriptor=descriptor / np.linalg.norm(descriptor),
                centres=rng.standard_normal((4, 4)).astype(np.float16),
                centre_xyz=rng.standard_normal((4, 3)).astype(np.float32),
                points=points,
                timestamp=float(i),
            )
        )
    return records


def test_the_cloud_reads_a_bounded_number_of_frames_spread_along_the_trajectory(tmp_path: Path) -> None:
    # 80 frames at x = 0..79 m, each storing 50 points at its camera centre: the cloud of a map larger
    # than MAX_CLOUD_FRAMES reads that many frames, one from each of as many equal runs of the trajectory.
    from index import MapStore
    from service.map_overview import MAX_CLOUD_FRAMES, cloud_of, trajectory_of

    store = MapStore(tmp_path / "store")
    records = _line_map(store, "line", 80)
    with store.open_map("line") as m:
        m.add_frames(records)
        view = m.snapshot()
        assert trajectory_of(view).frame_ids[:3] == ("f0000", "f0001", "f0002")
        cloud = cloud_of(view, 10_000)
        assert cloud.frames_sampled == MAX_CLOUD_FRAMES < 80
        xs = np.unique(cloud.xyz[:, 0].round())
        assert xs.tolist() == [float(frame_id[1:]) for frame_id in cloud.sampled]
        runs = (np.arange(MAX_CLOUD_FRAMES + 1) * 80) // MAX_CLOUD_FRAMES
        assert np.array_equal(np.searchsorted(xs, runs[:-1]), np.arange(MAX_CLOUD_FRAMES))  # one a run
        assert len(cloud.xyz) == MAX_CLOUD_FRAMES * 50 and (cloud.rgb == 128).all()
        assert len(cloud_of(view, 100).xyz) == 100


def test_a_commit_changes_few_of_the_cloud_frames(tmp_path: Path) -> None:
    # A 2000-frame map extended and pruned one frame at a time: each commit changes at most a few of
    # the sampled frames (about 1 expected), where frames spaced evenly by position would all move.
    from index import MapStore
    from service.map_overview import MAX_CLOUD_FRAMES, cloud_of

    store = MapStore(tmp_path / "store")
    records = _line_map(store, "long", 2000)
    with store.open_map("long") as m:
        m.add_frames(records)
        before = set(cloud_of(m.snapshot(), 50_000).sampled)
        changed = []
        for k in range(10):
            if k % 2:
                m.delete_frames([f"f{(k * 397) % 2000:04d}"])
            else:
                m.add_frames(_line_map(store, "long", 1, first=2000 + k))
            after = set(cloud_of(m.snapshot(), 50_000).sampled)
            assert len(after) == MAX_CLOUD_FRAMES
            changed.append(len(after - before))
            before = after
        assert max(changed) <= 3 and sum(changed) <= 12, changed


def _record(
    i: int, rng: np.random.Generator, timestamp: float | None, x: float | None = None, name: str = ""
):
    from index import FrameRecord, Intrinsics

    descriptor = rng.standard_normal(8).astype(np.float32)
    points = rng.uniform(-2.0, 2.0, size=(40, 9)).astype(np.float16)
    points[:, 6:9] = rng.uniform(0.0, 1.0, size=(40, 3))
    return FrameRecord(
        frame_id=name or f"f{i:03d}",
        pose=_pose(rng.uniform(-5, 5) if x is None else x, rng.uniform(-3, 3)),
        intrinsics=Intrinsics(500.0, 500.0, 320.0, 240.0, 640, 480),
        model_fingerprint="test",
        descriptor=descriptor / np.linalg.norm(descriptor),
        centres=rng.standard_normal((4, 4)).astype(np.float16),
        centre_xyz=rng.standard_normal((4, 3)).astype(np.float32),
        points=points,
        timestamp=timestamp,
    )


def test_reads_kept_across_commits_equal_reads_of_a_fresh_copy(tmp_path: Path) -> None:
    # The per-map state keeps each frame's pose, JSON and cloud sample across versions and reads only new
    # rows: after every kind of commit its answers are byte for byte those of an imported copy of the
    # same version (a new map, so nothing kept), and in the documented order.
    from index import MapConfig, MapStore
    from service.map_overview import MAX_CLOUD_FRAMES, cloud_of, page_json, trajectory_of
    from service.rest.routes_viewer import TrajectoryPage

    config = MapConfig(model_fingerprint="test", descriptor_dim=8, num_centres=4, centre_dim=4, max_points=40)
    rng = np.random.default_rng(1)
    store = MapStore(tmp_path / "store")
    store.create_map("live", config)
    # Repeated and missing timestamps: the order falls back on the id, then puts untimed frames last.
    stamps = [float(rng.integers(0, 20)) if i % 7 else None for i in range(90)]
    with store.open_map("live") as m:
        # An id JSON must escape (quotes, a backslash) and one it must not (non-ASCII).
        odd = [_record(90, rng, 3.0, name='say "hi" \\ there'), _record(91, rng, None, name="café/€")]
        m.add_frames([_record(i, rng, stamps[i]) for i in range(70)] + odd)
        first = m.version
        commits = [
            lambda: m.add_frames([_record(i, rng, stamps[i]) for i in range(70, 90)]),
            lambda: m.delete_frames(["f003", "f040", "f071"]),
            lambda: m.add_frames([_record(5, rng, 100.0, x=40.0), _record(6, rng, None, x=-40.0)]),  # replace
            lambda: m.rollback(first),
            lambda: m.compact(),
            lambda: m.delete_frames([f"f{i:03d}" for i in range(0, 70, 2)]),
        ]
        f005_x = []
        for k, commit in enumerate([lambda: None, *commits]):
            commit()
            live = m.snapshot()
            fresh_name = f"fresh-{k}"
            store.import_map(live.export(tmp_path / f"v{k}.placerec"), fresh_name)
            with store.open_map(fresh_name) as copy:
                fresh = copy.snapshot()
                for offset, limit in ((0, 10_000), (0, 13), (26, 13), (500, 10)):
                    ours = page_json("live", trajectory_of(live), offset, limit)
                    theirs = page_json("live", trajectory_of(fresh), offset, limit)  # version 1 (import)
                    assert ours.replace(b'"map_version":%d' % live.version, b"") == theirs.replace(
                        b'"map_version":1', b""
                    ), (k, offset, limit)
                for budget in (50_000, 333, 7):
                    assert cloud_of(live, budget).to_bytes() == cloud_of(fresh, budget).to_bytes(), (
                        k,
                        budget,
                    )
            everything = live.all_poses()
            order = sorted(
                range(live.frame_count),
                key=lambda i: (
                    everything.timestamps[i] is None,
                    everything.timestamps[i] or 0.0,
                    everything.frame_ids[i],
                ),
            )
            trajectory = trajectory_of(live)
            # The page is what the REST model writes for the same values, byte for byte.
            assert (
                page_json("live", trajectory, 0, 10_000)
                == TrajectoryPage.model_construct(
                    map_id="live",
                    map_version=live.version,
                    total=live.frame_count,
                    offset=0,
                    next_offset=None,
                    frame_ids=list(trajectory.frame_ids),
                    poses=trajectory.poses.tolist(),
                    timestamps=list(trajectory.timestamps),
                )
                .model_dump_json()
                .encode()
            )
            assert list(trajectory.frame_ids) == [everything.frame_ids[i] for i in order]
            np.testing.assert_array_equal(trajectory.poses, everything.poses.reshape(-1, 16)[order])
            assert trajectory.timestamps == tuple(everything.timestamps[i] for i in order)
            assert cloud_of(live, 50_000).frames_sampled == min(MAX_CLOUD_FRAMES, live.frame_count)
            f005_x.append(trajectory.poses[trajectory.frame_ids.index("f005"), 3])
        # The replacement showed, and the rollback brought back the first record under its old key.
        assert f005_x[3] == 40.0 and f005_x[4] == f005_x[0] != 40.0


def test_a_recreated_map_of_the_same_name_shows_its_own_frames(keyed) -> None:
    # Same name, same frame id, same record key (the first of each map), another pose: nothing of the
    # deleted map's trajectory or cloud is answered for the new one.
    _ingest(keyed, "a-again", [synthetic_frame(0, "f0", _pose(1.0))])
    before = keyed.get("/v1/maps/a-again/trajectory", headers=_auth("reader-a")).json()
    cloud_before, _ = _cloud(keyed.get("/v1/maps/a-again/cloud", headers=_auth("reader-a")))
    assert keyed.delete("/v1/maps/a-again", headers=_auth("admin")).status_code in (200, 204)
    _ingest(keyed, "a-again", [synthetic_frame(0, "f0", _pose(9.0))])
    after = keyed.get("/v1/maps/a-again/trajectory", headers=_auth("reader-a")).json()
    cloud_after, _ = _cloud(keyed.get("/v1/maps/a-again/cloud", headers=_auth("reader-a")))
    assert before["frame_ids"] == after["frame_ids"] == ["f0"]
    assert before["poses"][0][3] == 1.0 and after["poses"][0][3] == 9.0
    np.testing.assert_allclose(
        cloud_after - cloud_before, np.tile([8.0, 0, 0], (len(cloud_after), 1)), atol=1e-4
    )


def test_polling_clients_get_304_until_a_commit(keyed) -> None:
    _ingest(keyed, "a-poll", [synthetic_frame(0, "f0")])
    for path in ("/v1/maps/a-poll/trajectory?limit=5", "/v1/maps/a-poll/cloud?max_points=100"):
        first = keyed.get(path, headers=_auth("reader-a"))
        tag = first.headers["etag"]
        again = keyed.get(path, headers={**_auth("reader-a"), "If-None-Match": tag})
        assert again.status_code == 304 and again.content == b"" and again.headers["etag"] == tag
        other = keyed.get(
            path.replace("5", "6").replace("100", "101"), headers={**_auth("reader-a"), "If-None-Match": tag}
        )
        assert other.status_code == 200 and other.headers["etag"] != tag
        # The key still decides: a tag is no way around the read scope.
        assert keyed.get(path, headers={"If-None-Match": tag}).status_code == 401
    tags = {
        p: keyed.get(p, headers=_auth("reader-a")).headers["etag"]
        for p in ("/v1/maps/a-poll/trajectory", "/v1/maps/a-poll/cloud")
    }
    _ingest(keyed, "a-poll", [synthetic_frame(1, "f1", _pose(2.0))])
    for path, tag in tags.items():
        changed = keyed.get(path, headers={**_auth("reader-a"), "If-None-Match": tag})
        assert changed.status_code == 200 and changed.headers["etag"] != tag
    assert keyed.get("/v1/maps/a-poll/trajectory", headers=_auth("reader-a")).json()["total"] == 2


_RESTARTED = """
import hashlib, sys
from index import MapStore
from service.map_overview import page_json, trajectory_of
with MapStore(sys.argv[1]).open_map(sys.argv[2]) as m:
    trajectory = trajectory_of(m.snapshot())
    print(trajectory.encoded, hashlib.sha256(page_json("live", trajectory, 0, 10_000)).hexdigest())
"""


@pytest.mark.slow
def test_a_restarted_reader_loads_the_frames_file_and_distrusts_a_damaged_one(tmp_path: Path) -> None:
    # Each "restart" is a new process: it encodes only the frames the file lacks, answers the page a
    # process that computed everything answers, and computes everything where the file is damaged or
    # was written for another map identity.
    import hashlib
    import subprocess
    import sys
    import time

    from server_process import quiet_env

    from index import MapConfig, MapStore
    from index.pose_rows import derived_file
    from service.map_overview import FRAMES_FILE, page_json, trajectory_of

    def restarted(name: str) -> tuple[int, str]:
        out = subprocess.run(
            [sys.executable, "-c", _RESTARTED, str(tmp_path / "store"), name],
            capture_output=True,
            text=True,
            check=True,
            cwd=ROOT,
            env=quiet_env(),
            timeout=120,
        )
        encoded, digest = out.stdout.split()
        return int(encoded), digest

    def here(view) -> tuple[int, str]:
        trajectory = trajectory_of(view)
        return trajectory.encoded, hashlib.sha256(page_json("live", trajectory, 0, 10_000)).hexdigest()

    def written(path: Path, since: float) -> None:
        deadline = time.monotonic() + 30
        while not (path.exists() and path.stat().st_mtime_ns > since) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert path.exists(), "the frames file was not written"

    config = MapConfig(model_fingerprint="test", descriptor_dim=8, num_centres=4, centre_dim=4, max_points=40)
    rng = np.random.default_rng(2)
    store = MapStore(tmp_path / "store")
    store.create_map("live", config)
    with store.open_map("live") as m:
        m.add_frames([_record(i, rng, float(i) if i % 5 else None) for i in range(60)])
        view = m.snapshot()
        path = derived_file(view, FRAMES_FILE)
        encoded, digest = here(view)
        assert encoded == 60
        written(path, 0)
        assert restarted("live") == (0, digest)
        # A commit: the file still holds the deleted frames and lacks the new ones.
        m.delete_frames(["f003", "f010"])
        m.add_frames([_record(i, rng, float(i)) for i in range(60, 63)])
        encoded, digest = here(m.snapshot())
        assert encoded == 3
        assert restarted("live") == (3, digest)
        # Damaged (one byte flipped): ignored.
        raw = bytearray(path.read_bytes())
        raw[len(raw) // 2] ^= 0x01
        path.write_bytes(bytes(raw))
        assert restarted("live") == (61, digest)
        # Another map's file, byte for byte intact, in this map's folder: ignored.
        store.import_map(m.snapshot().export(tmp_path / "copy.placerec"), "copy")
    with store.open_map("copy") as copy:
        theirs = derived_file(copy.snapshot(), FRAMES_FILE)
        started = time.time_ns()
        assert here(copy.snapshot())[0] == 61
        written(theirs, started - 1)
    path.write_bytes(theirs.read_bytes())
    assert restarted("live") == (61, digest)
