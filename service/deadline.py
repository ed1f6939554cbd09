"""Deadlines on the server side: stop work that cannot finish in time instead of finishing late.

gRPC drops a response that arrives after the client's deadline, so work past it only wastes the CPU other
requests need. `Deadline` turns ``context.time_remaining()`` (or, for localize and ingest where the
client sets none, the server's `Settings.work_deadline_s`; REST always uses that one) into a monotonic
instant at the start of a call; handlers call `check(stage)` before each stage (and between
the messages of a stream), and the recognizer checks the same instant between its own stages.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import TYPE_CHECKING

from service.errors import ServiceError

if TYPE_CHECKING:
    import grpc


class DeadlineExceeded(ServiceError):
    """The client's deadline passed (or would pass) before the next stage could run."""

    http_status = 504
    grpc_code = "DEADLINE_EXCEEDED"
    title = "Deadline exceeded"


@dataclass(frozen=True)
class Deadline:
    """A call's deadline as a `time.monotonic()` instant; ``at=None`` means none."""

    at: float | None

    @classmethod
    def after(cls, seconds: float | None) -> Deadline:
        """``seconds`` from now (None: no deadline)."""
        return cls(None if seconds is None else time.monotonic() + max(0.0, seconds))

    @classmethod
    def of(cls, context: grpc.aio.ServicerContext) -> Deadline:
        """The deadline of the call ``context`` serves (None when the client sent no deadline)."""
        return cls.after(context.time_remaining())

    def remaining(self) -> float | None:
        """Seconds left (negative once passed), or None without a deadline."""
        return None if self.at is None else self.at - time.monotonic()

    def check(self, stage: str) -> None:
        """Raise DeadlineExceeded when the deadline has passed before ``stage`` starts."""
        left = self.remaining()
        if left is not None and left <= 0.0:
            raise DeadlineExceeded(f"the deadline passed before {stage}", None)
