"""Prometheus metrics shared by both transports: one registry per `ServiceMetrics` (not the global one,
so tests and several apps in one process never collide).

    requests_total{transport, operation, code}     requests answered, by outcome code
    request_seconds{transport, operation}          end-to-end latency as the transport saw it
    stage_seconds{operation, stage}                recognizer stages: decode, preprocess, embed, search,
                                                   rerank, fetch, pose, overlap, store, ... (operation:
                                                   ingest | localize)
    frames_ingested_total{outcome}                 stored | rejected
    localize_status_total{status}                  LOCALIZED | NOT_LOCALIZED
    open_maps, open_map_frames                     how many maps are open, frames in them (aggregates)
    map_frames{map}                                frames per open map, only for maps the scraper's key
                                                   may read (every map when authentication is off)
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Iterator

from prometheus_client import (
    CONTENT_TYPE_LATEST,
    CollectorRegistry,
    Counter,
    Gauge,
    Histogram,
    generate_latest,
)

# Latency buckets, seconds: dense between 1 ms and 200 ms where localize lives, then coarse to 30 s.
_BUCKETS = (0.001, 0.0025, 0.005, 0.01, 0.02, 0.03, 0.05, 0.075, 0.1, 0.15, 0.2, 0.3, 0.5, 1, 2, 5, 10, 30)


class ServiceMetrics:
    """The service's metric families, in their own registry."""

    def __init__(self) -> None:
        self.registry = CollectorRegistry(auto_describe=True)
        self.requests = Counter(
            "placerec_requests_total",
            "Requests answered, by transport, operation and outcome code.",
            ("transport", "operation", "code"),
            registry=self.registry,
        )
        self.request_seconds = Histogram(
            "placerec_request_seconds",
            "Request latency seen by the transport, seconds.",
            ("transport", "operation"),
            buckets=_BUCKETS,
            registry=self.registry,
        )
        self.stage_seconds = Histogram(
            "placerec_stage_seconds",
            "Recognizer stage latency, seconds.",
            ("operation", "stage"),
            buckets=_BUCKETS,
            registry=self.registry,
        )
        self.frames_ingested = Counter(
            "placerec_frames_ingested_total",
            "Frames received for ingestion, by outcome (stored | rejected).",
            ("outcome",),
            registry=self.registry,
        )
        self.localize_status = Counter(
            "placerec_localize_status_total",
            "Localize answers by status.",
            ("status",),
            registry=self.registry,
        )
        # Per-map series name maps, so they are rendered apart and only where the key may read them.
        self._per_map = CollectorRegistry(auto_describe=True)
        self.map_frames = Gauge(
            "placerec_map_frames", "Frames in each open map.", ("map",), registry=self._per_map
        )
        self._sizes: dict[str, int] = {}
        self._sizes_lock = threading.Lock()
        self._open_maps = Gauge("placerec_open_maps", "Maps open in the server.", registry=self.registry)
        self._open_frames = Gauge(
            "placerec_open_map_frames", "Frames in all open maps.", registry=self.registry
        )

    def observe_stages(self, operation: str, timing_ms: dict[str, float]) -> None:
        """Record a timing breakdown (milliseconds per stage; `total` is skipped, the transport has it)."""
        for stage, ms in timing_ms.items():
            if stage != "total":
                self.stage_seconds.labels(operation, stage).observe(ms / 1000.0)

    def observe_request(self, transport: str, operation: str, code: str, seconds: float) -> None:
        """Count one answered request and its latency."""
        self.requests.labels(transport, operation, code).inc()
        self.request_seconds.labels(transport, operation).observe(seconds)

    def set_map_size(self, map_id: str, frames: int | None) -> None:
        """Set a map's frame count (None removes the series, for a deleted map)."""
        with self._sizes_lock:
            if frames is None:
                self._sizes.pop(map_id, None)
                try:
                    self.map_frames.remove(map_id)
                except KeyError:
                    pass
            else:
                self._sizes[map_id] = frames
                self.map_frames.labels(map_id).set(frames)
            self._open_maps.set(len(self._sizes))
            self._open_frames.set(sum(self._sizes.values()))

    def render(self, may_read: Callable[[str], bool] | None = None) -> tuple[bytes, str]:
        """The Prometheus text exposition and its content type; per-map series only for the maps
        `may_read` accepts (None: all)."""
        per_map = CollectorRegistry(auto_describe=False)
        per_map.register(_MapFilter(self._per_map, may_read or (lambda _: True)))
        return generate_latest(self.registry) + generate_latest(per_map), CONTENT_TYPE_LATEST


class _MapFilter:
    """A collector of `registry`'s metrics keeping the samples whose `map` label passes `keep`."""

    def __init__(self, registry: CollectorRegistry, keep: Callable[[str], bool]) -> None:
        self._registry = registry
        self._keep = keep

    def collect(self) -> Iterator:
        for metric in self._registry.collect():
            metric.samples = [s for s in metric.samples if self._keep(s.labels.get("map", ""))]
            yield metric
