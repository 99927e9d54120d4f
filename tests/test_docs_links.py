"""Every relative link in README.md, docs/ and the READMEs of experiments/ and scripts/ resolves, and the README
stays short (issue 31).

No server, no model: the markdown is read as text. A link is `[text](target)` or `![alt](target)`, outside code
(fenced blocks and inline spans). Links with a scheme (http, https, mailto, ...) are not checked; a relative target
must be a file or folder next to the linking file, and its `#anchor`, when the target is markdown (or the link is a
bare `#anchor`), one of the target's headings as GitHub slugs them.
"""

from __future__ import annotations

import re
from pathlib import Path
from urllib.parse import unquote

ROOT = Path(__file__).resolve().parents[1]
README_MAX_LINES = 130

_FENCE = re.compile(r"^\s{0,3}(`{3,}|~{3,})")
_INLINE_CODE = re.compile(r"(`+)(?:(?!\1).)+?\1")
_LINK = re.compile(r"!?\[(?:[^\[\]]|\[[^\[\]]*\])*\]\(\s*<?([^()\s<>]+)>?(?:\s+(?:\"[^\"]*\"|'[^']*'))?\s*\)")
_SCHEME = re.compile(r"^[A-Za-z][A-Za-z0-9+.-]*:")
_HEADING = re.compile(r"^\s{0,3}(#{1,6})\s+(.*?)\s*#*\s*$")


def _prose_lines(text: str, blank_code: bool = True) -> list[tuple[int, str]]:
    """(line number, line) of the lines outside fenced code blocks, inline code spans blanked if blank_code."""
    lines, fence = [], None
    for number, line in enumerate(text.splitlines(), start=1):
        match = _FENCE.match(line)
        if match:
            marker = match.group(1)
            if fence is None:
                fence = marker
            elif marker[0] == fence[0] and len(marker) >= len(fence):
                fence = None
            continue
        if fence is None:
            lines.append((number, _INLINE_CODE.sub("", line) if blank_code else line))
    return lines


def slug(heading: str) -> str:
    """GitHub's anchor of a heading: links reduced to their text, lower case, punctuation dropped, spaces to -."""
    text = re.sub(r"!?\[([^\]]*)\]\([^)]*\)", r"\1", heading)
    text = re.sub(r"<[^>]+>", "", text).strip().lower()
    text = re.sub(r"[^\w\- ]", "", text)
    return text.replace(" ", "-")


def anchors(path: Path) -> set[str]:
    """The anchors of a markdown file's headings, duplicates numbered -1, -2 as GitHub does."""
    seen: dict[str, int] = {}
    found = set()
    for _, line in _prose_lines(path.read_text(encoding="utf-8"), blank_code=False):
        match = _HEADING.match(line)
        if not match:
            continue
        base = slug(match.group(2))
        count = seen.get(base, 0)
        seen[base] = count + 1
        found.add(base if count == 0 else f"{base}-{count}")
    return found


def links(path: Path) -> list[tuple[int, str]]:
    """(line number, target) of every link in a markdown file, outside code."""
    text = path.read_text(encoding="utf-8")
    # Inline code is blanked line by line, which is enough here: no page splits a code span across lines.
    return [(number, m.group(1)) for number, line in _prose_lines(text) for m in _LINK.finditer(line)]


def broken_links(path: Path) -> list[str]:
    """What is wrong with the relative links of one markdown file, one line each (empty: all resolve)."""
    problems = []
    for number, target in links(path):
        if _SCHEME.match(target):
            continue  # http(s), mailto, ...: not checked here
        file_part, _, anchor = target.partition("#")
        resolved = (path.parent / unquote(file_part)).resolve() if file_part else path
        where = f"{path}:{number}: [{target}]"
        if not resolved.exists():
            problems.append(f"{where}: {resolved} does not exist")
            continue
        is_markdown = resolved.is_file() and resolved.suffix.lower() == ".md"
        if anchor and is_markdown and unquote(anchor).lower() not in anchors(resolved):
            problems.append(f"{where}: no heading with anchor #{anchor} in {resolved.name}")
    return problems


def markdown_files(root: Path = ROOT) -> list[Path]:
    folder_guides = [root / folder / "README.md" for folder in ("experiments", "scripts")]
    return [root / "README.md", *sorted((root / "docs").rglob("*.md")), *(p for p in folder_guides if p.is_file())]


def first_code_block(text: str) -> str:
    """The body of the first fenced code block of a markdown text ('' when there is none)."""
    body, fence = [], None
    for line in text.splitlines():
        match = _FENCE.match(line)
        if match and fence is None:
            fence = match.group(1)
        elif match and match.group(1)[0] == fence[0] and len(match.group(1)) >= len(fence):
            return "\n".join(body)
        elif fence is not None:
            body.append(line)
    return ""


def test_every_relative_link_resolves() -> None:
    files = markdown_files()
    assert len(files) > 3, files
    problems = [problem for path in files for problem in broken_links(path)]
    assert not problems, "broken links:\n" + "\n".join(problems)


def test_the_readme_is_short_and_starts_with_the_two_commands() -> None:
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    lines = text.splitlines()
    assert len(lines) <= README_MAX_LINES, f"README.md has {len(lines)} lines (at most {README_MAX_LINES})"
    block = first_code_block(text)
    assert "make serve" in block, f"the first code block must hold `make serve`:\n{block}"
    assert "make test" in block, f"the first code block must hold `make test`:\n{block}"


def test_the_readme_links_the_reader_pages() -> None:
    targets = {target.partition("#")[0] for _, target in links(ROOT / "README.md")}
    assert {"docs/api.md", "docs/operations.md", "docs/model.md"} <= targets, targets


def test_the_checker_finds_broken_links_and_anchors(tmp_path: Path) -> None:
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "other.md").write_text("# Other page\n\n## Calibration (issue 21)\n\n## Twice\n\n## Twice\n")
    (tmp_path / "picture.png").write_bytes(b"")
    page = tmp_path / "page.md"
    page.write_text(
        "# Page\n\n"
        "## A `code` heading: here\n\n"
        "[fine](sub/other.md) [fine too](sub/other.md#calibration-issue-21) ![img](picture.png) [dir](sub)\n"
        "[second twice](sub/other.md#twice-1) [self](#a-code-heading-here) [web](https://example.com/missing.md)\n"
        "[mail](mailto:someone@example.com) `[in code](missing-in-code.md)`\n"
        "```\n[in a fence](missing-in-fence.md)\n```\n"
        "[gone](missing.md)\n"
        "[bad anchor](sub/other.md#no-such-heading)\n"
        "[bad self](#nowhere) ![gone image](nothing.png)\n"
    )
    problems = broken_links(page)
    assert len(problems) == 4, problems
    assert any(":11: [missing.md]" in p and "does not exist" in p for p in problems), problems
    assert any(":12: [sub/other.md#no-such-heading]" in p for p in problems), problems
    assert any(":13: [#nowhere]" in p for p in problems), problems
    assert any(":13: [nothing.png]" in p for p in problems), problems
    assert anchors(tmp_path / "sub" / "other.md") == {"other-page", "calibration-issue-21", "twice", "twice-1"}


def test_the_readme_checks_can_fail(tmp_path: Path) -> None:
    assert first_code_block("# T\n\ntext\n\n```bash\nmake serve\nmake test\n```\n\n```\nlater\n```\n") == (
        "make serve\nmake test"
    )
    assert first_code_block("no code at all\n") == ""
    assert "make serve" not in first_code_block("```\nmake test\n```\n```\nmake serve\n```\n")
