"""Paths as recorded in docs and results: relative to the checkout, or to a variable, never this machine's folders.

A command a user copies from docs/ must run on their machine: the checkout's own folder becomes relative, the long
run's cache folder `$ADEN_LEARN_HOME`, the home folder `~` and the temp folder `$TMPDIR`. `resolved` undoes it
where a recorded path is read back (a results file's checkpoint, say).
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def learn_home() -> Path:
    """The long training run's cache folder (scripts/learn_e2e.py, the Makefile's LEARN_HOME)."""
    return Path(os.environ.get("ADEN_LEARN_HOME", Path.home() / ".cache" / "aden-learn"))


def _replacements() -> list[tuple[str, str]]:
    """Most specific first: the cache folder lies in the home folder, the checkout may too."""
    pairs = [
        (str(learn_home()), "$ADEN_LEARN_HOME"),
        (str(ROOT) + os.sep, ""),
        (str(ROOT), "."),
        (tempfile.gettempdir(), "$TMPDIR"),
        (str(Path.home()), "~"),
    ]
    return sorted((p for p in pairs if p[0] not in ("", os.sep)), key=lambda p: -len(p[0]))


def portable(text: str) -> str:
    """`text` with this machine's folders spelled as paths that hold anywhere (see the module's docstring)."""
    for folder, spelled in _replacements():
        text = text.replace(folder, spelled)
    return text


def resolved(path: str) -> Path:
    """A recorded path on this machine: variables and ~ expanded, a relative path taken from the checkout."""
    path = path.replace("$ADEN_LEARN_HOME", str(learn_home())).replace("$TMPDIR", tempfile.gettempdir())
    expanded = Path(os.path.expanduser(os.path.expandvars(path)))
    return expanded if expanded.is_absolute() else ROOT / expanded
