"""The served OpenAPI document states the limits this server enforces, not only the schema's hard caps.

The request models carry fixed caps (models.MAX_FRAMES_CAP, MAX_TOP_CAP); a server is configured lower
(`max_frames_per_request`, `max_top_n`), so the document is adjusted once, when first asked for, to
those settings. Every `{map_id}` path parameter gets the store's name pattern and every `{frame_id}`
the frame-id pattern, whichever router declared it, so a request valid by the document is never
refused for its names.
"""

from __future__ import annotations

from typing import Any

from fastapi import FastAPI

from service.rest.models import FRAME_ID_PATTERN, MAP_ID_PATTERN
from service.settings import Settings

_NAME_SCHEMAS = {
    "map_id": {"type": "string", "pattern": MAP_ID_PATTERN, "minLength": 1, "maxLength": 64},
    "frame_id": {"type": "string", "pattern": FRAME_ID_PATTERN, "minLength": 1, "maxLength": 256},
}


def _set_maximum(schema: dict[str, Any], maximum: int) -> None:
    """Set `maximum` on an integer schema, or on the integer branch of an `anyOf` (optional fields)."""
    for branch in schema.get("anyOf", [schema]):
        if branch.get("type") == "integer":
            branch["maximum"] = maximum


def state_limits(document: dict[str, Any], settings: Settings) -> dict[str, Any]:
    """`document` (an OpenAPI dict) with the configured limits and the name patterns, changed in place."""
    for operations in document.get("paths", {}).values():
        for operation in operations.values():
            for parameter in operation.get("parameters", []):
                name, where = parameter.get("name"), parameter.get("in")
                if where == "path" and name in _NAME_SCHEMAS:
                    title = parameter.get("schema", {}).get("title")
                    parameter["schema"] = {**_NAME_SCHEMAS[name], **({"title": title} if title else {})}
                elif where == "query" and name in ("top_n", "top_k"):
                    _set_maximum(parameter["schema"], settings.max_top_n)
    schemas = document.get("components", {}).get("schemas", {})
    ingest = schemas.get("IngestRequest", {}).get("properties", {})
    if "frames" in ingest:
        ingest["frames"]["maxItems"] = settings.max_frames_per_request
    localize = schemas.get("LocalizeRequest", {}).get("properties", {})
    for name in ("top_n", "top_k"):
        if name in localize:
            _set_maximum(localize[name], settings.max_top_n)
    return document


def install_openapi_limits(app: FastAPI, settings: Settings) -> None:
    """Make `app.openapi()` return the document adjusted by `state_limits` (computed once)."""
    generate = app.openapi

    def openapi() -> dict[str, Any]:
        if app.openapi_schema is None:
            app.openapi_schema = state_limits(generate(), settings)
        return app.openapi_schema

    app.openapi = openapi  # type: ignore[method-assign]
