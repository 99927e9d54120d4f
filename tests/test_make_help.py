"""`make` alone prints the menu (issue 46): the newcomer's two commands first, and only targets that exist."""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_make_alone_prints_the_menu_of_existing_targets():
    if shutil.which("make") is None:
        pytest.skip("no make on this machine")
    menu = subprocess.run(["make", "-s"], cwd=ROOT, capture_output=True, text=True, check=True, timeout=60).stdout
    lines = menu.splitlines()
    assert lines[0].startswith("make serve ")
    assert lines[1].startswith("make test ")
    defined = set(re.findall(r"^([A-Za-z0-9][A-Za-z0-9_.-]*):", (ROOT / "Makefile").read_text(), flags=re.M))
    listed = {name for line in lines if line.startswith("make ") for name in line.split("  ")[0][5:].split(" | ")}
    assert listed - defined == set()
    assert len(listed) >= 10
