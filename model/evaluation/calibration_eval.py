"""What `aden evaluate` and `aden calibrate` record about the probabilities, per non-reference image of each set.

With the answers of one ranking (the discriminator's, or a density ranking's), at each temperature asked for (the
raw softmax, the checkpoint's): the top-1's confidence, mass_within_15deg,
against whether the top-1 lies within 15 degrees of the truth; and the top mode's probability against whether its
representative does (model/modes.py, the service's own code path). For the temperature fit, also the raw logits and
which hypotheses lie within 15 degrees of the truth (model/calibration.py).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch

from model.calibration import CALIBRATION_DEG, ECE_BINS, auroc, expected_calibration_error, reliability_bins
from model.geometry import geodesic_distance
from model.postprocess import Ranking, rank_hypotheses

_LIMIT = math.radians(CALIBRATION_DEG)


class CalibrationRecorder:
    """`temperatures`: label -> T (e.g. {"raw": 1.0, "calibrated": 2.3}); the answers come from `ranking`
    (model/postprocess.py, at `candidates` for a density ranking); `keep_logits` keeps the raw logits for the fit."""

    def __init__(
        self,
        temperatures: dict[str, float],
        keep_logits: bool = False,
        ranking: Ranking = "discriminator",
        candidates: int | None = None,
    ) -> None:
        self.temperatures = dict(temperatures)
        self.keep_logits = keep_logits
        self.ranking, self.candidates = ranking, candidates
        keys = ("confidence", "top1_correct", "mode_probability", "mode_correct")
        self.rows: dict[str, dict[str, list[torch.Tensor]]] = {label: {k: [] for k in keys} for label in temperatures}
        self.logits: list[torch.Tensor] = []
        self.inside: list[torch.Tensor] = []

    def add(self, outputs: dict, mask: torch.Tensor, truths: Sequence[torch.Tensor]) -> None:
        """One batch of sets: the heads' outputs, the mask and each set's (n, 3, 3) true rotations relative to its
        image 1."""
        for label, temperature in self.temperatures.items():
            answers = rank_hypotheses(
                outputs, mask, 1, self.ranking, temperature=temperature, candidates=self.candidates
            )
            row = self.rows[label]
            for poses, truth in zip(answers, truths, strict=True):
                images = poses[1:]
                if not images:
                    continue
                best = torch.stack([image.best_rotation for image in images])
                modes = torch.stack([image.modes.rotations[0] for image in images])  # type: ignore[union-attr]
                row["confidence"].append(torch.tensor([image.mass_within_15deg for image in images]))
                row["mode_probability"].append(torch.stack([image.modes.probabilities[0] for image in images]))  # type: ignore[union-attr]
                row["top1_correct"].append(geodesic_distance(best, truth[1:].float()) < _LIMIT)
                row["mode_correct"].append(geodesic_distance(modes, truth[1:].float()) < _LIMIT)
        if self.keep_logits:
            for b, truth in enumerate(truths):
                n = len(truth)
                self.logits.append(outputs["pred_logits"][b, 1:n].float())
                rotations = outputs["pred_rotations"][b, 1:n].float()
                self.inside.append(geodesic_distance(rotations, truth[1:, None].float()) < _LIMIT)

    def fit_inputs(self) -> tuple[torch.Tensor, torch.Tensor]:
        """(I, M) raw logits and (I, M) near-truth flags of every recorded image."""
        if not self.logits:
            raise ValueError("nothing recorded: no set was evaluated")
        return torch.cat(self.logits), torch.cat(self.inside)

    def summary(self, bins: int = ECE_BINS) -> dict:
        """Per label: its temperature, the image count, and for "top1" and "mode": ECE, mean confidence, accuracy
        and the reliability bins."""
        out = {}
        for label, row in self.rows.items():
            if not row["confidence"]:
                continue
            entry: dict = {
                "temperature": self.temperatures[label],
                "images": int(sum(len(c) for c in row["confidence"])),
            }
            for name, conf, hit in (
                ("top1", "confidence", "top1_correct"),
                ("mode", "mode_probability", "mode_correct"),
            ):
                confidence = torch.cat(row[conf]).double().clamp(0.0, 1.0)
                correct = torch.cat(row[hit])
                entry[name] = {
                    "ece": expected_calibration_error(confidence, correct, bins),
                    "mean_confidence": float(confidence.mean()),
                    "accuracy": float(correct.double().mean()),
                    # right vs wrong top-1 told apart by the confidence; None while every answer is right or wrong
                    "auroc": None if math.isnan(area := auroc(confidence.numpy(), correct.numpy())) else area,
                    "bins": reliability_bins(confidence, correct, bins),
                }
            out[label] = entry
        return out
