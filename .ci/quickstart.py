"""Print one of the README Quickstart commands: ``main`` (line 1) or ``test`` (line 2) of its first sh block."""

from __future__ import annotations

import re
import sys
from pathlib import Path


def quickstart_commands(readme: Path) -> list[str]:
    """The non-empty lines of the first ```sh block under '## Quickstart'."""
    text = readme.read_text(encoding="utf-8")
    section = text.split("## Quickstart", 1)[1]
    block = re.search(r"```(?:sh|bash)\n(.*?)```", section, flags=re.S)
    if block is None:
        raise SystemExit("README.md: no sh block under '## Quickstart'")
    return [line.strip() for line in block.group(1).splitlines() if line.strip()]


if __name__ == "__main__":
    which = sys.argv[1] if len(sys.argv) > 1 else "test"
    commands = quickstart_commands(Path(__file__).resolve().parents[1] / "README.md")
    if len(commands) != 2:
        raise SystemExit(f"README.md Quickstart must hold exactly two commands, found {len(commands)}")
    print(commands[0] if which == "main" else commands[1])
