"""placerec.index: the map store (frame records) and the FAISS index derived from it.

    store = MapStore(Path("maps"))
    store.create_map("office", MapConfig(model_fingerprint=fp))
    with store.open_map("office") as m:
        v = m.add_frames(records)                 # durable once it returns
        hits = m.search(descriptor, top_n=20)     # [(frame_id, score)], inner products, best first
        centres = m.fetch_centres([h.frame_id for h in hits])

See `index.store` for the on-disk layout and `index.map` for the write protocol.
"""

from index.config import IndexConfig, MapConfig, OpenOptions
from index.errors import (
    CorruptExportError,
    CorruptMapError,
    FrameNotFound,
    InvalidMapName,
    InvalidRecord,
    MapBusy,
    MapClosed,
    MapExists,
    MapNotFound,
    ModelMismatch,
    StoreError,
    VersionNotFound,
)
from index.map import Map, VerifyReport, VersionInfo
from index.records import FrameRecord, Intrinsics
from index.store import MapInfo, MapStore
from index.view import Centres, MapView, OpenReport, SearchHit

__all__ = [
    "Centres",
    "CorruptExportError",
    "CorruptMapError",
    "FrameNotFound",
    "FrameRecord",
    "IndexConfig",
    "Intrinsics",
    "InvalidMapName",
    "InvalidRecord",
    "Map",
    "MapBusy",
    "MapClosed",
    "MapConfig",
    "MapExists",
    "MapInfo",
    "MapNotFound",
    "MapStore",
    "MapView",
    "ModelMismatch",
    "OpenOptions",
    "OpenReport",
    "SearchHit",
    "StoreError",
    "VerifyReport",
    "VersionInfo",
    "VersionNotFound",
]
