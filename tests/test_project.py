"""The project's front door: README quickstart, CI script, console script and lint."""

from __future__ import annotations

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
