"""RFC 9457 problem details for every error the REST app returns (application/problem+json).

Service errors carry their own status and field; FastAPI's request validation errors become 422 with
the failing fields (at most MAX_LISTED_ERRORS of them, and the count of the rest, so a body of 300 000
bad items cannot make a 300 000-entry answer); unknown routes and other HTTP errors keep their status;
a wrong method answers 405 with `Allow` listing every method the path has; anything unexpected becomes
a 500 problem (logged with the request id), never an HTML or plain-text page. `ERRORS` is what every
route documents of these in OpenAPI.
"""

from __future__ import annotations

import logging
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.routing import Match

from service.errors import ServiceError
from service.rest.models import Problem
from service.rest.request_id import current_request_id, log_safe

log = logging.getLogger(__name__)

PROBLEM_MEDIA_TYPE = "application/problem+json"
MAX_LISTED_ERRORS = 20
_TYPE_PREFIX = "urn:placerec:problem:"
_HTTP_TITLES = {
    400: "Bad request",
    401: "Unauthenticated",
    403: "Permission denied",
    404: "Not found",
    405: "Method not allowed",
    406: "Not acceptable",
    409: "Conflict",
    411: "Length required",
    413: "Request too large",
    415: "Unsupported media type",
    422: "Invalid input",
    500: "Internal error",
    503: "Service unavailable",
}


# The error responses every route documents in OpenAPI (all application/problem+json).
_PROBLEM = {"application/problem+json": {"schema": Problem.model_json_schema()}}


def _documented(description: str) -> dict[str, Any]:
    return {"description": description, "content": _PROBLEM}


ERRORS: dict[int | str, dict[str, Any]] = {
    400: _documented("Malformed request"),
    401: _documented("Missing or unknown API key"),
    403: _documented("The API key lacks the scope"),
    404: _documented("No such map or frame"),
    409: _documented(
        "Already exists, the map was encoded by another model, or the map is busy (another writer)"
    ),
    413: _documented("Body, image or batch over the limit"),
    422: _documented("A field is invalid (the problem names it)"),
    503: _documented(
        "Starting up, the map is unavailable, or the server is at its work limit (see Retry-After)"
    ),
    504: _documented("Not done within the server's deadline (localize and ingest)"),
}


def problem_response(
    status: int,
    detail: str,
    *,
    title: str | None = None,
    slug: str | None = None,
    field: str | None = None,
    instance: str | None = None,
    errors: list[dict[str, Any]] | None = None,
    errors_omitted: int = 0,
    headers: dict[str, str] | None = None,
) -> JSONResponse:
    """A problem+json response (`errors_omitted`: how many errors were left out of `errors`)."""
    body: dict[str, Any] = {
        "type": _TYPE_PREFIX + slug if slug else "about:blank",
        "title": title or _HTTP_TITLES.get(status, "Error"),
        "status": status,
        "detail": detail,
    }
    if instance:
        body["instance"] = instance
    if field:
        body["field"] = field
    request_id = current_request_id()
    if request_id:
        body["request_id"] = request_id
    if errors is not None:
        body["errors"] = errors
    if errors_omitted:
        body["errors_omitted"] = errors_omitted
    return JSONResponse(body, status_code=status, media_type=PROBLEM_MEDIA_TYPE, headers=headers)


def no_frame_stored(frames: list[Any], instance: str, *, in_body_list: bool = True) -> JSONResponse:
    """The 422 problem of an ingest that stored no frame (`frames`: its `FrameOutcome`s): `errors` lists
    every frame's reason; `detail` and `field` name the first rejected one, `field` as `frames[i].x` for
    a JSON body's list (the binary points form's one frame is the request itself: bare `x`)."""
    first = next((o for o in frames if not o.stored), None)
    if first is None:
        detail, field = "no frame stored", "frames"
    else:
        detail = f"no frame stored; frame {first.index}: {first.error}"
        field = (
            first.field
            if not in_body_list
            else (f"frames[{first.index}].{first.field}" if first.field else "frames")
        )
    return problem_response(
        422,
        detail,
        slug="invalid-input",
        field=field,
        instance=instance,
        errors=[o.model_dump() for o in frames],
    )


