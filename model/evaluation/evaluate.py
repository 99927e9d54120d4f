"""The paper's test protocol on a CO3D v2 root: N = 2..8 (or any), 5 fixed orders, seen and unseen categories.

Per category and N, errors are pooled over every set (sequences x orders) and every ordered pair; the
category accuracies are then averaged (RelPose++'s and ADen's reporting). Camera centres likewise.
"""

from __future__ import annotations

import json
import time
from collections.abc import Sequence
from pathlib import Path

import torch
from tqdm import tqdm

from model.data.cameras import normalize_cameras
from model.data.co3d import CO3DDataset, Preprocess
from model.evaluation.metrics import (
    CENTRE_THRESHOLDS,
    ROTATION_THRESHOLDS_DEG,
    accuracy,
    camera_centre_errors,
    pairwise_rotation_errors,
)
from model.geometry import geodesic_distance
from model.grid_scoring import RotationGrid
from model.inference import PosePredictor
from model.postprocess import rank_hypotheses

TOP_K = 5  # hypotheses per image kept for the best-of-top-k figure
ERROR_KINDS = ("rotation", "centre", "top_k", "prior", "best_of_m")
# CO3D v2's held-out categories (shared/reference/protocol.md); rendered sets name theirs in dataset_card.json.
CO3D_UNSEEN = ("ball", "book", "couch", "frisbee", "hotdog", "kite", "remote", "sandwich", "skateboard", "suitcase")


def category_splits(root: str | Path, categories: Sequence[str]) -> dict[str, list[str]]:
    """{"seen": [...], "unseen": [...]} from the dataset card of `aden render`, else CO3D's own split."""
    card = Path(root) / "dataset_card.json"
    if card.is_file():
        listed = json.loads(card.read_text())["categories"]
        unseen = set(next((v for k, v in listed.items() if k.startswith("unseen")), []))
    else:
        unseen = set(CO3D_UNSEEN)
    return {
        "seen": [c for c in categories if c not in unseen],
        "unseen": [c for c in categories if c in unseen],
    }


class HypothesisSource:
    """Where the scored hypotheses come from: the generator (all M, or the first `num_hypotheses` of its
    queries, an inference-time subset for the sample-efficiency curve) or a uniform rotation grid.

    It also times the heads (generation + scoring), the part whose cost depends on the number of hypotheses.
    """

    def __init__(self, num_hypotheses: int | None = None, grid: RotationGrid | None = None) -> None:
        if num_hypotheses is not None and grid is not None:
            raise ValueError("choose generated hypotheses or a grid, not both")
        self.num_hypotheses, self.grid = num_hypotheses, grid
        self.head_seconds, self.head_sets = 0.0, 0

    def describe(self) -> str:
        if self.grid is not None:
            return f"grid:{self.grid.size}"
        return "generator" if self.num_hypotheses is None else f"generator:{self.num_hypotheses}"

    def __call__(self, model, features: torch.Tensor) -> dict:
        started = time.perf_counter()
        if self.grid is not None:
            outputs = self.grid.heads(model, features, keep=TOP_K)
        else:
            outputs = model.heads(features)
            if self.num_hypotheses is not None:
                outputs = {key: _first_hypotheses(key, value, self.num_hypotheses) for key, value in outputs.items()}
        self.head_seconds += time.perf_counter() - started
        self.head_sets += features.shape[0]
        return outputs


def _first_hypotheses(key: str, value, count: int):
    """Keeps hypotheses 0..count-1 of a (B, N, M, ...) output; the fused features pass through."""
    if key == "features" or value is None:
        return value
    return value[:, :, :count]


@torch.inference_mode()
def evaluate_category(
    predictor: PosePredictor,
    root: Path,
    category: str,
    n_values: Sequence[int],
    num_orders: int = 5,
    batch_sets: int = 16,
    source: HypothesisSource | None = None,
    max_sequences: int | None = None,
    preprocess: Preprocess = "recipe",
    split: str = "test",
) -> dict[int, dict[str, torch.Tensor]]:
    """Per N: every rotation-pair error (degrees) and camera-centre error (scene-scale fraction) of a category.

    The index is built once (at the largest N); a set of size N is the first N frames of each fixed order.
    A frame's backbone feature depends on that frame alone, so it is computed once per sequence and
    reused by every set that holds the frame (35 sets per sequence for N = 2..8): the same numbers as
    running each set end to end, several times faster. `split="train"` scores the training sequences with the
    same protocol (fixed orders, evaluation crops): the overfitting stage's figure.

    Beside the top-1 pairs: "prior", the identity rotation's pair errors (what a model that reads nothing scores
    when views are close), and "best_of_m", each non-reference image's best hypothesis relative to image 1.
    """
    model = predictor.model
    source = source or HypothesisSource()
    dataset = CO3DDataset(
        root,
        [category],
        split,
        predictor.config.image_size,
        max(n_values),
        jitter=False,
        fixed_orders=True,
        num_orders=num_orders,
        preprocess=preprocess,
    )
    errors: dict[int, dict[str, list]] = {n: {key: [] for key in ERROR_KINDS} for n in n_values}
    for s, orders in enumerate(dataset.orders[:max_sequences]):
        frames = sorted({i for order in orders for i in order[: max(n_values)]})
        whole = dataset.get_set(s, frames)
        slot = {frame: k for k, frame in enumerate(frames)}
        with predictor.compute():  # fp32, or bf16 autocast (`aden evaluate --precision`)
            features = model.backbone(whole["images"].to(predictor.device)).float()  # (F, D_backbone)
        sets = [(n, [slot[i] for i in order[:n]]) for n in n_values for order in orders]
        for start in range(0, len(sets), batch_sets):
            chunk = sets[start : start + batch_sets]
            n_max = max(n for n, _ in chunk)
            mask = torch.zeros(len(chunk), n_max, dtype=torch.bool)
            tokens = features.new_zeros(len(chunk), n_max, *features.shape[1:])
            crops = torch.zeros(len(chunk), n_max, 3)
            for b, (n, ids) in enumerate(chunk):
                mask[b, :n], tokens[b, :n], crops[b, :n] = True, features[ids], whole["crop_params"][ids]
            with predictor.compute():
                fused = model.fuse(tokens, crops.to(predictor.device), mask.to(predictor.device))
            with predictor.heads_compute():
                outputs = source(model, fused.float())
            outputs = {k: v.cpu() if torch.is_tensor(v) else v for k, v in outputs.items()}
            answers = rank_hypotheses(outputs, mask, TOP_K, predictor.ranking)
            for b, ((n, ids), poses) in enumerate(zip(chunk, answers, strict=True)):
                gt_r, gt_t, _, _ = normalize_cameras(
                    whole["rotations"][ids].double(), whole["translations"][ids].double()
                )
                r = torch.stack([p.best_rotation for p in poses])
                t = torch.stack([p.best_translation for p in poses])
                errors[n]["rotation"].append(pairwise_rotation_errors(r, gt_r.float()))
                errors[n]["centre"].append(camera_centre_errors(r, t, gt_r.float(), gt_t.float()))
                errors[n]["top_k"].append(best_of_top_k_errors(poses, gt_r.float()))
                errors[n]["prior"].append(pairwise_rotation_errors(torch.eye(3).expand(n, 3, 3), gt_r.float()))
                errors[n]["best_of_m"].append(best_of_m_errors(outputs["pred_rotations"][b, 1:n], gt_r[1:].float()))
    sets_per_n = len(dataset.orders[:max_sequences]) * num_orders
    return {
        n: {**{key: torch.cat(e[key]) for key in ERROR_KINDS}, "sets": sets_per_n}
        for n, e in errors.items()
        if e["rotation"]
    }


