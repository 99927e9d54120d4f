"""What a capture session answers for each of its frames: the averaged rotation where the matches reach the frame,
ADen's hypotheses elsewhere, ranked together as one distribution.

For a frame in the first frame's component the averaged rotation (model/multiview/view_graph.py) joins ADen's M
hypotheses (the model's answer for the set [frame 0, this frame], all M of them, model/inference.py) with the
probability its support earns (`support_probability`), and ADen's hypotheses share the rest in proportion; its
translation is ADen's top one's (the matches fix a translation's direction only, not the object-centric scale).
A frame the matches do not reach keeps ADen's answer unchanged, and says so (`reached` False).
The joined distribution is over ADen's discriminator probabilities, and it is also the reached frame's ranking: its
M + 1 hypotheses are listed by it, so there a hypothesis's `probability` and `discriminator_probability` are the
same number (the averaged rotation's is its support's). The modes, the mass within 15 degrees and the symmetry flag
are computed over the M + 1 as for a unary answer.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from model.geometry import matrix_to_quaternion
from model.modes import image_modes, looks_symmetric, mass_within
from model.multiview.support import FrameSupport
from model.postprocess import ImagePoses, reference_poses

# The averaged rotation's probability, logistic in its support: log(1 + inliers of its backing pairs) and the
# pair count. Fit on the val split's dense walk-arounds (`make capture-eval`: `aden evaluate-capture --fit`, slopes
# L2-penalised; docs/capture.md). The pair count's slope is negative because the inliers are summed over the pairs:
# the same inliers spread over more pairs back each pair less.
SUPPORT_BIAS = -12.05
SUPPORT_PER_LOG_INLIERS = 2.96
SUPPORT_PER_PAIR = -0.51
MAX_SUPPORT_PROBABILITY = 0.995  # ADen keeps a say: a wrong loop closure can back a frame with many inliers


@dataclass(frozen=True)
class SupportModel:
    bias: float = SUPPORT_BIAS
    per_log_inliers: float = SUPPORT_PER_LOG_INLIERS
    per_pair: float = SUPPORT_PER_PAIR

    def probability(self, support: FrameSupport) -> float:
        """The probability that a frame's averaged rotation is within 15 degrees, from what backs it."""
        if support.pairs == 0:
            return 0.0
        z = self.bias + self.per_log_inliers * math.log1p(support.inliers) + self.per_pair * support.pairs
        return min(MAX_SUPPORT_PROBABILITY, 1.0 / (1.0 + math.exp(-z)))


@dataclass(frozen=True)
class FrameAnswer:
    """One frame's answer; `poses` is what a unary request would return for it (top_k hypotheses, modes)."""

    poses: ImagePoses
    reached: bool
    support: FrameSupport


def frame_answer(
    adan: ImagePoses,
    rotation: np.ndarray | None,
    support: FrameSupport,
    top_k: int,
    support_model: SupportModel | None = None,
) -> FrameAnswer:
    """`adan`: the model's ranked hypotheses for the frame, all M of them (top_k = M); `rotation`: the frame's
    averaged rotation, None where the matches do not reach it."""
    if rotation is None:
        return FrameAnswer(_top(adan, top_k), False, support)
    p = (support_model or SupportModel()).probability(support)
    r = torch.as_tensor(rotation, dtype=adan.rotations.dtype)[None]
    rotations = torch.cat([r, adan.rotations])
    quaternions = torch.cat([matrix_to_quaternion(r), adan.quaternions])
    translations = torch.cat([adan.translations[:1], adan.translations])
    belief = adan.discriminator_probabilities  # what the modes sum, not the ranking's shares
    probabilities = torch.cat([torch.tensor([p], dtype=belief.dtype), (1.0 - p) * belief])
    order = probabilities.argsort(descending=True, stable=True)
    rotations, quaternions = rotations[order], quaternions[order]
    translations, probabilities = translations[order], probabilities[order]
    modes = image_modes(quaternions[None], rotations[None], translations[None], probabilities[None])[0]
    mass = float(mass_within(quaternions[None], probabilities[None])[0])
    poses = ImagePoses(
        rotations[:top_k],
        quaternions[:top_k],
        translations[:top_k],
        probabilities[:top_k],
        probabilities[:top_k],
        modes=modes,
        mass_within_15deg=mass,
        symmetric=looks_symmetric(modes),
        geometry_inliers=support.inliers,
    )
    return FrameAnswer(poses, True, support)


def session_answers(
    adan: list[ImagePoses | None],
    rotations: np.ndarray,
    reached: np.ndarray,
    supports: list[FrameSupport],
    top_k: int,
    support_model: SupportModel | None = None,
) -> list[FrameAnswer]:
    """Every frame's answer: frame 0 the reference pose; adan[0] may be None."""
    answers = [FrameAnswer(reference_poses(), True, supports[0] if supports else FrameSupport())]
    for i in range(1, len(adan)):
        rotation = rotations[i] if reached[i] else None
        answers.append(frame_answer(adan[i], rotation, supports[i], top_k, support_model))
    return answers


def _top(poses: ImagePoses, k: int) -> ImagePoses:
    return ImagePoses(
        poses.rotations[:k],
        poses.quaternions[:k],
        poses.translations[:k],
        poses.probabilities[:k],
        poses.discriminator_probabilities[:k],
        modes=poses.modes,
        mass_within_15deg=poses.mass_within_15deg,
        symmetric=poses.symmetric,
        geometry_inliers=0,
    )
