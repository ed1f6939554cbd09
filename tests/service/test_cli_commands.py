"""`placerec ingest`, `localize` and `maps` (typer runner) against a store folder (in-process recognizer): outputs,
--json and exit codes (0 ok, 1 some frames rejected, 2 bad input, 3 unknown map / unusable target)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from service.cli.app import app

pytestmark = [pytest.mark.slow, pytest.mark.data]

LOUNGE = "7scenes_layout/3dmatch_lounge"


class _Result:
    def __init__(self, returncode: int, stdout: str, stderr: str) -> None:
        self.returncode, self.stdout, self.stderr = returncode, stdout, stderr


def _run(*args: str) -> _Result:
    result = CliRunner().invoke(app, list(args))
    if result.exception is not None and not isinstance(result.exception, SystemExit):
        raise result.exception
    return _Result(result.exit_code, result.stdout, result.stderr)


def test_ingest_localize_and_manage_maps_in_a_store(
    shared_data: Path, model_dir: Path, tmp_path: Path
) -> None:
    store = ["--store", str(tmp_path / "store"), "--model-dir", str(model_dir)]
    data = str(shared_data / LOUNGE)
    ingested = _run(
        "ingest", data, "--map", "lounge", "--source", "7scenes", "--limit", "4", "--json", *store
    )
    assert ingested.returncode == 0, ingested.stderr
    summary = json.loads(ingested.stdout)
    assert summary["stored"] == 4 and summary["rejected"] == [] and summary["frames_per_s"] > 0

    listed = _run("maps", "list", "--json", *store)
    assert [m["map_id"] for m in json.loads(listed.stdout)["maps"]] == ["lounge"]
    shown = json.loads(_run("maps", "show", "lounge", "--json", *store).stdout)
    assert shown["frame_count"] == 4

    # Frame 4 was held out of the map.
    found = _run("localize", data, "--map", "lounge", "--source", "7scenes", "--index", "4", "--json", *store)
    assert found.returncode == 0, found.stderr
    answer = json.loads(found.stdout)
    assert answer["status"] in ("LOCALIZED", "NOT_LOCALIZED") and len(answer["matches"]) == 4

    export = tmp_path / "lounge.placerec"
    assert _run("maps", "export", "lounge", str(export), *store).returncode == 0
    imported = _run("maps", "import", str(export), "copy", "--json", *store)
    assert imported.returncode == 0 and json.loads(imported.stdout)["frame_count"] == 4
    assert _run("maps", "delete", "lounge", *store).returncode == 0
    names = [m["map_id"] for m in json.loads(_run("maps", "list", "--json", *store).stdout)["maps"]]
    assert names == ["copy"]

    missing = _run("maps", "show", "lounge", "--json", *store)
    assert missing.returncode == 3 and json.loads(missing.stdout)["ok"] is False
    no_target = _run("maps", "list")
    assert no_target.returncode == 2
    bad_source = _run("ingest", str(tmp_path), "--map", "x", "--source", "tum", *store)
    assert bad_source.returncode == 2
    bad_query = _run(
        "localize", "--map", "copy", "--depth", str(export), "--intrinsics", "1,1,1,1", "--json", *store
    )
    assert bad_query.returncode == 2 and "depth" in json.loads(bad_query.stdout)["error"]
