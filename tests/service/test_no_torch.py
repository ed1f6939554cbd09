"""Serving never loads torch: the recognizer, the REST app, the gRPC server and the serve command."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.slow
def test_the_serving_modules_do_not_import_torch() -> None:
    modules = [
        "service.recognizer",
        "service.rest",
        "service.grpc",
        "service.cli.serve_cmd",
        "service.cli.targets",
    ]
    code = "import importlib, sys\n" + "".join(f"importlib.import_module({m!r})\n" for m in modules)
    code += "print(sorted(m for m in ('torch', 'onnx') if m in sys.modules))\n"
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]", out.stdout + out.stderr
