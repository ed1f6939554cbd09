"""Dataset readers: one per layout, each a lazy ``FrameSource`` of ``RGBDFrame`` (numpy + PIL only).

    from model.data.sources import open_source
    source = open_source("tum", Path("rgbd_dataset_freiburg1_rpy"), load_color=False)
    len(source), source.frame_ids[:3], source[0].pose

``SOURCES`` maps a name to a ``SourceSpec`` (how to open a path, and the frozen options dataclass whose
fields ``open_source`` accepts as keyword arguments). Add a layout with ``register_source``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from model.data.errors import DatasetFormatError, UnknownSourceError
from model.data.sources.arkit import ARKitOptions, ARKitScenesSource
from model.data.sources.redwood import RedwoodOptions, RedwoodSource
from model.data.sources.scannet import ScanNetExportSource, ScanNetOptions, ScanNetSensSource, open_scannet
from model.data.sources.sevenscenes import SevenScenesOptions, SevenScenesSource
from model.data.sources.source import FrameSource
from model.data.sources.tum import TUMOptions, TUMSource


@dataclass(frozen=True)
class SourceSpec:
    """A registered layout: ``opener(path, options)`` returns the FrameSource; ``options`` is its dataclass."""

    opener: Callable[[Path, Any], FrameSource]
    options: type
    description: str


SOURCES: dict[str, SourceSpec] = {
    "tum": SourceSpec(TUMSource, TUMOptions, "TUM RGB-D: rgb.txt, depth.txt, groundtruth.txt"),
    "7scenes": SourceSpec(
        SevenScenesSource, SevenScenesOptions, "7-Scenes / 3DMatch: seq-XX/frame-NNNNNN.{color,depth,pose}"
    ),
    "redwood": SourceSpec(
        RedwoodSource, RedwoodOptions, "Redwood / ICL-NUIM: image/, depth/, trajectory.log"
    ),
    "scannet": SourceSpec(
        open_scannet, ScanNetOptions, "ScanNet v2: <scene>.sens or color/ depth/ pose/ intrinsic/"
    ),
    "arkit": SourceSpec(
        ARKitScenesSource, ARKitOptions, "ARKitScenes 3DOD: lowres_wide, lowres_depth, .traj"
    ),
}


def register_source(name: str, spec: SourceSpec, *, replace: bool = False) -> None:
    """Add a layout to SOURCES (e.g. a synthetic generator); an existing name needs replace=True."""
    if name in SOURCES and not replace:
        raise ValueError(f"source {name!r} is already registered")
    SOURCES[name] = spec


def open_source(name: str, path: Path | str, **options: Any) -> FrameSource:
    """Open ``path`` with the reader registered as ``name``; keyword arguments fill its options dataclass.

    Unknown names raise UnknownSourceError (a KeyError) listing the choices; unknown option names raise
    TypeError listing the accepted ones; a folder that does not follow the layout raises DatasetFormatError.
    """
    spec = SOURCES.get(name)
    if spec is None:
        choices = ", ".join(sorted(SOURCES))
        raise UnknownSourceError(f"unknown source {name!r}; choose one of: {choices}")
    fields = {field.name for field in dataclasses.fields(spec.options)}
    unknown = sorted(set(options) - fields)
    if unknown:
        raise TypeError(f"source {name!r} has no option(s) {unknown}; accepted: {sorted(fields)}")
    return spec.opener(Path(path), spec.options(**options))


__all__ = [
    "SOURCES",
    "ARKitOptions",
    "ARKitScenesSource",
    "DatasetFormatError",
    "FrameSource",
    "RedwoodOptions",
    "RedwoodSource",
    "ScanNetExportSource",
    "ScanNetOptions",
    "ScanNetSensSource",
    "SevenScenesOptions",
    "SevenScenesSource",
    "SourceSpec",
    "TUMOptions",
    "TUMSource",
    "UnknownSourceError",
    "open_scannet",
    "open_source",
    "register_source",
]
