"""The JSON sidecar beside each exported graph (`encoder.onnx.json`, `reranker.onnx.json`).

    {
      "format": "placerec-onnx", "format_version": 1,
      "graph": "encoder" | "reranker", "file": "encoder.onnx", "file_sha256": "<sha256 of the .onnx bytes>",
      "fingerprint": "<model.fingerprint: config + weights, the same in both sidecars of a model>",
      "model_name": "cpu", "config": {<the full ModelConfig>},
      "opset": 17,
      "inputs":  [{"name": "points", "dtype": "float32", "shape": ["batch", 3000, 9]}, ...],
      "outputs": [{"name": "descriptor", "dtype": "float32", "shape": ["batch", 256]}, ...],
      "source": {"checkpoint": null | "<path>", "variant": null | "<name>", "seed": 0},
      "trained": true | false (false: a random initialisation, for tests and benchmarks),
      "producer": {"placerec": "0.1.0", "torch": "...", "onnx": "..."},
      "verification": null | {"frames" | "candidates": n, "max_abs_diff": 1e-6, "tolerance": 1e-4},
      "ranking": {"mode": "local" | "fused" | "global", "global_weight": 0.5,
                  "verified_first": "never" | "pose" | "localized",
                  "pose_order": "verified" | "overlap"}   (reranker only; model.ranking)
    }

The serving runtime reads this format without importing model.export (service.runtime.model_files
keeps its own copy of the names; a test holds the two equal). file_sha256 lets a reader detect a
corrupt or swapped graph; the fingerprint says which model it is.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from pathlib import Path
from typing import Any

FORMAT = "placerec-onnx"
FORMAT_VERSION = 1
ENCODER_FILE = "encoder.onnx"
RERANKER_FILE = "reranker.onnx"
CHECKPOINT_FILE = "checkpoint.pt"
SIDECAR_SUFFIX = ".json"


def sidecar_path(graph_path: Path) -> Path:
    """encoder.onnx -> encoder.onnx.json."""
    return graph_path.with_name(graph_path.name + SIDECAR_SUFFIX)


def file_sha256(path: Path, chunk: int = 1 << 20) -> str:
    """sha256 hex digest of a file's bytes."""
    digest = hashlib.sha256()
    with path.open("rb") as fh:
        while block := fh.read(chunk):
            digest.update(block)
    return digest.hexdigest()


def write_json_atomic(path: Path, data: dict[str, Any]) -> None:
    """Write data as indented JSON through a temp file and a rename (never a half-written sidecar)."""
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            json.dump(data, fh, indent=2, sort_keys=False)
            fh.write("\n")
        os.chmod(tmp, 0o644)  # mkstemp makes 0600; a serving container may run as another user
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def read_sidecar(graph_path: Path) -> dict[str, Any] | None:
    """The sidecar of graph_path if it exists and is this format's JSON, else None."""
    path = sidecar_path(graph_path)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if (
        not isinstance(data, dict)
        or data.get("format") != FORMAT
        or data.get("format_version") != FORMAT_VERSION
    ):
        return None
    return data


def is_finished(
    graph_path: Path, fingerprint: str, trained: bool, ranking: dict[str, Any] | None = None
) -> bool:
    """True when graph_path and its sidecar exist, the sidecar names `fingerprint` and `trained` (and,
    when given, this `ranking`), and the bytes match."""
    data = read_sidecar(graph_path)
    if data is None or data.get("fingerprint") != fingerprint or data.get("trained") is not trained:
        return False
    if ranking is not None and data.get("ranking") != ranking:
        return False
    if not graph_path.is_file():
        return False
    return data.get("file_sha256") == file_sha256(graph_path)
