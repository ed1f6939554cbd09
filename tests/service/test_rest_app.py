"""The REST app in-process (real recognizer, test-variant model, temporary store): endpoints, per-frame
outcomes, errors as problem+json naming the field, limits, request ids, API keys, metrics."""

from __future__ import annotations

import base64

import numpy as np
import pytest
from wire_frames import b64, jpeg, png16, query_of, synthetic_depth, synthetic_frame

PROBLEM = "application/problem+json"


def _problem(response, status: int, field: str | None = None) -> dict:
    assert response.status_code == status, response.text
    assert response.headers["content-type"].startswith(PROBLEM)
    body = response.json()
    assert body["status"] == status and body["title"] and body["detail"] and body["type"]
    if field is not None:
        assert body.get("field") == field, body
    return body


def _map_with_frames(client, map_id: str = "office", count: int = 3) -> list[dict]:
    assert client.post("/v1/maps", json={"map_id": map_id}).status_code == 201
    frames = [synthetic_frame(i, f"f{i}") for i in range(count)]
    response = client.post(f"/v1/maps/{map_id}/frames", json={"frames": frames})
    assert response.status_code == 200, response.text
    assert response.json()["stored"] == count
    return frames


def test_map_lifecycle_and_frames(client) -> None:
    created = client.post("/v1/maps", json={"map_id": "office"})
    assert created.status_code == 201 and created.headers["location"] == "/v1/maps/office"
    assert created.json()["frame_count"] == 0 and created.json()["compatible"] is True
    _problem(client.post("/v1/maps", json={"map_id": "office"}), 409, "map_id")

    frames = [synthetic_frame(i, f"f{i}") for i in range(3)]
    out = client.post("/v1/maps/office/frames", json={"frames": frames}).json()
    assert [f["stored"] for f in out["frames"]] == [True] * 3 and out["rejected"] == 0
    described = client.get("/v1/maps/office").json()
    assert described["frame_count"] == 3 and described["version"] == out["map_version"]
    assert [m["map_id"] for m in client.get("/v1/maps").json()["maps"]] == ["office"]

    record = client.get("/v1/maps/office/frames/f1").json()
    assert record["pose"] == frames[1]["pose"] and record["intrinsics"]["width"] == 160
    assert record["model_fingerprint"] == described["model_fingerprint"] and record["num_points"] > 0

    deleted = client.delete("/v1/maps/office/frames/f1")
    assert deleted.status_code == 200 and deleted.json()["map_version"] > out["map_version"]
    _problem(client.get("/v1/maps/office/frames/f1"), 404, "frame_id")
    _problem(client.delete("/v1/maps/office/frames/f1"), 404, "frame_id")

    assert client.delete("/v1/maps/office").status_code == 204
    _problem(client.get("/v1/maps/office"), 404, "map_id")
    _problem(client.delete("/v1/maps/office"), 404, "map_id")


def test_localize_ranks_by_rerank_score_and_reports_stages(client) -> None:
    frames = _map_with_frames(client, count=4)
    out = client.post("/v1/maps/office/localize", json={**query_of(frames[2]), "top_n": 4, "top_k": 3})
    assert out.status_code == 200, out.text
    body = out.json()
    assert body["status"] in ("LOCALIZED", "NOT_LOCALIZED")
    scores = [m["score"] for m in body["matches"]]
    assert len(scores) == 3 and scores == sorted(scores, reverse=True)
    assert {m["frame_id"] for m in body["matches"]} <= {f"f{i}" for i in range(4)}
    for stage in ("decode", "preprocess", "embed", "search", "rerank", "total"):
        assert body["timing_ms"][stage] >= 0
    assert body["timing_ms"]["total"] >= body["timing_ms"]["embed"]
    # The same frame as query: its own record is the most similar descriptor (identical preprocessing).
    plain = client.post("/v1/maps/office/localize", json={**query_of(frames[2]), "rerank": False}).json()
    assert plain["matches"][0]["frame_id"] == "f2"
    assert plain["matches"][0]["global_score"] == pytest.approx(1.0, abs=1e-3)
    assert [m["score"] for m in plain["matches"]] == [m["global_score"] for m in plain["matches"]]
    assert plain["matches"][0]["pose"] == frames[2]["pose"]


