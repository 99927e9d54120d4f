"""An object's rotational symmetry: the rotations about its centre that leave its appearance unchanged.

Four kinds: "none" (the pose can be seen: well-posed), "k-fold" (rotations by 2 pi m / k about an axis),
"continuous" (any rotation about an axis: a plain bowl) and "spherical" (any rotation: a plain ball).
Only symmetries about an axis through the centre are labelled: objects stand on a support seen in the
photos, so a flip that would put one upside down is not counted as an ambiguity.

A label is stored in a sequence's annotation record (key "symmetry") with its axis in the annotation's
world frame, so that a loader can turn it into each frame's camera axes with that frame's R alone.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

KINDS = ("none", "k-fold", "continuous", "spherical")


@dataclass(frozen=True)
class Symmetry:
    kind: str = "none"
    axis: tuple[float, float, float] = (0.0, 0.0, 1.0)  # object frame (z up) unless said otherwise
    order: int = 1  # k of a k-fold symmetry; 1 otherwise

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"symmetry kind {self.kind!r} unknown; choose one of {KINDS}")
        if self.kind == "k-fold" and self.order < 2:
            raise ValueError("a k-fold symmetry needs k >= 2")

    @property
    def well_posed(self) -> bool:
        """True when no rotation but the identity leaves the object unchanged."""
        return self.kind == "none"

    def record(self, object_to_world: np.ndarray | None = None) -> dict:
        """The annotation record; the axis taken into the world by the rotation part of `object_to_world`."""
        axis = np.asarray(self.axis, dtype=np.float64)
        if object_to_world is not None:
            axis = np.asarray(object_to_world)[:3, :3] @ axis
        axis = axis / np.linalg.norm(axis)
        return {"kind": self.kind, "order": int(self.order), "axis": [float(v) for v in axis]}

    @classmethod
    def from_record(cls, record: dict | None) -> Symmetry | None:
        """The label of an annotation record; None for records without one (old renders, real CO3D)."""
        if not record:
            return None
        return cls(record["kind"], tuple(float(v) for v in record.get("axis", (0, 0, 1))), int(record.get("order", 1)))


def symmetry_class(record: dict | None) -> str:
    """ "well-posed", "symmetric" or "unlabelled", the groups `aden evaluate` reports apart."""
    label = Symmetry.from_record(record)
    if label is None:
        return "unlabelled"
    return "well-posed" if label.well_posed else "symmetric"
