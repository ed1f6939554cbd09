"""`placerec export` as a user runs it (subprocess): a random-init variant and a checkpoint."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from model.ranking import RankingConfig
from service.runtime import ModelRuntime

ROOT = Path(__file__).resolve().parents[2]


def placerec(*args: str) -> subprocess.CompletedProcess[str]:
    cmd = [sys.executable, "-c", "from service.cli.app import main; main()", *args]
    return subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=300)


@pytest.mark.slow
def test_export_random_init_variant(tmp_path: Path) -> None:
    out = tmp_path / "model"
    done = placerec("export", "--variant", "test", "--random-init", "--seed", "0", "--out", str(out))
    assert done.returncode == 0, done.stderr
    summary = json.loads(done.stdout)
    assert summary["trained"] is False and summary["model_name"] == "test"
    assert summary["files"] == ["encoder.onnx", "encoder.onnx.json", "reranker.onnx", "reranker.onnx.json"]
    sidecar = json.loads((out / "reranker.onnx.json").read_text())
    assert sidecar["trained"] is False and sidecar["source"] == {
        "checkpoint": None,
        "variant": "test",
        "seed": 0,
    }
    assert sidecar["verification"]["max_abs_diff"] < 1e-4
    assert sidecar["config"]["name"] == "test"
    runtime = ModelRuntime.from_dir(out)
    assert runtime.fingerprint == summary["fingerprint"]
    q = np.random.default_rng(0).normal(size=(100, runtime.centre_dim)).astype(np.float32)
    for n in (1, 4):  # the candidate axis is dynamic
        assert runtime.rerank(q, np.stack([q] * n)).shape == (n,)
    # Same seed, same model: a second run finds the graphs done and leaves them alone.
    mtime = (out / "encoder.onnx").stat().st_mtime_ns
    again = placerec("export", "--variant", "test", "--random-init", "--seed", "0", "--out", str(out))
    assert again.returncode == 0 and json.loads(again.stdout)["fingerprint"] == summary["fingerprint"]
    assert (out / "encoder.onnx").stat().st_mtime_ns == mtime


@pytest.mark.slow
def test_export_checkpoint(tmp_path: Path) -> None:
    import torch

    from model.checkpoint import save_checkpoint
    from model.cscpr import CSCPRModel
    from model.variants import get_variant

    torch.manual_seed(3)
    ckpt = save_checkpoint(tmp_path / "best.pt", CSCPRModel(get_variant("test")), {"step": 7})
    out = tmp_path / "model"
    done = placerec("export", "--checkpoint", str(ckpt), "--out", str(out), "--no-verify")
    assert done.returncode == 0, done.stderr
    summary = json.loads(done.stdout)
    assert summary["trained"] is True and "checkpoint.pt" in summary["files"]
    assert (out / "checkpoint.pt").read_bytes() == ckpt.read_bytes()
    from model.checkpoint import read_checkpoint

    assert ModelRuntime.from_dir(out).fingerprint == read_checkpoint(ckpt).fingerprint


@pytest.mark.slow
def test_export_checkpoint_on_another_variants_input(tmp_path: Path) -> None:
    """--checkpoint with --variant: the same weights on the variant's input, a new model (and checkpoint);
    weights that do not fit the variant's networks are refused."""
    import torch

    from model.checkpoint import read_checkpoint, save_checkpoint
    from model.cscpr import CSCPRModel
    from model.variants import get_variant

    torch.manual_seed(5)
    cpu = save_checkpoint(tmp_path / "cpu.pt", CSCPRModel(get_variant("cpu")))
    out = tmp_path / "fast"
    done = placerec(
        "export", "--checkpoint", str(cpu), "--variant", "cpu_fast", "--out", str(out), "--no-verify"
    )
    assert done.returncode == 0, done.stderr
    summary = json.loads(done.stdout)
    assert summary["trained"] is True and summary["model_name"] == "cpu_fast"
    derived, original = read_checkpoint(out / "checkpoint.pt"), read_checkpoint(cpu)
    assert derived.config == get_variant("cpu_fast") and derived.fingerprint != original.fingerprint
    assert derived.metadata["weights_of"] == original.fingerprint
    assert all(torch.equal(derived.state_dict[k], v) for k, v in original.state_dict.items())
    runtime = ModelRuntime.from_dir(out)
    assert runtime.fingerprint == derived.fingerprint
    assert runtime.preprocess_config.num_points == get_variant("cpu_fast").preprocess.num_points

    tiny = save_checkpoint(tmp_path / "test.pt", CSCPRModel(get_variant("test")))
    refused = placerec(
        "export", "--checkpoint", str(tiny), "--variant", "cpu_fast", "--out", str(tmp_path / "x")
    )
    assert refused.returncode == 2 and "do not fit variant 'cpu_fast'" in refused.stderr
    assert not (tmp_path / "x" / "encoder.onnx").exists()


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--variant", "test"], "--random-init"),
        # These two get past argument parsing and import torch in the subprocess (several seconds).
        pytest.param(["--variant", "nope", "--random-init"], "unknown variant", marks=pytest.mark.slow),
        ([], "--checkpoint, --variant, or both"),
        pytest.param(["--checkpoint", "missing.pt"], "not found", marks=pytest.mark.slow),
    ],
)
def test_bad_arguments(tmp_path: Path, args: list[str], message: str) -> None:
    done = placerec("export", *args, "--out", str(tmp_path / "m"))
    assert done.returncode != 0
    assert message in done.stderr + done.stdout
    assert not (tmp_path / "m" / "encoder.onnx").exists()


