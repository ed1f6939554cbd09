"""Bad or unusual input to the keypoint parts of localize and ingest never gives a 5xx, and each answer says
what happened: a query without colour, colour of another size than the depth, no valid depth where the
keypoints are, a map created without keypoints (as maps made before keypoints exist on disk), a points-only
frame in a keypoint map.

In-process REST app (the route code of `placerec serve`) over the SHIPPED model, whose verification
outcomes mean something (skipped without it), and real TUM fr3/teddy frames from the shared data."""

from __future__ import annotations

import base64
import dataclasses
import io
import json
import shutil
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from wire_frames import assert_served_order, frame_body, jpeg, png16, query_of, shipped_pose_order

pytestmark = [pytest.mark.slow, pytest.mark.data]

MAP_FRAMES = list(range(0, 60, 6))  # 10 frames: 0, 6, ..., 54
QUERY = 45  # held out, 3 frames after map frame 42
MAX_METRES, MAX_DEGREES = 0.10, 10.0
OLD_MAP = "old"  # created as a map without keypoints (keypoint_bytes = 0) before the app opens the store


def _service_map_config(model: Path, **changes: object):
    """The MapConfig `Recognizer.create_map` makes for this model folder, with `changes`."""
    from index import MapConfig
    from model.geometry.registration.keypoints import ORB_BYTES
    from service.runtime import ModelRuntime

    runtime = ModelRuntime.from_dir(model)
    config = MapConfig(
        model_fingerprint=runtime.fingerprint,
        descriptor_dim=runtime.descriptor_dim,
        num_centres=runtime.num_centres,
        centre_dim=runtime.centre_dim,
        max_points=max(runtime.preprocess_config.num_points, 1),
        keypoint_bytes=ORB_BYTES,
        max_keypoints=runtime.localization.keypoints.max_keypoints,
    )
    return dataclasses.replace(config, **changes)


def _client(store: Path, model: Path):
    from fastapi.testclient import TestClient

    from service.rest import create_app
    from service.settings import Settings

    return TestClient(create_app(None, Settings(store=store, model_dir=model)), raise_server_exceptions=False)


@pytest.fixture(scope="module")
def store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("keypoint-inputs") / "store"


@pytest.fixture(scope="module")
def client(store: Path, trained_model: Path, teddy) -> Iterator:
    """An app over a store holding map "teddy" (created by the service: keypoints) and map OLD_MAP
    (created on disk without keypoints before the app opened the store), both with MAP_FRAMES."""
    from index import MapStore

    MapStore(store).create_map(OLD_MAP, _service_map_config(trained_model, keypoint_bytes=0, max_keypoints=0))
    with _client(store, trained_model) as c:
        assert c.post("/v1/maps", json={"map_id": "teddy"}).status_code == 201
        yield c


@pytest.fixture(scope="module")
def ingested(client, teddy) -> dict[str, dict]:
    """The ingest answers of MAP_FRAMES into both maps (map id -> last response body)."""
    answers = {}
    for map_id in ("teddy", OLD_MAP):
        for start in range(0, len(MAP_FRAMES), 5):
            frames = [frame_body(teddy[i]) for i in MAP_FRAMES[start : start + 5]]
            response = client.post(f"/v1/maps/{map_id}/frames", json={"frames": frames})
            assert response.status_code == 200, response.text
            assert response.json()["stored"] == len(frames) and response.json()["rejected"] == 0
            answers[map_id] = response.json()
    return answers


@pytest.fixture(scope="module")
def query(teddy) -> tuple[dict, np.ndarray]:
    """The held-out query's localize body and ground-truth pose."""
    return query_of(frame_body(teddy[QUERY])), np.asarray(teddy[QUERY].pose)


def _localize(client, body: dict, map_id: str = "teddy") -> dict:
    response = client.post(f"/v1/maps/{map_id}/localize", json=body)
    assert response.status_code == 200, response.text
    return response.json()


