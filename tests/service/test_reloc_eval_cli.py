"""`placerec eval --pose --scene ...` (service/reloc_eval.py): scene specs, the protocol's checks, the
summary figures, and the CLI's exit code 2 with one error line for bad input (no real run: too slow)."""

from __future__ import annotations

import math

import pytest
from typer.testing import CliRunner

from service.cli.app import app
from service.reloc_eval import Answer, Protocol, SceneSpec, SceneSpecError, summarize

# --- SceneSpec.parse -----------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        (
            "teddy=tum:/data/rgbd_dataset_freiburg3_teddy",
            SceneSpec("teddy", ("tum", "/data/rgbd_dataset_freiburg3_teddy")),
        ),
        ("cab@2,1=tum:/data/cabinet", SceneSpec("cab", ("tum", "/data/cabinet"), None, 2, 1)),
        ("lounge@10,7=7scenes:rel/lounge", SceneSpec("lounge", ("7scenes", "rel/lounge"), None, 10, 7)),
        (
            "office=tum:/d/fr1_xyz+tum:/d/fr1_rpy",
            SceneSpec("office", ("tum", "/d/fr1_xyz"), ("tum", "/d/fr1_rpy")),
        ),
        (
            "mixed=redwood:/a+scannet:/b",
            SceneSpec("mixed", ("redwood", "/a"), ("scannet", "/b")),
        ),
        # Only the first ':' separates the source: paths may hold colons (C:\..., URLs of a mount).
        ("win=tum:C:\\data\\teddy", SceneSpec("win", ("tum", "C:\\data\\teddy"))),
    ],
)
def test_scene_specs_parse(text: str, expected: SceneSpec) -> None:
    assert SceneSpec.parse(text) == expected


@pytest.mark.parametrize(
    "text",
    [
        "bad",  # no '='
        "",
        "=tum:/data/teddy",  # no name
        "@2,1=tum:/data/teddy",  # no name, only a split
        "teddy=",  # no source
        "teddy=tum",  # no ':'
        "teddy=:/data/teddy",  # empty source
        "teddy=tum:",  # empty path
        "teddy=tum:/a+",  # empty query source
        "teddy=tum:/a+tum",  # query source without path
        "teddy=tum:/a+tum:/b+tum:/c",  # two '+'
        "teddy@2=tum:/a",  # one integer
        "teddy@2,1,0=tum:/a",  # three integers
        "teddy@x,y=tum:/a",  # not integers
        "teddy@1,0=tum:/a",  # EVERY < 2
        "teddy@3,0=tum:/a",  # OFFSET 0: queries would be map frames
        "teddy@3,3=tum:/a",  # OFFSET >= EVERY
        "teddy@3,-1=tum:/a",
    ],
)
def test_bad_scene_specs_raise_a_scene_spec_error_quoting_the_text(text: str) -> None:
    with pytest.raises(SceneSpecError) as info:
        SceneSpec.parse(text)
    assert isinstance(info.value, ValueError)
    assert repr(text) in str(info.value) or repr(text.partition("=")[2].split("+")[-1]) in str(info.value)


def test_spec_errors_say_what_was_expected() -> None:
    with pytest.raises(SceneSpecError, match="NAME"):
        SceneSpec.parse("bad")
    with pytest.raises(SceneSpecError, match="SOURCE:PATH"):
        SceneSpec.parse("teddy=tum")
    with pytest.raises(SceneSpecError, match="two integers"):
        SceneSpec.parse("teddy@x=tum:/a")
    with pytest.raises(SceneSpecError, match="at most one"):
        SceneSpec.parse("a=tum:/a+tum:/b+tum:/c")


# --- Protocol ------------------------------------------------------------------------------------------


def test_the_default_protocol_is_valid() -> None:
    proto = Protocol()
    assert proto.map_every >= 2 and 0 < proto.query_offset < proto.map_every and proto.query_every >= 1


@pytest.mark.parametrize(
    "kwargs",
    [
        {"map_every": 1, "query_offset": 0},
        {"map_every": 1},
        {"query_offset": 0},
        {"query_offset": 6},  # == map_every: a query would be the next map frame
        {"map_every": 4, "query_offset": 5},
        {"query_every": 0},
    ],
)
def test_a_bad_protocol_raises_a_scene_spec_error(kwargs: dict) -> None:
    with pytest.raises(SceneSpecError):
        Protocol(**kwargs)


# --- summarize -----------------------------------------------------------------------------------------


def _a(
    method: str,
    t: float,
    r: float,
    localized: bool,
    in_map: bool = True,
    scene: str = "teddy",
    timing: dict | None = None,
) -> Answer:
    return Answer(
        scene=scene,
        map=scene,
        query=f"q{t}{r}{localized}{in_map}",
        method=method,
        in_map=in_map,
        localized=localized,
        t_err=t,
        r_err=r,
        inliers=50 if localized else 5,
        inlier_ratio=0.5,
        fitness=0.7 if localized else float("nan"),
        confidence=0.9 if localized else 0.1,
        timing_ms=timing or {},
    )


