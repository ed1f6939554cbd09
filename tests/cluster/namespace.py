"""Running Ray checks inside a network namespace that has nothing but loopback.

Ray registers its node under the host's interface address; in a namespace whose only interface is `lo`
every Ray process talks over 127.0.0.1 and nothing leaves the machine. `run_in_loopback_namespace`
re-executes a pytest file of checks (``*_checks.py``, not collected by the normal run) under
``unshare --net`` (root, or a user namespace where permitted) and reports its outcome.
"""

from __future__ import annotations

import importlib.util
import os
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
#: Set inside the namespace, so the checks know they run there.
IN_NAMESPACE = "PLACEREC_LOOPBACK_NAMESPACE"


def skip_reason() -> str | None:
    """Why the Ray checks cannot run here, or None."""
    if os.environ.get("PLACEREC_RAY_TESTS") != "1":
        # Minutes each on a 2-core host: beyond what the CI budget leaves, so a documented opt-in.
        return "the Ray checks run on request: PLACEREC_RAY_TESTS=1 python -m pytest -q tests/cluster"
    if importlib.util.find_spec("ray") is None:
        return "ray is not installed (pip install 'placerec[cluster]')"
    for tool in ("unshare", "ip"):
        if shutil.which(tool) is None:
            return f"`{tool}` not found: the Ray checks need a loopback-only network namespace"
    probe = subprocess.run(["unshare", "--net", "true"], capture_output=True, text=True, timeout=30)
    if probe.returncode != 0:
        return f"unshare --net is not permitted here: {probe.stderr.strip() or probe.returncode}"
    return None


def run_in_loopback_namespace(checks: str, timeout_s: float) -> None:
    """Run `pytest tests/cluster/<checks>` in a fresh loopback-only namespace; fail with its output when
    it fails, skip with its reason when everything in it skipped."""
    reason = skip_reason()
    if reason:
        pytest.skip(reason)
    env = dict(os.environ, **{IN_NAMESPACE: "1"})
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    # A base folder of its own: pytest's default one is pruned by every other pytest run on the machine,
    # which would delete the store under a running Ray job.
    basetemp = tempfile.mkdtemp(prefix=f"placerec-{Path(checks).stem}-")
    inner = [
        sys.executable,
        "-m",
        "pytest",
        "-q",
        "-x",
        "-rs",
        "-p",
        "no:cacheprovider",
        "-p",
        "no:xdist",
        "--basetemp",
        basetemp,
        "-o",
        "python_files=*_checks.py",
        str(Path(__file__).parent / checks),
    ]
    script = "ip link set lo up && exec " + " ".join(f"'{a}'" for a in inner)
    try:
        done = subprocess.run(
            ["unshare", "--net", "bash", "-c", script],
            cwd=ROOT,
            env=env,
            capture_output=True,
            text=True,
            timeout=timeout_s,
        )
    except subprocess.TimeoutExpired as exc:
        pytest.fail(f"{checks} did not finish in {timeout_s:.0f} s:\n{(exc.stdout or b'')[-4000:]!r}")
    output = done.stdout + done.stderr
    if done.returncode == 0:
        shutil.rmtree(basetemp, ignore_errors=True)  # kept when it failed, for its logs
    if done.returncode == 5 or (done.returncode == 0 and " passed" not in output):
        found = re.findall(r"SKIPPED \[\d+\] [^:]+:\d+: (.*)", output)
        pytest.skip(found[0] if found else f"nothing ran in {checks}")
    assert done.returncode == 0, f"{checks} failed in the loopback namespace:\n{output[-6000:]}"


def require_namespace() -> None:
    """Inside a checks file: refuse to run Ray outside the namespace (it would register the host's address)."""
    if os.environ.get(IN_NAMESPACE) != "1":
        pytest.skip("Ray checks run only in a loopback-only namespace (tests/cluster/test_ray_engine.py)")
