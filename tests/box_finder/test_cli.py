"""`aden box-finder`: every subcommand reaches its own handler (one once fell through to training)."""

import argparse

from model.box_finder import cli


def test_every_subcommand_has_its_own_handler():
    parser = argparse.ArgumentParser()
    cli.configure(parser)
    subcommands = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction)).choices
    assert set(subcommands) == set(cli.ACTIONS)


def test_benchmark_section_is_written_by_its_own_handler(tmp_path, monkeypatch):
    page = tmp_path / "benchmark.md"
    page.write_text("# Benchmark\n\n## Methods compared\n")
    called = []
    monkeypatch.setattr(cli, "_train", lambda args: called.append("train") or 0)
    monkeypatch.setitem(cli.ACTIONS, "train", cli._train)
    import model.box_finder.report as report

    monkeypatch.setattr(report, "benchmark_section", lambda pairs: f"## Photos as users send them\n\n{sorted(pairs)}")
    photos, mask = tmp_path / "p.json", tmp_path / "m.json"
    photos.write_text("{}")
    mask.write_text("{}")
    parser = argparse.ArgumentParser()
    cli.configure(parser)
    args = parser.parse_args(["benchmark-section", "--page", str(page), "--pair", f"held-out={photos},{mask}"])
    assert cli.run(args) == 0
    assert called == []
    text = page.read_text()
    assert text.index("## Photos as users send them") < text.index("## Methods compared")
    assert "['held-out']" in text