def test_localize_on_an_empty_map_is_not_localized(client) -> None:
    client.post("/v1/maps", json={"map_id": "empty"})
    body = client.post("/v1/maps/empty/localize", json=query_of(synthetic_frame(0))).json()
    assert body["status"] == "NOT_LOCALIZED" and body["matches"] == [] and body["pose"] is None


def test_a_bad_frame_is_rejected_alone_and_named(client) -> None:
    client.post("/v1/maps", json={"map_id": "office"})
    good = synthetic_frame(0, "good")
    bad_pose = {**synthetic_frame(1, "sheared"), "pose": [1, 0.5, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1]}
    not_png = {**synthetic_frame(2, "jpeg-depth"), "depth": jpeg(np.zeros((8, 8, 3), np.uint8))}
    dup = synthetic_frame(3, "good")
    out = client.post("/v1/maps/office/frames", json={"frames": [good, bad_pose, not_png, dup]})
    assert out.status_code == 200
    frames = out.json()["frames"]
    assert [f["stored"] for f in frames] == [True, False, False, False]
    assert [f["field"] for f in frames[1:]] == ["pose", "depth", "frame_id"]
    assert "rigid" in frames[1]["error"]
    assert "twice" in frames[3]["error"]
    assert client.get("/v1/maps/office").json()["frame_count"] == 1


@pytest.mark.parametrize(
    ("change", "field"),
    [
        ({"depth": b64(b"not an image")}, "depth"),
        ({"depth": "***"}, "depth"),
        ({"color": b64(b"\x89PNG\r\n\x1a\n broken")}, "color"),
        ({"depth": jpeg(np.zeros((16, 16, 3), np.uint8))}, "depth"),  # 8-bit colour where depth belongs
        ({"intrinsics": {"fx": 0, "fy": 525, "cx": 1, "cy": 1}}, "intrinsics.fx"),
        ({"intrinsics": {"fx": 525, "fy": -1, "cx": 1, "cy": 1}}, "intrinsics.fy"),
        ({"depth_scale": 0}, "depth_scale"),
        ({"depth": png16(np.zeros((120, 160), np.uint16))}, "depth"),  # no valid depth: too little geometry
        ({"points": {"xyz": b64(b"\x00" * 13)}, "depth": None, "color": None}, "points.xyz"),
        (
            {
                "points": {"xyz": b64(np.full((400, 3), np.nan, "<f4").tobytes())},
                "depth": None,
                "color": None,
            },
            "points.xyz",
        ),
        ({"top_n": 0}, "top_n"),
        ({"top_k": 30, "top_n": 20}, "top_k"),
        ({"unknown_field": 1}, "unknown_field"),
    ],
)
def test_bad_queries_are_4xx_naming_the_field(shared_client, change: dict, field: str) -> None:
    client = shared_client
    client.post("/v1/maps", json={"map_id": "office"})
    body = {**query_of(synthetic_frame(0)), **change}
    body = {k: v for k, v in body.items() if v is not None}
    problem = _problem(client.post("/v1/maps/office/localize", json=body), 422)
    assert problem["field"] == field, problem


def test_non_finite_numbers_in_json_are_refused(client) -> None:
    client.post("/v1/maps", json={"map_id": "office"})
    frame = synthetic_frame(0, "nan")
    text = str({"frames": [frame]}).replace("'", '"').replace("None", "null")
    text = text.replace('"pose": [1.0', '"pose": [NaN', 1)
    response = client.post(
        "/v1/maps/office/frames", content=text, headers={"content-type": "application/json"}
    )
    problem = _problem(response, 422)
    assert problem["field"].startswith("frames[0].pose")
    assert client.get("/v1/maps/office").json()["frame_count"] == 0


