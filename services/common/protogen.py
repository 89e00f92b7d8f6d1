"""Generate the Python modules of ``proto/`` with grpcio-tools (no system protoc needed).

``python -m services.common.protogen`` regenerates them in place; the test suite regenerates
into a temporary folder and checks that the committed files are identical.
"""

from __future__ import annotations

import sys
from pathlib import Path

PROTO_ROOT = Path(__file__).resolve().parents[2] / "proto"
PROTO_DIR = PROTO_ROOT / "a3cqp" / "v1"


def proto_files() -> list[Path]:
    return sorted(PROTO_DIR.glob("*.proto"))


def generate(out_root: Path) -> list[Path]:
    """Compile every schema into ``out_root/a3cqp/v1/*_pb2.py``; returns the files written."""
    import grpc_tools
    from grpc_tools import protoc

    include = Path(grpc_tools.__file__).parent / "_proto"
    args = ["protoc", f"-I{PROTO_ROOT}", f"-I{include}", f"--python_out={out_root}"]
    args += [str(p.relative_to(PROTO_ROOT)) for p in proto_files()]
    if protoc.main(args) != 0:
        raise RuntimeError(f"protoc failed: {' '.join(args)}")
    return sorted((out_root / "a3cqp" / "v1").glob("*_pb2.py"))


if __name__ == "__main__":
    written = generate(PROTO_ROOT)
    print("\n".join(str(p) for p in written))
    sys.exit(0)
