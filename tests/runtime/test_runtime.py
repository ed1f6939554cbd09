"""ModelRuntime: embed / embed_batch / rerank on an exported model folder, through ONNX Runtime only."""

from __future__ import annotations

import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from model.geometry.preprocess import preprocess_frame
from model.variants import get_variant
from service.runtime import Embedding, ModelRuntime, RuntimeConfig
from service.runtime.sessions import session_options

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def runtime(model_dir: Path) -> ModelRuntime:
    return ModelRuntime.from_dir(model_dir)


def served(runtime: ModelRuntime, frame):
    """`frame` preprocessed as the recognizer serves it: the runtime's config, its narrow tables."""
    return preprocess_frame(frame, runtime.preprocess_config, widths=runtime.table_widths)


def test_properties_come_from_the_sidecar(runtime: ModelRuntime) -> None:
    cfg = get_variant("test")
    assert runtime.preprocess_config == cfg.preprocess
    assert (runtime.descriptor_dim, runtime.num_centres, runtime.centre_dim) == (
        256,
        100,
        cfg.reranker.centre_dim,
    )
    assert runtime.model_name == "test" and runtime.trained is False
    # The graph takes the kNN tables as wide as the encoder reads them, and the runtime builds those.
    widths = cfg.encoder.table_widths(cfg.preprocess.pyramid)
    assert runtime.table_widths == widths and widths.edges[0] < cfg.preprocess.pyramid.knn[0]
    shapes = {spec["name"]: spec["shape"] for spec in runtime.sidecar["inputs"]}
    assert shapes["edges_0"][2] == widths.edges[0] and shapes["self_edges_1"][2] == widths.self_edges[1]
    sidecar = runtime.sidecar
    assert sidecar["fingerprint"] == runtime.fingerprint and len(runtime.fingerprint) == 64
    sidecar["fingerprint"] = "changed"  # a copy: the runtime's own stays
    assert runtime.sidecar["fingerprint"] == runtime.fingerprint


def test_embed_a_frame_its_network_input_and_a_batch_alike(runtime: ModelRuntime, frames) -> None:
    emb = runtime.embed(served(runtime, frames[0]))
    assert isinstance(emb, Embedding)
    assert emb.descriptor.shape == (256,) and emb.centres.shape == (100, runtime.centre_dim)
    assert emb.centre_xyz.shape == (100, 3)
    assert all(a.dtype == np.float32 and a.flags.c_contiguous for a in emb)
    assert abs(float(np.linalg.norm(emb.descriptor)) - 1.0) < 1e-5
    # Full-width tables (what training builds) give the same embedding as the runtime's narrow ones.
    net_input = preprocess_frame(frames[0], runtime.preprocess_config)
    assert net_input.edges[0].shape[1] > runtime.table_widths.edges[0]
    np.testing.assert_array_equal(runtime.embed(net_input).centres, emb.centres)
    np.testing.assert_array_equal(runtime.embed(net_input).descriptor, emb.descriptor)
    # centre_xyz are points of the frame's own input cloud.
    xyz = net_input.points[:, :3]
    assert np.isin(emb.centre_xyz.view("V12"), xyz.view("V12")).all()
    batch = runtime.embed_batch([served(runtime, frames[0]), net_input, served(runtime, frames[1])])
    assert len(batch) == 3 and runtime.embed_batch([]) == []
    for a, b in zip(batch[0], emb, strict=True):
        np.testing.assert_allclose(a, b, atol=1e-5)
    assert not np.allclose(batch[2].centres, emb.centres, atol=1e-3)


def test_embed_batch_chunks_by_max_batch(model_dir: Path, runtime: ModelRuntime, frames) -> None:
    small = ModelRuntime.from_dir(model_dir, RuntimeConfig(max_batch=1))
    inputs = [served(runtime, f) for f in frames]
    got = small.embed_batch(inputs)
    want = runtime.embed_batch(inputs)
    for g, w in zip(got, want, strict=True):
        np.testing.assert_allclose(g.descriptor, w.descriptor, atol=1e-5)


