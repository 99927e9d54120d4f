"""No tracked file over 5 MB but the shipped checkpoint (issue 46): every clone pays for every version forever."""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest

from model.checkpoint import SHIPPED_CHECKPOINT

ROOT = Path(__file__).resolve().parents[1]
LIMIT_BYTES = 5 * 1024 * 1024


def tracked_sizes() -> dict[str, int]:
    """Each tracked file's size in the index (what a commit of the tree would hold)."""
    if not (ROOT / ".git").exists():
        pytest.skip("not a git checkout")
    listed = subprocess.run(
        ["git", "ls-files", "--format=%(objectname) %(path)"], cwd=ROOT, capture_output=True, text=True, check=True
    )
    entries = [line.split(" ", 1) for line in listed.stdout.splitlines()]
    sizes = subprocess.run(
        ["git", "cat-file", "--batch-check=%(objectname) %(objectsize)"],
        cwd=ROOT,
        input="\n".join(name for name, _ in entries),
        capture_output=True,
        text=True,
        check=True,
    )
    size_of = dict(line.split(" ") for line in sizes.stdout.splitlines())
    return {path: int(size_of[name]) for name, path in entries}


def test_no_tracked_file_over_5_mb_but_the_shipped_checkpoint():
    sizes = tracked_sizes()
    shipped = str(SHIPPED_CHECKPOINT.resolve().relative_to(ROOT))
    assert sizes[shipped] > LIMIT_BYTES  # the one large file, measured as any other
    assert {path: size for path, size in sizes.items() if size > LIMIT_BYTES and path != shipped} == {}
    assert "model/weights/learn_e2e.safetensors" not in sizes
