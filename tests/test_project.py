"""The project's front door: README quickstart, CI script, console script and lint."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / ".ci"))
from quickstart import quickstart_commands  # noqa: E402


def test_readme_quickstart_holds_exactly_two_commands() -> None:
    commands = quickstart_commands(ROOT / "README.md")
    assert len(commands) == 2
    assert "pip install" in commands[0] and "placerec" in commands[0]
    assert "pip install" in commands[1] and "pytest" in commands[1]


def test_ci_runs_the_readme_test_command() -> None:
    out = subprocess.run(
        [sys.executable, str(ROOT / ".ci/quickstart.py"), "test"], capture_output=True, text=True, check=True
    )
    assert out.stdout.strip() == quickstart_commands(ROOT / "README.md")[1]
    assert "quickstart.py test" in (ROOT / ".ci/run").read_text()


def test_console_script_lists_its_subcommands() -> None:
    exe = shutil.which("placerec")
    cmd = [exe] if exe else [sys.executable, "-m", "service.cli.app"]
    out = subprocess.run([*cmd, "--help"], cwd=ROOT, capture_output=True, text=True, check=True)
    for name in ("preprocess", "sources", "version"):
        assert name in out.stdout


@pytest.mark.slow
def test_demo_preprocessing_runs_from_the_cli() -> None:
    out = subprocess.run(
        [sys.executable, "-m", "service.cli.app", "preprocess", "--demo", "--json"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        check=True,
    )
    assert '"points": [3000, 9]' in out.stdout


@pytest.mark.skipif(shutil.which("ruff") is None, reason="ruff is not installed (pip install -e '.[dev]')")
def test_ruff_is_clean() -> None:
    out = subprocess.run(["ruff", "check", "."], cwd=ROOT, capture_output=True, text=True)
    assert out.returncode == 0, out.stdout + out.stderr


def _tracked(*paths: str) -> list[str]:
    if not (ROOT / ".git").exists():
        pytest.skip("not a git checkout")
    out = subprocess.run(["git", "ls-files", *paths], cwd=ROOT, capture_output=True, text=True, check=True)
    return out.stdout.split()


def test_the_package_tracks_no_experiment_files() -> None:
    """Logs, images and scratch scripts belong in experiments/: model/ is installed and copied into the image."""
    tracked = _tracked("model/")
    assert any(p.startswith("model/weights/cpu_fast/") for p in tracked)
    logs = [p for p in tracked if p.endswith((".log", ".jsonl"))]
    images = [p for p in tracked if p.lower().endswith((".png", ".jpg", ".jpeg", ".gif", ".svg", ".webp"))]
    scripts = [p for p in tracked if p.startswith("model/weights/") and p.endswith(".py")]
    assert not logs and not images and not scripts, (logs, images, scripts)


def test_the_readme_is_short() -> None:
    lines = (ROOT / "README.md").read_text(encoding="utf-8").splitlines()
    assert len(lines) <= 120, f"README.md has {len(lines)} lines; move details to docs/"


_LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)\)")


def _anchors(markdown: Path) -> set[str]:
    """GitHub's heading ids: lower case, punctuation dropped, spaces as hyphens."""
    text = re.sub(r"```.*?```", "", markdown.read_text(encoding="utf-8"), flags=re.S)
    headings = re.findall(r"^#{1,6}\s+(.+?)\s*$", text, flags=re.M)
    return {re.sub(r"[^\w\- ]", "", h.lower()).replace(" ", "-") for h in headings}


def _relative_links(markdown: Path) -> list[tuple[str, Path, str]]:
    text = re.sub(r"```.*?```", "", markdown.read_text(encoding="utf-8"), flags=re.S)
    links = []
    for target in _LINK.findall(text):
        if re.match(r"[a-z][a-z0-9+.-]*:", target) or target.startswith("#"):
            continue
        path, _, anchor = target.partition("#")
        links.append((target, (markdown.parent / path).resolve(), anchor))
    return links


def test_every_relative_link_of_the_readme_and_docs_resolves() -> None:
    documents = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
    assert len(documents) > 1
    broken = []
    for doc in documents:
        for target, path, anchor in _relative_links(doc):
            if not path.exists():
                broken.append(f"{doc.relative_to(ROOT)}: {target} (no such file)")
            elif anchor and path.suffix == ".md" and anchor not in _anchors(path):
                broken.append(f"{doc.relative_to(ROOT)}: {target} (no such heading)")
    assert not broken, "\n".join(broken)