def service_problem(exc: ServiceError, instance: str | None = None, **extra: Any) -> JSONResponse:
    """The problem response of a service error."""
    headers = {"WWW-Authenticate": "Bearer"} if exc.http_status == 401 else None
    retry_after = getattr(exc, "retry_after_s", None)  # service.admission.Overloaded
    if retry_after is not None:
        headers = {"Retry-After": str(retry_after)}
    return problem_response(
        exc.http_status,
        exc.message,
        title=exc.title,
        slug=exc.type_slug,
        field=exc.field,
        instance=instance,
        headers=headers,
        **extra,
    )


def _field_of(loc: tuple[Any, ...] | list[Any]) -> str:
    """("body", "frames", 0, "pose") -> "frames[0].pose"."""
    parts = list(loc)
    if parts and parts[0] in ("body", "path", "query", "header"):
        parts = parts[1:]
    out = ""
    for part in parts:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out or "body"


_METHODS = ("DELETE", "GET", "HEAD", "PATCH", "POST", "PUT")


def allowed_methods(request: Request) -> str:
    """The methods some route of the app fully matches for the request's path (for `Allow`).

    Asked method by method, as included routers match as a whole and expose no method list."""
    routes = request.app.router.routes
    allowed = [
        method
        for method in _METHODS
        if any(route.matches({**request.scope, "method": method})[0] == Match.FULL for route in routes)
    ]
    return ", ".join(allowed)


def install_problem_handlers(app: FastAPI) -> None:
    """Register the handlers that turn every error into problem+json."""

    @app.exception_handler(ServiceError)
    async def _service(request: Request, exc: ServiceError) -> JSONResponse:
        return service_problem(exc, instance=request.url.path)

    @app.exception_handler(RequestValidationError)
    async def _validation(request: Request, exc: RequestValidationError) -> JSONResponse:
        found = exc.errors()
        errors = [
            {"field": _field_of(e.get("loc", ())), "message": e.get("msg", ""), "type": e.get("type", "")}
            for e in found[:MAX_LISTED_ERRORS]
        ]
        first = errors[0] if errors else {"field": "body", "message": "invalid request"}
        detail = "; ".join(f"{e['field']}: {e['message']}" for e in errors[:5])
        if len(found) > 5:
            detail += f"; and {len(found) - 5} more"
        return problem_response(
            422,
            detail or "invalid request",
            slug="invalid-input",
            field=first["field"],
            instance=request.url.path,
            errors=errors,
            errors_omitted=len(found) - len(errors),
        )

    @app.exception_handler(StarletteHTTPException)
    async def _http(request: Request, exc: StarletteHTTPException) -> JSONResponse:
        detail = exc.detail if isinstance(exc.detail, str) else str(exc.detail)
        field = getattr(exc, "field", None)
        slug = getattr(exc, "slug", None)
        headers = dict(getattr(exc, "headers", None) or {})
        if exc.status_code == 405:
            # Starlette names the methods of the one route it tried; a path served by several routes
            # (GET and HEAD of /healthz, GET and DELETE of a map) allows the union of theirs.
            headers["Allow"] = allowed_methods(request)
        return problem_response(
            exc.status_code,
            detail,
            slug=slug,
            field=field,
            instance=request.url.path,
            headers=headers or None,
        )

    @app.exception_handler(Exception)
    async def _unexpected(request: Request, exc: Exception) -> JSONResponse:
        log.exception("unexpected error on %s %s", request.method, log_safe(request.url.path))
        return problem_response(
            500,
            "internal error; the request id is in the server log",
            slug="internal",
            instance=request.url.path,
        )
