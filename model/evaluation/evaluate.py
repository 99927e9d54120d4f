"""The paper's test protocol on a CO3D v2 root: N = 2..8 (or any), 5 fixed orders, seen and unseen categories.

Per category and N, errors are pooled over every set (sequences x orders) and every ordered pair; the
category accuracies are then averaged (RelPose++'s and ADen's reporting). Camera centres likewise.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

import torch
from tqdm import tqdm

from model.data.co3d import CO3DDataset
from model.evaluation.metrics import (
    CENTRE_THRESHOLDS,
    ROTATION_THRESHOLDS_DEG,
    accuracy,
    camera_centre_errors,
    pairwise_rotation_errors,
)
from model.inference import PosePredictor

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


def evaluate_category(
    predictor: PosePredictor,
    root: Path,
    category: str,
    n_values: Sequence[int],
    num_orders: int = 5,
    batch_sets: int = 8,
) -> dict[int, dict[str, torch.Tensor]]:
    """Per N: every rotation-pair error (degrees) and camera-centre error (scene-scale fraction) of a category.

    The index is built once (at the largest N); a set of size N is the first N frames of each fixed order.
    """
    dataset = CO3DDataset(root, [category], "test", predictor.config.image_size, max(n_values), num_orders=num_orders)
    results = {}
    for n in n_values:
        rotation_errors, centre_errors = [], []
        sets = [(s, order[:n]) for s, orders in enumerate(dataset.orders) for order in orders]
        for start in range(0, len(sets), batch_sets):
            items = [dataset.get_set(s, ids) for s, ids in sets[start : start + batch_sets]]
            answers = predictor.predict_prepared([(i["images"], i["crop_params"]) for i in items], top_k=1)
            for item, poses in zip(items, answers, strict=True):
                r = torch.stack([p.best_rotation for p in poses])
                t = torch.stack([p.best_translation for p in poses])
                rotation_errors.append(pairwise_rotation_errors(r, item["rotations"]))
                centre_errors.append(camera_centre_errors(r, t, item["rotations"], item["translations"]))
        if sets:
            results[n] = {"rotation": torch.cat(rotation_errors), "centre": torch.cat(centre_errors), "sets": len(sets)}
    return results


def summarise(errors: dict[str, torch.Tensor]) -> dict[str, float]:
    row = {f"rot_acc@{k}": accuracy(errors["rotation"], k) for k in ROTATION_THRESHOLDS_DEG}
    row.update({f"cc_acc@{k}": accuracy(errors["centre"], k) for k in CENTRE_THRESHOLDS})
    row["sets"] = int(errors["sets"])
    return row


def evaluate(
    predictor: PosePredictor,
    root: str | Path,
    categories: Sequence[str],
    n_values: Sequence[int] = tuple(range(2, 9)),
    num_orders: int = 5,
    progress: bool = True,
) -> dict:
    """{"per_category": {cat: {N: row}}, "seen"/"unseen": {N: category-averaged row}}."""
    root = Path(root)
    per_category: dict[str, dict[int, dict[str, float]]] = {}
    for category in tqdm(categories, desc="evaluate", disable=not progress, dynamic_ncols=True):
        errors = evaluate_category(predictor, root, category, n_values, num_orders)
        if errors:  # a category with no test sequence (all its objects in train) has nothing to report
            per_category[category] = {n: summarise(e) for n, e in errors.items()}
    results: dict = {"per_category": per_category}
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