def best_of_m_errors(rotations: torch.Tensor, gt_rotations: torch.Tensor) -> torch.Tensor:
    """(N - 1, M, 3, 3) hypotheses of the non-reference images, (N - 1, 3, 3) truths -> (N - 1,) degrees: how close
    the best of all M comes (the generator's share; top-1 is the discriminator's pick among them)."""
    return geodesic_distance(rotations.float(), gt_rotations[:, None]).min(-1).values.rad2deg()


def best_of_top_k_errors(poses: list, gt_rotations: torch.Tensor) -> torch.Tensor:
    """Per non-reference image: the smallest error (degrees) of its top-k rotations relative to image 1.

    Not a protocol metric: it tells whether the truth is among the few modes ranked highest, which is
    what a multimodal answer offers on symmetric objects (where a top-1 metric must often miss).
    """
    errors = [geodesic_distance(image.rotations, gt_rotations[i]).min() for i, image in enumerate(poses) if i > 0]
    return torch.stack(errors).rad2deg()


def summarise(errors: dict[str, torch.Tensor]) -> dict[str, float]:
    row = {f"rot_acc@{k}": accuracy(errors["rotation"], k) for k in ROTATION_THRESHOLDS_DEG}
    row.update({f"cc_acc@{k}": accuracy(errors["centre"], k) for k in CENTRE_THRESHOLDS})
    row.update({f"top{TOP_K}_acc@{k}": accuracy(errors["top_k"], k) for k in ROTATION_THRESHOLDS_DEG})
    row.update({f"prior_acc@{k}": accuracy(errors["prior"], k) for k in ROTATION_THRESHOLDS_DEG})
    row.update({f"best_of_m_acc@{k}": accuracy(errors["best_of_m"], k) for k in ROTATION_THRESHOLDS_DEG})
    row["sets"] = int(errors["sets"])
    return row


def evaluate(
    predictor: PosePredictor,
    root: str | Path,
    categories: Sequence[str],
    n_values: Sequence[int] = tuple(range(2, 9)),
    num_orders: int = 5,
    progress: bool = True,
    source: HypothesisSource | None = None,
    max_sequences: int | None = None,
    preprocess: Preprocess = "recipe",
    split: str = "test",
) -> dict:
    """{"per_category": {cat: {N: row}}, "seen"/"unseen": {N: category-averaged row}, "heads": timing}.

    `max_sequences` keeps the first test sequences of each category (for the costly large grids).
    `preprocess="service"` crops the photo files as the service does (CO3DDataset, served_crop).
    """
    root = Path(root)
    source = source or HypothesisSource()
    per_category: dict[str, dict[int, dict[str, float]]] = {}
    for category in tqdm(categories, desc="evaluate", disable=not progress, dynamic_ncols=True):
        errors = evaluate_category(
            predictor,
            root,
            category,
            n_values,
            num_orders,
            source=source,
            max_sequences=max_sequences,
            preprocess=preprocess,
            split=split,
        )
        if errors:  # a category with no test sequence (all its objects in train) has nothing to report
            per_category[category] = {n: summarise(e) for n, e in errors.items()}
    results: dict = {
        "per_category": per_category,
        "hypotheses": source.describe(),
        "head_ms_per_set": 1000 * source.head_seconds / max(1, source.head_sets),
    }
    for split, members in category_splits(root, list(per_category)).items():
        if not members:
            continue
        results[split] = {}
        for n in n_values:
            rows = [per_category[c][n] for c in members]
            averaged = {k: sum(r[k] for r in rows) / len(rows) for k in rows[0] if k != "sets"}
            averaged["sets"] = sum(r["sets"] for r in rows)
            averaged["categories"] = len(rows)
            results[split][n] = averaged
    return results
