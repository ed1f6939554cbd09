"""Keeps the open maps of a recognizer current with commits made by other processes.

A map is written by one process at a time, but not necessarily this one: ``placerec ingest --store``
or a second server may commit to a store this server reads. Every `interval_s` a daemon thread checks
each open map's manifest file (one stat) and, when it changed, picks the new version up with
`Map.refresh()`, so requests never wait for it and a query sees another process's frames within about
one interval. Commits of this process change the manifest too; their refresh finds nothing to do.
"""

from __future__ import annotations

import logging
import os
import threading
from collections.abc import Callable
from pathlib import Path

from index import Map, StoreError
from index.manifest import MANIFEST_NAME

log = logging.getLogger(__name__)


class MapRefresher:
    """The refresh thread; `start()` it, `stop()` it (idempotent)."""

    def __init__(self, store_root: Path, open_maps: Callable[[], dict[str, Map]], interval_s: float) -> None:
        self._root = Path(store_root)
        self._open_maps = open_maps
        self._interval = interval_s
        self._seen: dict[str, int] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="placerec-map-refresh", daemon=True)

    def start(self) -> None:
        """Start checking (no-op for a non-positive interval)."""
        if self._interval > 0:
            self._thread.start()

    def stop(self) -> None:
        """Stop checking and wait for the thread."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=10)

    def check_once(self) -> list[str]:
        """Refresh every open map whose manifest changed since the last check; returns their names."""
        refreshed = []
        for name, m in self._open_maps().items():
            try:
                stamp = os.stat(self._root / name / MANIFEST_NAME).st_mtime_ns
            except OSError:
                continue  # being deleted: the next request reports it
            if self._seen.get(name) == stamp:
                continue
            try:
                before = m.version
                m.refresh()
                self._seen[name] = stamp
                if m.version != before:
                    refreshed.append(name)
            except StoreError as exc:  # deleted or closed meanwhile; requests will say so
                log.info("map %r not refreshed: %s", name, exc)
        return refreshed

    def _run(self) -> None:
        while not self._stop.wait(self._interval):
            try:
                self.check_once()
            except Exception:  # keep refreshing the other maps on the next round
                log.exception("map refresh failed")
