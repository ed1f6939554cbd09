"""The recognizer called directly (as both transports call it): stage checks and thread safety."""

from __future__ import annotations

import threading
from pathlib import Path

import numpy as np
import pytest
from wire_frames import synthetic_depth

from service.errors import ServiceError
from service.frames import FrameInput
from service.recognizer import Recognizer
from service.settings import Settings


class Stop(ServiceError):
    """What a transport's deadline check raises."""

    http_status = 504
    grpc_code = "DEADLINE_EXCEEDED"


def _png(depth: np.ndarray) -> bytes:
    import io

    from PIL import Image

    buffer = io.BytesIO()
    Image.fromarray(depth).save(buffer, format="PNG")
    return buffer.getvalue()


def _frame(seed: int, frame_id: str | None = None) -> FrameInput:
    return FrameInput(
        frame_id=frame_id,
        depth=_png(synthetic_depth(seed)),
        depth_scale=1000.0,
        intrinsics=(525.0, 525.0, 79.5, 59.5),
        pose=tuple(np.eye(4).reshape(-1)),
    )


@pytest.fixture(scope="module")
def recognizer(model_dir: Path, tmp_path_factory: pytest.TempPathFactory):
    rec = Recognizer.open(Settings(store=tmp_path_factory.mktemp("rec-store"), model_dir=model_dir))
    rec.create_map("m")
    rec.ingest("m", [_frame(i, f"f{i}") for i in range(3)])
    yield rec
    rec.close()


def test_a_check_stops_the_work_between_stages(recognizer: Recognizer) -> None:
    seen: list[str] = []

    def stop_at(stage: str) -> None:
        seen.append(stage)
        if stage == "rerank":
            raise Stop("deadline passed before rerank")

    with pytest.raises(Stop):
        recognizer.localize("m", _frame(0), check=stop_at)
    assert seen == ["decode", "preprocess", "embed", "search", "rerank"]

    before = recognizer.describe_map("m")

    def stop_before_store(stage: str) -> None:
        if stage == "store":
            raise Stop("deadline passed before the commit")

    with pytest.raises(Stop):
        recognizer.ingest("m", [_frame(9, "late")], check=stop_before_store)
    after = recognizer.describe_map("m")
    assert (after.version, after.frame_count) == (before.version, before.frame_count)


def test_concurrent_ingest_and_localize_in_one_process(recognizer: Recognizer) -> None:
    errors: list[BaseException] = []

    def ingest(worker: int) -> None:
        try:
            for n in range(3):
                result = recognizer.ingest("m", [_frame(50 + 10 * worker + n, f"t{worker}-{n}")])
                assert result.stored == 1
        except BaseException as exc:  # collected for the assertion below
            errors.append(exc)

    def localize() -> None:
        try:
            for n in range(3):
                assert recognizer.localize("m", _frame(n), return_pose=False).matches
        except BaseException as exc:
            errors.append(exc)

    threads = [threading.Thread(target=ingest, args=(w,)) for w in range(2)]
    threads += [threading.Thread(target=localize) for _ in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=300)
    assert not errors, errors
    assert recognizer.describe_map("m").frame_count == 3 + 6


@pytest.mark.slow
def test_a_fused_model_folder_ranks_by_the_fused_score(
    model_dir: Path, tmp_path: Path, tmp_path_factory: pytest.TempPathFactory
) -> None:
    import shutil
    import subprocess

    from server_process import placerec_cli, quiet_env

    fused_dir = Path(shutil.copytree(model_dir, tmp_path / "fused"))
    done = subprocess.run(
        [
            *placerec_cli(),
            "export",
            "--variant",
            "test",
            "--random-init",
            "--seed",
            "0",
            "--out",
            str(fused_dir),
        ]
        + ["--ranking", "fused", "--global-weight", "0.3"],
        capture_output=True,
        text=True,
        env=quiet_env(),
        timeout=300,
    )
    assert done.returncode == 0, done.stderr
    answers = {}
    for name, folder in (("local", model_dir), ("fused", fused_dir)):
        rec = Recognizer.open(Settings(store=tmp_path_factory.mktemp(f"rank-{name}"), model_dir=folder))
        try:
            assert rec.runtime.ranking.mode == name
            rec.create_map("m")
            rec.ingest("m", [_frame(i, f"f{i}") for i in range(4)])
            result = rec.localize("m", _frame(1), top_n=4, top_k=4, return_pose=False)
            answers[name] = {m.frame_id: (m.score, m.global_score) for m in result.matches}
            assert [m.score for m in result.matches] == sorted(
                (m.score for m in result.matches), reverse=True
            )
        finally:
            rec.close()
    assert answers["local"].keys() == answers["fused"].keys()
    for fid, (local, glob) in answers["local"].items():
        fused, glob_f = answers["fused"][fid]
        assert glob_f == pytest.approx(glob, abs=1e-6)
        assert fused == pytest.approx(0.3 * glob + 0.7 * local, abs=1e-5)
