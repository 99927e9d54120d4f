"""Generated sections inside a generated page: a block between two HTML comments that another script writes.

docs/benchmark.md is written whole by `aden report`; its calibration section comes from a different run
(model/reports/calibration.py). Each writer replaces only its own block, and `aden report` carries the blocks of
the page it overwrites into the new page, so neither has to rerun the other's measurements.
"""

from __future__ import annotations

import re

CALIBRATION = "calibration"
SYMMETRY = "symmetry"  # model/reports/symmetry.py
PHOTOS = "photos"  # aden box-finder benchmark-section: the shipped model on photos alone, first on the page
ABLATIONS = "ablations"  # model/reports/ablations.py: the shipped model's inference ablations


def markers(name: str) -> tuple[str, str]:
    return f"<!-- generated section {name}: begin -->", f"<!-- generated section {name}: end -->"


def extract_section(text: str, name: str) -> str | None:
    """The block `name` of `text`, markers included, or None."""
    begin, end = markers(name)
    found = re.search(re.escape(begin) + r".*?" + re.escape(end), text, flags=re.DOTALL)
    return found.group(0) if found else None


def splice_section(text: str, name: str, body: str, before: str | None = None) -> str:
    """`text` with block `name` holding `body`: in place of the old block, else before the first line that is
    `before` (where given and found), else appended at the end."""
    begin, end = markers(name)
    block = f"{begin}\n{body.strip()}\n{end}"
    old = extract_section(text, name)
    if old is not None:
        return text.replace(old, block, 1)
    if before is not None and f"\n{before}\n" in text:
        return text.replace(f"\n{before}\n", f"\n{block}\n\n{before}\n", 1)
    return text.rstrip("\n") + "\n\n" + block + "\n"


FIRST_HEADING = "## Methods compared"  # where a block that belongs at the top of the page goes
# The heading a carried block goes before (the others go at the end of the page).
PLACES = {PHOTOS: FIRST_HEADING, ABLATIONS: "## Sample efficiency"}


def carry_sections(
    old_text: str, new_text: str, names: tuple[str, ...] = (PHOTOS, CALIBRATION, SYMMETRY, ABLATIONS)
) -> str:
    """`new_text` with the blocks `names` of `old_text` that it lacks (PHOTOS before the first heading)."""
    for name in names:
        block = extract_section(old_text, name)
        if block is not None and extract_section(new_text, name) is None:
            begin, end = markers(name)
            before = PLACES.get(name)
            new_text = splice_section(new_text, name, block[len(begin) : -len(end)], before)
    return new_text
