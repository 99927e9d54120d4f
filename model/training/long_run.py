"""The ledger of a training run that spans several stretches of work (issue 29, scripts/learn_e2e.py).

A stretch lasts a few hours and the machine may be new at the next one, so what the run needs to go on is committed:
its trained tensors (model/checkpoint.py, `save_trained_checkpoint`) and this ledger, a JSON file holding the phase
it is in, the steps and training seconds of each phase, the learning curve (a validation point every chunk of
training) and the decisions taken from it. Everything here is pure: reading, updating and rendering the ledger.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

PHASES = ("warmup", "aden", "done")
# The rule: go on while val top-1 rises by at least this many points per this many hours of training.
MIN_RISE_POINTS = 1.0
RISE_WINDOW_HOURS = 2.0


@dataclass
class CurvePoint:
    phase: str
    step: int  # the phase's optimiser steps so far
    train_hours: float  # the whole run's training hours so far (every phase)
    val: dict[str, float]  # top-1 Acc@15 by row ("well-posed", "symmetric", ...), held-out objects
    train: dict[str, float]  # the same on training sequences (the fit)
    when: str  # UTC time the point was measured
    host: str


@dataclass
class Ledger:
    phase: str = "warmup"
    steps: dict[str, int] = field(default_factory=dict)  # phase -> optimiser steps done
    seconds: dict[str, float] = field(default_factory=dict)  # phase -> training seconds
    curve: list[CurvePoint] = field(default_factory=list)
    events: list[str] = field(default_factory=list)  # decisions and resumes, in order, each with its figure

    @property
    def train_hours(self) -> float:
        return sum(self.seconds.values()) / 3600

    def save(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        partial = path.with_name(path.name + ".partial")
        partial.write_text(json.dumps(asdict(self), indent=2) + "\n")
        partial.replace(path)

    @classmethod
    def load(cls, path: Path) -> Ledger:
        if not path.is_file():
            return cls()
        raw = json.loads(path.read_text())
        raw["curve"] = [CurvePoint(**point) for point in raw.get("curve", [])]
        ledger = cls(**raw)
        if ledger.phase not in PHASES:
            raise ValueError(f"{path}: unknown phase {ledger.phase!r}")
        return ledger


def rise_over_window(curve: list[CurvePoint], phase: str, key: str = "well-posed") -> tuple[float, float] | None:
    """(points gained, hours) of val top-1 `key` over the last RISE_WINDOW_HOURS of `phase`'s training: the newest
    point against the newest one at least that long before it; None while the phase has not trained that long."""
    points = [p for p in curve if p.phase == phase and key in p.val]
    if not points:
        return None
    newest = points[-1]
    earlier = [p for p in points if newest.train_hours - p.train_hours >= RISE_WINDOW_HOURS]
    if not earlier:
        return None
    base = earlier[-1]
    return newest.val[key] - base.val[key], newest.train_hours - base.train_hours


def plateaued(curve: list[CurvePoint], phase: str, key: str = "well-posed") -> bool:
    """The issue's stopping rule: the phase's val top-1 rose by less than MIN_RISE_POINTS per RISE_WINDOW_HOURS."""
    rise = rise_over_window(curve, phase, key)
    if rise is None:
        return False
    gained, hours = rise
    return gained < MIN_RISE_POINTS * hours / RISE_WINDOW_HOURS


def curve_markdown(ledger: Ledger, rows: tuple[str, ...]) -> str:
    """The learning curve as a table: one line per validation point, val and train top-1 per row."""
    header = " | ".join(f"val {r}" for r in rows) + " | " + " | ".join(f"train {r}" for r in rows)
    lines = [
        f"| phase | step | training hours | {header} | measured |",
        "|---|---|---|" + "---|" * (2 * len(rows)) + "---|",
    ]
    for p in ledger.curve:
        cells = [_cell(p.val, r) for r in rows] + [_cell(p.train, r) for r in rows]
        lines.append(f"| {p.phase} | {p.step} | {p.train_hours:.2f} | " + " | ".join(cells) + f" | {p.when} |")
    return "\n".join(lines)


def _cell(figures: dict[str, float], row: str) -> str:
    return f"{figures[row]:.1f}" if row in figures else "-"  # a sample without that class's objects
