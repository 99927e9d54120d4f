"""Geometry-guided ranking (issue 18): ADen's hypotheses checked against the photos' matches.

For image i of a set (i >= 2; image 1 is the reference) and the pair (image 1, image i):
- every hypothesis's log-probability gains `weight` times its truncated Sampson log-likelihood under the pair's
  inlier matches, a match it puts behind either camera counted as a mismatch (model/two_view/epipolar.py), so
  hypotheses the matches refute sink. The model's log-probability
  is its logit over the checkpoint's temperature (model/calibration.py), so the logit gains temperature x weight x
  the log-likelihood: a calibrated model's flatter belief leaves the matches more say, and the weight means the
  same whatever scale a checkpoint's raw logits have;
- the pair's essential-matrix rotation joins the hypotheses as a proposal, with the top hypothesis's translation
  (the matches fix a translation's direction only, not the service's object-centric scale), scored by the
  discriminator like the others.
- then the top hypothesis is refined on the pair's inliers by a few robust Gauss-Newton steps
  (model/two_view/refine.py).
A pair with too few inliers is untrusted: its term is zero and its proposal gets probability 0, so the model's
ranking stands unchanged.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

from model.geometry import matrix_to_quaternion
from model.two_view.epipolar import PairGeometry, rotation_log_likelihood
from model.two_view.refine import refine_rotation
from model.two_view.settings import GeometrySettings


@torch.no_grad()
def guide(
    model,
    outputs: dict,
    pairs: Sequence[Sequence[PairGeometry | None]],
    settings: GeometrySettings | None = None,
    temperature: float = 1.0,
) -> dict:
    """`outputs` of ADen.heads for B sets (M hypotheses an image); pairs[b][i]: the pair (image 1, image i) of set
    b, None for image 1 and padding; `temperature`: the one the ranking divides the logits by. Returns new outputs
    with M + 1 hypotheses an image (the proposal last) and the guided logits; the other keys unchanged."""
    settings = settings or GeometrySettings()
    rotations = outputs["pred_rotations"].float()
    translations = outputs["pred_translations"].float()
    logits = outputs["pred_logits"].float()
    b_size, n_size, m = logits.shape
    proposal_r = rotations[:, :, :1].clone()  # placeholder where untrusted: hypothesis 0, probability 0
    top = logits.argmax(-1)[..., None, None]  # (B, N, 1, 1)
    proposal_t = translations.gather(2, top.expand(b_size, n_size, 1, 3))  # the top hypothesis's translation
    trusted = torch.zeros(b_size, n_size, dtype=torch.bool)
    implied = settings.translation == "hypothesis"
    first_t = torch.tensor([0.0, 0.0, 1.0])  # image 1's canonical translation (model/geometry.py canonical_pose)
    if implied:  # the top hypothesis's rotation, for its baseline
        top_r = rotations.gather(2, top[..., None].expand(b_size, n_size, 1, 3, 3))
    for b, row in enumerate(pairs):
        for i, pair in enumerate(row):
            if pair is not None and pair.trusted:
                proposal_r[b, i, 0] = torch.as_tensor(pair.rotation, dtype=proposal_r.dtype)
                trusted[b, i] = True
                if implied:  # the proposal's translation implies the essential matrix's direction, top's baseline
                    baseline = (proposal_t[b, i, 0] - top_r[b, i, 0] @ first_t).norm()
                    direction = torch.as_tensor(pair.translation, dtype=proposal_t.dtype)
                    proposal_t[b, i, 0] = proposal_r[b, i, 0] @ first_t + baseline * direction
    proposal_logit = model.discriminator(outputs["features"].float(), proposal_r, proposal_t)  # (B, N, 1)
    all_r = torch.cat([rotations, proposal_r], dim=2)
    all_t = torch.cat([translations, proposal_t], dim=2)
    all_logits = torch.cat([logits, proposal_logit.masked_fill(~trusted[..., None], float("-inf"))], dim=2)
    bonus = torch.zeros_like(all_logits)
    for b, row in enumerate(pairs):
        for i, pair in enumerate(row):
            if pair is not None and pair.trusted:
                relative_t = None
                if implied:  # X_i = R X_1 + (T - R T_1): the pair's translation each hypothesis implies
                    relative_t = (all_t[b, i] - all_r[b, i] @ first_t).double().numpy()
                ll = rotation_log_likelihood(
                    all_r[b, i].double().numpy(), pair, settings.sigma_px / pair.focal, translations=relative_t
                )
                bonus[b, i] = torch.from_numpy(ll).to(bonus.dtype)
    guided_logits = all_logits + temperature * settings.weight * bonus
    # The model's own quaternions for its M hypotheses (a round trip through the matrix could flip a sign).
    all_q = torch.cat([outputs["pred_quaternions"].float(), matrix_to_quaternion(proposal_r)], dim=2)
    if settings.refine:
        all_r, all_q = _refine_top(all_r, all_q, guided_logits, pairs, settings)
    guided = dict(outputs)
    guided.update(
        pred_rotations=all_r,
        pred_translations=all_t,
        pred_quaternions=all_q,
        pred_logits=guided_logits,
        pred_log_scales=None,
        geometry_trusted=trusted,
    )
    return guided


def _refine_top(rotations, quaternions, logits, pairs, settings: GeometrySettings):
    """The top hypothesis of every trusted image moved to fit its pair's inliers (refine_rotation), unless it is the
    proposal: the essential matrix's rotation is already MAGSAC++'s fit to the matches, and refining it again on a
    few inliers only moves it within their noise (on data v2's test split it moved right answers away)."""
    rotations, quaternions = rotations.clone(), quaternions.clone()
    top = logits.argmax(-1)
    proposal = rotations.shape[2] - 1
    for b, row in enumerate(pairs):
        for i, pair in enumerate(row):
            if pair is not None and pair.trusted and int(top[b, i]) != proposal:
                k = int(top[b, i])
                start = rotations[b, i, k].double().numpy()
                refined = refine_rotation(start, pair, settings.sigma_px)
                if refined is not start:
                    rotations[b, i, k] = torch.from_numpy(refined).to(rotations.dtype)
                    quaternions[b, i, k] = matrix_to_quaternion(rotations[b, i, k][None])[0]
    return rotations, quaternions


def matches_alone(pairs: Sequence[PairGeometry | None]) -> np.ndarray:
    """(N, 3, 3) rotations relative to image 1 from the matches only: the essential matrix's rotation of each
    trusted pair, the identity elsewhere (the baseline of a COLMAP-like two-view solver)."""
    out = np.tile(np.eye(3), (len(pairs), 1, 1))
    for i, pair in enumerate(pairs):
        if pair is not None and pair.trusted:
            out[i] = pair.rotation
    return out
