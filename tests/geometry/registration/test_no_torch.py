"""The registration package is numpy + scipy only: importing every module of it loads no torch."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[3]


def test_registration_modules_never_load_torch() -> None:
    modules = ["model.geometry.registration"] + [
        f"model.geometry.registration.{p.stem}"
        for p in sorted((ROOT / "model/geometry/registration").glob("*.py"))
        if p.stem != "__init__"
    ]
    assert len(modules) > 10
    code = "import importlib, sys\n" + "".join(f"importlib.import_module({m!r})\n" for m in modules)
    code += "print('torch' in sys.modules)\n"
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False", out.stdout + out.stderr
