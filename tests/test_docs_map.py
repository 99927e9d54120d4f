"""docs/README.md is the docs' map (issue 46): the README links it, every page under docs/ can be reached from it by
links (a link to a folder reaches what the folder holds), and each page it lists as archived says so at its top."""

from __future__ import annotations

import re
from pathlib import Path

from tests.test_docs_links import ROOT, links

MAP = ROOT / "docs" / "README.md"
ARCHIVED_HEADING = "## Archived"
BANNER = "> **Archived: this page describes the previous model, cpu-v1**"


def _targets(page: Path) -> list[Path]:
    """The local files and folders a markdown page links to (anchors and web links dropped)."""
    found = []
    for _, target in links(page):
        file_part = target.partition("#")[0]
        if file_part and "://" not in file_part and not file_part.startswith("mailto:"):
            found.append((page.parent / file_part).resolve())
    return found


def reachable(start: Path) -> set[Path]:
    """Every file reached from `start` by following links through markdown pages; a folder reaches its files."""
    seen, queue = set(), [start.resolve()]
    while queue:
        path = queue.pop()
        if path in seen or not path.exists():
            continue
        seen.add(path)
        if path.is_dir():
            queue.extend(p.resolve() for p in path.iterdir() if p.is_file())
        elif path.suffix == ".md":
            queue.extend(_targets(path))
    return seen


def archived_pages(map_page: Path = MAP) -> list[Path]:
    """The markdown pages the map's archive section links."""
    section = map_page.read_text(encoding="utf-8").partition(ARCHIVED_HEADING)[2].split("\n## ")[0]
    return [(map_page.parent / target).resolve() for target in re.findall(r"\]\(([^)#\s]+\.md)", section)]


def test_the_readme_links_the_map():
    assert MAP.resolve() in _targets(ROOT / "README.md")


def test_every_page_under_docs_is_reached_from_the_map():
    reached = reachable(MAP)
    missing = sorted(str(p.relative_to(ROOT)) for p in (ROOT / "docs").rglob("*.md") if p.resolve() not in reached)
    assert not missing, "pages no link from docs/README.md leads to:\n" + "\n".join(missing)


def test_archived_pages_say_so_at_their_top():
    pages = archived_pages()
    assert pages, "the map lists no archived page"
    for page in pages:
        top = page.read_text(encoding="utf-8").splitlines()[:3]
        banner = next((line for line in top if line.startswith(BANNER)), "")
        assert "(benchmark.md)" in banner, f"{page.name} lacks the archive banner, linking benchmark.md, at its top"


def test_a_page_no_link_reaches_is_found(tmp_path):
    (tmp_path / "runs").mkdir()
    (tmp_path / "runs" / "a.md").write_text("# A\n")
    (tmp_path / "lost.md").write_text("# Lost\n")
    (tmp_path / "index.md").write_text("# Index\n\n[the runs](runs) [web](https://example.com/x.md)\n")
    reached = reachable(tmp_path / "index.md")
    assert (tmp_path / "runs" / "a.md").resolve() in reached
    assert (tmp_path / "lost.md").resolve() not in reached
