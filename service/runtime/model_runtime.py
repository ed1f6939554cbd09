"""ModelRuntime: a model folder's two ONNX graphs behind embed / rerank, with checked input (no torch)."""

from __future__ import annotations

import copy
import dataclasses
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from model.config_json import ConfigFormatError, config_from_dict
from model.geometry.errors import GeometryError
from model.geometry.network_feed import collate_arrays
from model.geometry.preprocess import NetworkInput, PreprocessConfig
from model.geometry.pyramid import Pyramid, TableWidths
from model.localization import LocalizationConfig, LocalizationFormatError, read_localization
from model.ranking import RankingConfig
from service.runtime.config import RuntimeConfig
from service.runtime.errors import (
    InferenceError,
    InputShapeError,
    InputTypeError,
    ModelFormatError,
)
from service.runtime.input_checks import as_centres, check_feed
from service.runtime.model_files import ModelFiles, read_model_files
from service.runtime.sessions import TensorSpec, open_session

DEFAULT_CONFIG = RuntimeConfig()
ENCODER_OUTPUTS = ("descriptor", "centres", "centre_xyz")
RERANKER_INPUTS = ("query_centres", "candidate_centres")


def _spec(specs: Sequence[TensorSpec], name: str, graph: Path) -> TensorSpec:
    for spec in specs:
        if spec.name == name:
            return spec
    raise ModelFormatError(f"{graph}: the graph has no {name!r} tensor")


def _static(spec: TensorSpec, axis: int, graph: Path) -> int:
    size = spec.shape[axis]
    if isinstance(size, str):
        raise ModelFormatError(f"{graph}: {spec.name} axis {axis} must have a fixed size, it is {size!r}")
    return size


class Embedding(NamedTuple):
    """One frame's embedding (numpy, float32, C-contiguous, owned by the caller).

    descriptor [D] (256): the L2-normalised global descriptor, for the nearest-neighbour search.
    centres [M x C] (100 x centre_dim): the reranker's centre features, stored in the map.
    centre_xyz [M x 3]: camera-frame position (metres) of each centre, for pose estimation.
    """

    descriptor: np.ndarray
    centres: np.ndarray
    centre_xyz: np.ndarray


