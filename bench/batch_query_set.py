"""The query set of the batch benchmarks: in-map frames first, then out-of-map ones, as REST frame files.

A batch job re-localizing recordings against a map meets frames of the mapped place and frames of
other places; so a set of N queries is, in this order:

  in-map      TUM fr1/rpy (720 frames, stride 1: the map "desk" is every 20th of them, so these are the
              map's own frames and the ones between), then TUM fr1/xyz_first10 (10: the same room and
              world frame, another recording)
  out-of-map  TUM fr3/teddy_first200 (190), TUM fr3/cabinet_keyframes (58), then ICL-NUIM living room 1
              (211, synthetic): other places, which the map does not hold

The set is written once as a folder of REST frame JSON-lines files (``00-fr1_rpy.jsonl``, ...; a folder
is read by name, so the order is the files' and their lines'), the input form both engines of
`placerec batch` read the same way (service/cli/batch_inputs.py), whereas a dataset folder would be one
sequence only. Each frame is encoded as `placerec batch --source` encodes it (batch_inputs.query_frame:
JPEG quality 95 colour, 16-bit PNG depth) and keeps its ground-truth pose as the known pose (not sent).
"""

from __future__ import annotations

import functools
import json
from dataclasses import dataclass
from pathlib import Path

DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data"

# (name, reader, folder under ../shared/data)
IN_MAP = (
    ("fr1_rpy", "tum", "tum/rgbd_dataset_freiburg1_rpy"),
    ("fr1_xyz", "tum", "tum/rgbd_dataset_freiburg1_xyz_first10"),
)
OUT_OF_MAP = (
    ("fr3_teddy", "tum", "tum/rgbd_dataset_freiburg3_teddy_first200"),
    ("fr3_cabinet", "tum", "tum/rgbd_dataset_freiburg3_cabinet_keyframes"),
    ("icl_livingroom1", "redwood", "icl_nuim/livingroom1_clean_micro"),
)


@dataclass(frozen=True)
class QuerySet:
    """The written folder, how many of its queries are in-map (the first `in_map`) and out-of-map (the
    rest), and the frames taken from each sequence, in order."""

    folder: Path
    in_map: int
    out_of_map: int
    parts: tuple[tuple[str, int], ...]


@functools.cache
def _open(reader: str, folder: str):  # -> a model.data.sources reader; opening one takes seconds
    from model.data.sources import open_source

    return open_source(reader, DATA / folder)


def _take(sources: tuple[tuple[str, str, str], ...], count: int) -> list[tuple[str, str, str, int]]:
    taken = []
    for name, reader, folder in sources:
        if count <= 0:
            break
        n = min(count, len(_open(reader, folder)))
        taken.append((name, reader, folder, n))
        count -= n
    if count > 0:
        raise ValueError(f"{count} more queries asked than these sequences hold")
    return taken


def write_query_set(folder: Path, count: int, out_of_map: int | None = None) -> QuerySet:
    """Write `count` queries into `folder`: the in-map frames first, then `out_of_map` others (default:
    as many as `count` needs beyond the 730 in-map frames)."""
    from service.cli.batch_inputs import query_frame
    from service.cli.targets import frame_json

    in_map_total = sum(len(_open(r, f)) for _, r, f in IN_MAP)
    if out_of_map is None:
        out_of_map = max(0, count - in_map_total)
    if not 0 <= out_of_map <= count:
        raise ValueError(f"out-of-map queries must be 0..{count}, not {out_of_map}")
    plan = _take(IN_MAP, count - out_of_map) + _take(OUT_OF_MAP, out_of_map)
    folder.mkdir(parents=True, exist_ok=True)
    for k, (name, reader, folder_name, n) in enumerate(plan):
        source = _open(reader, folder_name)
        with (folder / f"{k:02d}-{name}.jsonl").open("w", encoding="utf-8") as sink:
            for i in range(n):
                query = query_frame(source[i])
                body = frame_json(query.frame, with_pose=False)
                body["frame_id"] = f"{name}/{query.frame.frame_id}"  # unique across sequences
                if query.known_pose is not None:
                    body["pose"] = list(query.known_pose)
                sink.write(json.dumps(body) + "\n")
    return QuerySet(folder, count - out_of_map, out_of_map, tuple((name, n) for name, _, _, n in plan))