def test_all_frames_rejected_is_a_422_listing_each_and_nothing_is_written(client) -> None:
    _map_with_frames(client, count=1)
    before = client.get("/v1/maps/office").json()
    bad = {**synthetic_frame(5, "f0"), "depth": png16(np.zeros((120, 160), np.uint16))}
    problem = _problem(client.post("/v1/maps/office/frames", json={"frames": [bad]}), 422, "frames[0].depth")
    assert problem["errors"][0]["stored"] is False and "geometry" in problem["errors"][0]["error"]
    after = client.get("/v1/maps/office").json()
    assert (after["version"], after["frame_count"]) == (before["version"], before["frame_count"])
    # The stored f0 was not replaced by the rejected one.
    assert client.get("/v1/maps/office/frames/f0").json()["map_version"] == before["version"]


def test_unknown_map_names_and_routes_are_problems(shared_client) -> None:
    client = shared_client
    _problem(client.post("/v1/maps/nope/localize", json=query_of(synthetic_frame(0))), 404, "map_id")
    _problem(client.post("/v1/maps/nope/frames", json={"frames": [synthetic_frame(0)]}), 404, "map_id")
    _problem(client.post("/v1/maps", json={"map_id": "Bad Name!"}), 422, "map_id")
    _problem(client.get("/v1/maps/Bad%20Name"), 422, "map_id")
    _problem(client.get("/no/such/route"), 404)
    _problem(client.put("/v1/maps"), 405)
    _problem(client.post("/v1/maps", content=b"{not json", headers={"content-type": "application/json"}), 422)


def test_body_limits_refuse_before_reading(make_app) -> None:
    client = make_app(max_body_bytes=4096, max_frames_per_request=2)
    client.post("/v1/maps", json={"map_id": "office"})
    big = {"frames": [synthetic_frame(0)]}
    _problem(client.post("/v1/maps/office/frames", json=big), 413, "body")

    def chunks():  # no Content-Length: the streamed body is counted as it arrives
        for _ in range(10):
            yield b" " * 1024

    response = client.post(
        "/v1/maps/office/frames", content=chunks(), headers={"content-type": "application/json"}
    )
    _problem(response, 413, "body")
    roomy = make_app(max_frames_per_request=2)
    roomy.post("/v1/maps", json={"map_id": "office"})
    three = {"frames": [synthetic_frame(i, f"f{i}") for i in range(3)]}
    _problem(roomy.post("/v1/maps/office/frames", json=three), 413, "frames")
    assert roomy.get("/v1/maps/office").json()["frame_count"] == 0


def test_image_pixel_limit_is_checked_from_the_header(make_app) -> None:
    client = make_app(max_image_pixels=100 * 100)
    client.post("/v1/maps", json={"map_id": "office"})
    body = query_of(synthetic_frame(0))  # 160 x 120 > 100 x 100
    _problem(client.post("/v1/maps/office/localize", json=body), 413, "depth")


def test_request_ids_are_echoed_or_generated(shared_client) -> None:
    client = shared_client
    sent = client.get("/healthz", headers={"X-Request-ID": "trace-42"})
    assert sent.headers["x-request-id"] == "trace-42"
    generated = client.get("/v1/maps/nope")
    rid = generated.headers["x-request-id"]
    assert len(rid) == 32 and generated.json()["request_id"] == rid
    hostile = client.get("/healthz", headers={"X-Request-ID": "a b\tc" * 100})
    assert hostile.headers["x-request-id"] != "a b\tc" * 100


