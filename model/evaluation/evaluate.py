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
from model.data.co3d import BoxMode, CO3DDataset, Preprocess
from model.data.symmetry import symmetry_class
from model.evaluation.calibration_eval import CalibrationRecorder
from model.evaluation.geometry_eval import by_gap
from model.evaluation.metrics import (
    CENTRE_THRESHOLDS,
    ROTATION_THRESHOLDS_DEG,
    accuracy,
    camera_centre_errors,
    pairwise_rotation_errors,
    pairwise_symmetric_rotation_errors,
    prior_rotation_errors,
    symmetric_errors_to_reference,
    symmetry_coverage,
)
from model.geometry import geodesic_distance
from model.grid_scoring import RotationGrid
from model.inference import PosePredictor, guided_or_plain, guided_ranking
from model.photo_crop import BoxFinding
from model.postprocess import Ranking
from model.two_view.settings import GeometrySettings

TOP_K = 5  # hypotheses per image kept for the best-of-top-k figure
# Per-pair errors kept for every set: the plain and symmetry-aware rotation errors, the prior's (the identity as
# every relative rotation) plain and symmetry-aware, the camera centres' and the best of the top k.
# best_of_m and the modes' keys are per non-reference image (relative to image 1), not per pair: the best of all M
# hypotheses, the best mode up to the object's symmetry, the share of the equivalent rotations the modes cover, and
# whether the image was flagged symmetric (model/modes.py).
_PAIR_KEYS = (
    "rotation",
    "rotation_sym",
    "prior",
    "prior_sym",
    "centre",
    "top_k",
    "best_of_m",
    "modes_sym",
    "mode_coverage",
    "symmetric_flag",
)
# With geometry on, each pair's errors under the four answers of one run (the model alone, each photo's pair with
# image 1 alone, the rotations averaged over every pair alone, and the served combination), and whether the pair is
# anchored (both its images image 1 or reached by the matches): what by_gap_answers and by_gap_anchoring split.
_ANCHORING_KEYS = ("rotation_model", "rotation_matches", "rotation_averaged", "anchored")
_ANSWERS = {
    "model": "rotation_model",
    "matches": "rotation_matches",
    "averaged": "rotation_averaged",
    "both": "rotation",
}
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

    It also times the heads (generation + scoring), the part whose cost depends on the number of hypotheses, and
    the ranking (softmax, top-k, the modes of model/modes.py), the service's post-processing.
    """

    def __init__(self, num_hypotheses: int | None = None, grid: RotationGrid | None = None) -> None:
        if num_hypotheses is not None and grid is not None:
            raise ValueError("choose generated hypotheses or a grid, not both")
        self.num_hypotheses, self.grid = num_hypotheses, grid
        self.head_seconds, self.head_sets = 0.0, 0
        self.rank_seconds = 0.0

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

    def rank(self, predictor: PosePredictor, outputs: dict, mask: torch.Tensor, ranking: Ranking | None = None) -> list:
        started = time.perf_counter()
        answers = predictor.rank(outputs, mask, TOP_K, ranking)
        self.rank_seconds += time.perf_counter() - started
        return answers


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
    geometry: str = "off",
    geometry_settings: GeometrySettings | None = None,
    recorder: CalibrationRecorder | None = None,
    symmetry_classes: Sequence[str] | None = None,
    boxes: BoxMode = "mask",
    finder: BoxFinding | None = None,
    box_stats: BoxStats | None = None,
) -> dict[int, dict]:
    """Per N: every rotation-pair error (degrees) and camera-centre error (scene-scale fraction) of a category,
    and the same per symmetry class of the objects ("by_class": well-posed, symmetric, unlabelled).

    The index is built once (at the largest N); a set of size N is the first N frames of each fixed order.
    A frame's backbone feature depends on that frame alone, so it is computed once per sequence and
    reused by every set that holds the frame (35 sets per sequence for N = 2..8): the same numbers as
    running each set end to end, several times faster.

    `geometry`: "off" (the model alone), "on" (its hypotheses guided by the photos' matches, model/two_view) or
    "only" (the matches alone: each image's essential-matrix rotation to image 1, the identity when untrusted).
    `recorder` (model/evaluation/calibration_eval.py), when given, records every set's probabilities.
    `symmetry_classes`, when given, keeps only the sequences of those classes ("symmetric", "well-posed");
    `max_sequences` then counts the kept ones.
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
        boxes=boxes,
        finder=finder,
    )
    keys = (*_PAIR_KEYS, *(_ANCHORING_KEYS if geometry == "on" else ()), "class", "backdrop")
    errors: dict[int, dict[str, list]] = {n: {key: [] for key in keys} for n in n_values}
    kept = [
        s
        for s in range(len(dataset.orders))
        if symmetry_classes is None or symmetry_class(dataset.sequences[s].symmetry) in symmetry_classes
    ]
    for s in kept[:max_sequences]:
        orders = dataset.orders[s]
        backdrop = backdrop_style(Path(root), category, dataset.sequences[s].name)
        frames = sorted({i for order in orders for i in order[: max(n_values)]})
        whole = dataset.get_set(s, frames)
        if box_stats is not None:
            box_stats.add(whole["object_boxes"], whole["mask_boxes"])
        slot = {frame: k for k, frame in enumerate(frames)}
        matches = None
        if geometry != "off":  # OpenCV only when asked for
            from model.evaluation.geometry_eval import SequenceMatches
            from model.two_view.guidance import averaged_alone, guide, matches_alone

            matches = SequenceMatches(Path(root), whole)
        with predictor.compute():  # fp32, or bf16 autocast (`aden evaluate --precision`)
            features = model.backbone(whole["images"].to(predictor.device)).float()  # (F, D_backbone)
        sets = [(n, [slot[i] for i in order[:n]]) for n in n_values for order in orders]
        for start in range(0, len(sets), batch_sets):
            chunk = sets[start : start + batch_sets]
            n_max = max(n for n, _ in chunk)
            mask = torch.zeros(len(chunk), n_max, dtype=torch.bool)
            tokens = features.new_zeros(len(chunk), n_max, features.shape[-1])
            crops = torch.zeros(len(chunk), n_max, 3)
            for b, (n, ids) in enumerate(chunk):
                mask[b, :n], tokens[b, :n], crops[b, :n] = True, features[ids], whole["crop_params"][ids]
            with predictor.compute():
                fused = model.fuse(tokens, crops.to(predictor.device), mask.to(predictor.device))
            with predictor.heads_compute():
                outputs = source(model, fused.float())
            outputs = {k: v.cpu() if torch.is_tensor(v) else v for k, v in outputs.items()}
            pairs = [matches.to_reference(ids, n_max) for _, ids in chunk] if matches is not None else None
            unguided = evidence = None
            if geometry == "on":  # as served: every pair of the set, the rotations averaged (service/geometry.py)
                guidance = geometry_settings or GeometrySettings()
                unguided = source.rank(predictor, outputs, mask)
                evidence = [matches.evidence(ids, n_max) for _, ids in chunk]
                outputs = guide(model, outputs, evidence, guidance, temperature=predictor.temperature)
            answers = source.rank(predictor, outputs, mask, guided_ranking(guidance) if geometry == "on" else None)
            if unguided is not None:  # as served: photos without trusted geometry ranked as without it
                trusted = outputs["geometry_trusted"]
                answers = [
                    guided_or_plain(a, u, trusted[b]) for b, (a, u) in enumerate(zip(answers, unguided, strict=True))
                ]
            truths = [
                normalize_cameras(whole["rotations"][ids].double(), whole["translations"][ids].double())
                for _, ids in chunk
            ]
            if recorder is not None:
                recorder.add(outputs, mask, [gt[0] for gt in truths])
            for b, ((n, ids), poses) in enumerate(zip(chunk, answers, strict=True)):
                gt_r, gt_t, _, _ = truths[b]
                r = torch.stack([p.best_rotation for p in poses])
                if geometry == "only":
                    r = torch.from_numpy(matches_alone(pairs[b][:n])).float()
                t = torch.stack([p.best_translation for p in poses])
                symmetry, axes = whole["symmetry"], whole["symmetry_axes"][ids]
                identity = torch.eye(3).expand(n, 3, 3)
                errors[n]["rotation"].append(pairwise_rotation_errors(r, gt_r.float()))
                errors[n]["rotation_sym"].append(pairwise_symmetric_rotation_errors(r, gt_r.float(), symmetry, axes))
                errors[n]["prior"].append(prior_rotation_errors(gt_r.float()))
                errors[n]["prior_sym"].append(
                    pairwise_symmetric_rotation_errors(identity, gt_r.float(), symmetry, axes)
                )
                errors[n]["centre"].append(camera_centre_errors(r, t, gt_r.float(), gt_t.float()))
                errors[n]["top_k"].append(best_of_top_k_errors(poses, gt_r.float()))
                errors[n]["best_of_m"].append(best_of_m_errors(outputs["pred_rotations"][b, 1:n], gt_r[1:].float()))
                for key, values in mode_figures(poses, gt_r, symmetry, axes).items():
                    errors[n][key].append(values)
                if unguided is not None and evidence is not None:
                    alone = torch.stack([p.best_rotation for p in unguided[b]])
                    matched = torch.from_numpy(matches_alone(pairs[b][:n])).float()
                    averaged = torch.from_numpy(averaged_alone(evidence[b][:n])).float()
                    errors[n]["rotation_model"].append(pairwise_rotation_errors(alone, gt_r.float()))
                    errors[n]["rotation_matches"].append(pairwise_rotation_errors(matched, gt_r.float()))
                    errors[n]["rotation_averaged"].append(pairwise_rotation_errors(averaged, gt_r.float()))
                    errors[n]["anchored"].append(anchored_pairs(evidence[b][:n]))
                errors[n]["class"].append(symmetry_class(symmetry))
                errors[n]["backdrop"].append(backdrop)
    return {n: _pooled(e) for n, e in errors.items() if e["rotation"]}


class BoxStats:
    """The boxes the crops were drawn around against the mask boxes, one entry per evaluated frame."""

    def __init__(self) -> None:
        self.ious: list[float] = []

    def add(self, used: torch.Tensor, masks: torch.Tensor) -> None:
        """(F, 4) boxes used and (F, 4) mask boxes of one sequence's frames."""
        from model.box_finder.locate import box_iou

        self.ious += [box_iou(tuple(u.tolist()), tuple(m.tolist())) for u, m in zip(used, masks, strict=True)]

    def summary(self) -> dict[str, float | int]:
        if not self.ious:
            return {}
        ious = torch.tensor(self.ious)
        return {
            "frames": len(self.ious),
            "iou_mean": float(ious.mean()),
            "iou_median": float(ious.median()),
            "iou_at_least_0.5": float((ious >= 0.5).float().mean()),
            "iou_at_least_0.75": float((ious >= 0.75).float().mean()),
        }


def backdrop_style(root: Path, category: str, sequence: str) -> str:
    """What surrounds the object in a data-v2 render (its render.json): "room" (a scene the cameras move in, so
    its background matches between views), "photo" (a panned photo) or "flat"; "unknown" elsewhere (CO3D)."""
    sidecar = root / category / sequence / "render.json"
    if not sidecar.is_file():
        return "unknown"
    return str(json.loads(sidecar.read_text()).get("scene", {}).get("style", "unknown"))


def _pooled(errors: dict[str, list]) -> dict:
    """Per-set error lists -> {key: all pairs, "sets": count, "by_class": {class: the same over its sets},
    "by_backdrop": {style: the same}}."""
    classes, backdrops = errors["class"], errors["backdrop"]

    keys = [key for key in errors if key not in ("class", "backdrop") and errors[key]]

    def pool(keep: list[bool]) -> dict:
        row = {key: torch.cat([e for e, k in zip(errors[key], keep, strict=True) if k]) for key in keys}
        return {**row, "sets": sum(keep)}

    by_class = {c: pool([x == c for x in classes]) for c in sorted(set(classes))}
    by_backdrop = {b: pool([x == b for x in backdrops]) for b in sorted(set(backdrops))}
    return {**pool([True] * len(classes)), "by_class": by_class, "by_backdrop": by_backdrop}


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


def mode_figures(poses: list, gt_rotations: torch.Tensor, symmetry: dict | None, axes: torch.Tensor) -> dict:
    """Per non-reference image i, from its modes (relative rotations to image 1, whose predicted pose is the
    identity): the best mode's symmetry-aware error (degrees), the share of the true R_1i's equivalent rotations
    within 15 degrees of a mode (model/evaluation/metrics.py symmetry_coverage), and the symmetric flag (0 or 1)."""
    truths = gt_rotations[1:].double() @ gt_rotations[0].double().T  # R_1i = R_i R_1^T
    best, coverage, flagged = [], [], []
    for i, image in enumerate(poses[1:], start=1):
        modes = image.modes.rotations if image.modes is not None else image.rotations[:1]
        best.append(symmetric_errors_to_reference(modes, truths[i - 1], symmetry, axes[i]).min())
        coverage.append(symmetry_coverage(modes, truths[i - 1], symmetry, axes[i]))
        flagged.append(float(image.symmetric))
    return {
        "modes_sym": torch.stack(best).float(),
        "mode_coverage": torch.tensor(coverage),
        "symmetric_flag": torch.tensor(flagged),
    }


def summarise(errors: dict[str, torch.Tensor]) -> dict[str, float]:
    row = {f"rot_acc@{k}": accuracy(errors["rotation"], k) for k in ROTATION_THRESHOLDS_DEG}
    row.update({f"cc_acc@{k}": accuracy(errors["centre"], k) for k in CENTRE_THRESHOLDS})
    row.update({f"top{TOP_K}_acc@{k}": accuracy(errors["top_k"], k) for k in ROTATION_THRESHOLDS_DEG})
    if "best_of_m" in errors:
        row.update({f"best_of_m_acc@{k}": accuracy(errors["best_of_m"], k) for k in ROTATION_THRESHOLDS_DEG})
    if "modes_sym" in errors:
        row["modes_sym_acc@15"] = accuracy(errors["modes_sym"], 15)
        row["mode_coverage"] = 100.0 * errors["mode_coverage"].mean().item()
        row["symmetric_flagged"] = 100.0 * errors["symmetric_flag"].mean().item()
    if "rotation_sym" in errors:
        row.update({f"sym_rot_acc@{k}": accuracy(errors["rotation_sym"], k) for k in ROTATION_THRESHOLDS_DEG})
        row.update({f"prior_rot_acc@{k}": accuracy(errors["prior"], k) for k in ROTATION_THRESHOLDS_DEG})
        row.update({f"prior_sym_rot_acc@{k}": accuracy(errors["prior_sym"], k) for k in ROTATION_THRESHOLDS_DEG})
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
    geometry: str = "off",
    geometry_settings: GeometrySettings | None = None,
    recorder: CalibrationRecorder | None = None,
    symmetry_classes: Sequence[str] | None = None,
    boxes: BoxMode = "mask",
    finder: BoxFinding | None = None,
) -> dict:
    """{"per_category": {cat: {N: row}}, "seen"/"unseen": {N: category-averaged row}, "heads": timing,
    "symmetry": {"seen"/"unseen": {class: {N: row pooled over the pairs of that class's sets}}}}.

    `max_sequences` keeps the first test sequences of each category (for the costly large grids);
    `symmetry_classes` only the sequences of those symmetry classes (a large sample of the symmetric objects).
    `preprocess="service"` crops the photo files as the service does (CO3DDataset, served_crop).
    `split`: "test"; "val" (calibration and early stopping on held-out objects); "train" (the overfitting check).
    "calibration": ECE and reliability bins of the raw softmax and of the predictor's temperature (when it has
    one), in the ranking the answers came from, for generated hypotheses (model/evaluation/calibration_eval.py);
    `recorder` replaces the default one (`aden calibrate` keeps the logits).
    """
    root = Path(root)
    source = source or HypothesisSource()
    if recorder is None and source.grid is None:
        # The probabilities as served: guided photos in the guided ranking, the others in the predictor's.
        guided = guided_ranking(geometry_settings or GeometrySettings()) if geometry == "on" else None
        ranking = guided or predictor.ranking
        temperatures = {"raw": 1.0}
        if predictor.temperature != 1.0:
            temperatures["calibrated"] = predictor.temperature
        recorder = CalibrationRecorder(temperatures, ranking=ranking, candidates=predictor.candidates)
    per_category: dict[str, dict[int, dict[str, float]]] = {}
    pooled: dict[str, dict] = {}
    box_stats = BoxStats()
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
            geometry=geometry,
            geometry_settings=geometry_settings,
            recorder=recorder,
            symmetry_classes=symmetry_classes,
            boxes=boxes,
            finder=finder,
            box_stats=box_stats,
        )
        if errors:  # a category with no test sequence (all its objects in train) has nothing to report
            per_category[category] = {n: summarise(e) for n, e in errors.items()}
            pooled[category] = errors
    results: dict = {
        "per_category": per_category,
        "hypotheses": source.describe(),
        "head_ms_per_set": 1000 * source.head_seconds / max(1, source.head_sets),
        "rank_ms_per_set": 1000 * source.rank_seconds / max(1, source.head_sets),
        "temperature": predictor.temperature,
        "ranking": predictor.ranking,
        "candidates": predictor.candidates,
        "calibration": recorder.summary() if recorder is not None else {},
        "boxes": {"mode": boxes, **box_stats.summary()},
        "split": split,
        "geometry": geometry,
        "symmetry": {},
        "by_gap": {},
        "by_gap_backdrop": {},
        "by_gap_anchoring": {},
        "by_gap_answers": {},
    }
    for group, members in category_splits(root, list(per_category)).items():
        if not members:
            continue
        results[group] = {}
        for n in n_values:
            rows = [per_category[c][n] for c in members]
            averaged = {k: sum(r[k] for r in rows) / len(rows) for k in rows[0] if k != "sets"}
            averaged["sets"] = sum(r["sets"] for r in rows)
            averaged["categories"] = len(rows)
            results[group][n] = averaged
        results["symmetry"][group] = _by_class(pooled, members, n_values)
        results["by_gap"][group] = _by_gap(pooled, members, n_values)
        results["by_gap_backdrop"][group] = _by_gap_backdrop(pooled, members, n_values)
        if geometry == "on":
            results["by_gap_anchoring"][group] = _by_gap_anchoring(pooled, members, n_values)
            results["by_gap_answers"][group] = _by_gap_answers(pooled, members, n_values)
    return results


