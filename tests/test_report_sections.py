"""Generated sections of a generated page: replaced in place, appended when new, carried over by `aden report`."""

from model.evaluation.sections import carry_sections, extract_section, markers, splice_section


def test_a_section_is_appended_then_replaced_in_place():
    page = "# Benchmark\n\nintro\n"
    once = splice_section(page, "calibration", "## Calibration\n\nT = 2")
    begin, end = markers("calibration")
    assert once.startswith(page.rstrip("\n"))
    assert once.rstrip().endswith(end)
    twice = splice_section(once + "\n## Later\n", "calibration", "## Calibration\n\nT = 3")
    assert twice.count(begin) == 1
    assert "T = 3" in twice
    assert "T = 2" not in twice
    assert twice.index("T = 3") < twice.index("## Later")  # in place, not appended again
    assert extract_section(twice, "calibration").startswith(begin)
    assert extract_section(page, "calibration") is None


def test_report_carries_the_blocks_of_the_page_it_overwrites():
    old = splice_section("# Benchmark\nold tables\n", "calibration", "## Calibration\nT = 2")
    new = carry_sections(old, "# Benchmark\nnew tables\n")
    assert "new tables" in new
    assert "old tables" not in new
    assert extract_section(new, "calibration") == extract_section(old, "calibration")
    assert carry_sections("# no sections\n", "# Benchmark\n") == "# Benchmark\n"
