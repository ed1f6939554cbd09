"""Reading and checking a model folder (layout in the package docstring), without torch or model.export.

The names and the sidecar format are those model.export.sidecar writes; tests/runtime holds the two
copies equal.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from service.runtime.errors import (
    ModelChecksumError,
    ModelFilesMissingError,
    ModelFormatError,
    ModelMismatchError,
)

FORMAT = "placerec-onnx"
FORMAT_VERSION = 1
ENCODER_FILE = "encoder.onnx"
RERANKER_FILE = "reranker.onnx"
SIDECAR_SUFFIX = ".json"
CHECKPOINT_FILE = "checkpoint.pt"

_REQUIRED_KEYS = ("graph", "file_sha256", "fingerprint", "config", "inputs", "outputs")


@dataclass(frozen=True)
class GraphFile:
    """One graph of a model folder: its bytes (already checked against the sidecar) and its sidecar."""

    path: Path
    data: bytes
    sidecar: dict[str, Any]


@dataclass(frozen=True)
class ModelFiles:
    """Both graphs of a model folder, consistent with each other."""

    root: Path
    encoder: GraphFile
    reranker: GraphFile

    @property
    def fingerprint(self) -> str:
        """The model's fingerprint (config + weights), equal in both sidecars."""
        return str(self.encoder.sidecar["fingerprint"])


def sha256_hex(data: bytes) -> str:
    """sha256 hex digest of bytes."""
    return hashlib.sha256(data).hexdigest()


def read_sidecar(graph_path: Path) -> dict[str, Any]:
    """The sidecar beside graph_path, checked to be this format; ModelLoadError subclasses otherwise."""
    path = graph_path.with_name(graph_path.name + SIDECAR_SUFFIX)
    if not path.is_file():
        raise ModelFilesMissingError(f"model folder {graph_path.parent}: sidecar {path.name} is missing")
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError) as err:
        raise ModelFormatError(f"{path}: not readable JSON ({err})") from err
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise ModelFormatError(f"{path}: not a {FORMAT} sidecar")
    if data.get("format_version") != FORMAT_VERSION:
        raise ModelFormatError(
            f"{path}: sidecar format version {data.get('format_version')!r} is not supported "
            f"(this runtime reads version {FORMAT_VERSION})"
        )
    missing = [key for key in _REQUIRED_KEYS if key not in data]
    if missing:
        raise ModelFormatError(f"{path}: sidecar lacks {', '.join(missing)}")
    if not isinstance(data["config"], dict) or not isinstance(data["inputs"], list):
        raise ModelFormatError(f"{path}: sidecar config must be an object and inputs a list")
    return data


def read_graph(path: Path, graph: str, verify_sha256: bool) -> GraphFile:
    """A graph's bytes and sidecar; the sidecar must describe `graph` and, if verify_sha256, these bytes."""
    if not path.is_file():
        raise ModelFilesMissingError(f"model folder {path.parent}: {path.name} is missing")
    sidecar = read_sidecar(path)
    if sidecar["graph"] != graph:
        raise ModelFormatError(f"{path}: its sidecar describes a {sidecar['graph']!r} graph, not {graph!r}")
    try:
        data = path.read_bytes()
    except OSError as err:
        raise ModelFilesMissingError(f"{path}: cannot be read ({err})") from err
    if verify_sha256:
        digest = sha256_hex(data)
        if digest != sidecar["file_sha256"]:
            raise ModelChecksumError(
                f"{path}: sha256 {digest[:16]}... does not match its sidecar's file_sha256 "
                f"{str(sidecar['file_sha256'])[:16]}...; the file is corrupt or belongs to another export"
            )
    return GraphFile(path=path, data=data, sidecar=sidecar)


def read_model_files(root: Path, verify_sha256: bool = True) -> ModelFiles:
    """Read and check a model folder: both graphs, their sidecars, and that they describe one model."""
    root = Path(root)
    if not root.is_dir():
        raise ModelFilesMissingError(f"model folder {root} does not exist or is not a folder")
    encoder = read_graph(root / ENCODER_FILE, "encoder", verify_sha256)
    reranker = read_graph(root / RERANKER_FILE, "reranker", verify_sha256)
    for key in ("fingerprint", "config"):
        if encoder.sidecar[key] != reranker.sidecar[key]:
            raise ModelMismatchError(
                f"model folder {root}: {ENCODER_FILE} and {RERANKER_FILE} come from different models "
                f"(their sidecars' {key} differ)"
            )
    return ModelFiles(root=root, encoder=encoder, reranker=reranker)