def test_rerank(runtime: ModelRuntime, frames) -> None:
    a, b = (e.centres for e in runtime.embed_batch([served(runtime, f) for f in frames]))
    rng = np.random.default_rng(0)
    candidates = np.stack([b, a + rng.normal(0, 0.3, a.shape).astype(np.float32), b[::-1].copy()])
    scores = runtime.rerank(a, candidates)
    assert scores.shape == (3,) and scores.dtype == np.float32
    assert ((scores > 0) & (scores < 1)).all() and np.ptp(scores) > 0
    # Each candidate is scored on its own, whatever else is in the batch.
    for k in range(3):
        np.testing.assert_allclose(runtime.rerank(a, candidates[k : k + 1]), scores[k : k + 1], atol=1e-6)
    np.testing.assert_allclose(
        runtime.rerank(a.astype(np.float64), candidates.astype(np.float16)),
        runtime.rerank(a, candidates.astype(np.float16).astype(np.float32)),
        atol=1e-6,
    )
    empty = runtime.rerank(a, np.zeros((0, 100, runtime.centre_dim), np.float32))
    assert empty.shape == (0,) and empty.dtype == np.float32


def test_session_options_follow_the_config() -> None:
    options = session_options(RuntimeConfig(intra_op_threads=2, inter_op_threads=1))
    assert (options.intra_op_num_threads, options.inter_op_num_threads) == (2, 1)
    assert options.get_session_config_entry("session.intra_op.allow_spinning") == "0"
    assert (
        session_options(RuntimeConfig(allow_spinning=True)).get_session_config_entry(
            "session.intra_op.allow_spinning"
        )
        == "1"
    )
    for bad in ({"intra_op_threads": 0}, {"inter_op_threads": -1}, {"providers": ()}, {"max_batch": 0}):
        with pytest.raises(ValueError):
            RuntimeConfig(**bad)  # type: ignore[arg-type]


def test_results_do_not_depend_on_threads(model_dir: Path, runtime: ModelRuntime, frames) -> None:
    two = ModelRuntime.from_dir(model_dir, RuntimeConfig(intra_op_threads=2))
    net = served(runtime, frames[0])
    np.testing.assert_allclose(two.embed(net).centres, runtime.embed(net).centres, atol=1e-5)


