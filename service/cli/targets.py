"""Where the client commands (`ingest`, `localize`, `maps`) act: a running server over REST (``--url``)
or a store folder opened in-process (``--store``, with the model of ``--model-dir``).

Both answer the same JSON-ready dicts (the REST response bodies), so ``--json`` output is the same
either way. Failures raise `TargetError` with the exit code the command should end with:
  2 the request was invalid (bad input, no frame stored);  3 the server or store could not be used
  (unreachable, unknown map, conflict, authentication, another model's map).
"""

from __future__ import annotations

import base64
import json
from pathlib import Path
from typing import Any

from service.frames import FrameInput

EXIT_OK, EXIT_SOME_REJECTED, EXIT_BAD_INPUT, EXIT_SERVER = 0, 1, 2, 3


class TargetError(Exception):
    """A failed operation: the message to print, the exit code, and the problem body when there is one."""

    def __init__(self, message: str, exit_code: int, problem: dict[str, Any] | None = None) -> None:
        super().__init__(message)
        self.exit_code = exit_code
        self.problem = problem


def _b64(data: bytes | None) -> str | None:
    return None if data is None else base64.b64encode(data).decode("ascii")


def frame_json(frame: FrameInput, *, with_pose: bool) -> dict[str, Any]:
    """FrameInput -> the REST frame object (base64 fields; pose and frame_id only for ingestion)."""
    fx, fy, cx, cy = frame.intrinsics or (0.0, 0.0, 0.0, 0.0)
    body: dict[str, Any] = {
        "depth_scale": frame.depth_scale,
        "intrinsics": {"fx": fx, "fy": fy, "cx": cx, "cy": cy},
    }
    if frame.is_points:
        points: dict[str, Any] = {"xyz": _b64(frame.points_xyz)}
        if frame.points_rgb is not None:
            points["rgb"] = _b64(frame.points_rgb)
        if frame.image_size is not None:
            points["width"], points["height"] = frame.image_size
        body["points"] = points
    else:
        body["depth"] = _b64(frame.depth)
        if frame.color is not None:
            body["color"] = _b64(frame.color)
    if frame.timestamp is not None:
        body["timestamp"] = frame.timestamp
    if with_pose:
        if frame.frame_id is not None:
            body["frame_id"] = frame.frame_id
        if frame.pose is not None:
            body["pose"] = list(frame.pose)
    return body


class RestTarget:
    """A running server's REST API."""

    def __init__(self, url: str, api_key: str | None = None, timeout_s: float = 120.0) -> None:
        import httpx

        headers = {"Authorization": f"Bearer {api_key}"} if api_key else {}
        self._client = httpx.Client(base_url=url.rstrip("/"), headers=headers, timeout=timeout_s)
        self.url = url

    def close(self) -> None:
        """Close the connection pool."""
        self._client.close()

    def _request(self, method: str, path: str, body: Any = None) -> Any:
        import httpx

        try:
            response = self._client.request(method, path, json=body)
        except httpx.HTTPError as exc:
            raise TargetError(f"cannot reach {self.url}: {exc}", EXIT_SERVER) from exc
        if response.status_code == 204:
            return {}
        try:
            data = response.json()
        except json.JSONDecodeError:
            data = {"detail": response.text[:200]}
        if response.status_code >= 400:
            detail = data.get("detail", response.reason_phrase) if isinstance(data, dict) else str(data)
            code = EXIT_BAD_INPUT if response.status_code in (400, 413, 422) else EXIT_SERVER
            raise TargetError(
                f"HTTP {response.status_code}: {detail}", code, data if isinstance(data, dict) else None
            )
        return data

    def create_map(self, map_id: str) -> dict[str, Any]:
        """POST /v1/maps."""
        return self._request("POST", "/v1/maps", {"map_id": map_id})

    def list_maps(self) -> list[dict[str, Any]]:
        """GET /v1/maps."""
        return self._request("GET", "/v1/maps")["maps"]

    def describe_map(self, map_id: str) -> dict[str, Any]:
        """GET /v1/maps/{map_id}."""
        return self._request("GET", f"/v1/maps/{map_id}")

    def delete_map(self, map_id: str) -> None:
        """DELETE /v1/maps/{map_id}."""
        self._request("DELETE", f"/v1/maps/{map_id}")

    def ingest(self, map_id: str, frames: list[FrameInput]) -> dict[str, Any]:
        """POST /v1/maps/{map_id}/frames; a 422 "no frame stored" comes back as an all-rejected result."""
        body = {"frames": [frame_json(f, with_pose=True) for f in frames]}
        try:
            return self._request("POST", f"/v1/maps/{map_id}/frames", body)
        except TargetError as exc:
            problem = exc.problem or {}
            if problem.get("errors") and all("stored" in e for e in problem["errors"]):
                return {
                    "map_version": None,
                    "stored": 0,
                    "rejected": len(frames),
                    "frames": problem["errors"],
                }
            raise

    def localize(self, map_id: str, frame: FrameInput, **options: Any) -> dict[str, Any]:
        """POST /v1/maps/{map_id}/localize."""
        body = frame_json(frame, with_pose=False)
        body.update({k: v for k, v in options.items() if v is not None})
        return self._request("POST", f"/v1/maps/{map_id}/localize", body)

    def export_map(self, map_id: str, path: Path) -> Path:
        """Not offered over REST: exports are files of the server's machine."""
        raise TargetError("maps export works on a store folder: use --store", EXIT_BAD_INPUT)

    def import_map(self, path: Path, map_id: str) -> dict[str, Any]:
        """Not offered over REST: imports read files of the server's machine."""
        raise TargetError("maps import works on a store folder: use --store", EXIT_BAD_INPUT)


