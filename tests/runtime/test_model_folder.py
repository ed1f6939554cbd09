"""ModelRuntime.from_dir refuses unusable model folders with a typed error, never a crash in ONNX Runtime."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import pytest

from service.runtime import (
    ModelChecksumError,
    ModelFilesMissingError,
    ModelFormatError,
    ModelLoadError,
    ModelMismatchError,
    ModelRuntime,
    RuntimeConfig,
)


def _edit_sidecar(folder: Path, graph: str, **changes: object) -> None:
    path = folder / f"{graph}.onnx.json"
    data = json.loads(path.read_text())
    data.update(changes)
    path.write_text(json.dumps(data))


def test_missing(tmp_path: Path, model_copy: Path) -> None:
    with pytest.raises(ModelFilesMissingError, match="does not exist"):
        ModelRuntime.from_dir(tmp_path / "nowhere")
    (model_copy / "reranker.onnx").unlink()
    with pytest.raises(ModelFilesMissingError, match="reranker.onnx is missing"):
        ModelRuntime.from_dir(model_copy)


def test_missing_sidecar(model_copy: Path) -> None:
    (model_copy / "encoder.onnx.json").unlink()
    with pytest.raises(ModelFilesMissingError, match="sidecar encoder.onnx.json is missing"):
        ModelRuntime.from_dir(model_copy)


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("{not json", "not readable JSON"),
        ('{"format": "other"}', "not a placerec-onnx sidecar"),
        ("[1, 2]", "sidecar"),
    ],
)
def test_bad_sidecar(model_copy: Path, text: str, match: str) -> None:
    (model_copy / "reranker.onnx.json").write_text(text)
    with pytest.raises(ModelFormatError, match=match):
        ModelRuntime.from_dir(model_copy)


def test_newer_format_version(model_copy: Path) -> None:
    _edit_sidecar(model_copy, "encoder", format_version=99)
    with pytest.raises(ModelFormatError, match="format version 99"):
        ModelRuntime.from_dir(model_copy)


def test_corrupt_graph_fails_the_checksum(model_copy: Path) -> None:
    path = model_copy / "encoder.onnx"
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF  # one weight byte: ONNX Runtime would load it and compute garbage
    path.write_bytes(bytes(data))
    with pytest.raises(ModelChecksumError, match="sha256 .* does not match"):
        ModelRuntime.from_dir(model_copy)


def test_unloadable_graph(model_copy: Path) -> None:
    path = model_copy / "reranker.onnx"
    data = path.read_bytes()[:500]  # truncated, and the sidecar updated to match: ONNX Runtime must refuse
    path.write_bytes(data)
    _edit_sidecar(model_copy, "reranker", file_sha256=hashlib.sha256(data).hexdigest())
    with pytest.raises(ModelFormatError, match="ONNX Runtime cannot load"):
        ModelRuntime.from_dir(model_copy)


def test_swapped_graphs(model_copy: Path) -> None:
    enc, rr = model_copy / "encoder.onnx", model_copy / "reranker.onnx"
    enc_bytes, rr_bytes = enc.read_bytes(), rr.read_bytes()
    enc.write_bytes(rr_bytes)
    rr.write_bytes(enc_bytes)
    with pytest.raises(ModelChecksumError):
        ModelRuntime.from_dir(model_copy)
    # Without the checksum the graphs' inputs give the swap away.
    with pytest.raises(ModelFormatError, match="not those its sidecar lists"):
        ModelRuntime.from_dir(model_copy, RuntimeConfig(verify_sha256=False))


def test_sidecars_of_two_models(model_copy: Path) -> None:
    _edit_sidecar(model_copy, "reranker", fingerprint="0" * 64)
    with pytest.raises(ModelMismatchError, match="different models"):
        ModelRuntime.from_dir(model_copy)


def test_unavailable_provider(model_dir: Path) -> None:
    with pytest.raises(ModelLoadError, match="not available"):
        ModelRuntime.from_dir(model_dir, RuntimeConfig(providers=("NoSuchExecutionProvider",)))


def test_load_errors_are_value_errors() -> None:
    assert issubclass(ModelLoadError, ValueError)


@pytest.mark.parametrize(
    ("ranking", "match"),
    [({"mode": "nearest"}, "ranking mode"), ({"mode": "fused", "global_weight": 2}, "global_weight")],
)
def test_bad_ranking_in_the_reranker_sidecar(model_copy: Path, ranking: dict, match: str) -> None:
    path = model_copy / "reranker.onnx.json"
    data = json.loads(path.read_text())
    data["ranking"] = ranking
    path.write_text(json.dumps(data))
    with pytest.raises(ModelFormatError, match=f"sidecar ranking: .*{match}"):
        ModelRuntime.from_dir(model_copy)


def test_a_sidecar_without_ranking_ranks_by_the_reranker(model_copy: Path) -> None:
    path = model_copy / "reranker.onnx.json"
    data = json.loads(path.read_text())
    data.pop("ranking", None)
    path.write_text(json.dumps(data))
    assert ModelRuntime.from_dir(model_copy).ranking.mode == "local"