def test_api_keys_and_scopes(make_app, tmp_path) -> None:
    keyfile = tmp_path / "keys"
    keyfile.write_text("# operators\nadmin-key admin\nsite-writer write:site-*\n")
    client = make_app(api_keys=["reader read:*"], api_key_file=keyfile)

    def auth(key: str) -> dict:
        return {"Authorization": f"Bearer {key}"}

    _problem(client.get("/v1/maps"), 401, "authorization")
    assert client.get("/v1/maps").headers["www-authenticate"] == "Bearer"
    _problem(client.get("/v1/maps", headers=auth("wrong")), 401)
    _problem(client.post("/v1/maps", json={"map_id": "office"}, headers=auth("reader")), 403)
    _problem(client.post("/v1/maps", json={"map_id": "office"}, headers=auth("site-writer")), 403)
    assert client.post("/v1/maps", json={"map_id": "site-a"}, headers=auth("site-writer")).status_code == 201
    assert client.post("/v1/maps", json={"map_id": "office"}, headers=auth("admin-key")).status_code == 201
    frames = {"frames": [synthetic_frame(0, "f0")]}
    _problem(client.post("/v1/maps/office/frames", json=frames, headers=auth("site-writer")), 403)
    _problem(client.post("/v1/maps/site-a/frames", json=frames, headers=auth("reader")), 403)
    assert client.post("/v1/maps/site-a/frames", json=frames, headers=auth("site-writer")).status_code == 200
    assert (
        client.post(
            "/v1/maps/site-a/localize", json=query_of(frames["frames"][0]), headers=auth("reader")
        ).status_code
        == 200
    )
    listed = client.get("/v1/maps", headers=auth("site-writer")).json()["maps"]
    assert [m["map_id"] for m in listed] == ["site-a"]
    assert client.get("/healthz").status_code == 200  # probes need no key


def test_readyz_metrics_and_openapi(client) -> None:
    ready = client.get("/readyz").json()
    assert ready["status"] == "ready" and ready["model_fingerprint"]
    _map_with_frames(client, count=2)
    client.post("/v1/maps/office/localize", json=query_of(synthetic_frame(0)))
    text = client.get("/metrics").text
    assert 'placerec_requests_total{code="200",operation="localize",transport="rest"} 1.0' in text
    assert 'placerec_stage_seconds_count{operation="localize",stage="rerank"} 1.0' in text
    assert 'placerec_map_frames{map="office"} 2.0' in text
    assert 'placerec_frames_ingested_total{outcome="stored"} 2.0' in text
    spec = client.get("/openapi.json").json()
    assert {"/v1/maps", "/v1/maps/{map_id}/frames", "/v1/maps/{map_id}/localize"} <= set(spec["paths"])
    assert client.get("/docs").status_code == 200
    assert client.head("/healthz").status_code == 200 and client.head("/readyz").status_code == 200


def test_readyz_is_503_when_the_model_cannot_load(make_app, tmp_path) -> None:
    client = make_app(model_dir=tmp_path / "missing-model")
    assert client.get("/healthz").status_code == 200
    problem = _problem(client.get("/readyz"), 503)
    assert "model folder" in problem["detail"]
    _problem(client.get("/v1/maps"), 503)


def test_points_form_is_ingested_and_queried(client) -> None:
    client.post("/v1/maps", json={"map_id": "cloud"})
    depth = synthetic_depth(3).astype(np.float32) / 1000.0
    v, u = np.nonzero(depth > 0)
    z = depth[v, u]
    xyz = np.stack([(u - 79.5) / 525.0 * z, (v - 59.5) / 525.0 * z, z], axis=1).astype("<f4")
    rgb = np.full(xyz.shape, 128, np.uint8)
    frame = {
        "frame_id": "c0",
        "points": {"xyz": b64(xyz.tobytes()), "rgb": b64(rgb.tobytes()), "width": 160, "height": 120},
        "intrinsics": {"fx": 525.0, "fy": 525.0, "cx": 79.5, "cy": 59.5},
        "pose": np.eye(4).reshape(-1).tolist(),
    }
    out = client.post("/v1/maps/cloud/frames", json={"frames": [frame]}).json()
    assert out["stored"] == 1
    record = client.get("/v1/maps/cloud/frames/c0").json()
    assert (record["intrinsics"]["width"], record["intrinsics"]["height"]) == (160, 120)
    query = {k: v for k, v in frame.items() if k not in ("pose", "frame_id")}
    body = client.post("/v1/maps/cloud/localize", json={**query, "rerank": False}).json()
    assert body["matches"][0]["frame_id"] == "c0"
    assert body["matches"][0]["global_score"] == pytest.approx(1.0, abs=1e-3)
    wrong_rgb = {**query, "points": {**query["points"], "rgb": base64.b64encode(b"\x01\x02").decode()}}
    _problem(client.post("/v1/maps/cloud/localize", json=wrong_rgb), 422, "points.rgb")


