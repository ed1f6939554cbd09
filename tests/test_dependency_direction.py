"""The package dependency rules of the architecture page, checked statically (imports) and at run time."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

# package (folder) -> top-level modules it must never import
FORBIDDEN = {
    "index": {"torch", "model", "service"},
    "model/geometry": {"torch"},
    "model/data/sources": {"torch"},
    "service": {"torch"},
    "proto": {"torch", "model", "service", "index"},
}
# service may use the numpy-only parts of model, nothing else
SERVICE_ALLOWED_MODEL = ("model.geometry", "model.data.sources", "model.data.errors", "model.config_json")


def _imports(path: Path) -> list[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    names: list[str] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.extend(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.append(node.module)
    return names


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_static_imports_follow_the_dependency_direction(package: str) -> None:
    offenders = []
    for path in sorted((ROOT / package).rglob("*.py")):
        for name in _imports(path):
            top = name.split(".")[0]
            if top in FORBIDDEN[package]:
                if package == "service" and top == "model" and name.startswith(SERVICE_ALLOWED_MODEL):
                    continue
                offenders.append(f"{path.relative_to(ROOT)} imports {name}")
    assert not offenders, "\n".join(offenders)


def test_serving_path_and_geometry_never_load_torch_at_run_time() -> None:
    modules = [
        "service",
        "service.cli.app",
        "service.runtime",
        "index",
        "model.geometry",
        "model.data.sources",
    ]
    modules += [
        f"model.geometry.{p.stem}"
        for p in sorted((ROOT / "model/geometry").glob("*.py"))
        if p.stem != "__init__"
    ]
    code = "import importlib, sys\n" + "".join(f"importlib.import_module({m!r})\n" for m in modules)
    code += "print('torch' in sys.modules)\n"
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False", out.stdout + out.stderr
