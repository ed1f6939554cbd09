"""The default install and `placerec serve` stay Ray-free: only service/cluster imports ray, the commands
reach service/cluster inside their `--engine ray` branch only, and the plain serving path, run, loads no
ray even where ray is installed. (Not marked `ray`: this runs everywhere, without Ray.)"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
LAZY_CALLERS = {"service/cli/serve_cmd.py", "service/cli/batch_cmd.py"}


def _imports(path: Path) -> list[tuple[str, bool]]:
    """(module, at module level) of every import in `path`."""
    found: list[tuple[str, bool]] = []

    def visit(node: ast.AST, top: bool) -> None:
        for child in ast.iter_child_nodes(node):
            inner = top and not isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef | ast.Lambda)
            if isinstance(child, ast.Import):
                found.extend((alias.name, top) for alias in child.names)
            elif isinstance(child, ast.ImportFrom) and child.module and not child.level:
                found.append((child.module, top))
            visit(child, inner)

    visit(ast.parse(path.read_text(encoding="utf-8")), True)
    return found


def test_only_the_cluster_package_imports_ray_and_the_commands_import_it_lazily() -> None:
    wrong = []
    for path in sorted((ROOT / "service").rglob("*.py")):
        rel = path.relative_to(ROOT).as_posix()
        if rel.startswith("service/cluster/"):
            continue
        for module, top in _imports(path):
            if module == "ray" or module.startswith("ray."):
                wrong.append(f"{rel} imports {module}")
            if module.startswith("service.cluster") and (top or rel not in LAZY_CALLERS):
                wrong.append(f"{rel} imports {module} {'at module level' if top else ''}")
    for root in ("index", "model", "proto"):
        for path in sorted((ROOT / root).rglob("*.py")):
            wrong += [
                f"{path.relative_to(ROOT)} imports {m}" for m, _ in _imports(path) if m.split(".")[0] == "ray"
            ]
    assert wrong == []


@pytest.mark.slow
def test_the_plain_serving_path_loads_no_ray() -> None:
    code = (
        "import sys\n"
        "import service.cli.app, service.cli.serve_cmd, service.cli.batch_cmd, service.recognizer, service.grpc\n"
        "from service.rest import create_app\n"
        "from service.settings import Settings\n"
        "create_app(None, Settings())\n"
        "print(sorted(m for m in sys.modules if m == 'ray' or m.startswith('ray.')))\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True, timeout=120
    )
    assert out.stdout.strip().splitlines()[-1] == "[]", out.stdout + out.stderr
