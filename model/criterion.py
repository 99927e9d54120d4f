"""ADen's training losses (the paper's Sec. 3.4) and the supplement's KDE / MM likelihood variants.

    L = L_g + L_d
    L_g = sum_i  d(R*_i, R^_i) + |t*_i - t^_i|          over the hypothesis nearest the ground truth only
    L_d = -sum_i log p^(P*_i),  p^ = softmax over [x*_i, x_{i,1..K}]   negatives from noisy queries

Sums over images are taken as means over the real images of the batch (padding weighs nothing), so a
loss value does not depend on the batch size or on N.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from model.config import LossConfig
from model.density import kde_log_density, mixture_log_density
from model.generator import Hypotheses
from model.geometry import (
    geodesic_distance,
    geodesic_loss,
    matrix_to_quaternion,
    perturbed_rotations,
    random_rotations,
)


def translation_error(predicted: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Euclidean distance |t - t*| along the last axis, with a finite gradient at zero."""
    return ((predicted - target) ** 2).sum(-1).add(1e-12).sqrt()


@torch.no_grad()
def nearest_hypotheses(
    rotations: torch.Tensor,
    translations: torch.Tensor,
    gt_rotations: torch.Tensor,
    gt_translations: torch.Tensor,
    k: int | None,
    match_on: str = "rotation",
    translation_weight: float = 1.0,
) -> torch.Tensor:
    """Indices (B, N, k) of the k hypotheses nearest each image's ground truth, nearest first.

    Invariant: selection carries no gradient; only the selected hypotheses are then regressed, so the
    other M - k are free to cover other modes (the paper's defence against mode collapse).
    """
    cost = geodesic_distance(rotations, gt_rotations.unsqueeze(2))  # (B, N, M)
    if match_on == "pose":
        cost = cost + translation_weight * translation_error(translations, gt_translations.unsqueeze(2))
    num = cost.shape[-1] if k is None else min(k, cost.shape[-1])
    return cost.topk(num, dim=-1, largest=False).indices