class ModelRuntime:
    """The served model: the encoder graph (frame -> Embedding) and the reranker graph (centres -> scores).

    Thread-safe: ONNX Runtime sessions may be run from several threads at once. Build with from_dir().
    """

    def __init__(self, files: ModelFiles, cfg: RuntimeConfig = DEFAULT_CONFIG) -> None:
        self.cfg = cfg
        self.root = files.root
        self._files = files
        self._encoder, self._encoder_inputs, encoder_outputs = open_session(files.encoder, cfg)
        self._reranker, reranker_inputs, reranker_outputs = open_session(files.reranker, cfg)
        enc_path, rr_path = files.encoder.path, files.reranker.path
        names = tuple(s.name for s in encoder_outputs)
        if names != ENCODER_OUTPUTS:
            raise ModelFormatError(f"{enc_path}: outputs {names}, expected {ENCODER_OUTPUTS}")
        if tuple(s.name for s in reranker_inputs) != RERANKER_INPUTS or len(reranker_outputs) != 1:
            raise ModelFormatError(f"{rr_path}: expected inputs {RERANKER_INPUTS} and one output (scores)")
        descriptor, centres = encoder_outputs[0], encoder_outputs[1]
        self._descriptor_dim = _static(descriptor, 1, enc_path)
        self._num_centres, self._centre_dim = _static(centres, 1, enc_path), _static(centres, 2, enc_path)
        query = _spec(reranker_inputs, "query_centres", rr_path)
        if (_static(query, 0, rr_path), _static(query, 1, rr_path)) != (self._num_centres, self._centre_dim):
            raise ModelFormatError(
                f"{rr_path}: query_centres {query.shape} do not match the encoder's centres {centres.shape[1:]}"
            )
        self._preprocess = self._read_preprocess_config()
        self._widths = self._read_table_widths()
        self._ranking = self._read_ranking()
        try:
            self._localization = read_localization(files.encoder.path.parent)
        except LocalizationFormatError as err:
            raise ModelFormatError(str(err)) from err

    @classmethod
    def from_dir(cls, path: Path, cfg: RuntimeConfig = DEFAULT_CONFIG) -> ModelRuntime:
        """Load a model folder (see the package docstring); ModelLoadError subclasses when it cannot be."""
        return cls(read_model_files(Path(path), verify_sha256=cfg.verify_sha256), cfg)

    def _read_preprocess_config(self) -> PreprocessConfig:
        config = self.sidecar["config"]
        try:
            return config_from_dict(PreprocessConfig, config.get("preprocess", {}), "config.preprocess")
        except (ConfigFormatError, GeometryError) as err:
            raise ModelFormatError(f"{self._files.encoder.path}: sidecar preprocess config: {err}") from err

    def _read_table_widths(self) -> TableWidths:
        # The graph declares how many columns of each kNN table it reads (model.export.graphs); a table it
        # does not take is built at its full K, and so is every table of an export from before narrowing.
        knn = self._preprocess.pyramid.knn
        specs = {spec.name: spec for spec in self._encoder_inputs}

        def width(name: str, s: int) -> int:
            spec = specs.get(f"{name}_{s}")
            return knn[s] if spec is None else _static(spec, 2, self._files.encoder.path)

        widths = TableWidths(
            edges=tuple(width("edges", s) for s in range(len(knn))),
            self_edges=tuple(width("self_edges", s) for s in range(len(knn))),
        )
        try:
            widths.check(self._preprocess.pyramid)
        except GeometryError as err:
            raise ModelFormatError(f"{self._files.encoder.path}: kNN table inputs: {err}") from err
        return widths

    def _read_ranking(self) -> RankingConfig:
        # A sidecar written before the ranking entry existed ranks by the reranker score (the old behaviour).
        try:
            return config_from_dict(RankingConfig, self._files.reranker.sidecar.get("ranking", {}), "ranking")
        except (ConfigFormatError, ValueError) as err:
            raise ModelFormatError(f"{self._files.reranker.path}: sidecar ranking: {err}") from err

    @property
    def ranking(self) -> RankingConfig:
        """How reranked candidates are ordered: the reranker score alone, or fused with the global cosine."""
        return self._ranking

    def with_ranking(self, ranking: RankingConfig) -> ModelRuntime:
        """This runtime (the same sessions) ordering the candidates by `ranking` instead: evaluation
        compares orders of one model without loading it twice."""
        other = copy.copy(self)
        other._ranking = ranking
        return other

    @property
    def ranking_provenance(self) -> dict[str, Any] | None:
        """What the ranking was chosen on (scenes, figures, date, command), when the folder says."""
        prov = self._files.reranker.sidecar.get("ranking_provenance")
        return copy.deepcopy(prov) if isinstance(prov, dict) else None

    @property
    def localization(self) -> LocalizationConfig:
        """The model folder's localization operating point (localization.json; defaults without one)."""
        return self._localization

    @property
    def fingerprint(self) -> str:
        """sha256 of the model's config and weights: the identity a map records (model.fingerprint)."""
        return self._files.fingerprint

    @property
    def sidecar(self) -> dict[str, Any]:
        """A copy of the encoder's sidecar: config, fingerprint, trained, source, producer, tensor specs."""
        return copy.deepcopy(self._files.encoder.sidecar)

    @property
    def model_name(self) -> str:
        """The model's variant name (e.g. "cpu")."""
        return str(self._files.encoder.sidecar.get("model_name", ""))

    @property
    def trained(self) -> bool:
        """False for a randomly initialised export (tests, benchmarks): its scores mean nothing."""
        return bool(self._files.encoder.sidecar.get("trained", True))

    @property
    def preprocess_config(self) -> PreprocessConfig:
        """How frames are turned into this model's input (rebuilt from the sidecar)."""
        return self._preprocess

    @property
    def table_widths(self) -> TableWidths:
        """How many nearest neighbours of each kNN table the encoder graph reads (preprocess with these)."""
        return self._widths

    @property
    def descriptor_dim(self) -> int:
        """Length D of the global descriptor (256)."""
        return self._descriptor_dim

    @property
    def num_centres(self) -> int:
        """Centres M per frame (100)."""
        return self._num_centres

    @property
    def centre_dim(self) -> int:
        """Width C of a centre feature (heads * head_dim of the reranker)."""
        return self._centre_dim

    def _as_network_input(self, frame: object, position: int) -> NetworkInput:
        if isinstance(frame, NetworkInput):
            # A frame preprocessed with full tables (training code, another model's widths) is fed the
            # prefixes the graph reads: the rows ascend by distance.
            narrowed = frame.pyramid.narrowed(self._widths) if isinstance(frame.pyramid, Pyramid) else None
            if narrowed is None or narrowed is frame.pyramid:
                return frame
            return dataclasses.replace(frame, pyramid=narrowed)
        where = "" if position < 0 else f" (item {position})"
        raise InputTypeError(
            f"expected a NetworkInput (model.geometry.preprocess with this model's preprocess_config and "
            f"table_widths){where}, got {type(frame).__name__}"
        )

    def embed(self, frame: NetworkInput) -> Embedding:
        """One frame -> Embedding(descriptor [D], centres [M x C], centre_xyz [M x 3]), float32.

        frame: a NetworkInput made with preprocess_config, its kNN tables as wide as table_widths (what
            the recognizer builds: ``preprocess_frame(frame, preprocess_config, widths=table_widths)``)
            or wider (training code's full tables: the graph is fed their prefixes).
        Raises RuntimeInputError subclasses for input the model cannot take.
        """
        return self._run_encoder([self._as_network_input(frame, -1)])[0]

    def embed_batch(self, frames: Sequence[NetworkInput]) -> list[Embedding]:
        """embed() of each frame, in order, running the encoder on up to cfg.max_batch frames at a time."""
        inputs = [self._as_network_input(f, i) for i, f in enumerate(frames)]
        out: list[Embedding] = []
        for start in range(0, len(inputs), self.cfg.max_batch):
            out.extend(self._run_encoder(inputs[start : start + self.cfg.max_batch]))
        return out

    def _run_encoder(self, inputs: list[NetworkInput]) -> list[Embedding]:
        try:
            feed = collate_arrays(inputs)
        except ValueError as err:
            raise InputShapeError(f"frames cannot be batched: {err}") from err
        except (AttributeError, TypeError) as err:
            raise InputTypeError(f"malformed NetworkInput: {err}") from err
        checked = check_feed(feed, self._encoder_inputs)
        try:
            descriptor, centres, centre_xyz = self._encoder.run(list(ENCODER_OUTPUTS), checked)
        except Exception as err:  # onnxruntime's own exception types; input was checked, so this is a defect
            raise InferenceError(f"{self._files.encoder.path}: ONNX Runtime failed: {err}") from err
        b = len(inputs)
        want = (
            (b, self._descriptor_dim),
            (b, self._num_centres, self._centre_dim),
            (b, self._num_centres, 3),
        )
        if (descriptor.shape, centres.shape, centre_xyz.shape) != want:
            raise InferenceError(
                f"{self._files.encoder.path}: outputs {descriptor.shape}, {centres.shape}, {centre_xyz.shape} "
                f"are not the {want} its sidecar lists"
            )
        return [
            Embedding(
                np.ascontiguousarray(descriptor[i]),
                np.ascontiguousarray(centres[i]),
                np.ascontiguousarray(centre_xyz[i]),
            )
            for i in range(len(inputs))
        ]

    def rerank(self, query_centres: np.ndarray, candidate_centres: np.ndarray) -> np.ndarray:
        """Local scores of N candidates for one query: [M x C], [N x M x C] -> scores [N] float32 in (0, 1).

        Higher = more likely the same place. N = 0 gives an empty array. Floating arrays of any precision
        are accepted (converted to float32); RuntimeInputError subclasses for wrong shapes, dtypes, NaN.
        """
        m, c = self._num_centres, self._centre_dim
        query = as_centres(query_centres, "query_centres", (m, c))
        candidates = as_centres(candidate_centres, "candidate_centres", (None, m, c))
        if candidates.shape[0] == 0:
            return np.zeros(0, dtype=np.float32)
        try:
            (scores,) = self._reranker.run(None, {"query_centres": query, "candidate_centres": candidates})
        except Exception as err:  # onnxruntime's own exception types; input was checked, so this is a defect
            raise InferenceError(f"{self._files.reranker.path}: ONNX Runtime failed: {err}") from err
        if scores.shape != (candidates.shape[0],):
            raise InferenceError(
                f"{self._files.reranker.path}: scores {scores.shape} for {candidates.shape[0]} candidates"
            )
        return np.ascontiguousarray(scores, dtype=np.float32)
