"""Typed errors of the serving runtime; every one is a ValueError with a message a client can read.

RuntimeInputError            bad input to embed / rerank (the caller's fault: HTTP 400 / INVALID_ARGUMENT)
    InputTypeError           not a NetworkInput or numpy array
    InputShapeError          an array of the wrong rank or size for this model
    InputDtypeError          an array of a dtype that cannot be fed (e.g. float centres as int)
    NonFiniteInputError      NaN or inf in points or centres
    InputIndexError          a pyramid index outside the level it points into
ModelLoadError               a model folder that cannot be served (the operator's fault)
    ModelFilesMissingError   the folder or one of its files does not exist
    ModelFormatError         a sidecar or graph that is not what placerec writes
    ModelChecksumError       a graph whose sha256 differs from its sidecar's file_sha256
    ModelMismatchError       two sidecars that describe different models
InferenceError               ONNX Runtime failed on input that passed every check (a bug; RuntimeError)
"""

from __future__ import annotations


class RuntimeInputError(ValueError):
    """Input that embed / rerank refuse before it reaches ONNX Runtime."""


class InputTypeError(RuntimeInputError):
    """An object of a type the runtime does not take."""


class InputShapeError(RuntimeInputError):
    """An array whose rank or sizes do not match the model."""


class InputDtypeError(RuntimeInputError):
    """An array whose dtype cannot be converted to what the graph takes without changing its meaning."""


class NonFiniteInputError(RuntimeInputError):
    """NaN or inf values."""


class InputIndexError(RuntimeInputError):
    """A sampling-pyramid index that points outside its level."""


class ModelLoadError(ValueError):
    """A model folder that cannot be loaded."""


class ModelFilesMissingError(ModelLoadError):
    """The folder, a graph or a sidecar is missing."""


class ModelFormatError(ModelLoadError):
    """A sidecar that is not placerec-onnx JSON, or a graph ONNX Runtime cannot load or that does not
    have the inputs and outputs its sidecar lists."""


class ModelChecksumError(ModelLoadError):
    """A graph whose bytes do not hash to its sidecar's file_sha256 (corrupt or swapped file)."""


class ModelMismatchError(ModelLoadError):
    """The encoder's and the reranker's sidecars name different models (fingerprint or config)."""


class InferenceError(RuntimeError):
    """ONNX Runtime failed on checked input: a defect of the model folder or the runtime, not the caller."""