def _assert_answer(out: dict, truth: np.ndarray, where: str) -> None:
    """A well-formed answer: LOCALIZED with a pose near the truth, or NOT_LOCALIZED saying why."""
    from model.geometry.registration.rigid import pose_error

    assert out["status"] in ("LOCALIZED", "NOT_LOCALIZED"), where
    if out["status"] == "LOCALIZED":
        assert out["reasons"] == [] and out["pose"] is not None, where
        metres, degrees = pose_error(np.asarray(out["pose"]).reshape(4, 4), truth)
        assert metres < MAX_METRES and degrees < MAX_DEGREES, f"{where}: {metres:.3f} m {degrees:.2f} deg"
    else:
        assert out["reasons"] and all(out["reasons"]), where
    assert_served_order(out, where, shipped_pose_order())


def _stored_keypoints(store: Path, map_id: str, frame_ids: list[str]):
    """(map config, has_keypoints, keypoints of frame_ids or the exception fetching them raised), read by a
    second store handle beside the app's."""
    from index import MapStore, StoreError

    opened = MapStore(store).open_map(map_id)
    try:
        view = opened.snapshot()
        try:
            keypoints = view.fetch_keypoints(frame_ids)
        except StoreError as exc:
            keypoints = exc
        return opened.config, view.has_keypoints, keypoints
    finally:
        opened.close()


# (a) ---------------------------------------------------------------------------------------------
def test_a_query_without_colour_is_verified_with_geometry_and_says_so(client, ingested, query) -> None:
    body, truth = query
    colourless = {k: v for k, v in body.items() if k != "color"}
    out = _localize(client, colourless)
    _assert_answer(out, truth, "no colour")
    evidence = out["evidence"]
    assert evidence["method"] == "centres"
    assert evidence["note"] and "colour" in evidence["note"], evidence
    assert "geometry" in evidence["note"]


# (b) ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("scale", [0.5, 2.0], ids=["colour-half-size", "colour-double-size"])
def test_a_colour_image_of_another_size_is_mapped_onto_the_depth(
    client, ingested, query, teddy, scale
) -> None:
    body, truth = query
    colour = teddy[QUERY].color
    height, width = colour.shape[:2]
    resized = np.asarray(Image.fromarray(colour).resize((int(width * scale), int(height * scale))))
    out = _localize(client, {**body, "color": jpeg(resized)})
    _assert_answer(out, truth, f"colour x{scale}")
    evidence = out["evidence"]
    assert evidence["method"] == "keypoints" and evidence["note"] is None
    # The keypoints were lifted with the depth image (by the size ratio) and matched the map's: with
    # the first shipped model 120-130 matches, > 90 % inliers, LOCALIZED within 1 cm.
    assert evidence["matches"] > 0 and evidence["inliers"] > 0, evidence


# (c) ---------------------------------------------------------------------------------------------
def test_depth_valid_only_in_a_small_patch_is_refused_by_name(client, ingested, query, teddy) -> None:
    body, _ = query
    depth = teddy[QUERY].depth
    patch = np.zeros_like(depth)
    patch[200:240, 300:340] = depth[200:240, 300:340]
    response = client.post("/v1/maps/teddy/localize", json={**body, "depth": png16(patch)})
    assert response.status_code == 422, response.text
    problem = response.json()
    assert problem["field"] == "depth" and "too little geometry" in problem["detail"], problem


def _keypoint_pixels(body: dict, model: Path) -> np.ndarray:
    """uv [K x 2] (depth pixels) of every ORB keypoint the service detects in the body's colour image
    (decoded as the service decodes it, detected with the model folder's keypoint settings, lifted
    with an all-valid depth so none is dropped)."""
    from model.geometry.frame import Intrinsics
    from model.geometry.registration.keypoints import extract_keypoints
    from model.localization import read_localization
    from service.decode import DecodeLimits, decode_colour

    colour = decode_colour(base64.b64decode(body["color"]), DecodeLimits())
    k = body["intrinsics"]
    flat = np.full(colour.shape[:2], 2.0, dtype=np.float32)
    found = extract_keypoints(
        colour, flat, Intrinsics(k["fx"], k["fy"], k["cx"], k["cy"]), read_localization(model).keypoints
    )
    assert len(found) > 100  # a textured frame
    return found.uv