def _by_gap(pooled: dict[str, dict], members: list[str], n_values: Sequence[int]) -> dict:
    """{class: {bucket: row}}: top-1 accuracy by the true angle between the views (the prior's error is that
    angle), pairs pooled over N and the categories `members`."""
    return {
        cls: by_gap(torch.cat([r["rotation"] for r in rows]), torch.cat([r["prior"] for r in rows]))
        for cls, rows in _class_rows(pooled, members, n_values).items()
    }


def _class_rows(pooled: dict[str, dict], members: list[str], n_values: Sequence[int]) -> dict[str, list[dict]]:
    """{class: the pooled rows of that class, over the categories `members` and every N}."""
    classes = {c for category in members for n in n_values for c in pooled[category].get(n, {}).get("by_class", {})}
    return {
        cls: [
            pooled[c][n]["by_class"][cls]
            for c in members
            for n in n_values
            if cls in pooled[c].get(n, {}).get("by_class", {})
        ]
        for cls in sorted(classes)
    }


def _by_gap_anchoring(pooled: dict[str, dict], members: list[str], n_values: Sequence[int]) -> dict:
    """With geometry on: {class: {"anchored"/"unanchored": {bucket: {"pairs", "model", "matches", "both"}}}}, Acc@15
    of each class's pairs (well-posed, symmetric, unlabelled), pooled over N and `members`, split by whether both
    images of the pair are anchored to image 1 by trusted matches (anchored_pairs): where the matches speak, and
    where only the model (or the identity that matches alone falls back to) can."""
    out: dict[str, dict] = {}
    for cls, rows in _class_rows(pooled, members, n_values).items():
        rows = [r for r in rows if "anchored" in r]
        if not rows:
            continue
        gaps = torch.cat([r["prior"] for r in rows])
        anchored = torch.cat([r["anchored"] for r in rows])
        answers = {name: torch.cat([r[key] for r in rows]) for name, key in _ANSWERS.items()}
        out[cls] = {}
        for name, keep in (("anchored", anchored), ("unanchored", ~anchored)):
            buckets: dict[str, dict] = {}
            for answer, errors in answers.items():
                for bucket, row in by_gap(errors[keep], gaps[keep]).items():
                    buckets.setdefault(bucket, {"pairs": row["pairs"]})[answer] = row["rot_acc@15"]
            out[cls][name] = buckets
    return out