def test_summarize_counts_each_scene_and_method_over_its_in_map_queries() -> None:
    inf = float("inf")
    answers = [
        _a("served", 0.01, 1.0, True, timing={"match": 2.0, "icp": 4.0}),  # LOCALIZED within 5 cm / 5 deg
        _a("served", 0.08, 2.0, True, timing={"match": 4.0}),  # LOCALIZED within 10 cm / 10 deg only
        _a("served", 0.50, 1.0, True, timing={"match": 6.0, "icp": 8.0}),  # LOCALIZED, wrong (> 25 cm)
        _a("served", 0.02, 12.0, True),  # LOCALIZED, wrong (> 10 deg)
        _a("served", 0.03, 1.0, False),  # right pose, not LOCALIZED
        _a("served", inf, inf, False),  # no pose
        _a("served", 0.4, 30.0, True, in_map=False),  # out-of-map LOCALIZED
        _a("served", inf, inf, False, in_map=False),
        _a("centres", inf, inf, False),
        _a("served", 0.01, 0.5, True, scene="office"),
    ]
    report = summarize(answers)
    assert set(report) == {"teddy", "office"}
    assert set(report["teddy"]) == {"served", "centres"} and set(report["office"]) == {"served"}
    s = report["teddy"]["served"]
    assert s["queries"] == 6
    assert s["localized"] == pytest.approx(4 / 6)
    assert s["localized_within_5cm_5deg"] == pytest.approx(1 / 6)
    assert s["localized_within_10cm_10deg"] == pytest.approx(2 / 6)
    assert s["localized_wrong"] == pytest.approx(2 / 6)
    assert s["pose_within_10cm_10deg"] == pytest.approx(3 / 6)
    # Medians over the queries with a pose (5 of them): translations 0.01 0.02 0.03 0.08 0.5.
    assert s["median_t_err_m"] == pytest.approx(0.03)
    assert s["median_r_err_deg"] == pytest.approx(1.0)
    assert s["out_of_map_queries"] == 2 and s["out_of_map_localized"] == pytest.approx(0.5)
    # Stage medians over in-map queries, a stage a query did not run counting 0.
    assert set(s["median_ms"]) == {"match", "icp"}
    assert s["median_ms"]["match"] == pytest.approx(1.0)  # 2 4 6 0 0 0
    c = report["teddy"]["centres"]
    assert c["queries"] == 1 and c["localized"] == 0.0
    assert c["median_t_err_m"] is None and c["median_r_err_deg"] is None
    assert c["out_of_map_queries"] == 0 and c["out_of_map_localized"] is None
    assert report["office"]["served"]["localized_within_5cm_5deg"] == 1.0


def test_summarize_of_only_out_of_map_queries_does_not_divide_by_zero() -> None:
    report = summarize([_a("served", float("inf"), float("inf"), False, in_map=False)])
    s = report["teddy"]["served"]
    assert s["queries"] == 0 and s["localized"] == 0.0 and s["out_of_map_localized"] == 0.0
    assert all(not (isinstance(v, float) and math.isnan(v)) for v in s.values())
    assert summarize([]) == {}


# --- the CLI -------------------------------------------------------------------------------------------


def _eval(*args: str) -> tuple[int, str]:
    result = CliRunner().invoke(app, ["eval", *args])
    # Exit through typer.Exit / SystemExit only: no exception escapes (no traceback for the user).
    assert result.exception is None or isinstance(result.exception, SystemExit), result.exception
    return result.exit_code, result.output


def _one_error_line(output: str) -> str:
    lines = [line for line in output.splitlines() if line.strip()]
    assert len(lines) == 1, output
    assert lines[0].startswith("error: "), output
    assert "Traceback" not in output
    return lines[0]


@pytest.mark.parametrize(
    ("args", "says"),
    [
        (["--pose", "--scene", "bad"], "'bad'"),
        (["--pose", "--scene", "teddy=tum"], "SOURCE:PATH"),
        (["--pose", "--scene", "teddy@3,3=tum:/x"], "OFFSET"),
        (["--pose", "--scene", "a=tum:/x+tum:/y+tum:/z"], "'+'"),
        (["--pose", "--scene", "a=tum:/x", "--negatives", "nocolon"], "'nocolon'"),
        (["--pose", "--scene", "a=tum:/x", "--scene", "a=tum:/y"], "unique"),
        (["--pose", "--scene", "a=nosuchsource:/x"], "nosuchsource"),
        (["--pose", "--scene", "a=tum:/x", "--map-every", "4", "--query-offset", "4"], "query_offset"),
    ],
)
def test_bad_scene_input_exits_2_with_one_error_line(args: list[str], says: str) -> None:
    code, output = _eval(*args)
    assert code == 2
    assert says in _one_error_line(output)


def test_an_unknown_calibrate_on_name_exits_2_naming_it(tmp_path) -> None:
    code, output = _eval(
        "--pose",
        "--scene",
        f"teddy=tum:{tmp_path / 'missing'}",
        "--calibrate-on",
        "kitchen",
        "--out",
        str(tmp_path),
    )
    assert code == 2
    line = _one_error_line(output)
    assert "--calibrate-on" in line and "kitchen" in line


def test_a_missing_sequence_folder_exits_2(tmp_path) -> None:
    missing = tmp_path / "no-such-sequence"
    code, output = _eval("--pose", "--scene", f"teddy=tum:{missing}", "--out", str(tmp_path / "out"))
    assert code == 2
    assert str(missing) in _one_error_line(output)


def test_scene_without_pose_exits_2() -> None:
    code, output = _eval("--scene", "teddy=tum:/x")
    assert code == 2
    assert "--pose" in _one_error_line(output)
