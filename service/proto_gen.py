"""Generates the committed gRPC stubs of proto/pose/v1/pose_service.proto into service/grpc_stubs/.

    python -m service.proto_gen            # rewrite the committed stubs
    python -m service.proto_gen --check    # exit 1 if they are not current

protoc writes `from pose.v1 import pose_service_pb2` into the gRPC module; it is rewritten to a
relative import so the stubs live inside the `service` package and need no path tricks. The lines
that only stamp the generator's version are ignored by the check, so a newer grpcio-tools does not
make committed stubs look stale while the schema is unchanged.
"""

from __future__ import annotations

import argparse
import re
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PROTO_ROOT = ROOT / "proto"
PROTO_FILE = PROTO_ROOT / "pose" / "v1" / "pose_service.proto"
STUB_DIR = Path(__file__).resolve().parent / "grpc_stubs"
STUB_NAMES = ("pose_service_pb2.py", "pose_service_pb2.pyi", "pose_service_pb2_grpc.py")
_VERSION_LINES = re.compile(r"^(# Protobuf Python Version:.*|GRPC_GENERATED_VERSION = .*|\s+\d+,\s*$)$", re.MULTILINE)


def generate(out_dir: Path) -> dict[str, str]:
    """Runs protoc (grpcio-tools) and returns {file name: text} of the three stubs, imports rewritten."""
    from grpc_tools import protoc

    with tempfile.TemporaryDirectory() as tmp:
        args = [
            "protoc",
            f"-I{PROTO_ROOT}",
            f"--python_out={tmp}",
            f"--pyi_out={tmp}",
            f"--grpc_python_out={tmp}",
            str(PROTO_FILE),
        ]
        if protoc.main(args) != 0:
            raise RuntimeError(f"protoc failed on {PROTO_FILE}")
        generated = Path(tmp) / "pose" / "v1"
        texts = {}
        for name in STUB_NAMES:
            text = (generated / name).read_text()
            texts[name] = text.replace("from pose.v1 import pose_service_pb2", "from . import pose_service_pb2")
    out_dir.mkdir(parents=True, exist_ok=True)
    for name, text in texts.items():
        (out_dir / name).write_text(text)
    return texts


def normalized(text: str) -> str:
    return _VERSION_LINES.sub("", text)


def stale_stubs(stub_dir: Path = STUB_DIR) -> list[str]:
    """Names of committed stubs that differ from a fresh generation (empty when current)."""
    with tempfile.TemporaryDirectory() as tmp:
        fresh = generate(Path(tmp))
    stale = []
    for name, text in fresh.items():
        path = stub_dir / name
        if not path.is_file() or normalized(path.read_text()) != normalized(text):
            stale.append(name)
    return stale


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="only check that the committed stubs are current")
    args = parser.parse_args(argv)
    if args.check:
        stale = stale_stubs()
        if stale:
            print(f"stale gRPC stubs {stale}: run `make proto` and commit service/grpc_stubs/", file=sys.stderr)
            return 1
        print("gRPC stubs are current")
        return 0
    generate(STUB_DIR)
    print(f"wrote {', '.join(STUB_NAMES)} to {STUB_DIR}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