def _by_gap_answers(pooled: dict[str, dict], members: list[str], n_values: Sequence[int]) -> dict:
    """With geometry on: {backdrop: {bucket: {"pairs", "model", "matches", "averaged", "both"}}}, Acc@15 of every
    class's pairs pooled over N and `members`, under each answer of the run (_ANSWERS), by what surrounds the object."""
    rows_of: dict[str, list[dict]] = {}
    for c in members:
        for n in n_values:
            for style, row in pooled[c].get(n, {}).get("by_backdrop", {}).items():
                if "rotation_averaged" in row:
                    rows_of.setdefault(style, []).append(row)
    out: dict[str, dict] = {}
    for style, rows in sorted(rows_of.items()):
        gaps = torch.cat([r["prior"] for r in rows])
        buckets: dict[str, dict] = {}
        for answer, key in _ANSWERS.items():
            for bucket, row in by_gap(torch.cat([r[key] for r in rows]), gaps).items():
                buckets.setdefault(bucket, {"pairs": row["pairs"]})[answer] = row["rot_acc@15"]
        out[style] = buckets
    return out


def anchored_pairs(evidence: Sequence) -> torch.Tensor:
    """(N (N - 1),) bool over a set's ordered pairs, in pairwise_rotation_errors' order: both images anchored to image
    1 (image 1 itself, or reached by the matches: its FrameEvidence, or its pair with image 1 trusted), so that the
    matches alone fix their relative rotation."""
    anchored = torch.tensor([True] + [item is not None and getattr(item, "trusted", True) for item in evidence[1:]])
    both = anchored[:, None] & anchored[None, :]
    return both[~torch.eye(len(anchored), dtype=torch.bool)]


