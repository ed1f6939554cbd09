"""The localize answer's `evidence` in the REST schema (OpenAPI) and in `placerec localize`'s printed output,
without a model or a server (the REST/gRPC equality of the JSON lives in grpc/test_messages.py)."""

from __future__ import annotations

from pathlib import Path

import pytest
from typer.testing import CliRunner

from service.results import LocalizeResult, Match, PoseEvidence

POSE = tuple(float(v) for v in (1, 0, 0, 0.5, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1))
KEYPOINTS = PoseEvidence("keypoints", "f3", 3, 120, 57, 57 / 120, 0.8312, 0.012, 2)
CENTRES = PoseEvidence("centres", None, 0, 0, 0, 0.0, note="the map has no keypoints")


def test_openapi_documents_the_evidence_of_a_localize_answer(tmp_path: Path) -> None:
    from service.rest import create_app
    from service.settings import Settings

    # The schema is built without opening the recognizer (no lifespan runs).
    spec = create_app(None, Settings(store=tmp_path / "store", model_dir=tmp_path / "model")).openapi()
    schemas = spec["components"]["schemas"]
    evidence = schemas["LocalizeOut"]["properties"]["evidence"]
    refs = [option.get("$ref") for option in evidence["anyOf"]]
    assert "#/components/schemas/PoseEvidenceOut" in refs and {"type": "null"} in evidence["anyOf"]
    assert "null when no pose was asked for" in evidence["description"]
    fields = schemas["PoseEvidenceOut"]["properties"]
    assert set(fields) == set(PoseEvidence.__dataclass_fields__)
    for name, schema in fields.items():
        assert len(schema.get("description", "")) > 20, f"evidence.{name} is undocumented"
    assert "keypoints" in fields["method"]["description"] and "centres" in fields["method"]["description"]
    assert "metres" in fields["icp_rmse"]["description"]
    localize = spec["paths"]["/v1/maps/{map_id}/localize"]["post"]["responses"]["200"]
    assert localize["content"]["application/json"]["schema"] == {"$ref": "#/components/schemas/LocalizeOut"}


def test_localize_out_carries_the_evidence() -> None:
    from service.rest.convert import localize_out

    body = localize_out(LocalizeResult("LOCALIZED", [], 2, {}, pose=POSE, evidence=KEYPOINTS)).model_dump()
    assert body["evidence"] == {**KEYPOINTS.__dict__}
    assert localize_out(LocalizeResult("NOT_LOCALIZED", [], 2, {})).model_dump()["evidence"] is None


class _FakeTarget:
    def __init__(self, result: LocalizeResult) -> None:
        self.result = result

    def localize(self, map_id: str, frame, **options) -> dict:
        from service.rest.convert import localize_out

        return localize_out(self.result).model_dump()

    def close(self) -> None:
        pass


@pytest.mark.parametrize(
    ("result", "line"),
    [
        (
            LocalizeResult(
                "LOCALIZED",
                [Match("f3", 0.9, 0.8, POSE)],
                2,
                {"total": 5.0},
                pose=POSE,
                pose_confidence=0.9,
                inliers=57,
                pose_candidate="f3",
                evidence=KEYPOINTS,
            ),
            "  evidence: keypoints, candidate f3, inliers 57/120, ICP fitness 0.831",
        ),
        (
            LocalizeResult("NOT_LOCALIZED", [], 2, {"total": 5.0}, evidence=CENTRES),
            "  evidence: centres, candidate -, inliers 0/0, ICP fitness - (the map has no keypoints)",
        ),
        (LocalizeResult("NOT_LOCALIZED", [], 2, {"total": 5.0}), None),
    ],
    ids=["keypoints", "centres", "none"],
)
def test_localize_prints_the_evidence_on_one_line(
    result: LocalizeResult, line: str | None, monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    import service.cli.localize_cmd as localize_cmd
    from service.cli.app import app

    monkeypatch.setattr(localize_cmd, "open_target", lambda *args: _FakeTarget(result))
    depth = tmp_path / "d.png"
    depth.write_bytes(b"png")
    args = [
        "localize",
        "--map",
        "m",
        "--store",
        str(tmp_path),
        "--depth",
        str(depth),
        "--intrinsics",
        "1,1,1,1",
    ]
    out = CliRunner().invoke(app, args)
    assert out.exit_code == 0, out.output
    evidence_lines = [text for text in out.stdout.splitlines() if "evidence:" in text]
    assert evidence_lines == ([] if line is None else [line])