def test_pose_of_a_stored_frame_is_its_stored_pose(client) -> None:
    from model.geometry.pose import make_pose, quaternion_to_matrix

    client.post("/v1/maps", json={"map_id": "posed"})
    pose = make_pose(quaternion_to_matrix(np.array([0.1, -0.2, 0.05, 0.97])), np.array([1.0, -0.5, 2.0]))
    frames = [synthetic_frame(7, "p0", pose), synthetic_frame(8, "p1")]
    assert client.post("/v1/maps/posed/frames", json={"frames": frames}).json()["stored"] == 2
    body = client.post("/v1/maps/posed/localize", json={**query_of(frames[0]), "rerank": False}).json()
    assert body["matches"][0]["frame_id"] == "p0" and body["pose_candidate"] == "p0"
    estimated = np.asarray(body["pose"]).reshape(4, 4)
    assert np.abs(estimated[:3, 3] - pose[:3, 3]).max() < 0.01
    assert np.abs(estimated[:3, :3] - pose[:3, :3]).max() < 0.01
    assert body["inliers"] >= 8 and 0.0 <= body["pose_confidence"] <= 1.0
    assert body["timing_ms"]["pose"] > 0
    no_pose = client.post(
        "/v1/maps/posed/localize", json={**query_of(frames[0]), "return_pose": False}
    ).json()
    assert no_pose["pose"] is None and "pose" not in no_pose["timing_ms"]
    strict = client.post("/v1/maps/posed/localize", json={**query_of(frames[0]), "rerank": False}).json()
    assert strict["status"] == "LOCALIZED" and strict["reasons"] == []


def test_a_map_of_another_model_is_listed_but_not_served(make_app, tmp_path) -> None:
    from index import MapConfig, MapStore

    store = tmp_path / "foreign-store"
    MapStore(store).create_map("old", MapConfig(model_fingerprint="another-model", descriptor_dim=8))
    client = make_app(store=store)
    listed = client.get("/v1/maps").json()["maps"]
    assert [(m["map_id"], m["compatible"]) for m in listed] == [("old", False)]
    _problem(client.post("/v1/maps/old/localize", json=query_of(synthetic_frame(0))), 409, "map_id")
    _problem(client.post("/v1/maps/old/frames", json={"frames": [synthetic_frame(0)]}), 409, "map_id")
    assert client.get("/v1/maps/old").json()["frame_count"] == 0


def test_a_map_of_the_previous_shipped_model_says_which_model_folder_encoded_it(make_app, tmp_path) -> None:
    import json

    from index import MapConfig, MapStore
    from service.settings import shipped_model_dir

    previous = shipped_model_dir().parent / "cpu"
    sidecar = previous / "encoder.onnx.json"
    if not sidecar.is_file():
        pytest.skip("the previous shipped model (model/weights/cpu) is not present")
    fingerprint = json.loads(sidecar.read_text())["fingerprint"]
    store = tmp_path / "old-model-store"
    MapStore(store).create_map("kitchen", MapConfig(model_fingerprint=fingerprint, descriptor_dim=8))
    client = make_app(store=store)
    answer = client.post("/v1/maps/kitchen/localize", json=query_of(synthetic_frame(0)))
    problem = _problem(answer, 409, "map_id")
    assert "re-ingest it with model 'test'" in problem["detail"], problem
    assert f"--model-dir {previous}" in problem["detail"], problem


def _camera_cloud(seed: int) -> np.ndarray:
    depth = synthetic_depth(seed).astype(np.float32) / 1000.0
    v, u = np.nonzero(depth > 0)
    z = depth[v, u]
    return np.stack([(u - 79.5) / 525.0 * z, (v - 59.5) / 525.0 * z, z], axis=1).astype("<f4")