def _by_gap_backdrop(pooled: dict[str, dict], members: list[str], n_values: Sequence[int]) -> dict:
    """{backdrop: {bucket: row}}: as _by_gap, every object class together, by what surrounds the object (the
    geometry bar asks about renders whose backgrounds do not belong to one scene apart)."""
    out: dict[str, dict] = {}
    rows_of: dict[str, list[dict]] = {}
    for c in members:
        for n in n_values:
            for style, row in pooled[c].get(n, {}).get("by_backdrop", {}).items():
                rows_of.setdefault(style, []).append(row)
    for style, rows in sorted(rows_of.items()):
        out[style] = by_gap(torch.cat([r["rotation"] for r in rows]), torch.cat([r["prior"] for r in rows]))
    return out


def _by_class(pooled: dict[str, dict], members: list[str], n_values: Sequence[int]) -> dict:
    """{class: {N: row}}: pairs pooled over the sets of that symmetry class in the categories `members`."""
    out: dict[str, dict] = {}
    for n in n_values:
        parts: dict[str, list[dict]] = {}
        for category in members:
            for cls, errors in pooled[category].get(n, {}).get("by_class", {}).items():
                parts.setdefault(cls, []).append(errors)
        for cls, rows in parts.items():
            merged = {key: torch.cat([r[key] for r in rows]) for key in _PAIR_KEYS}
            out.setdefault(cls, {})[n] = summarise({**merged, "sets": sum(r["sets"] for r in rows)})
    return out
