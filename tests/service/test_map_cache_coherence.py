"""The server's cache of open maps: coherent with other processes, and never opened under its lock.

Two real servers on one store: server A keeps the maps it has served open; server B deletes and
re-creates one of them. A must notice (the map's uuid in its manifest changed, or the manifest is
gone), drop its cached map and answer from the store as it now is: no 404 "re-created while open",
no 503 "corrupt".
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import numpy as np
import pytest
import server_process
from wire_frames import query_of, synthetic_depth, synthetic_frame

from index import Map, MapStore, OpenOptions
from service.frames import FrameInput
from service.recognizer import Recognizer
from service.settings import Settings

MAP = "/v1/maps/shared"


@pytest.fixture(scope="module")
def two_servers(
    model_dir: Path, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[list[tuple[str, Path]]]:
    root = tmp_path_factory.mktemp("two-servers")
    store = root / "store"
    servers = []
    try:
        for name in ("a", "b"):
            servers.append(server_process.start(store, model_dir, root / f"{name}.log", args=["--no-grpc"]))
        yield [(srv.rest_url, srv.log) for srv in servers]
    finally:
        for srv in servers:
            server_process.stop(srv)


def _ingest(http: httpx.Client, seeds: dict[str, int]) -> dict:
    frames = [synthetic_frame(seed, frame_id) for frame_id, seed in seeds.items()]
    out = http.post(f"{MAP}/frames", json={"frames": frames})
    assert out.status_code == 200, out.text
    assert out.json()["rejected"] == 0, out.text
    return out.json()


def _top_match(http: httpx.Client, seed: int) -> tuple[str, list[str]]:
    out = http.post(f"{MAP}/localize", json={**query_of(synthetic_frame(seed)), "rerank": False, "top_k": 3})
    assert out.status_code == 200, out.text
    ids = [m["frame_id"] for m in out.json()["matches"]]
    return ids[0], ids


@pytest.mark.slow
def test_a_map_deleted_and_recreated_elsewhere_is_served_as_it_now_is(two_servers) -> None:
    (url_a, log_a), (url_b, _) = two_servers
    with httpx.Client(base_url=url_a, timeout=120) as a, httpx.Client(base_url=url_b, timeout=120) as b:
        assert a.post("/v1/maps", json={"map_id": "shared"}).status_code == 201
        _ingest(a, {"old0": 0, "old1": 1, "old2": 2})
        assert _top_match(a, 1)[0] == "old1"  # A now holds the map open, with its view and caches

        assert b.delete(MAP).status_code == 204
        assert b.post("/v1/maps", json={"map_id": "shared"}).status_code == 201

        # A writes to and reads the new map, never the ghost of the old one.
        _ingest(a, {"new0": 10, "new1": 11})
        best, ids = _top_match(a, 11)
        assert best == "new1"
        assert set(ids) <= {"new0", "new1"}, ids
        described = a.get(MAP).json()
        assert described["frame_count"] == 2
        assert a.get(f"{MAP}/frames/new0").status_code == 200
        assert a.get(f"{MAP}/frames/old0").status_code == 404

        # Deleted elsewhere (and not re-created): A drops it without being asked (its refresher, every
        # 2 s, closes the ghost, so the deleted files are freed), and answers 404, never 503.
        dropped = "map 'shared' was deleted or re-created by another process"
        seen = log_a.read_text().count(dropped)
        assert b.delete(MAP).status_code == 204
        deadline = time.monotonic() + 20
        while log_a.read_text().count(dropped) == seen and time.monotonic() < deadline:
            time.sleep(0.2)
        assert log_a.read_text().count(dropped) == seen + 1
        query = {**query_of(synthetic_frame(11)), "rerank": False}
        for response in (
            a.post(f"{MAP}/localize", json=query),
            a.get(f"{MAP}/frames/new0"),
            a.post(f"{MAP}/frames", json={"frames": [synthetic_frame(12, "late")]}),
        ):
            assert response.status_code == 404, response.text

        # ...and serves it again once it is re-created, by either server.
        assert b.post("/v1/maps", json={"map_id": "shared"}).status_code == 201
        _ingest(b, {"b0": 20})
        _ingest(a, {"a0": 21})
        assert _top_match(a, 20)[0] == "b0"
        assert a.get(MAP).json()["frame_count"] == 2


class GatedStore(MapStore):
    """A store whose opens of map "slow" wait for `gate` (a map that takes long to verify)."""

    def __init__(self, root: Path) -> None:
        super().__init__(root)
        self.gate = threading.Event()
        self.opens: list[str] = []

    def open_map(self, name: str, options: OpenOptions | None = None) -> Map:
        self.opens.append(name)
        if name == "slow":
            assert self.gate.wait(30)
        return super().open_map(name, options)


def _png(depth: np.ndarray) -> bytes:
    import io

    from PIL import Image

    buffer = io.BytesIO()
    Image.fromarray(depth).save(buffer, format="PNG")
    return buffer.getvalue()


def test_a_slow_open_blocks_neither_other_maps_nor_readiness(model_dir: Path, tmp_path: Path) -> None:
    store_dir = tmp_path / "store"
    maker = Recognizer.open(Settings(store=store_dir, model_dir=model_dir))
    frame = FrameInput(
        frame_id="f0",
        depth=_png(synthetic_depth(0)),
        depth_scale=1000.0,
        intrinsics=(525.0, 525.0, 79.5, 59.5),
        pose=tuple(np.eye(4).reshape(-1)),
    )
    for name in ("slow", "fast"):
        maker.create_map(name)
        maker.ingest(name, [frame])
    maker.close()

    store = GatedStore(store_dir)
    rec = Recognizer(maker.runtime, store, maker.config)
    results: dict[str, object] = {}

    def call(key: str, fn, *args) -> threading.Thread:
        def run() -> None:
            try:
                results[key] = fn(*args)
            except BaseException as exc:  # reported by the assertions below
                results[key] = exc

        thread = threading.Thread(target=run)
        thread.start()
        return thread

    try:
        slow = [call(f"slow{i}", rec.get_frame, "slow", "f0") for i in range(2)]
        ready = call("ready", rec.check_ready)
        ready.join(5)
        assert not ready.is_alive(), "/readyz waited for another map's open"
        fast = call("fast", rec.get_frame, "fast", "f0")
        fast.join(30)
        assert not fast.is_alive(), "a request to an open-able map waited for another map's open"
        assert results["fast"].frame_id == "f0"
        assert all(t.is_alive() for t in slow)  # still waiting for their (one) open
    finally:
        store.gate.set()
        for t in slow:
            t.join(30)
    assert results["slow0"].frame_id == results["slow1"].frame_id == "f0"
    assert store.opens.count("slow") == 1  # the second request waited for the first one's open
    rec.close()
