"""The serving runtime: a model folder's ONNX graphs run with ONNX Runtime and numpy only (never torch).

    runtime = ModelRuntime.from_dir(Path("models/cpu"), RuntimeConfig(intra_op_threads=2))
    net = preprocess_frame(frame, runtime.preprocess_config, widths=runtime.table_widths)  # as served
    emb = runtime.embed(net)                         # NetworkInput -> Embedding
    scores = runtime.rerank(emb.centres, stored)     # [M x C], [N x M x C] -> [N]

Model folder layout (written by ``placerec export`` / model.export.export_model_dir):

    DIR/encoder.onnx          one frame's network input -> descriptor [B x 256], centres [B x 100 x C],
                              centre_xyz [B x 100 x 3]; inputs points [B x 3000 x 9] float32 and the
                              sampling pyramid idx_s / edges_s / self_edges_s int64 (model.geometry
                              network_feed names); B dynamic
    DIR/encoder.onnx.json     its sidecar (below)
    DIR/reranker.onnx         query_centres [100 x C], candidate_centres [N x 100 x C] -> scores [N]; N dynamic
    DIR/reranker.onnx.json    its sidecar
    DIR/checkpoint.pt         optional: the torch checkpoint the graphs were exported from (not read here)

A sidecar is JSON: format "placerec-onnx", format_version 1, graph ("encoder" | "reranker"), file,
file_sha256 (of the .onnx bytes, checked on loading), fingerprint (sha256 of the model's config and
weights, equal in both sidecars: the identity a map records), model_name, config (the full ModelConfig;
its "preprocess" part rebuilds the PreprocessConfig frames go through), trained (false for a random
initialisation), opset, inputs / outputs (name, dtype, shape; a str dimension is dynamic), source,
producer, verification.

Every bad input raises a RuntimeInputError subclass (service.runtime.errors) before ONNX Runtime runs, and
every unusable folder a ModelLoadError subclass; both are ValueErrors.
"""

from __future__ import annotations

from service.runtime.config import RuntimeConfig
from service.runtime.errors import (
    InferenceError,
    InputDtypeError,
    InputIndexError,
    InputShapeError,
    InputTypeError,
    ModelChecksumError,
    ModelFilesMissingError,
    ModelFormatError,
    ModelLoadError,
    ModelMismatchError,
    NonFiniteInputError,
    RuntimeInputError,
)
from service.runtime.model_runtime import Embedding, ModelRuntime

__all__ = [
    "Embedding",
    "InferenceError",
    "InputDtypeError",
    "InputIndexError",
    "InputShapeError",
    "InputTypeError",
    "ModelChecksumError",
    "ModelFilesMissingError",
    "ModelFormatError",
    "ModelLoadError",
    "ModelMismatchError",
    "ModelRuntime",
    "NonFiniteInputError",
    "RuntimeConfig",
    "RuntimeInputError",
]
