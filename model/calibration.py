"""Calibration: the discriminator's softmax temperature, fitted on held-out sets, and the error it is judged by.

The temperature T divides the logits before the softmax over an image's M hypotheses. It is fitted by minimising
the mean negative log-likelihood of the event the service reports on: the truth lying within 15 degrees of the
model's hypotheses, -log sum_{j: d(R_j, R_true) < 15 deg} softmax(l / T)_j, over every non-reference image of the
held-out sets. That is the log score of a proper scoring rule (the model's probability of the ball around the
truth), so a model that knows where the truth is cannot gain by reporting anything but its belief. An image with
no hypothesis within 15 degrees of the truth has the same (infinite) loss at every T and is left out of the fit.

T = 1 is the raw softmax; T > 1 flattens it (an over-confident model), T < 1 sharpens it.
"""

from __future__ import annotations

import math

import torch

CALIBRATION_DEG = 15.0
ECE_BINS = 15
# Where the fit looks: wide enough for a discriminator that does not rank at all (T -> large, the softmax flattens
# towards the generator's own density) and for one far too timid.
TEMPERATURE_RANGE = (1e-2, 1e4)


def reliability_bins(confidences: torch.Tensor, correct: torch.Tensor, bins: int = ECE_BINS) -> list[dict]:
    """Equal-width bins of [0, 1] (1.0 falls in the last): per bin its bounds, count, mean confidence and accuracy
    (None for an empty bin)."""
    confidences, correct = confidences.double().flatten(), correct.double().flatten()
    if confidences.shape != correct.shape:
        raise ValueError(f"{confidences.numel()} confidences for {correct.numel()} outcomes")
    if confidences.numel() and not bool(((confidences >= 0) & (confidences <= 1)).all()):
        raise ValueError("confidences must lie in [0, 1]")
    index = (confidences * bins).long().clamp(max=bins - 1)
    out = []
    for b in range(bins):
        inside = index == b
        n = int(inside.sum())
        out.append(
            {
                "lower": b / bins,
                "upper": (b + 1) / bins,
                "count": n,
                "confidence": float(confidences[inside].mean()) if n else None,
                "accuracy": float(correct[inside].mean()) if n else None,
            }
        )
    return out


def expected_calibration_error(confidences: torch.Tensor, correct: torch.Tensor, bins: int = ECE_BINS) -> float:
    """ECE: sum over equal-width bins of (share of samples) x |accuracy - mean confidence| (Guo et al., 2017)."""
    total = confidences.numel()
    if total == 0:
        return float("nan")
    rows = reliability_bins(confidences, correct, bins)
    return sum(r["count"] / total * abs(r["accuracy"] - r["confidence"]) for r in rows if r["count"])


def auroc(scores, labels) -> float:
    """The probability that a right answer scores above a wrong one (ties count half): the Mann-Whitney statistic
    from average ranks, O(n log n). NaN when either class is empty."""
    import numpy as np

    scores = np.asarray(scores, dtype=np.float64).ravel()
    labels = np.asarray(labels, dtype=bool).ravel()
    right, wrong = int(labels.sum()), int((~labels).sum())
    if right == 0 or wrong == 0:
        return float("nan")
    order = np.argsort(scores, kind="mergesort")
    _, first, counts = np.unique(scores[order], return_index=True, return_counts=True)
    ranks = np.empty(len(scores))
    ranks[order] = np.repeat(first + (counts + 1) / 2, counts)  # 1-based, ties at their average rank
    return float((ranks[labels].sum() - right * (right + 1) / 2) / (right * wrong))


def region_nll(logits: torch.Tensor, inside: torch.Tensor, temperature: float) -> float:
    """Mean over images of -log(softmax(logits / T) summed over `inside`); (I, M) logits and bool, every row with at
    least one hypothesis inside."""
    scaled = logits.double() / temperature
    outside = torch.full_like(scaled, -math.inf)
    inner = torch.where(inside, scaled, outside)
    return float((scaled.logsumexp(-1) - inner.logsumexp(-1)).mean())


def fit_temperature(
    logits: torch.Tensor, inside: torch.Tensor, bounds: tuple[float, float] = TEMPERATURE_RANGE
) -> tuple[float, int]:
    """(T minimising region_nll, images used) for (I, M) logits and (I, M) `inside` (hypothesis near the truth).

    A grid over log T finds the basin (the loss need not be convex in T when several hypotheses are inside), then a
    golden-section search refines it to about 1e-4 in log T."""
    usable = inside.any(-1)
    logits, inside = logits[usable], inside[usable]
    if len(logits) == 0:
        raise ValueError("no image has a hypothesis within the calibration radius of its truth: nothing to fit")
    low, high = math.log(bounds[0]), math.log(bounds[1])

    def loss(log_t: float) -> float:
        return region_nll(logits, inside, math.exp(log_t))

    grid = [low + (high - low) * k / 120 for k in range(121)]
    best = min(range(len(grid)), key=lambda k: loss(grid[k]))
    a, b = grid[max(best - 1, 0)], grid[min(best + 1, len(grid) - 1)]
    ratio = (math.sqrt(5) - 1) / 2
    c, d = b - ratio * (b - a), a + ratio * (b - a)
    fc, fd = loss(c), loss(d)
    while b - a > 1e-4:
        if fc < fd:
            b, d, fd = d, c, fc
            c = b - ratio * (b - a)
            fc = loss(c)
        else:
            a, c, fc = c, d, fd
            d = a + ratio * (b - a)
            fd = loss(d)
    return math.exp((a + b) / 2), int(usable.sum())
