"""Authentication and per-map authorization before any request body is read or parsed.

An ASGI middleware: from the method, the path and the ``Authorization: Bearer KEY`` header alone it
decides whether the request may go on, so an unauthenticated client cannot make the server read,
parse or validate a body (a 60 MB JSON list is refused with 401 as cheaply as an empty one).

What a path needs:
  /healthz, /readyz, /metrics, /docs, /openapi.json, /static/..., /viewer   nothing (ops and docs; readyz
                                        and metrics show map names only to keys that may read them)
  GET/HEAD /v1/maps/{map_id}[/...]      read on map_id
  POST /v1/maps/{map_id}/localize[/points]   read on map_id
  any other method on /v1/maps/{map_id}[/...]  write on map_id
  /v1/maps and anything else            a known key (creating a map checks write on the name given in
                                        the body, listing filters by read access)

With authentication off every request goes on. The request's scopes are not cached: routes that need
a finer check (create, list) ask `ApiKeys` again with the same header.
"""

from __future__ import annotations

from starlette.types import ASGIApp, Receive, Scope, Send

from service.auth import Access, ApiKeys
from service.errors import ServiceError
from service.rest.problems import service_problem

_PUBLIC = ("/healthz", "/readyz", "/metrics", "/docs", "/openapi.json", "/viewer")
_PUBLIC_PREFIXES = ("/static/", "/docs/")
_MAPS = "/v1/maps/"
_READ_METHODS = ("GET", "HEAD")
_READ_POSTS = ("localize", "localize/points")


def bearer_key_of(headers: list[tuple[bytes, bytes]] | tuple[tuple[bytes, bytes], ...]) -> str | None:
    """The key of an ``Authorization: Bearer KEY`` header (None when absent or another scheme)."""
    for name, value in headers:
        if name.lower() == b"authorization":
            scheme, _, credential = value.decode("latin-1").partition(" ")
            if scheme.lower() == "bearer" and credential.strip():
                return credential.strip()
            return None
    return None


def required_access(method: str, path: str) -> tuple[str | None, Access] | None:
    """(map_id, access) a request needs; (None, "read") for "a known key"; None for a public path."""
    if path in _PUBLIC or path.startswith(_PUBLIC_PREFIXES):
        return None
    if not path.startswith(_MAPS) or len(path) == len(_MAPS):
        return None, "read"
    # The ASGI path is already percent-decoded, as the routes see it: the same map id is checked.
    map_id, _, rest = path[len(_MAPS) :].partition("/")
    if method in _READ_METHODS or (method == "POST" and rest in _READ_POSTS):
        return map_id, "read"
    return map_id, "write"


class AuthenticationMiddleware:
    """ASGI middleware: 401 / 403 problems from the headers alone (see the module docstring)."""

    def __init__(self, app: ASGIApp, keys: ApiKeys) -> None:
        self.app = app
        self.keys = keys

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http" or not self.keys.enabled:
            await self.app(scope, receive, send)
            return
        need = required_access(scope["method"], scope["path"])
        if need is not None:
            key = bearer_key_of(scope.get("headers", ()))
            map_id, access = need
            try:
                if map_id is None:
                    self.keys.scopes_of(key)
                else:
                    self.keys.authorize(key, map_id, access)
            except ServiceError as exc:
                # Nothing of the body was read; the client may still be sending it, so close after.
                response = service_problem(exc, instance=scope["path"])
                response.headers["Connection"] = "close"
                await response(scope, receive, send)
                return
        await self.app(scope, receive, send)
