"""How strongly the matches guide the ranking (no OpenCV import: the CLI and the service read these)."""

from __future__ import annotations

from dataclasses import dataclass

# The log-probability bonus per unit of log-likelihood (the logit gains the checkpoint's temperature times it:
# model/two_view/guidance.py); `aden evaluate --geometry on --geometry-weight W` on the validation
# split is how it is chosen.
DEFAULT_WEIGHT = 0.2  # the best of 0.01, 0.05, 0.2 and 1.0 on data v2's val split (docs/geometry.md)
DEFAULT_SIGMA_PX = 2.0  # the matches' noise, pixels
GEOMETRY_MODES = ("off", "on", "only")  # the model alone, model + matches, matches alone


@dataclass(frozen=True)
class GeometrySettings:
    weight: float = DEFAULT_WEIGHT
    sigma_px: float = DEFAULT_SIGMA_PX
    refine: bool = True  # the top hypothesis refined on the matches (model/two_view/refine.py)