def test_no_valid_depth_at_the_keypoints_gives_not_localized_with_a_reason(
    client, ingested, query, teddy, trained_model
) -> None:
    body, _ = query
    depth = teddy[QUERY].depth.copy()
    uv = np.rint(_keypoint_pixels(body, trained_model)).astype(int)
    r = 3  # wider than the lifting window (3 x 3 around the rounded pixel)
    for u, v in uv:
        depth[max(v - r, 0) : v + r + 1, max(u - r, 0) : u + r + 1] = 0
    assert (depth > 0).mean() > 0.5  # most of the geometry is still there
    out = _localize(client, {**body, "depth": png16(depth)})
    assert out["status"] == "NOT_LOCALIZED"
    evidence = out["evidence"]
    # Every keypoint was dropped for want of depth: nothing to match, no pose, and the reason says so.
    assert evidence["method"] == "keypoints" and evidence["matches"] == 0 and evidence["inliers"] == 0
    assert evidence["candidate"] is None and out["pose"] is None and out["pose_candidate"] is None
    assert any("keypoint" in reason for reason in out["reasons"]), out["reasons"]
    assert out["matches"], "retrieval still answers from the geometry"


@pytest.mark.parametrize("half", ["left", "right"])
def test_depth_missing_in_half_of_the_image_is_answered(client, ingested, query, teddy, half) -> None:
    body, truth = query
    depth = teddy[QUERY].depth.copy()
    width = depth.shape[1]
    if half == "left":
        depth[:, : width // 2] = 0
    else:
        depth[:, width // 2 :] = 0
    out = _localize(client, {**body, "depth": png16(depth)})
    _assert_answer(out, truth, f"{half} half without depth")
    assert out["evidence"]["method"] == "keypoints"


# (d) ---------------------------------------------------------------------------------------------
def test_a_map_without_keypoints_ingests_and_localizes_with_geometry(client, ingested, query, store) -> None:
    info = client.get(f"/v1/maps/{OLD_MAP}").json()
    assert info["frame_count"] == len(MAP_FRAMES) and info["compatible"], info
    assert ingested[OLD_MAP]["stored"] > 0
    from index import KeypointsUnavailable

    config, has_keypoints, keypoints = _stored_keypoints(
        store, OLD_MAP, [ingested[OLD_MAP]["frames"][0]["frame_id"]]
    )
    assert config.keypoint_bytes == 0 and not has_keypoints
    assert isinstance(keypoints, KeypointsUnavailable), keypoints  # the schema has no place for them
    body, truth = query
    for what, sent in (
        ("with colour", body),
        ("without colour", {k: v for k, v in body.items() if k != "color"}),
    ):
        out = _localize(client, sent, OLD_MAP)
        _assert_answer(out, truth, f"old map, query {what}")
        evidence = out["evidence"]
        assert evidence["method"] == "centres", what
        note = evidence["note"] or ""
        assert "without keypoints" in note and "re-ingest" in note, (what, note)


# (e) ---------------------------------------------------------------------------------------------
def _points_body(frame, with_colour: bool = True) -> bytes:
    from model.geometry.rgbd import depth_to_points

    cloud = depth_to_points(frame.depth, frame.depth_scale, frame.intrinsics, frame.color, stride=2)
    body = np.ascontiguousarray(cloud.xyz, dtype="<f4").tobytes()
    if with_colour:
        body += np.clip(np.rint(cloud.rgb * 255.0), 0, 255).astype(np.uint8).tobytes()
    return body


def test_a_points_frame_goes_into_a_keypoint_map(client, teddy, store) -> None:
    """A points-only frame (no colour image: no keypoints) is stored in a map with keypoints, and a query
    whose best retrieved candidate is that frame is still verified (by the neighbours' keypoints)."""
    assert client.post("/v1/maps", json={"map_id": "mixed"}).status_code == 201
    frames = [frame_body(teddy[i]) for i in (18, 24, 30, 36)]
    assert client.post("/v1/maps/mixed/frames", json={"frames": frames}).json()["stored"] == 4
    frame = teddy[27]
    k = frame.intrinsics
    params = {"fx": k.fx, "fy": k.fy, "cx": k.cx, "cy": k.cy, "colour": "uint8", "width": 640, "height": 480}
    params["pose"] = ",".join(repr(float(v)) for v in np.asarray(frame.pose).reshape(-1))
    headers = {"content-type": "application/octet-stream"}
    response = client.put(
        "/v1/maps/mixed/frames/cloud-27/points", content=_points_body(frame), params=params, headers=headers
    )
    assert response.status_code == 200, response.text
    assert response.json()["stored"] == 1 and response.json()["frames"][0]["frame_id"] == "cloud-27"
    stored = client.get("/v1/maps/mixed/frames/cloud-27")
    assert stored.status_code == 200 and stored.json()["num_points"] > 0
    config, has_keypoints, keypoints = _stored_keypoints(store, "mixed", ["cloud-27", frames[1]["frame_id"]])
    assert config.keypoint_bytes == 32 and has_keypoints
    assert keypoints[0].xyz.shape == (0, 3) and keypoints[0].descriptors.shape == (0, 32)
    assert keypoints[1].xyz.shape[0] > 100
    # The same place as an RGB-D query: the cloud of it is retrieved, has no keypoints to match, and the
    # verification still finds the pose with the RGB-D neighbours.
    query = query_of(frame_body(frame))
    out = _localize(client, {**query, "top_k": 5}, "mixed")
    assert "cloud-27" in [m["frame_id"] for m in out["matches"]]
    _assert_answer(out, np.asarray(frame.pose), "RGB-D query beside a cloud frame")
    assert out["evidence"]["method"] == "keypoints"
    assert out["evidence"]["candidate"] != "cloud-27"
    # And a cloud query is verified with geometry, saying why.
    response = client.post(
        "/v1/maps/mixed/localize/points",
        content=_points_body(teddy[33], with_colour=False),
        params={"fx": k.fx, "fy": k.fy, "cx": k.cx, "cy": k.cy, "colour": "none"},
        headers=headers,
    )
    assert response.status_code == 200, response.text
    cloud_out = response.json()
    _assert_answer(cloud_out, np.asarray(teddy[33].pose), "cloud query")
    assert cloud_out["evidence"]["method"] == "centres" and "point cloud" in cloud_out["evidence"]["note"]


# edge cases found while writing these --------------------------------------------------------------------------------------
def _png(array: np.ndarray) -> str:
    buffer = io.BytesIO()
    Image.fromarray(array).save(buffer, format="PNG")
    return base64.b64encode(buffer.getvalue()).decode()


@pytest.mark.parametrize("size", [(1, 1), (640, 1), (1, 480)], ids=["1x1", "640x1", "1x480"])
def test_a_degenerate_colour_image_is_no_server_error(client, ingested, query, teddy, size) -> None:
    body, _ = query
    colour = np.asarray(Image.fromarray(teddy[QUERY].color).resize(size))
    response = client.post("/v1/maps/teddy/localize", json={**body, "color": _png(colour)})
    assert response.status_code < 500, response.text
    ingest = frame_body(teddy[QUERY])
    ingest.update(color=_png(colour), frame_id=f"tiny-colour-{size[0]}x{size[1]}")
    response = client.post("/v1/maps/teddy/frames", json={"frames": [ingest]})
    assert response.status_code < 500, response.text


def test_a_map_made_before_a_new_localization_file_still_ingests(
    trained_model, teddy, tmp_path: Path
) -> None:
    from index import MapStore

    model = tmp_path / "model"
    model.mkdir()
    for name in ("encoder.onnx", "encoder.onnx.json", "reranker.onnx", "reranker.onnx.json"):
        shutil.copy(trained_model / name, model / name)
    store = tmp_path / "store"
    before = _service_map_config(model)  # what the service made with the folder as it was
    MapStore(store).create_map("teddy", dataclasses.replace(before, max_keypoints=600))
    (model / "localization.json").write_text(
        json.dumps({"keypoints": {"max_keypoints": 1000}, "calibration": {"by": "a later calibration"}})
    )
    with _client(store, model) as c:
        response = c.post("/v1/maps/teddy/frames", json={"frames": [frame_body(teddy[6])]})
    assert response.status_code == 200 and response.json()["stored"] == 1, response.text
