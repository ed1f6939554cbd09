"""The viewer in a real browser: headless Chromium (Debian's `chromium`, driven over the DevTools
protocol, see cdp_browser.py) against a real `placerec serve` on 127.0.0.1 with API keys on, over the
shipped model and a map of TUM fr3/teddy ingested over REST (every 2nd frame; frame 101 held out).

The page is used as a user would: the key typed in (kept in sessionStorage), the map picked from the
list, a camera clicked, a colour + depth pair chosen in the file input and localized. Asserted: the map
list shows what the key may read and only that; every frame's camera centre is drawn in the trajectory
colour at the pixel the page projects it to, over a drawn cloud; the frame count shown is the map's;
the page is ready in under 2 s; the localization shown is the API's answer for the same files, drawn
in the map; /docs renders every operation with no request leaving 127.0.0.1.

Skipped without Chromium (saying how to install it), the shipped model or the shared data.
"""

from __future__ import annotations

import base64
import json
import shutil
from collections.abc import Iterator
from pathlib import Path

import httpx
import numpy as np
import pytest
import server_process
from cdp_browser import INSTALL_HINT, Browser, chromium_path
from wire_frames import b64, jpeg

pytestmark = [pytest.mark.slow, pytest.mark.data]

SEQUENCE = "tum/rgbd_dataset_freiburg3_teddy_first200"
QUERY = 101  # odd, so not in the map
ADMIN, READER = "viewer-admin", "viewer-reader"
TRAJECTORY = (255, 210, 63)  # viewer.css --traj
QUERY_CAMERA = (255, 43, 214)  # viewer.css --query
BACKGROUND = (16, 20, 28)
FR3 = "535.4,539.2,320.1,247.6,5000"  # the page's "TUM fr3" preset: fx, fy, cx, cy, depth units / m


def _body(frame, root: Path) -> dict:
    """An ingest body sending the sequence's own depth PNG (no re-encoding) and its colour as JPEG."""
    k = frame.intrinsics
    return {
        "frame_id": frame.frame_id,
        "depth": b64((root / frame.frame_id).read_bytes()),
        "depth_scale": float(frame.depth_scale),
        "color": jpeg(frame.color),
        "intrinsics": {"fx": k.fx, "fy": k.fy, "cx": k.cx, "cy": k.cy},
        "pose": np.asarray(frame.pose).reshape(-1).tolist(),
        "timestamp": frame.timestamp,
    }


@pytest.fixture(scope="module")
def chromium() -> str:
    path = chromium_path()
    if path is None:
        pytest.skip(f"Chromium not found: {INSTALL_HINT}")
    return path


