"""Fixtures of the service tests: a test-variant model folder, an in-process REST app, frame bodies.

Puts this folder on sys.path for the helper modules (`wire_frames`, `server_process`).
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent
if str(HERE) not in sys.path:
    sys.path.insert(0, str(HERE))

from server_process import placerec_cli, quiet_env  # noqa: E402


def _export_key() -> str:
    """What the exported test model depends on: the model and export code, torch and onnx versions."""
    from importlib.metadata import version

    root = HERE.parents[1]
    digest = hashlib.sha256()
    for name in ("torch", "onnx", "onnxruntime"):
        digest.update(f"{name}={version(name)};".encode())
    for path in sorted([*(root / "model").rglob("*.py"), *(root / "service" / "cli").glob("export*.py")]):
        digest.update(str(path.relative_to(root)).encode() + b"\0" + path.read_bytes())
    return digest.hexdigest()[:24]


@pytest.fixture(scope="session")
def model_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """An exported `test` variant (random weights, seed 0), made with `placerec export`.

    Kept under .pytest_cache keyed by the code it depends on, so reruns of the suite (and the second
    xdist worker) skip the ~15 s export; a clean clone (CI) always exports afresh.
    """
    cached = HERE.parents[1] / ".pytest_cache" / "placerec-test-model" / _export_key()
    if (cached / "encoder.onnx.json").is_file() and (cached / "reranker.onnx.json").is_file():
        return cached
    out = tmp_path_factory.mktemp("service-model") / "model"
    subprocess.run(
        [*placerec_cli(), "export", "--variant", "test", "--random-init", "--seed", "0", "--out", str(out)],
        check=True,
        capture_output=True,
        env=quiet_env(),
        timeout=300,
    )
    cached.parent.mkdir(parents=True, exist_ok=True)
    staged = cached.parent / f".{cached.name}.{os.getpid()}"
    shutil.copytree(out, staged)
    try:
        staged.rename(cached)  # atomic; another worker that got there first keeps its identical copy
    except OSError:
        shutil.rmtree(staged, ignore_errors=True)
    return out


@pytest.fixture(scope="session")
def shipped_model_dir() -> Path | None:
    """The shipped, trained cpu model when it is present (its scores mean something), else None."""
    from service.settings import shipped_model_dir as shipped

    path = shipped()
    return path if (path / "encoder.onnx").is_file() and (path / "reranker.onnx").is_file() else None


@pytest.fixture(scope="session")
def trained_model(shipped_model_dir: Path | None) -> Path:
    """The shipped model's folder, or skip: tests whose outcome depends on trained weights."""
    if shipped_model_dir is None:
        pytest.skip("the shipped model (model/weights/cpu_fast encoder.onnx + reranker.onnx) is not present")
    return shipped_model_dir


@pytest.fixture(scope="session")
def teddy(shared_data: Path):
    """TUM fr3/teddy (a place no model was trained on), from the shared data."""
    from model.data.sources import open_source

    return open_source("tum", shared_data / "tum/rgbd_dataset_freiburg3_teddy_first200")


@pytest.fixture()
def make_app(model_dir: Path, tmp_path: Path):
    """A factory of in-process REST apps over a fresh store: ``with make_app(**settings) as client``."""
    from fastapi.testclient import TestClient

    from service.rest import create_app
    from service.settings import Settings

    clients: list[TestClient] = []

    def factory(**overrides: object) -> TestClient:
        values = {"store": tmp_path / f"store{len(clients)}", "model_dir": model_dir, **overrides}
        client = TestClient(create_app(None, Settings(**values)), raise_server_exceptions=False)
        client.__enter__()
        clients.append(client)
        return client

    yield factory
    for client in clients:
        client.__exit__(None, None, None)


@pytest.fixture(scope="module")
def shared_client(model_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Iterator:
    """One in-process REST client per test module, for tests that only read or that reject input."""
    from fastapi.testclient import TestClient

    from service.rest import create_app
    from service.settings import Settings

    settings = Settings(store=tmp_path_factory.mktemp("shared-store"), model_dir=model_dir)
    with TestClient(create_app(None, settings), raise_server_exceptions=False) as client:
        yield client


@pytest.fixture()
def client(make_app) -> Iterator:
    """An in-process REST client over a fresh store, default settings, no API keys."""
    yield make_app()


@pytest.fixture(autouse=True, scope="session")
def _single_threaded_numerics() -> None:
    # The machine is shared: keep ONNX Runtime, BLAS and OpenMP to one thread in tests.
    for name in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        os.environ.setdefault(name, "1")