@pytest.mark.slow
def test_export_ranking_goes_into_the_reranker_sidecar_only(tmp_path: Path) -> None:
    out = tmp_path / "model"
    base = ("export", "--variant", "test", "--random-init", "--out", str(out))
    first = placerec(*base)
    assert first.returncode == 0, first.stderr
    assert json.loads(first.stdout)["ranking"] == {
        "mode": "local",
        "global_weight": 0.5,
        "verified_first": "never",
        "pose_order": "verified",
    }
    assert ModelRuntime.from_dir(out).ranking.mode == "local"
    encoder_mtime = (out / "encoder.onnx").stat().st_mtime_ns
    fused = placerec(*base, "--ranking", "fused", "--global-weight", "0.4")
    assert fused.returncode == 0, fused.stderr
    summary = json.loads(fused.stdout)
    # Same model (fingerprint), same encoder graph; only the reranker's sidecar says how to rank.
    assert summary["fingerprint"] == json.loads(first.stdout)["fingerprint"]
    assert (out / "encoder.onnx").stat().st_mtime_ns == encoder_mtime
    assert json.loads((out / "reranker.onnx.json").read_text())["ranking"] == {
        "mode": "fused",
        "global_weight": 0.4,
        "verified_first": "never",
        "pose_order": "verified",
    }
    runtime = ModelRuntime.from_dir(out)
    assert (runtime.ranking.mode, runtime.ranking.global_weight) == ("fused", 0.4)
    bad = placerec(*base, "--ranking", "fused", "--global-weight", "1.0")
    assert bad.returncode == 2 and "global_weight" in bad.stderr
    assert ModelRuntime.from_dir(out).ranking.global_weight == 0.4  # a refused export changes nothing
    verified = placerec(*base, "--ranking", "global", "--verified-first", "pose")
    assert verified.returncode == 0, verified.stderr
    assert ModelRuntime.from_dir(out).ranking == RankingConfig(mode="global", verified_first="pose")
    bad = placerec(*base, "--ranking", "global", "--verified-first", "always")
    assert bad.returncode == 2 and "verified_first" in bad.stderr
    by_overlap = placerec(*base, "--ranking", "global", "--verified-first", "pose", "--pose-order", "overlap")
    assert by_overlap.returncode == 0, by_overlap.stderr
    assert ModelRuntime.from_dir(out).ranking == RankingConfig(
        mode="global", verified_first="pose", pose_order="overlap"
    )
    # An overlap order needs a pose stage that reorders (verified_first); refused, nothing changes.
    bad = placerec(*base, "--ranking", "global", "--pose-order", "overlap")
    assert bad.returncode == 2 and "pose_order" in bad.stderr
    assert ModelRuntime.from_dir(out).ranking.pose_order == "overlap"
