"""Geometry-guided ranking (issue 18): ADen's hypotheses checked against the photos' matches.

For image i of a set (i >= 2; image 1 is the reference) and its evidence (model/multiview/evidence.py: the rotation
averaged over every trusted pair of the set, and the pairs of image i that agree with it; or, given one
PairGeometry, the pair (image 1, image i) alone):
- every hypothesis's log-probability gains `weight` times its truncated Sampson log-likelihood under the inlier
  matches of each of those pairs (a pair (i, j) sees the relative rotation the hypothesis implies with image j's
  averaged rotation), a match it puts behind either camera counted as a mismatch (model/two_view/epipolar.py), so
  hypotheses the matches refute sink. The model's log-probability
  is its logit over the checkpoint's temperature (model/calibration.py), so the logit gains temperature x weight x
  the log-likelihood: a calibrated model's flatter belief leaves the matches more say, and the weight means the
  same whatever scale a checkpoint's raw logits have;
- the averaged rotation (with one pair: its essential-matrix rotation) joins the hypotheses as a proposal, with
  the top hypothesis's translation (the matches fix a translation's direction only, not the service's
  object-centric scale), scored by the discriminator like the others.
- then the top hypothesis is refined on the pair (image 1, image i)'s inliers by a few robust Gauss-Newton steps
  (model/two_view/refine.py), where the evidence is that one pair.
An image without evidence (its pairs untrusted, or not connected to image 1) has a zero term and its proposal gets
probability 0, so the model's ranking of it stands unchanged.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import torch

from model.geometry import matrix_to_quaternion
from model.multiview.evidence import FrameEvidence, reference_evidence
from model.two_view.epipolar import PairGeometry, rotation_log_likelihood, supporting_matches
from model.two_view.refine import refine_rotation
from model.two_view.settings import GeometrySettings


@torch.no_grad()
def guide(
    model,
    outputs: dict,
    pairs: Sequence[Sequence[PairGeometry | FrameEvidence | None]],
    settings: GeometrySettings | None = None,
    temperature: float | torch.Tensor = 1.0,
) -> dict:
    """`outputs` of ADen.heads for B sets (M hypotheses an image); pairs[b][i]: image i's FrameEvidence, or the
    pair (image 1, image i) of set b, None for image 1, padding and images without evidence; `temperature`: the one
    the ranking divides the logits by. Returns new outputs with M + 1 hypotheses an image (the proposal last, with
    the top hypothesis's mixture scale where the model predicts scales) and the guided logits; the other keys
    unchanged."""
    settings = settings or GeometrySettings()
    pairs = [[as_evidence(item) for item in row] for row in pairs]
    if settings.min_model_mass > 0 or settings.min_model_ratio > 0:
        pairs = model_veto(outputs, pairs, settings, temperature)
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
        for i, evidence in enumerate(row):
            if evidence is not None:
                proposal_r[b, i, 0] = torch.as_tensor(evidence.rotation, dtype=proposal_r.dtype)
                trusted[b, i] = True
                reference = _reference_pair(evidence)
                if implied and reference is not None:  # the essential matrix's direction, top's baseline
                    baseline = (proposal_t[b, i, 0] - top_r[b, i, 0] @ first_t).norm()
                    direction = torch.as_tensor(reference.translation, dtype=proposal_t.dtype)
                    proposal_t[b, i, 0] = proposal_r[b, i, 0] @ first_t + baseline * direction
    proposal_logit = model.discriminator(outputs["features"].float(), proposal_r, proposal_t)  # (B, N, 1)
    all_r = torch.cat([rotations, proposal_r], dim=2)
    all_t = torch.cat([translations, proposal_t], dim=2)
    all_logits = torch.cat([logits, proposal_logit.masked_fill(~trusted[..., None], float("-inf"))], dim=2)
    bonus = torch.zeros_like(all_logits)
    for b, row in enumerate(pairs):
        for i, evidence in enumerate(row):
            if evidence is not None:
                hypotheses = all_r[b, i].double().numpy()
                reference = _reference_pair(evidence)
                relative_t = None
                if implied and reference is not None:  # X_i = R X_1 + (T - R T_1): each hypothesis's translation
                    relative_t = (all_t[b, i] - all_r[b, i] @ first_t).double().numpy()
                ll = sum(
                    rotation_log_likelihood(
                        backing.relative(hypotheses),
                        backing.pair,
                        settings.sigma_px / backing.pair.focal,
                        translations=relative_t,
                    )
                    for backing in evidence.pairs
                )
                bonus[b, i] = torch.from_numpy(np.asarray(ll)).to(bonus.dtype)
    guided_logits = all_logits + temperature * settings.weight * bonus
    # The model's own quaternions for its M hypotheses (a round trip through the matrix could flip a sign).
    all_q = torch.cat([outputs["pred_quaternions"].float(), matrix_to_quaternion(proposal_r)], dim=2)
    if settings.refine:
        all_r, all_q = _refine_top(all_r, all_q, guided_logits, pairs, settings)
    scales = outputs.get("pred_log_scales")
    if scales is not None:  # the proposal takes the top hypothesis's mixture scale, as it takes its translation
        scales = torch.cat([scales.float(), scales.float().gather(2, top[..., 0])], dim=2)
    guided = dict(outputs)
    guided.update(
        pred_rotations=all_r,
        pred_translations=all_t,
        pred_quaternions=all_q,
        pred_logits=guided_logits,
        pred_log_scales=scales,
        geometry_trusted=trusted,
    )
    return guided


def model_veto(
    outputs: dict,
    pairs: list[list[FrameEvidence | None]],
    settings: GeometrySettings,
    temperature: float | torch.Tensor,
) -> list[list[FrameEvidence | None]]:
    """`pairs` without the evidence the model does not believe: the tempered softmax's mass within
    settings.model_radius_deg of the evidence's rotation below settings.min_model_mass, or below
    settings.min_model_ratio times the most it puts that near any of its own hypotheses."""
    probabilities = torch.softmax(outputs["pred_logits"].float() / temperature, dim=-1)
    # Two rotations are within the radius where their quaternions' |dot| exceeds cos(radius / 2): the M x M case
    # is one matmul, 50x cheaper than geodesic distances of matrices.
    cos_half = math.cos(math.radians(settings.model_radius_deg) / 2)
    kept = []
    for b, row in enumerate(pairs):
        kept.append([])
        for i, evidence in enumerate(row):
            if evidence is not None:
                quaternions = outputs["pred_quaternions"][b, i].float()
                matched = matrix_to_quaternion(torch.as_tensor(evidence.rotation, dtype=torch.float32)[None])[0]
                mass = float(probabilities[b, i][(quaternions @ matched).abs() > cos_half].sum())
                densest = 0.0
                if settings.min_model_ratio > 0:
                    close = (quaternions @ quaternions.T).abs() > cos_half
                    densest = float((close.float() @ probabilities[b, i]).max())
                if mass < settings.min_model_mass or mass < settings.min_model_ratio * densest:
                    evidence = None
            kept[-1].append(evidence)
    return kept


def as_evidence(item: PairGeometry | FrameEvidence | None) -> FrameEvidence | None:
    """An image's evidence: a FrameEvidence as it is, one PairGeometry (image 1, image i) as its own."""
    if item is None or isinstance(item, FrameEvidence):
        return item
    return reference_evidence(item)


def evidence_support(rotation: np.ndarray, evidence: PairGeometry | FrameEvidence) -> int:
    """The inlier matches a photo's rotation explains, over every pair of its evidence (geometry_inliers)."""
    frame = as_evidence(evidence)
    if frame is None:
        return 0
    return sum(supporting_matches(backing.relative(rotation[None])[0], backing.pair) for backing in frame.pairs)


def _reference_pair(evidence: FrameEvidence) -> PairGeometry | None:
    """The pair (image 1, image i) when it is the image's only evidence (the one-pair path), else None."""
    return evidence.reference_pair


def _refine_top(rotations, quaternions, logits, pairs, settings: GeometrySettings):
    """The top hypothesis of every trusted image moved to fit its pair's inliers (refine_rotation), unless it is the
    proposal: the essential matrix's rotation is already MAGSAC++'s fit to the matches, and refining it again on a
    few inliers only moves it within their noise (on data v2's test split it moved right answers away)."""
    rotations, quaternions = rotations.clone(), quaternions.clone()
    top = logits.argmax(-1)
    proposal = rotations.shape[2] - 1
    for b, row in enumerate(pairs):
        for i, evidence in enumerate(row):
            pair = None if evidence is None else _reference_pair(evidence)
            if pair is not None and int(top[b, i]) != proposal:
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


def averaged_alone(evidence: Sequence[FrameEvidence | None]) -> np.ndarray:
    """(N, 3, 3) rotations relative to image 1 from the matches averaged over every pair of the set only: each
    reached image's averaged rotation, the identity elsewhere."""
    out = np.tile(np.eye(3), (len(evidence), 1, 1))
    for i, item in enumerate(evidence):
        if item is not None:
            out[i] = item.rotation
    return out
