"""The committed gRPC stubs are what `python -m proto.generate` produces from the committed .proto."""

from __future__ import annotations

from pathlib import Path

import pytest

from proto import generate as gen


def test_committed_stubs_match_a_fresh_generation(tmp_path: Path) -> None:
    written = gen.generate(tmp_path)
    assert len(written) == len(gen.PROTO_FILES) * len(gen.STUB_SUFFIXES)
    stale = []
    for proto_file in gen.PROTO_FILES:
        fresh_paths = gen.stub_paths(tmp_path, proto_file)
        committed_paths = gen.stub_paths(gen.REPO_ROOT, proto_file)
        for fresh, committed in zip(fresh_paths, committed_paths, strict=True):
            if not committed.is_file():
                stale.append(f"{committed} is missing")
                continue
            fresh_text = gen.without_tool_versions(fresh.read_text(encoding="utf-8"))
            committed_text = gen.without_tool_versions(committed.read_text(encoding="utf-8"))
            if fresh_text != committed_text:
                stale.append(str(committed.relative_to(gen.REPO_ROOT)))
    assert not stale, f"stale gRPC stubs {stale}: run `python -m proto.generate` and commit the result"


def test_a_changed_proto_is_detected_as_stale(tmp_path: Path) -> None:
    # The comparison must be sensitive to the protocol: a stub generated from an edited copy differs.
    stub = gen.stub_paths(gen.REPO_ROOT, gen.PROTO_FILES[0])[0].read_text(encoding="utf-8")
    edited = stub.replace("map_id", "map_name", 1)
    assert gen.without_tool_versions(edited) != gen.without_tool_versions(stub)


@pytest.mark.parametrize("line", ["# Protobuf Python Version: 9.1.0", "GRPC_GENERATED_VERSION = '2.0.0'"])
def test_only_tool_version_lines_are_ignored(line: str) -> None:
    assert gen.without_tool_versions(f"a = 1\n{line}\nb = 2\n") == "a = 1\n\nb = 2\n"


def test_stubs_import_and_describe_the_service() -> None:
    from proto.placerec.v1 import placerec_pb2, placerec_pb2_grpc

    service = placerec_pb2.DESCRIPTOR.services_by_name["PlaceRecognition"]
    assert service.full_name == "placerec.v1.PlaceRecognition"
    methods = {m.name: (m.client_streaming, m.server_streaming) for m in service.methods}
    assert methods == {
        "CreateMap": (False, False),
        "ListMaps": (False, False),
        "GetMap": (False, False),
        "DeleteMap": (False, False),
        "IngestFrames": (True, False),
        "GetFrame": (False, False),
        "DeleteFrame": (False, False),
        "Localize": (False, False),
        "LocalizeStream": (True, True),
    }
    assert hasattr(placerec_pb2_grpc, "PlaceRecognitionStub")
