"""The README's boxes line is rewritten from the runs, between its markers, and refuses a README without them."""

import pytest

from model.box_finder.report import README_END, README_START, update_readme


def _run(boxes: str, finder: bool, right: float) -> dict:
    """A run as `aden evaluate --out` writes it, cut to what the line reads (its accuracy stands in `right`)."""
    return {
        "meta": {"boxes": boxes, "box_finder": {"path": "f"} if finder else None, "max_sequences": 3, "right": right},
        "boxes": {"iou_mean": 0.81 if finder else 1.0},
        "calibration": {"calibrated": {"top1": {"ece": 0.12, "auroc": 0.78}}},
    }


def test_the_block_is_replaced_and_the_rest_kept(tmp_path, monkeypatch):
    import model.box_finder.report as report

    monkeypatch.setattr(report, "class_figure", lambda results, _: 100 * results["meta"]["right"])
    readme = tmp_path / "README.md"
    readme.write_text(f"intro\n{README_START}\nold line\n{README_END}\nafter\n")
    found, mask = _run("none", True, 0.3), _run("mask", False, 0.4)
    update_readme(readme, {"found": found, "mask": mask})
    text = readme.read_text()
    assert "old line" not in text
    assert text.startswith("intro\n")
    assert text.endswith(f"{README_END}\nafter\n")
    for figure in ("30.0 %", "40.0 %", "IoU with the mask box is 0.81"):
        assert figure in text


def test_a_readme_without_the_block_is_refused(tmp_path):
    readme = tmp_path / "README.md"
    readme.write_text("no markers\n")
    with pytest.raises(ValueError, match="block"):
        update_readme(readme, {})


def test_the_photos_section_goes_first_and_a_rewritten_page_keeps_it():
    from model.evaluation.sections import FIRST_HEADING, PHOTOS, carry_sections, extract_section, splice_section

    page = f"# Benchmark\n\nintro\n\n{FIRST_HEADING}\n\ntable\n"
    spliced = splice_section(page, PHOTOS, "## Photos as users send them\n\nrows", before=FIRST_HEADING)
    assert spliced.index("## Photos as users send them") < spliced.index(FIRST_HEADING)
    rewritten = carry_sections(spliced, f"# Benchmark\n\nnew intro\n\n{FIRST_HEADING}\n\nnew table\n")
    assert extract_section(rewritten, PHOTOS) == extract_section(spliced, PHOTOS)
    assert rewritten.index("## Photos as users send them") < rewritten.index(FIRST_HEADING)
    assert "new table" in rewritten