class StoreTarget:
    """A store folder, opened in-process with the model of `model_dir` (no server needed)."""

    def __init__(self, store: Path, model_dir: Path | None = None) -> None:
        from service.errors import ServiceError
        from service.recognizer import Recognizer
        from service.runtime import ModelLoadError
        from service.settings import Settings

        settings = Settings(store=store, **({"model_dir": model_dir} if model_dir is not None else {}))
        try:
            self._recognizer = Recognizer.open(settings)
        except (ModelLoadError, ServiceError) as exc:
            raise TargetError(f"cannot open: {exc}", EXIT_SERVER) from exc

    def close(self) -> None:
        """Close the maps (writing index caches)."""
        self._recognizer.close()

    def _call(self, fn: Any, *args: Any, **kwargs: Any) -> Any:
        from service.errors import InvalidInput, ServiceError, TooLarge

        try:
            return fn(*args, **kwargs)
        except ServiceError as exc:
            code = EXIT_BAD_INPUT if isinstance(exc, (InvalidInput, TooLarge)) else EXIT_SERVER
            field = f" (field {exc.field})" if exc.field else ""
            raise TargetError(f"{exc.title}: {exc.message}{field}", code) from exc

    def create_map(self, map_id: str) -> dict[str, Any]:
        """Create an empty map."""
        return self._call(self._recognizer.create_map, map_id).to_json()

    def list_maps(self) -> list[dict[str, Any]]:
        """Every map of the store."""
        return [m.to_json() for m in self._call(self._recognizer.list_maps)]

    def describe_map(self, map_id: str) -> dict[str, Any]:
        """One map."""
        return self._call(self._recognizer.describe_map, map_id).to_json()

    def delete_map(self, map_id: str) -> None:
        """Delete a map."""
        self._call(self._recognizer.delete_map, map_id)

    def ingest(self, map_id: str, frames: list[FrameInput]) -> dict[str, Any]:
        """Add frames in one commit."""
        return self._call(self._recognizer.ingest, map_id, frames).to_json()

    def localize(self, map_id: str, frame: FrameInput, **options: Any) -> dict[str, Any]:
        """Localize one frame."""
        return self._call(self._recognizer.localize, map_id, frame, **options).to_json()

    def export_map(self, map_id: str, path: Path) -> Path:
        """Write a map to an export file."""
        return self._call(self._recognizer.export_map, map_id, path)

    def import_map(self, path: Path, map_id: str) -> dict[str, Any]:
        """Create a map from an export file."""
        return self._call(self._recognizer.import_map, path, map_id).to_json()


def open_target(url: str | None, store: Path | None, model_dir: Path | None, api_key: str | None):
    """The target the flags name: exactly one of --url and --store."""
    if (url is None) == (store is None):
        raise TargetError(
            "give exactly one of --url (a running server) and --store (a store folder)", EXIT_BAD_INPUT
        )
    if url is not None:
        return RestTarget(url, api_key)
    return StoreTarget(store, model_dir)  # type: ignore[arg-type]
