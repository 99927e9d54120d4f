"""model/reports/geometry.py and symmetry.py: their verdicts and pooling come from the figures given."""

from __future__ import annotations

import json

import pytest

from model.evaluation.comparison import BOX_NOTES
from model.reports import geometry, symmetry


def _gap_results(model: float, matches: float, both: float) -> dict:
    bucket = {"0-30": {"pairs": 10, "rot_acc@15": 0.0}}
    result = {}
    for mode, accuracy in (("off", model), ("only", matches), ("on", both)):
        row = {"0-30": {**bucket["0-30"], "rot_acc@15": accuracy}}
        result[mode] = {"by_gap": {"seen": {"well-posed": row}}, "by_gap_backdrop": {"seen": {"photo": row}}}
    return result


def test_the_geometry_bar_names_the_buckets_below_the_better_of_model_and_matches():
    report = geometry
    _, misses = report.table(_gap_results(20.0, 30.0, 25.0), "by_gap", "seen", "well-posed", "seen, well-posed")
    assert misses == ["seen, well-posed, 0-30 deg: 25.0 < 30.0"]
    _, misses = report.table(_gap_results(20.0, 30.0, 30.0), "by_gap", "seen", "well-posed", "seen, well-posed")
    assert misses == []
    # Backdrops that do not belong to one scene: only more than 1 point below the model alone counts.
    _, misses = report.table(_gap_results(20.0, 0.0, 19.5), "by_gap_backdrop", "seen", "photo", "seen, photo")
    assert misses == []
    _, misses = report.table(_gap_results(20.0, 0.0, 18.5), "by_gap_backdrop", "seen", "photo", "seen, photo")
    assert misses == ["seen, photo, 0-30 deg: 18.5 < 20.0 - 1"]


def test_the_anchoring_tables_show_each_answer_on_its_part_of_the_pairs():
    report = geometry
    assert report.anchoring_lines({"by_gap_anchoring": {"seen": {}}}) == []  # geometry off: no such split
    row = {"pairs": 4, "model": 1.0, "matches": 50.0, "both": 75.0}
    parts = {"anchored": {"0-30": row}, "unanchored": {}}
    lines = report.anchoring_lines({"by_gap_anchoring": {"seen": {"well-posed": parts}}})
    assert "**seen categories, well-posed objects, anchored pairs**" in lines
    assert "| 0-30 deg | 4 | 1.0 | 50.0 | 75.0 |" in lines
    assert not any("unanchored pairs**" in line for line in lines)


def test_the_every_pair_bar_counts_only_the_scene_backdrops_buckets():
    report = geometry
    low = {"pairs": 6, "model": 10.0, "matches": 40.0, "averaged": 45.0, "both": 35.0}
    high = {**low, "both": 40.0}
    run = {"by_gap_answers": {"unseen": {"room": {"0-30": low, "30-60": high}, "photo": {"0-30": low}}}}
    lines, misses = report.answers_lines(run)
    assert misses == ["unseen categories, 0-30 deg: 35.0 < 40.0"]  # the photo backdrop's bucket is not judged
    assert "**unseen categories, room backdrop**" in lines
    assert "| 0-30 deg | 6 | 10.0 | 40.0 | 45.0 | 35.0 |" in lines


def test_symmetry_rows_pool_over_n_by_pairs_or_photos():
    report = symmetry
    row = {key: 0.0 for key, _ in report.ROWS}
    table = {"2": {**row, "sets": 3, "rot_acc@15": 10.0, "mode_coverage": 40.0}}
    table["4"] = {**row, "sets": 1, "rot_acc@15": 50.0, "mode_coverage": 100.0}
    pooled = report.pooled_over_n(table)
    # Pairs: 3 sets x 2 at N = 2, 1 x 12 at N = 4; photos: 3 x 1 and 1 x 3.
    assert pooled["rot_acc@15"] == pytest.approx((10 * 6 + 50 * 12) / 18)
    assert pooled["mode_coverage"] == pytest.approx((40 * 3 + 100 * 3) / 6)
    assert pooled["sets"] == 4


