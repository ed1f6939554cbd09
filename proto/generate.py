"""Generate the Python stubs of ``proto/placerec/v1/placerec.proto`` (the one documented command).

    python -m proto.generate

writes, next to the .proto file, ``placerec_pb2.py`` (messages), ``placerec_pb2.pyi`` (their types) and
``placerec_pb2_grpc.py`` (the service stub and servicer base), with the protoc bundled in grpcio-tools
(a dev dependency). The stubs are committed, so serving needs no code generation; ``tests/service/grpc/
test_stubs.py`` regenerates them into a temporary folder and fails when the committed ones are stale.

The include root is the repository root, so the generated modules import each other as
``proto.placerec.v1...`` (the package they live in) and the descriptor's file name is
``proto/placerec/v1/placerec.proto``.
"""

from __future__ import annotations

import re
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[1]
PROTO_FILES = ("proto/placerec/v1/placerec.proto",)
STUB_SUFFIXES = ("_pb2.py", "_pb2.pyi", "_pb2_grpc.py")

# Lines that name the versions of the generating tools, not anything the .proto says; a stale-stub check
# compares the stubs without them so it tracks the protocol, not the installed grpcio-tools release.
_TOOL_VERSION_LINE = re.compile(
    r"^(# Protobuf Python Version: .*"
    r"|\s+\d+,\s*$"
    r"|\s+'',\s*$"
    r"|GRPC_GENERATED_VERSION = .*)$",
    re.MULTILINE,
)


def stub_paths(root: Path, proto_file: str) -> list[Path]:
    """The three generated files of ``proto_file`` (relative to the repository root) under ``root``."""
    stem = proto_file.removesuffix(".proto")
    return [root / f"{stem}{suffix}" for suffix in STUB_SUFFIXES]


def generate(out_root: Path = REPO_ROOT) -> list[Path]:
    """Run protoc on every file of PROTO_FILES, writing stubs under ``out_root``; returns their paths.

    ``out_root`` mirrors the repository layout (``out_root/proto/placerec/v1/...``). Raises RuntimeError
    with protoc's exit status when generation fails.
    """
    from grpc_tools import protoc  # a dev dependency: imported only when stubs are generated

    include = str(Path(protoc.__file__).parent / "_proto")  # well-known types shipped with grpcio-tools
    out_root = Path(out_root)
    written: list[Path] = []
    for proto_file in PROTO_FILES:
        (out_root / proto_file).parent.mkdir(parents=True, exist_ok=True)
        args = [
            "grpc_tools.protoc",
            f"-I{REPO_ROOT}",
            f"-I{include}",
            f"--python_out={out_root}",
            f"--pyi_out={out_root}",
            f"--grpc_python_out={out_root}",
            str(REPO_ROOT / proto_file),
        ]
        status = protoc.main(args)
        if status != 0:
            raise RuntimeError(f"protoc failed with status {status} on {proto_file}")
        written.extend(stub_paths(out_root, proto_file))
    return written


def without_tool_versions(text: str) -> str:
    """Stub source with the generating tools' version lines removed (see _TOOL_VERSION_LINE)."""
    return _TOOL_VERSION_LINE.sub("", text)


if __name__ == "__main__":
    for path in generate():
        print(path.relative_to(REPO_ROOT))
