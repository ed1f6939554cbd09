"""Request ids: taken from ``X-Request-ID`` (when well formed) or generated, echoed in the response,
and attached to every log record emitted while the request is handled.
"""

from __future__ import annotations

import contextvars
import json
import logging
import re
import uuid

_REQUEST_ID: contextvars.ContextVar[str | None] = contextvars.ContextVar("placerec_request_id", default=None)
# Accept what tracing systems send (uuids, hex, W3C-ish ids); anything else is replaced, never echoed.
_VALID = re.compile(r"^[A-Za-z0-9._:@/+=-]{1,128}$")
HEADER = "x-request-id"


def current_request_id() -> str | None:
    """The id of the request being handled in this context, or None."""
    return _REQUEST_ID.get()


def choose_request_id(sent: str | None) -> str:
    """The client's id when well formed, else a fresh uuid4 hex."""
    if sent and _VALID.fullmatch(sent):
        return sent
    return uuid.uuid4().hex


def bind_request_id(request_id: str) -> contextvars.Token:
    """Make `request_id` current (returns the token to reset it)."""
    return _REQUEST_ID.set(request_id)


def reset_request_id(token: contextvars.Token) -> None:
    """Undo `bind_request_id`."""
    _REQUEST_ID.reset(token)


def log_safe(text: str) -> str:
    """`text` with control characters (and backslashes, quotes) escaped, for one-line log records: a
    client's percent-encoded ``%0a`` in a path must not start a forged line in the server log."""
    return json.dumps(text)[1:-1]


class RequestIdLogFilter(logging.Filter):
    """Adds `request_id` ("-" outside requests) to every record, for formats using %(request_id)s."""

    def filter(self, record: logging.LogRecord) -> bool:
        record.request_id = _REQUEST_ID.get() or "-"
        return True
