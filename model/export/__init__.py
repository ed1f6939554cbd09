"""ONNX export of a CSCPRModel: `main(ExportConfig(...)) -> out_dir` writes encoder.onnx, reranker.onnx
and a JSON sidecar per graph (config, names and shapes, opset, fingerprint). See onnx_export.py.

Imports torch and onnx: the serving side reads the files with service.runtime, never this package.
"""
