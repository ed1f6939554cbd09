"""The error responses every route documents in OpenAPI (all application/problem+json)."""

from __future__ import annotations

from typing import Any

from service.rest.models import Problem

_PROBLEM = {"application/problem+json": {"schema": Problem.model_json_schema()}}


def _err(description: str) -> dict[str, Any]:
    return {"description": description, "content": _PROBLEM}


ERRORS: dict[int | str, dict[str, Any]] = {
    400: _err("Malformed request"),
    401: _err("Missing or unknown API key"),
    403: _err("The API key lacks the scope"),
    404: _err("No such map or frame"),
    409: _err("Already exists, the map was encoded by another model, or the map is busy (another writer)"),
    413: _err("Body, image or batch over the limit"),
    422: _err("A field is invalid (the problem names it)"),
    503: _err("Starting up, the map is unavailable, or the server is at its work limit (see Retry-After)"),
    504: _err("Not done within the server's deadline (localize and ingest)"),
}