def test_the_val_sweep_counts_each_weights_buckets_below_the_better_alone(tmp_path):
    report = geometry
    paths = {}
    for name, accuracy in (("off", 20.0), ("only", 30.0), ("w0.2", 25.0), ("w1.0", 30.0)):
        result = _gap_results(accuracy, accuracy, accuracy)["on"]
        result["seen"] = {"2": {"rot_acc@15": accuracy}}
        result["meta"] = {"geometry_weight": name[1:], "command": f"aden evaluate {name}"}
        if name == "w1.0":
            result["meta"]["geometry_translation"] = "hypothesis"
        paths[name] = tmp_path / f"{name}.json"
        paths[name].write_text(json.dumps(result))
    lines = report.val_lines([paths["w0.2"], paths["w1.0"]], paths["off"], paths["only"])
    # Runs from before the ranking and veto options: the discriminator's, no veto.
    assert "| 0.2 | best | discriminator | 0 | 25.00 | - | - | 0 of 0 | 1 of 1 | `aden evaluate w0.2` |" in lines
    assert "| 1.0 | hypothesis | discriminator | 0 | 30.00 | - | - | 0 of 0 | 0 of 1 | `aden evaluate w1.0` |" in lines
    assert not any("below the better alone |" in line for line in report.val_lines([paths["w0.2"]], None, None))
    # Runs from before `aden evaluate --boxes` cropped at the mask box: the sweep says so beside its table.
    assert f"{BOX_NOTES['mask']} {report.MATCHES_WHOLE}" in lines


def test_the_sweep_judges_each_setting_by_its_own_runs_answers(tmp_path):
    report = geometry
    room = {"0-30": {"pairs": 10, "model": 50.0, "matches": 60.0, "averaged": 60.0, "both": 55.0},
            "90-180": {"pairs": 30, "model": 40.0, "matches": 5.0, "averaged": 5.0, "both": 44.0}}  # fmt: skip
    photo = {"0-30": {"pairs": 20, "model": 30.0, "matches": 0.0, "averaged": 0.0, "both": 28.5}}
    run = {"by_gap_answers": {"seen": {"room": room, "photo": photo}}, "seen": {"2": {"rot_acc@15": 47.0}}}
    run["meta"] = {"geometry_weight": 0.01, "geometry_ranking": "model", "geometry_min_mass": 0.05, "command": "c"}
    assert report.answer_misses(run) == (1, 1, 3)  # room 0-30 below the matches; photo 1.5 below the model
    assert report.served_gain(run, "room") == pytest.approx((5 * 10 + 4 * 30) / 40)
    path = tmp_path / "run.json"
    path.write_text(json.dumps(run))
    assert "| 0.01 | best | model | mass 0.05 within 30 deg | 47.00 | +4.2 | -1.5 | 2 of 3 | `c` |" in report.val_lines(
        [path], None, None
    )


def test_a_runs_veto_reads_as_its_mass_or_its_share_of_the_densest_region():
    report = geometry
    assert report.veto_cell({}) == "0"
    assert report.veto_cell({"geometry_min_ratio": 0.25}) == "0.25 of the densest within 30 deg"
    both = {"geometry_min_mass": 0.2, "geometry_min_ratio": 0.5, "geometry_model_radius": 15.0}
    assert report.veto_cell(both) == "mass 0.2 and 0.5 of the densest within 15 deg"


def test_the_geometry_page_names_the_box_mode_of_its_runs_and_refuses_a_mix(tmp_path, monkeypatch):
    report = geometry
    paths = {}
    for mode, accuracy in (("off", 20.0), ("only", 30.0), ("on", 30.0)):
        result = _gap_results(accuracy, accuracy, accuracy)["on"]
        result["by_gap_answers"] = {}
        result["meta"] = {"command": f"aden evaluate --geometry {mode}", "seconds": 1, "checkpoint": "c", "data": "d",
                          "split": "test", "max_sequences": 3, "hardware": "h", "geometry_weight": 0.01}  # fmt: skip
        paths[mode] = tmp_path / f"{mode}.json"
        paths[mode].write_text(json.dumps(result))
    out = tmp_path / "geometry.md"
    argv = ["geometry_report.py", "--out", str(out)] + [f"--{m}={p}" for m, p in paths.items()]
    monkeypatch.setattr("sys.argv", argv)
    assert report.main() == 0
    assert f"\n\n{BOX_NOTES['mask']} {report.MATCHES_WHOLE}\n\n## The bar (issue 30)" in out.read_text()
    photos = json.loads(paths["only"].read_text())
    photos["meta"]["boxes"] = "none"  # the matches alone on other crops: not the same sets
    paths["only"].write_text(json.dumps(photos))
    with pytest.raises(ValueError, match="different box modes"):
        report.main()


def test_the_symmetry_section_names_its_runs_box_mode():
    report = symmetry
    before = {"meta": {"command": "aden evaluate"}, "symmetry": {}}  # before --boxes: the mask box
    assert BOX_NOTES["mask"] in report.section(before)
    photos = {"meta": {"command": "aden evaluate --boxes none", "boxes": "none"}, "symmetry": {}}
    assert BOX_NOTES["none"] in report.section(photos)
