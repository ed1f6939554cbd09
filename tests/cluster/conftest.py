"""The cluster tests: helpers of tests/service (server processes, wire frames) on sys.path."""

from __future__ import annotations

import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
for folder in (HERE, HERE.parent / "service"):
    if str(folder) not in sys.path:
        sys.path.insert(0, str(folder))