def _gather(values: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """values (B, N, M, *rest), index (B, N, k) -> (B, N, k, *rest)."""
    rest = values.shape[3:]
    expanded = index.view(*index.shape, *([1] * len(rest))).expand(*index.shape, *rest)
    return values.gather(2, expanded)


def _gather_hypotheses(hypotheses: Hypotheses, index: torch.Tensor) -> Hypotheses:
    parts = (hypotheses.quaternions, hypotheses.rotations, hypotheses.translations)
    return Hypotheses(*(_gather(part, index) for part in parts))


def concatenate_hypotheses(first: Hypotheses, second: Hypotheses) -> Hypotheses:
    """The two sets side by side along the hypothesis axis (B, N, M1 + M2, ...)."""
    return Hypotheses(
        torch.cat([first.quaternions, second.quaternions], dim=2),
        torch.cat([first.rotations, second.rotations], dim=2),
        torch.cat([first.translations, second.translations], dim=2),
    )


def huber(distance: torch.Tensor, delta: float) -> torch.Tensor:
    """A distance made smooth below `delta` (Huber): x^2 / (2 delta) there, x - delta / 2 above, 0 disables it.

    A plain distance |x| has a unit gradient that flips sign at 0. Image 1's target is the identity in every set,
    so with a plain geodesic loss its term never leaves that kink: its gradient keeps a constant norm, dominates the
    clipped total and drowns the signal of the other images (measured: docs/learning.md, arm `reference`).
    """
    if delta <= 0:
        return distance
    return torch.where(distance < delta, 0.5 * distance**2 / delta, distance - 0.5 * delta)


def _masked_mean(per_image: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    return (per_image * weights).sum() / weights.sum().clamp_min(1.0)


class ADenCriterion(nn.Module):
    """Computes the losses of one batch: `criterion(model, outputs, batch)` -> dict of named scalars.

    `batch` holds ground truth "rotations" (B, N, 3, 3), "translations" (B, N, 3) and "mask" (B, N).
    It needs the model, not only its outputs, because the discriminator must also score the ground
    truth and the negatives, which the inference forward never sees.
    """

    def __init__(self, config: LossConfig) -> None:
        super().__init__()
        self.config = config

    def image_weights(self, mask: torch.Tensor) -> torch.Tensor:
        weights = mask.float()
        if not self.config.include_reference_image:
            weights[:, 0] = 0.0
        return weights

    def loss_generator(
        self, outputs: dict, gt_rotations, gt_translations, weights, topk="config", model: nn.Module | None = None
    ) -> torch.Tensor:
        """Regression of the `topk` nearest hypotheses (default: the config's; None: all of them).

        Outputs made without autograd (`ADen.heads(hypotheses_grad=False)`): the selected hypotheses are generated
        again, with autograd, from their queries alone (`model` is needed then). Same loss, same gradient, at the
        cost of k hypotheses per image instead of M.
        """
        cfg = self.config
        topk = cfg.generator_topk if topk == "config" else topk
        rotations, translations = outputs["pred_rotations"], outputs["pred_translations"]
        index = nearest_hypotheses(
            rotations,
            translations,
            gt_rotations,
            gt_translations,
            topk,
            cfg.match_on,
            cfg.translation_weight,
        )
        if rotations.requires_grad or model is None:
            rotations, translations = _gather(rotations, index), _gather(translations, index)
        else:
            selected = model.generator(outputs["features"], query_index=index)
            rotations, translations = selected.rotations, selected.translations
        rot_err = geodesic_loss(rotations, gt_rotations.unsqueeze(2))  # (B, N, k)
        trans_err = translation_error(translations, gt_translations.unsqueeze(2))
        rot_err = huber(rot_err, math.radians(cfg.smooth_below_deg))
        trans_err = huber(trans_err, cfg.smooth_below_translation)
        return _masked_mean((rot_err + cfg.translation_weight * trans_err).mean(-1), weights)

    def loss_translation(self, outputs: dict, gt_rotations, gt_translations, weights) -> torch.Tensor:
        """Translation of the rotation-nearest hypothesis: KDE / MM model rotations only."""
        translations = outputs["pred_translations"]
        index = nearest_hypotheses(outputs["pred_rotations"], translations, gt_rotations, gt_translations, 1)
        err = translation_error(_gather(translations, index), gt_translations.unsqueeze(2))
        err = huber(err, self.config.smooth_below_translation).mean(-1)
        return _masked_mean(self.config.translation_weight * err, weights)

    def negatives(self, model: nn.Module, outputs: dict) -> Hypotheses:
        """The discriminator's negatives, detached from the generator (its loss never moves them)."""
        cfg = self.config
        features = outputs["features"]
        generated = Hypotheses(outputs["pred_quaternions"], outputs["pred_rotations"], outputs["pred_translations"])
        batch, views, num_generated = generated.translations.shape[:3]
        # A random subset of the queries (num_negatives of them) when set; all M, the paper's, otherwise.
        subset = None
        if cfg.num_negatives is not None and cfg.num_negatives < num_generated:
            order = torch.rand(batch, views, num_generated, device=features.device).argsort(-1)
            subset = order[..., : cfg.num_negatives]
        clean = generated.detach() if subset is None else _gather_hypotheses(generated.detach(), subset)
        if cfg.negatives in ("noisy", "noisy+clean"):
            with torch.no_grad():
                noisy = model.generator(features, query_noise_std=cfg.query_noise_std, query_index=subset)
            return noisy if cfg.negatives == "noisy" else concatenate_hypotheses(noisy, clean)
        if cfg.negatives == "clean":
            return clean
        # Uniform random rotations, each paired with the translation of a random generated hypothesis.
        shape = (batch, views, cfg.num_random_negatives)
        rotations = random_rotations(shape).to(features)
        pick = torch.randint(num_generated, shape, device=features.device)
        translations = _gather(generated.translations.detach(), pick)
        return Hypotheses(matrix_to_quaternion(rotations), rotations, translations)

    def near_negatives(self, gt_rotations: torch.Tensor, gt_translations: torch.Tensor) -> Hypotheses:
        """The ground truth turned by 5 to near_negative_max_deg degrees, at its own translation (B, N, K, ...)."""
        cfg = self.config
        rotations = perturbed_rotations(gt_rotations, 5.0, cfg.near_negative_max_deg, cfg.near_negatives)
        translations = gt_translations.unsqueeze(2).expand(*rotations.shape[:3], 3)
        return Hypotheses(matrix_to_quaternion(rotations), rotations, translations)

    def loss_discriminator(self, model: nn.Module, outputs: dict, gt_rotations, gt_translations, weights):
        features = outputs["features"]
        negatives = self.negatives(model, outputs)
        if self.config.near_negatives:
            negatives = concatenate_hypotheses(negatives, self.near_negatives(gt_rotations, gt_translations))
        negative_logits = model.score(features, negatives)  # (B, N, K)
        if self.config.negative_exclusion_deg > 0:
            with torch.no_grad():
                too_close = geodesic_distance(negatives.rotations, gt_rotations.unsqueeze(2)).rad2deg()
                too_close = too_close < self.config.negative_exclusion_deg
            negative_logits = negative_logits.masked_fill(too_close, float("-inf"))
        gt_logits = model.discriminator(features, gt_rotations.unsqueeze(2), gt_translations.unsqueeze(2))
        all_logits = torch.cat([gt_logits, negative_logits], dim=-1)  # ground truth at index 0
        nll = torch.logsumexp(all_logits, dim=-1) - gt_logits.squeeze(-1)  # -log p^(P*)
        return _masked_mean(nll, weights)

    def loss_kde(self, outputs: dict, gt_rotations, weights) -> torch.Tensor:
        distances = geodesic_loss(outputs["pred_rotations"], gt_rotations.unsqueeze(2)).unsqueeze(-2)
        return _masked_mean(-kde_log_density(distances, self.config.kde_bandwidth).squeeze(-1), weights)

    def loss_mm(self, outputs: dict, gt_rotations, weights) -> torch.Tensor:
        distances = geodesic_loss(outputs["pred_rotations"], gt_rotations.unsqueeze(2)).unsqueeze(-2)
        log_weights = torch.log_softmax(outputs["pred_logits"], dim=-1)  # the discriminator's softmax
        scales = outputs.get("pred_log_scales")
        log_scales = scales if scales is not None else math.log(self.config.kde_bandwidth)
        return _masked_mean(-mixture_log_density(distances, log_weights, log_scales).squeeze(-1), weights)

    def forward(self, model: nn.Module, outputs: dict, batch: dict) -> dict[str, torch.Tensor]:
        gt_r, gt_t = batch["rotations"].to(outputs["features"]), batch["translations"].to(outputs["features"])
        weights = self.image_weights(batch["mask"])
        objective = self.config.objective
        if objective == "aden":
            losses = {
                "loss_generator": self.loss_generator(outputs, gt_r, gt_t, weights, model=model),
                "loss_discriminator": self.loss_discriminator(model, outputs, gt_r, gt_t, weights),
            }
        elif objective == "kde":
            losses = {"loss_kde": self.loss_kde(outputs, gt_r, weights)}
        elif objective == "mm":
            losses = {"loss_mm": self.loss_mm(outputs, gt_r, weights)}
        elif objective == "regression":
            losses = {"loss_generator": self.loss_generator(outputs, gt_r, gt_t, weights, topk=None)}
        else:
            raise ValueError(f"unknown objective {objective!r}")
        if "aux_rotations" in outputs:
            auxiliary = {"pred_rotations": outputs["aux_rotations"], "pred_translations": outputs["aux_translations"]}
            loss = self.loss_generator(auxiliary, gt_r, gt_t, weights, topk=1)
            losses["loss_aux"] = self.config.aux_weight * loss
        if objective in ("kde", "mm"):
            losses["loss_translation"] = self.loss_translation(outputs, gt_r, gt_t, weights)
        losses["loss"] = sum(losses.values())
        losses.update(rotation_errors(outputs, gt_r, weights))
        return losses


@torch.no_grad()
def rotation_errors(outputs: dict, gt_rotations: torch.Tensor, weights: torch.Tensor) -> dict[str, torch.Tensor]:
    """Monitoring, in degrees: the best of the M hypotheses (generator) and the top-ranked one (discriminator)."""
    errors = geodesic_distance(outputs["pred_rotations"], gt_rotations.unsqueeze(2)).rad2deg()  # (B, N, M)
    top1 = errors.gather(-1, outputs["pred_logits"].argmax(-1, keepdim=True)).squeeze(-1)
    return {
        "best_of_m_error_deg": _masked_mean(errors.min(-1).values, weights),
        "top1_error_deg": _masked_mean(top1, weights),
    }
