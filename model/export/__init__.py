"""ONNX export of a CSCPRModel to a model folder: encoder.onnx, reranker.onnx and a JSON sidecar per graph
(config, names and shapes, opset, fingerprint, trained). See onnx_export.py.

    main(ExportConfig(...)) -> out_dir          the pipeline step (a checkpoint or a random-init variant)
    export_model_dir(model, out_dir) -> out_dir an in-memory model

Imports torch and onnx: the serving side reads the files with service.runtime, never this package.
"""

from __future__ import annotations

from model.export.onnx_export import ExportConfig, export_model_dir, main

__all__ = ["ExportConfig", "export_model_dir", "main"]
