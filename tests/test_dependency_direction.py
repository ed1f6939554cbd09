"""The architecture as an import contract (README "Layout"), checked over every import of every module,
function-local ones included, and at run time for the serving path:

  index               imports neither model nor service (nor torch)
  model               never imports service or index
  model/geometry,
  model/data/sources  no torch
  service             no torch; from model only the numpy parts listed in SERVICE_MODEL, except the
                      commands that train, export and evaluate (TORCH_COMMANDS), which import the rest
                      of model inside the command only, so `placerec serve` never loads it
  proto               generated stubs: nothing of the project

and no import cycle inside index/ or model/ (imports under `if TYPE_CHECKING:` do not run, so they do
not count). The last tests show that the checks fail on a forbidden import and on a cycle.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

# The numpy-only parts of model the service uses (each is also imported without torch at run time below).
SERVICE_MODEL = (
    "model.geometry",
    "model.data.sources",
    "model.data.errors",
    "model.data.build",  # overlap labels for `placerec eval --retrieval` and `placerec dataset`
    "model.data.synthetic",  # numpy renderer: the procedural distractors of `eval --retrieval --protocol database`
    "model.config_json",
    "model.ranking",
    "model.localization",
)
TORCH_COMMANDS = (
    "service/cli/train_cmd.py",
    "service/cli/export_cmd.py",
    "service/cli/eval_cmd.py",
    "service/cli/dataset_cmd.py",
)


@dataclass(frozen=True)
class Contract:
    package: str  # a folder under the root
    forbidden: tuple[str, ...]  # module prefixes no module of the package may import
    allowed_model: tuple[str, ...] | None = None  # if set: the only model modules it may import
    lazy_ok: tuple[str, ...] = ()  # files that may import other model modules inside functions only


CONTRACTS = (
    Contract("index", ("torch", "model", "service")),
    Contract("model", ("service", "index")),
    Contract("model/geometry", ("torch", "service", "index")),
    Contract("model/data/sources", ("torch", "service", "index")),
    Contract("service", ("torch",), SERVICE_MODEL, TORCH_COMMANDS),
    Contract("proto", ("torch", "model", "service", "index")),
)


def _starts(name: str, prefixes: tuple[str, ...]) -> bool:
    return any(name == p or name.startswith(p + ".") for p in prefixes)


def _type_checking(node: ast.AST) -> bool:
    test = getattr(node, "test", None)
    return isinstance(node, ast.If) and (
        (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING")
        or (isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")
    )


def imports(path: Path, module: str) -> list[tuple[str, bool]]:
    """(imported module, at module level) of every import that runs: TYPE_CHECKING blocks are skipped;
    relative imports are resolved against `module` (the dotted name of `path`)."""
    found: list[tuple[str, bool]] = []

    def visit(node: ast.AST, top: bool) -> None:
        for child in ast.iter_child_nodes(node):
            if _type_checking(child):
                continue
            inner = top and not isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef | ast.Lambda)
            if isinstance(child, ast.Import):
                found.extend((alias.name, top) for alias in child.names)
            elif isinstance(child, ast.ImportFrom):
                if child.level:
                    base = module.split(".")
                    base = base if path.name == "__init__.py" else base[:-1]
                    base = base[: len(base) - child.level + 1]
                    name = ".".join(base + ([child.module] if child.module else []))
                else:
                    name = child.module or ""
                found.append((name, top))
                found.extend((f"{name}.{alias.name}", top) for alias in child.names)
            visit(child, inner)

    visit(ast.parse(path.read_text(encoding="utf-8"), filename=str(path)), True)
    return found


def _module(root: Path, path: Path) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def violations(root: Path, contract: Contract) -> list[str]:
    out = []
    for path in sorted((root / contract.package).rglob("*.py")):
        rel = path.relative_to(root).as_posix()
        for name, top in imports(path, _module(root, path)):
            if _starts(name, contract.forbidden):
                out.append(f"{rel} imports {name}")
            elif contract.allowed_model is not None and _starts(name, ("model",)):
                if name == "model" or _starts(name, contract.allowed_model):
                    continue
                if rel in contract.lazy_ok and not top:
                    continue
                where = "at module level" if rel in contract.lazy_ok else "(not a numpy part of model)"
                out.append(f"{rel} imports {name} {where}")
    return sorted(set(out))


def cycles(root: Path, package: str) -> list[list[str]]:
    """Strongly connected groups (> 1 module) of the run-time import graph inside `package`."""
    mods = {_module(root, p): p for p in (root / package).rglob("*.py")}
    graph = {m: sorted({n for n, _ in imports(p, m) if n in mods and n != m}) for m, p in mods.items()}
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    groups: list[list[str]] = []

    def connect(v: str) -> None:  # Tarjan
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph[v]:
            if w not in index:
                connect(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            group = []
            while True:
                w = stack.pop()
                on.discard(w)
                group.append(w)
                if w == v:
                    break
            if len(group) > 1:
                groups.append(sorted(group))

    for v in sorted(graph):
        if v not in index:
            connect(v)
    return groups


@pytest.mark.parametrize("contract", CONTRACTS, ids=lambda c: c.package)
def test_imports_follow_the_contract(contract: Contract) -> None:
    offenders = violations(ROOT, contract)
    assert not offenders, "\n".join(offenders)


@pytest.mark.parametrize("package", ["index", "model"])
def test_no_import_cycles(package: str) -> None:
    assert cycles(ROOT, package) == []


@pytest.mark.slow
def test_serving_path_and_geometry_never_load_torch_at_run_time() -> None:
    modules = [
        "service",
        "service.cli.app",
        "service.runtime",
        "service.rest",
        "service.grpc",
        "service.reloc_eval",
        "service.retrieval_eval",
        "index",
        *SERVICE_MODEL,
        "model.data.build.frameoverlap",
        "model.data.build.voxelsets",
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


def _tree(tmp_path: Path, files: dict[str, str]) -> Path:
    for rel, text in files.items():
        path = tmp_path / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    return tmp_path


def test_the_contract_check_fails_on_a_forbidden_import(tmp_path: Path) -> None:
    root = _tree(
        tmp_path,
        {
            "index/__init__.py": "",
            "index/bad.py": "def f():\n    from model.training import trainer\n",
            "service/__init__.py": "",
            "service/ok.py": "from model.geometry.frame import RGBDFrame\n",
            "service/bad.py": "from model.training.trainer import train\n",
            "service/cli/train_cmd.py": "from model.training import trainer\n\ndef cmd():\n    import model.export\n",
        },
    )
    assert violations(root, CONTRACTS[0]) == [
        "index/bad.py imports model.training",
        "index/bad.py imports model.training.trainer",
    ]
    found = violations(root, CONTRACTS[4])
    assert found == [
        "service/bad.py imports model.training.trainer (not a numpy part of model)",
        "service/bad.py imports model.training.trainer.train (not a numpy part of model)",
        "service/cli/train_cmd.py imports model.training at module level",
        "service/cli/train_cmd.py imports model.training.trainer at module level",
    ]


def test_the_cycle_check_finds_a_cycle_and_ignores_type_checking_imports(tmp_path: Path) -> None:
    root = _tree(
        tmp_path,
        {
            "pkg/__init__.py": "",
            "pkg/a.py": "from pkg.b import g\n",
            "pkg/b.py": "def g():\n    from pkg import a\n",
            "pkg/c.py": "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from pkg.d import D\n",
            "pkg/d.py": "from pkg.c import x\n",
        },
    )
    assert cycles(root, "pkg") == [["pkg.a", "pkg.b"]]