@pytest.mark.slow
def test_serving_never_imports_torch(model_dir: Path) -> None:
    code = (
        "import sys\n"
        "from pathlib import Path\n"
        "from service.runtime import ModelRuntime\n"
        "from service.cli.demo_frame import demo_frame\n"
        "from model.geometry.preprocess import preprocess_frame\n"
        f"rt = ModelRuntime.from_dir(Path({str(model_dir)!r}))\n"
        "e = rt.embed(preprocess_frame(demo_frame(320, 240), rt.preprocess_config, widths=rt.table_widths))\n"
        "s = rt.rerank(e.centres, e.centres[None])\n"
        "print(s.shape, 'torch' in sys.modules)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True)
    assert out.stdout.split()[-1] == "False", out.stdout + out.stderr


def test_format_names_match_the_exporter() -> None:
    from model.export import sidecar
    from service.runtime import model_files

    for name in (
        "FORMAT",
        "FORMAT_VERSION",
        "ENCODER_FILE",
        "RERANKER_FILE",
        "SIDECAR_SUFFIX",
        "CHECKPOINT_FILE",
    ):
        assert getattr(model_files, name) == getattr(sidecar, name), name


@pytest.mark.data
def test_real_frame(runtime: ModelRuntime, shared_data: Path) -> None:
    from model.data.sources import open_source

    path = shared_data / "tum" / "rgbd_dataset_freiburg1_xyz_first10"
    if not path.is_dir():
        pytest.skip(f"{path} not found")
    source = open_source("tum", path)
    a, b = runtime.embed_batch([served(runtime, source[0]), served(runtime, source[9])])
    assert np.isfinite(a.centres).all() and float(a.descriptor @ b.descriptor) > 0.5
    assert np.isfinite(runtime.rerank(a.centres, b.centres[None])).all()


def test_frame_types_are_checked(runtime: ModelRuntime, frames) -> None:
    from service.runtime import InputTypeError

    with pytest.raises(InputTypeError, match="expected a NetworkInput"):
        runtime.embed("frame.png")  # type: ignore[arg-type]
    # A raw frame is preprocessed by the caller (one preprocessing path: the recognizer's).
    with pytest.raises(InputTypeError, match="got RGBDFrame"):
        runtime.embed(frames[0])  # type: ignore[arg-type]
    with pytest.raises(InputTypeError, match="item 1"):
        runtime.embed_batch([served(runtime, frames[0]), np.zeros((480, 640))])  # type: ignore[list-item]


def test_bad_network_inputs(runtime: ModelRuntime, frames) -> None:
    from model.geometry.preprocess import PreprocessConfig
    from model.geometry.pyramid import PyramidConfig
    from service.runtime import InputIndexError, InputShapeError, NonFiniteInputError

    good = preprocess_frame(frames[1], runtime.preprocess_config)
    points = good.points.copy()
    points[7, 2] = np.nan
    with pytest.raises(NonFiniteInputError, match="NaN or inf"):
        runtime.embed(replace(good, points=points))
    edges = list(good.pyramid.edges)
    edges[1] = edges[1].copy()
    edges[1][3, 0] = 10_000
    with pytest.raises(InputIndexError, match="edges_1 holds indices"):
        runtime.embed(replace(good, pyramid=replace(good.pyramid, edges=tuple(edges))))
    with pytest.raises(InputShapeError, match="points must be"):
        runtime.embed(replace(good, points=good.points[:, :6].copy()))
    other = PreprocessConfig(num_points=2000, pyramid=PyramidConfig(sizes=(700, 300, 100, 40, 20)))
    with pytest.raises(InputShapeError):
        runtime.embed(preprocess_frame(frames[1], other))
    with pytest.raises(InputShapeError, match="cannot be batched"):
        runtime.embed_batch([good, preprocess_frame(frames[1], other)])


@pytest.mark.parametrize(
    ("query", "candidates", "error", "match"),
    [
        ((99, 16), (2, 100, 16), "InputShapeError", r"query_centres must be \[100 x 16\]"),
        ((100, 8), (2, 100, 16), "InputShapeError", "query_centres"),
        ((100, 16), (100, 16), "InputShapeError", r"candidate_centres must be \[N x 100 x 16\]"),
        ((100, 16), (2, 100, 15), "InputShapeError", "candidate_centres"),
        ((100, 16), (2, 99, 16), "InputShapeError", "candidate_centres"),
        ("int", (2, 100, 16), "InputDtypeError", "floating-point"),
        ((100, 16), "nan", "NonFiniteInputError", "NaN or inf"),
        ((100, 16), "overflow", "NonFiniteInputError", "NaN or inf"),
        ("list", (2, 100, 16), "InputTypeError", "numpy array"),
    ],
)
def test_bad_centres(runtime: ModelRuntime, query, candidates, error: str, match: str) -> None:
    import service.runtime as rt

    assert runtime.centre_dim == 16
    rng = np.random.default_rng(0)

    def make(spec):
        if spec == "int":
            return np.ones((100, 16), np.int64)
        if spec == "list":
            return [[0.0] * 16] * 100
        if spec == "nan":
            c = rng.normal(size=(2, 100, 16)).astype(np.float32)
            c[1, 5, 3] = np.nan
            return c
        if spec == "overflow":
            return np.full((2, 100, 16), 1e300)
        return rng.normal(size=spec).astype(np.float32)

    with pytest.raises(getattr(rt, error), match=match) as info:
        runtime.rerank(make(query), make(candidates))
    assert isinstance(info.value, rt.RuntimeInputError)


def test_the_shipped_model_reads_narrow_tables_and_embeds_as_with_full_ones(frames) -> None:
    # The shipped encoder graph takes the kNN prefixes its reducers read (8 of the 98 level-0
    # neighbours for cpu_fast), exported from a checkpoint of full tables: same embedding either way.
    from service.settings import shipped_model_dir

    path = shipped_model_dir()
    if not (path / "encoder.onnx").is_file():
        pytest.skip(f"no shipped model at {path}")
    shipped = ModelRuntime.from_dir(path)
    cfg = get_variant(shipped.model_name)
    assert shipped.table_widths == cfg.encoder.table_widths(cfg.preprocess.pyramid)
    width, level0 = cfg.encoder.reducer_neighbours[0], cfg.preprocess.pyramid.sizes[0]
    assert width is not None and shipped.table_widths.edges[0] == width < cfg.preprocess.pyramid.knn[0]
    full = preprocess_frame(frames[0], shipped.preprocess_config)
    narrow = served(shipped, frames[0])
    assert narrow.edges[0].shape == (level0, width) and full.edges[0].shape == (
        level0,
        cfg.preprocess.pyramid.knn[0],
    )
    a, b = shipped.embed(narrow), shipped.embed(full)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)
