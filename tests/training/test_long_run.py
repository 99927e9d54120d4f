"""The multi-stretch run's ledger: it round-trips, and its stopping rule reads the learning curve as issue 29 says."""

import pytest

from model.training.long_run import CurvePoint, Ledger, curve_markdown, plateaued, rise_over_window


def point(hours: float, well_posed: float, phase: str = "warmup") -> CurvePoint:
    return CurvePoint(phase, int(hours * 1000), hours, {"well-posed": well_posed}, {}, "t", "host")


def test_the_ledger_round_trips_and_a_missing_one_starts_the_warm_start(tmp_path):
    path = tmp_path / "ledger.json"
    assert Ledger.load(path).phase == "warmup"
    ledger = Ledger("aden", {"warmup": 10, "aden": 2}, {"warmup": 7200.0, "aden": 60.0}, [point(2.0, 5.0)], ["e"])
    ledger.save(path)
    assert Ledger.load(path) == ledger
    assert Ledger.load(path).train_hours == pytest.approx(2.0 + 60 / 3600)


def test_an_unknown_phase_is_refused(tmp_path):
    path = tmp_path / "ledger.json"
    Ledger("sideways").save(path)
    with pytest.raises(ValueError, match="unknown phase"):
        Ledger.load(path)


def test_the_rule_waits_for_two_hours_of_the_phase():
    curve = [point(0.0, 1.0), point(1.0, 1.0), point(1.9, 1.0)]
    assert rise_over_window(curve, "warmup") is None
    assert not plateaued(curve, "warmup")


def test_a_rise_of_a_point_in_two_hours_goes_on_and_less_stops():
    rising = [point(0.0, 1.0), point(1.0, 1.5), point(2.0, 2.2)]
    assert rise_over_window(rising, "warmup") == pytest.approx((1.2, 2.0))
    assert not plateaued(rising, "warmup")
    flat = [point(0.0, 1.0), point(1.0, 1.5), point(2.0, 1.8)]
    assert plateaued(flat, "warmup")


def test_the_rule_compares_against_the_newest_point_two_hours_back_and_within_the_phase():
    # Early gains older than the window do not count; the other phase's points are not this phase's curve.
    curve = [point(0.0, 0.0), point(1.0, 10.0), point(3.0, 10.5), point(3.5, 50.0, "aden")]
    assert rise_over_window(curve, "warmup") == pytest.approx((0.5, 2.0))
    assert plateaued(curve, "warmup")
    assert rise_over_window(curve, "aden") is None


def test_the_curve_table_has_a_line_per_point_and_a_dash_for_a_missing_class():
    ledger = Ledger(curve=[point(0.5, 3.25), point(1.0, 4.0)])
    table = curve_markdown(ledger, ("well-posed", "symmetric"))
    lines = table.splitlines()
    assert len(lines) == 4
    assert lines[2] == "| warmup | 500 | 0.50 | 3.2 | - | - | - | t |"