def test_binary_points_form(client) -> None:
    client.post("/v1/maps", json={"map_id": "raw"})
    xyz = _camera_cloud(4)
    rgb = np.full(xyz.shape, 200, np.uint8)
    body = xyz.tobytes() + rgb.tobytes()
    octet = {"content-type": "application/octet-stream"}
    k = {"fx": 525.0, "fy": 525.0, "cx": 79.5, "cy": 59.5}
    pose = ",".join(str(v) for v in np.eye(4).reshape(-1))
    put = client.put("/v1/maps/raw/frames/r0/points", params={**k, "pose": pose}, content=body, headers=octet)
    assert put.status_code == 200, put.text
    assert put.json()["stored"] == 1
    assert client.get("/v1/maps/raw/frames/r0").json()["intrinsics"]["width"] == 160
    found = client.post(
        "/v1/maps/raw/localize/points", params={**k, "rerank": "false"}, content=body, headers=octet
    ).json()
    assert found["matches"][0]["frame_id"] == "r0"
    assert found["matches"][0]["global_score"] == pytest.approx(1.0, abs=1e-3)
    plain = client.post(
        "/v1/maps/raw/localize/points", params={**k, "colour": "none"}, content=xyz.tobytes(), headers=octet
    )
    assert plain.status_code == 200
    _problem(
        client.post("/v1/maps/raw/localize/points", params=k, content=body[:-1], headers=octet), 422, "body"
    )
    _problem(client.post("/v1/maps/raw/localize/points", params=k, content=body), 422, "content-type")
    bad_pose = client.put(
        "/v1/maps/raw/frames/r1/points", params={**k, "pose": "1,2"}, content=body, headers=octet
    )
    _problem(bad_pose, 422, "pose")
    _problem(
        client.post("/v1/maps/raw/localize/points", params={**k, "fx": 0}, content=body, headers=octet), 422
    )
    assert client.get("/v1/maps/raw").json()["frame_count"] == 1


def test_an_unexpected_fault_is_a_500_problem_with_the_request_id(client, monkeypatch) -> None:
    client.post("/v1/maps", json={"map_id": "office"})
    recognizer = client.app.state.ctx.recognizer

    def broken(*args, **kwargs):
        raise RuntimeError("simulated defect")

    monkeypatch.setattr(recognizer, "describe_map", broken)
    response = client.get("/v1/maps/office", headers={"X-Request-ID": "fault-1"})
    problem = _problem(response, 500)
    assert problem["request_id"] == "fault-1" and "simulated" not in problem["detail"]
    assert response.headers["x-request-id"] == "fault-1"


def test_frame_ids_with_slashes_work_in_paths(client) -> None:
    # TUM frame ids are file paths such as "depth/1305031102.160407.png".
    client.post("/v1/maps", json={"map_id": "tum"})
    fid = "depth/1305031102.160407.png"
    assert (
        client.post("/v1/maps/tum/frames", json={"frames": [synthetic_frame(0, fid)]}).json()["stored"] == 1
    )
    assert client.get(f"/v1/maps/tum/frames/{fid}").json()["frame_id"] == fid
    xyz = _camera_cloud(1)
    octet = {"content-type": "application/octet-stream"}
    params = {"fx": 525.0, "fy": 525.0, "cx": 79.5, "cy": 59.5, "colour": "none"}
    params["pose"] = ",".join(str(v) for v in np.eye(4).reshape(-1))
    put = client.put(
        "/v1/maps/tum/frames/depth/2.png/points", params=params, content=xyz.tobytes(), headers=octet
    )
    assert put.status_code == 200 and put.json()["frames"][0]["frame_id"] == "depth/2.png"
    assert client.delete(f"/v1/maps/tum/frames/{fid}").status_code == 200
    _problem(client.get(f"/v1/maps/tum/frames/{fid}"), 404, "frame_id")


def test_the_routers_are_prepared_at_start_up_not_by_the_first_request(make_app) -> None:
    """FastAPI 0.137+ builds an included router's routes lazily; the app's lifespan builds them all."""
    from service.rest.app import prepare_routes

    client = make_app()
    included = [r for r in client.app.router.routes if hasattr(r, "effective_candidates")]
    if not included:
        pytest.skip("this FastAPI builds its routes eagerly (no included-router builders)")
    for router in included:  # built by the lifespan for the current routes
        assert router._effective_candidates_version == router.original_router._get_routes_version()
    assert prepare_routes(client.app.router.routes) >= len(included)
    assert client.get("/v1/maps").status_code == 200
