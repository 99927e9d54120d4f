"""No file under docs/ nor the README names a folder of the machine it was written on (issue 46): commands a user
copies must run on theirs. The folders are this machine's, read at run time: home, the checkout, temp."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

from model.portable_paths import portable

ROOT = Path(__file__).resolve().parents[1]
TEXT_SUFFIXES = (".md", ".json", ".csv", ".txt")


def machine_folders() -> list[str]:
    folders = {str(Path.home()), str(ROOT), tempfile.gettempdir(), os.path.realpath(tempfile.gettempdir())}
    return sorted(f.rstrip(os.sep) + os.sep for f in folders if f not in ("", os.sep))


def pages() -> list[Path]:
    return [ROOT / "README.md", *(p for p in (ROOT / "docs").rglob("*") if p.suffix in TEXT_SUFFIXES)]


def test_no_page_names_this_machines_folders():
    found = {}
    for page in pages():
        text = page.read_text(errors="replace")
        named = [folder for folder in machine_folders() if folder in text]
        if named:
            found[str(page.relative_to(ROOT))] = named
    assert found == {}, "spell them with model/portable_paths.py's portable()"


def test_portable_spells_the_folders_as_paths_that_hold_anywhere():
    home, temp = Path.home(), tempfile.gettempdir()
    text = f"aden train --out {home}/.cache/aden-learn/e2e --data {ROOT}/data/render-v2 --tmp {temp}/x"
    spelled = portable(text)
    assert all(folder not in spelled for folder in machine_folders())
    assert "--data data/render-v2" in spelled