@pytest.fixture(scope="module")
def server(
    chromium: str, trained_model: Path, teddy, shared_data: Path, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[server_process.Server]:
    """Keys on: ADMIN ingests map "teddy" and an unrelated map "hidden"; READER may read "teddy" only."""
    tmp = tmp_path_factory.mktemp("viewer-browser")
    keys = json.dumps([f"{ADMIN} admin", f"{READER} read:teddy"])
    srv = server_process.start(
        tmp / "store", trained_model, tmp / "server.log", env={"PLACEREC_API_KEYS": keys}, args=["--no-grpc"]
    )
    root = shared_data / SEQUENCE
    try:
        with httpx.Client(
            base_url=srv.rest_url, timeout=300, headers={"Authorization": f"Bearer {ADMIN}"}
        ) as http:
            for map_id in ("teddy", "hidden"):
                assert http.post("/v1/maps", json={"map_id": map_id}).status_code == 201
            frames = [_body(teddy[i], root) for i in range(0, len(teddy), 2)]
            for start in range(0, len(frames), 32):
                out = http.post("/v1/maps/teddy/frames", json={"frames": frames[start : start + 32]})
                assert out.status_code == 200 and out.json()["rejected"] == 0, out.text
        yield srv
    finally:
        server_process.stop(srv)


@pytest.fixture(scope="module")
def browser(chromium: str) -> Iterator[Browser]:
    b = Browser.launch(chromium)
    yield b
    b.close()


@pytest.fixture(scope="module")
def query_files(teddy, shared_data: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """The held-out frame as a user has it: a colour JPEG and the sequence's 16-bit depth PNG."""
    tmp = tmp_path_factory.mktemp("viewer-query")
    frame = teddy[QUERY]
    colour, depth = tmp / "query_colour.jpg", tmp / "query_depth.png"
    colour.write_bytes(base64.b64decode(jpeg(frame.color)))
    shutil.copy(shared_data / SEQUENCE / frame.frame_id, depth)
    return colour, depth


def _api(server: server_process.Server, path: str, **kwargs) -> httpx.Response:
    response = httpx.request(
        kwargs.pop("method", "GET"),
        server.rest_url + path,
        headers={"Authorization": f"Bearer {READER}"},
        timeout=120,
        **kwargs,
    )
    assert response.status_code == 200, response.text
    return response


def _open_teddy(browser: Browser, server: server_process.Server) -> None:
    """Load /viewer, type the reader's key, open map "teddy"."""
    page = browser.page
    page.navigate(server.rest_url + "/viewer")
    page.evaluate("sessionStorage.clear()")  # a new session: no key yet
    page.navigate(server.rest_url + "/viewer")
    page.wait_for("['maps', 'error'].includes(document.body.dataset.state)")
    assert "needs an API key" in page.evaluate("document.getElementById('message').textContent")
    page.evaluate("document.getElementById('api-key').focus()")
    page.send("Input.insertText", text=READER)
    page.evaluate("document.querySelector('#key-form button').click()")
    page.wait_for("document.querySelectorAll('#maps tbody tr').length > 0")
    assert page.evaluate("sessionStorage.getItem('placerec.apiKey')") == READER
    listed = page.evaluate("[...document.querySelectorAll('#maps tbody tr')].map(r => r.dataset.mapId)")
    assert listed == ["teddy"]  # "hidden" exists, but this key may not read it
    page.evaluate("document.querySelector('#maps tbody tr').click()")
    page.wait_for("document.body.dataset.state === 'ready'")


def _near(
    shot: np.ndarray, xy: list[float], colour: tuple[int, int, int], radius: int = 2, tol: int = 40
) -> bool:
    x, y = round(xy[0]), round(xy[1])
    patch = shot[max(0, y - radius) : y + radius + 1, max(0, x - radius) : x + radius + 1].astype(int)
    return bool((np.abs(patch - colour).max(axis=-1) <= tol).any())


def test_the_map_renders_its_trajectory_and_cloud(browser: Browser, server: server_process.Server) -> None:
    _open_teddy(browser, server)
    page = browser.page
    described = _api(server, "/v1/maps/teddy").json()
    shown = int(page.evaluate("document.getElementById('frame-count').textContent"))
    assert shown == described["frame_count"] == 95
    load_ms = float(page.evaluate("document.getElementById('load-ms').textContent"))
    print(f"viewer: map of {shown} real frames, trajectory + cloud fetched and drawn in {load_ms:.0f} ms")
    assert load_ms < 2000
    trajectory = _api(server, "/v1/maps/teddy/trajectory").json()["frame_ids"]
    shot = page.screenshot()
    pixels = page.evaluate(f"[...Array({shown}).keys()].map(i => placerecViewer.framePixel(i))")
    missing = [trajectory[i] for i, xy in enumerate(pixels) if not _near(shot, xy, TRAJECTORY)]
    assert not missing, f"{len(missing)} frames not drawn where the page projects them: {missing[:5]}"
    # Over a drawn cloud: most of the canvas is still background, but thousands of pixels are points.
    box = page.evaluate("(r => [r.left, r.top, r.right, r.bottom])(canvas.getBoundingClientRect())")
    canvas = shot[round(box[1]) : round(box[3]), round(box[0]) : round(box[2])].astype(int)
    drawn = np.abs(canvas - BACKGROUND).max(axis=-1) > 12
    assert 5000 < drawn.sum() < 0.8 * drawn.size
    # Clicking a camera shows that frame.
    k = shown // 2
    for kind in ("mousePressed", "mouseReleased"):
        page.send(
            "Input.dispatchMouseEvent", type=kind, x=pixels[k][0], y=pixels[k][1], button="left", clickCount=1
        )
    page.wait_for("document.getElementById('frame-info').textContent.includes('stored points')")
    info = page.evaluate("document.getElementById('frame-info').textContent")
    assert trajectory[k] in info or any(trajectory[j] in info for j in range(max(0, k - 2), k + 3))


def test_a_localization_from_the_page_is_the_apis(
    browser: Browser, server: server_process.Server, query_files: tuple[Path, Path], teddy
) -> None:
    _open_teddy(browser, server)
    page = browser.page
    page.set_files("#loc-files", list(query_files))
    page.wait_for("document.getElementById('loc-picked').textContent.includes('depth: query_depth.png')")
    page.evaluate(
        f"(s => {{ s.value = '{FR3}'; s.dispatchEvent(new Event('change')); }})(document.getElementById('preset'))"
    )
    page.evaluate("document.getElementById('loc-run').click()")
    page.wait_for("['done', 'error'].includes(document.body.dataset.localize)", timeout_s=60)
    assert page.evaluate("document.body.dataset.localize") == "done", page.evaluate(
        "document.getElementById('loc-result').textContent"
    )
    colour, depth = query_files
    fx, fy, cx, cy, scale = (float(v) for v in FR3.split(","))
    body = {
        "color": b64(colour.read_bytes()),
        "depth": b64(depth.read_bytes()),
        "depth_scale": scale,
        "intrinsics": {"fx": fx, "fy": fy, "cx": cx, "cy": cy},
        "top_k": 5,
    }
    answer = _api(server, "/v1/maps/teddy/localize", method="POST", json=body).json()
    assert answer["status"] == "LOCALIZED", answer["reasons"]
    assert page.evaluate("document.getElementById('loc-status').textContent") == answer["status"]
    shown_pose = np.asarray(json.loads(page.evaluate("document.getElementById('loc-pose').dataset.pose")))
    api_pose = np.asarray(answer["pose"])
    # The same bytes through the same seeded pipeline: the same pose, far inside its own error.
    assert np.abs(shown_pose - api_pose).max() < 1e-6
    truth = np.asarray(teddy[QUERY].pose)
    assert np.linalg.norm(api_pose.reshape(4, 4)[:3, 3] - truth[:3, 3]) < 0.05
    shown_matches = page.evaluate(
        "[...document.querySelectorAll('#loc-matches tbody tr')].map(r => [r.cells[0].textContent, r.cells[3].textContent])"
    )
    overlap = [("-" if m["overlap"] is None else f"{m['overlap']:.3f}") for m in answer["matches"]]
    assert shown_matches == [[m["frame_id"], o] for m, o in zip(answer["matches"], overlap, strict=True)]
    stages = page.evaluate("document.getElementById('loc-result').textContent")
    assert all(stage in stages for stage in answer["timing_ms"])
    where = page.evaluate("placerecViewer.queryPixel()")
    assert where is not None and _near(page.screenshot(), where, QUERY_CAMERA, radius=3)
    # The same request pasted as JSON gives the same answer.
    page.evaluate(f"document.getElementById('loc-json').value = {json.dumps(json.dumps(body))}")
    page.evaluate("document.getElementById('loc-run').click()")
    page.wait_for("['done', 'error'].includes(document.body.dataset.localize)", timeout_s=60)
    pasted = np.asarray(json.loads(page.evaluate("document.getElementById('loc-pose').dataset.pose")))
    assert np.abs(pasted - api_pose).max() < 1e-6


def test_docs_render_with_no_request_leaving_loopback(
    browser: Browser, server: server_process.Server
) -> None:
    page = browser.page
    operations = sum(
        len(ops) for ops in httpx.get(server.rest_url + "/openapi.json").json()["paths"].values()
    )
    page.navigate(server.rest_url + "/docs")
    page.wait_for(f"document.querySelectorAll('.opblock').length === {operations}")
    assert "placerec" in page.evaluate("document.querySelector('.swagger-ui .info .title').textContent")
    outside = [u for u in page.requests if not u.startswith((server.rest_url + "/", "data:"))]
    assert not outside and any(u.endswith("/swagger-ui-bundle.js") for u in page.requests)
