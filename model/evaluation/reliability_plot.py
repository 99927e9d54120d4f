"""The reliability diagram of an evaluation's "calibration" record: accuracy against confidence, bin by bin.

Two panels, the top-1's confidence (mass_within_15deg) and the top mode's probability; one curve per temperature
(raw softmax, calibrated), each bin a dot of area ~ its share of the images; a calibrated model lies on the diagonal.
"""

from __future__ import annotations

from pathlib import Path

PANELS = (
    ("top1", "top-1: mass within 15° vs top-1 within 15°"),
    ("mode", "top mode: probability vs its pose within 15°"),
)


def reliability_diagram(calibration: dict, out: Path, title: str = "") -> Path:
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    if not calibration:
        raise ValueError("no calibration record to draw (evaluate with the discriminator's ranking)")
    figure, axes = plt.subplots(1, 2, figsize=(10, 4.8), dpi=110)
    colours = plt.get_cmap("tab10")
    for ax, (key, label) in zip(axes, PANELS, strict=True):
        ax.plot([0, 1], [0, 1], color="grey", linestyle="--", linewidth=1, label="calibrated")
        for n, (name, entry) in enumerate(calibration.items()):
            bins = [b for b in entry[key]["bins"] if b["count"]]
            total = sum(b["count"] for b in bins)
            x = [b["confidence"] for b in bins]
            y = [b["accuracy"] for b in bins]
            sizes = [12 + 600 * b["count"] / total for b in bins]
            legend = f"{name} (T = {entry['temperature']:.3g}): ECE {entry[key]['ece']:.3f}"
            ax.plot(x, y, color=colours(n), linewidth=1.2, label=legend)
            ax.scatter(x, y, s=sizes, color=colours(n), alpha=0.6, edgecolors="none")
        ax.set_xlim(0, 1)
        ax.set_ylim(0, 1)
        ax.set_aspect("equal")
        ax.set_xlabel("confidence (bin mean)")
        ax.set_ylabel("accuracy (share correct at 15°)")
        ax.set_title(label, fontsize=9)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8, loc="upper left")
    if title:
        figure.suptitle(title, fontsize=9)
    figure.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(out)
    plt.close(figure)
    return out
