"""The error a dataset build raises for a bad request (unknown scene name, conflicting splits, ...)."""

from __future__ import annotations


class BuildError(ValueError):
    """A build that cannot be done as asked; the message says what to change."""
