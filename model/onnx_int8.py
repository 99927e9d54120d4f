"""The backbone in int8: ONNX Runtime static quantization (QDQ, per-channel int8 weights, uint8 activations),
`aden quantize` (issue 47, item 2).

The int8 graph is the MobileNetV2 backbone alone (crops (F, 3, S, S) -> features (F, D), F dynamic), calibrated on
crops of data v2's **train** split (mask boxes, the training recipe's crops; never val or test). It is derived from
the checkpoint, so it lives in the graph cache beside the fp32 graphs (model/onnx_runtime.py), named by the
checkpoint's SHA-256, and its metadata records that digest: a graph made from other weights is refused.

The fusion and heads stay fp32 (ONNX Runtime's fp32 graph of them per set size): only the backbone was quantized
and measured. Whether int8 may serve is decided offline on real crops, not by the service's synthetic probe:
`aden evaluate` on data v2 val (seen and unseen categories) for ONNX Runtime fp32 and int8, then
`aden quantize --accept FP32.json INT8.json` writes the accuracy record beside the graph (int8 passes when its
Acc@15 is within ACCEPT_POINTS of fp32's on both). runtime auto considers int8 only where that record passes
(model/measured_choice.py); `--runtime onnxruntime --precision int8` serves it wherever the graph exists.
"""

from __future__ import annotations

import json
import logging
import os
import tempfile
import warnings
from collections.abc import Iterable, Mapping, Sequence
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from model.aden import ADen
from model.file_digest import file_sha256

log = logging.getLogger(__name__)
FORMAT = "aden-int8-backbone/1"
RECORD_FORMAT = "aden-int8-accuracy/1"
SOURCE_KEY = "source_sha256"  # the checkpoint file's SHA-256, in the int8 graph's metadata
ACCEPT_POINTS = 0.5  # int8's Acc@15 at most this many points below fp32's, seen and unseen (issue 47)
ACCURACY_KEY = "rot_acc@15"
CALIBRATION_CROPS = 128
FEATURES = "features"
REST_INPUT = "image_features"  # the fusion's input ("features" is taken by an output of the graph)


class Int8Unavailable(RuntimeError):
    """No usable int8 graph for this checkpoint in the cache (absent, or made from other weights)."""


def graph_path(cache_dir: Path, checkpoint_sha256: str) -> Path:
    return Path(cache_dir) / f"aden-backbone-int8-{checkpoint_sha256[:16]}.onnx"


def record_path(cache_dir: Path, checkpoint_sha256: str) -> Path:
    return Path(cache_dir) / f"int8-accuracy-{checkpoint_sha256[:16]}.json"


# ---------------------------------------------------------------------------------------------------------------
# Export and quantization


def export_backbone(model: ADen, path: Path) -> Path:
    """The fp32 backbone of `model` (eval mode, norms folded or not) as an ONNX graph with a dynamic batch."""
    size = model.config.image_size
    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the TorchScript exporter's deprecation notice
        torch.onnx.export(
            model.backbone.eval(),
            (torch.zeros(2, 3, size, size),),
            str(path),
            dynamo=False,
            input_names=["crops"],
            output_names=[FEATURES],
            dynamic_axes={"crops": {0: "crops"}, FEATURES: {0: "crops"}},
        )
    return path


def calibration_crops(root: str | Path, image_size: int, count: int = CALIBRATION_CROPS) -> np.ndarray:
    """`count` normalised crops (count, 3, S, S) from data v2's train split, spread over its categories and
    sequences: the first sequences of every category, four frames of each (mask boxes, the recipe's crops)."""
    from model.data.co3d import CO3DDataset
    from model.data.co3d_format import list_categories

    categories = list_categories(root)
    per_sequence = 4
    sequences = max(1, -(-count // (per_sequence * len(categories))))
    crops: list[torch.Tensor] = []
    for category in categories:
        try:
            data = CO3DDataset(root, [category], "train", image_size, per_sequence, jitter=False, fixed_orders=False)
        except (FileNotFoundError, ValueError) as error:  # a category without training sequences
            log.info("calibration: %s skipped (%s)", category, error)
            continue
        for s in range(min(sequences, len(data.sequences))):
            frames = np.linspace(0, len(data.sequences[s].frames) - 1, per_sequence).round().astype(int).tolist()
            crops.append(data.get_set(s, frames)["images"])
    if not crops:
        raise ValueError(f"no training crops under {root}: calibrate on a CO3D v2 root with a train split")
    every = torch.cat(crops)
    picks = torch.linspace(0, len(every) - 1, min(count, len(every))).round().long()
    return every[picks].float().numpy()


def quantize_backbone(model: ADen, calibration: np.ndarray, metadata: Mapping[str, str]) -> bytes:
    """The int8 QDQ graph of `model`'s backbone (per-channel int8 weights, uint8 activations, MinMax ranges from
    `calibration`, one crop a batch), `metadata` in its properties."""
    import onnx
    from onnxruntime.quantization import CalibrationDataReader, QuantFormat, QuantType, quantize_static
    from onnxruntime.quantization.shape_inference import quant_pre_process

    class Crops(CalibrationDataReader):
        def __init__(self) -> None:
            self._left = iter([{"crops": calibration[i : i + 1]} for i in range(len(calibration))])

        def get_next(self):
            return next(self._left, None)

    with tempfile.TemporaryDirectory() as folder:
        plain, prepared, quantized = (Path(folder) / name for name in ("f.onnx", "p.onnx", "q.onnx"))
        export_backbone(model, plain)
        quant_pre_process(str(plain), str(prepared))
        quantize_static(
            str(prepared),
            str(quantized),
            Crops(),
            quant_format=QuantFormat.QDQ,
            per_channel=True,
            weight_type=QuantType.QInt8,
            activation_type=QuantType.QUInt8,
        )
        graph = onnx.load(str(quantized))
    for key, value in metadata.items():
        graph.metadata_props.add(key=key, value=value)
    return graph.SerializeToString()


def build_int8_graph(
    model: ADen, checkpoint: Path, cache_dir: Path, data: str | Path, count: int = CALIBRATION_CROPS
) -> Path:
    """Quantizes `model` (loaded from `checkpoint`) calibrated on `data`'s train crops; writes the graph into
    `cache_dir` (atomically) and returns its path."""
    from model.fast_path import fold_batchnorm

    sha = file_sha256(checkpoint)
    model = model.eval()
    fold_batchnorm(model.backbone)
    calibration = calibration_crops(data, model.config.image_size, count)
    metadata = {
        "format": FORMAT,
        SOURCE_KEY: sha,
        "checkpoint": Path(checkpoint).name,
        "calibration": f"{len(calibration)} crops of {Path(data).name}'s train split (mask boxes)",
        "quantization": "onnxruntime quantize_static: QDQ, per-channel QInt8 weights, QUInt8 activations, MinMax",
        "written": datetime.now(timezone.utc).isoformat(timespec="seconds"),
    }
    graph = quantize_backbone(model, calibration, metadata)
    path = graph_path(cache_dir, sha)
    _write_atomically(path, graph)
    return path


# ---------------------------------------------------------------------------------------------------------------
# Loading


def _session(graph: str | bytes, threads: int, config: dict[str, str] | None = None):
    import onnxruntime

    from model.onnx_runtime import served_session_options

    return onnxruntime.InferenceSession(
        graph, served_session_options(threads, config), providers=["CPUExecutionProvider"]
    )


def load_int8_session(cache_dir: Path | None, checkpoint_sha256: str, threads: int, config: dict | None = None):
    """The int8 backbone's session for the checkpoint of that digest; Int8Unavailable where the cache has no graph
    made from it."""
    if cache_dir is None:
        raise Int8Unavailable("no graph cache folder: the int8 graph is built into one by `aden quantize`")
    path = graph_path(cache_dir, checkpoint_sha256)
    if not path.is_file():
        raise Int8Unavailable(f"no int8 graph of this checkpoint at {path}: run `aden quantize`")
    session = _session(str(path), threads, config)
    made_from = session.get_modelmeta().custom_metadata_map.get(SOURCE_KEY)
    if made_from != checkpoint_sha256:
        raise Int8Unavailable(f"{path.name} was made from other weights (sha256 {made_from}): run `aden quantize`")
    return session


class OnnxBackbone(nn.Module):
    """An ONNX Runtime backbone session as the model's backbone: (F, 3, S, S) crops -> (F, D) features (fp32).
    `aden evaluate --runtime onnxruntime` puts it in place of the torch backbone."""

    def __init__(self, session) -> None:
        super().__init__()
        self.session = session

    def forward(self, images: torch.Tensor, start_block: int = 0, matcher_maps=None) -> torch.Tensor:
        if start_block or matcher_maps is not None:
            raise ValueError("the ONNX Runtime backbone runs whole crops only")
        if len(images) == 0:
            raise ValueError("no crops")
        (features,) = self.session.run([FEATURES], {"crops": images.float().contiguous().cpu().numpy()})
        return torch.from_numpy(features)


def fp32_backbone_session(model: ADen, threads: int):
    """The fp32 backbone of `model` in ONNX Runtime (exported in memory): the reference int8 is measured against."""
    with tempfile.TemporaryDirectory() as folder:
        path = export_backbone(model, Path(folder) / "backbone.onnx")
        return _session(path.read_bytes(), threads)


# ---------------------------------------------------------------------------------------------------------------
# The served forward: int8 backbone, fp32 fusion and heads


class _ExportedRest(nn.Module):
    def __init__(self, model: ADen) -> None:
        super().__init__()
        self.model = model

    def forward(self, features: torch.Tensor, crop_params: torch.Tensor, mask: torch.Tensor):
        from model.onnx_runtime import OUTPUTS

        out = self.model.heads(self.model.fuse(features, crop_params, mask))
        return tuple(out[name] for name in OUTPUTS)


def export_rest(model: ADen, path: Path, views: int, feature_dim: int) -> Path:
    """The fp32 fusion and heads of `model` on sets of `views` features (B dynamic)."""
    from model.onnx_runtime import OUTPUTS, exporting

    features = torch.zeros(1, views, feature_dim)
    params = torch.tensor([0.0, 0.0, 2.0]).expand(1, views, 3).contiguous()
    mask = torch.ones(1, views, dtype=torch.bool)
    with exporting():
        torch.onnx.export(
            _ExportedRest(model).eval(),
            (features, params, mask),
            str(path),
            dynamo=False,
            input_names=[REST_INPUT, "crop_params", "mask"],
            output_names=list(OUTPUTS),
            dynamic_axes={name: {0: "sets"} for name in (REST_INPUT, "crop_params", "mask")},
        )
    return path


class Int8Forward:
    """The int8 backbone (read from the cache; Int8Unavailable without it) and the fp32 fusion and heads per set
    size in `views` (exported, or read from the same cache): (images, crop_params, mask) -> the prediction dict.
    Only the real images go through the backbone."""

    def __init__(
        self,
        model: ADen,
        threads: int,
        views: Iterable[int],
        cache_dir: Path | None,
        checkpoint_sha256: str,
        spin_config: dict[str, str] | None = None,
    ) -> None:
        from model.onnx_runtime import _writable, graph_key

        self.backbone = load_int8_session(cache_dir, checkpoint_sha256, threads, spin_config)
        size = model.config.image_size
        with torch.no_grad():
            dim = int(model.backbone(torch.zeros(1, 3, size, size)).shape[-1])
        self.rest = {}
        key = graph_key(model)
        with tempfile.TemporaryDirectory() as scratch:
            folder = _writable(cache_dir) or Path(scratch)
            for n in views:
                path = folder / f"aden-rest-fp32-{key}-{n}.onnx"
                if not path.is_file():
                    handle, temporary = tempfile.mkstemp(dir=folder, prefix=f".{path.name}-", suffix=".tmp")
                    os.close(handle)
                    try:
                        export_rest(model, Path(temporary), n, dim)
                        os.replace(temporary, path)
                    finally:
                        if os.path.exists(temporary):
                            os.unlink(temporary)
                self.rest[n] = _session(str(path), threads, spin_config)

    def __call__(self, images: torch.Tensor, crop_params: torch.Tensor, mask: torch.Tensor) -> dict:
        from model.onnx_runtime import OUTPUTS

        batch, views = images.shape[:2]
        if views not in self.rest:
            raise ValueError(f"no exported graph for sets of {views} images; exported: {sorted(self.rest)}")
        keep = mask.cpu().numpy()
        crops = images.float().contiguous().numpy()[keep]
        (real,) = self.backbone.run([FEATURES], {"crops": crops})
        features = np.zeros((batch, views, real.shape[-1]), dtype=np.float32)
        features[keep] = real
        feed = {REST_INPUT: features, "crop_params": crop_params.float().contiguous().numpy(), "mask": keep}
        outputs = self.rest[views].run(list(OUTPUTS), feed)
        return {name: torch.from_numpy(value) for name, value in zip(OUTPUTS, outputs, strict=True)}


# ---------------------------------------------------------------------------------------------------------------
# The accuracy record


def acc15(results: Mapping[str, Any], group: str) -> float:
    """An `aden evaluate` result's Acc@15 of a category group ("seen", "unseen"): the mean over its set sizes."""
    rows = results[group]
    if not rows:
        raise ValueError(f"the result has no {group} categories")
    return float(np.mean([row[ACCURACY_KEY] for row in rows.values()]))


def accuracy_verdict(pairs: Sequence[tuple[Mapping[str, Any], Mapping[str, Any]]]) -> dict[str, Any]:
    """int8 against fp32: `pairs` of `aden evaluate` results (fp32, int8) on the same split and categories. Acc@15
    of every category group either pair holds ("seen", "unseen"; data v2's val has seen categories only, its unseen
    ones are in test alone), and whether every group is within ACCEPT_POINTS."""
    groups = {}
    for fp32, int8 in pairs:
        split = fp32.get("meta", {}).get("split", "?")
        for group in ("seen", "unseen"):
            if not fp32.get(group) or not int8.get(group):
                continue
            a, b = acc15(fp32, group), acc15(int8, group)
            groups[f"{group} ({split})"] = {"fp32": round(a, 3), "int8": round(b, 3), "drop": round(a - b, 3)}
    if not groups:
        raise ValueError("the results hold no category group to compare")
    passed = all(g["drop"] <= ACCEPT_POINTS for g in groups.values())
    return {
        "metric": f"{ACCURACY_KEY}, mean over set sizes",
        "bound_points": ACCEPT_POINTS,
        "groups": groups,
        "passed": passed,
    }


def write_record(cache_dir: Path, checkpoint_sha256: str, verdict: Mapping[str, Any], sources: Sequence[str]) -> Path:
    record = {
        "format": RECORD_FORMAT,
        SOURCE_KEY: checkpoint_sha256,
        "written": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "evaluations": list(sources),
        **verdict,
    }
    path = record_path(cache_dir, checkpoint_sha256)
    _write_atomically(path, (json.dumps(record, indent=2) + "\n").encode())
    return path


def read_record(cache_dir: Path | None, checkpoint_sha256: str) -> dict[str, Any] | None:
    """The accuracy record of this checkpoint's int8 graph, or None (absent, unreadable or another checkpoint's)."""
    if cache_dir is None:
        return None
    path = record_path(cache_dir, checkpoint_sha256)
    if not path.is_file():
        return None
    try:
        record = json.loads(path.read_text())
        if record.get("format") != RECORD_FORMAT or record.get(SOURCE_KEY) != checkpoint_sha256:
            raise ValueError("not this checkpoint's record")
    except (OSError, ValueError) as error:
        log.warning("int8 accuracy record %s ignored (%s)", path, error)
        return None
    return record


def int8_accepted(cache_dir: Path | None, checkpoint_sha256: str) -> bool:
    """Whether runtime auto may consider int8: its graph is in the cache and its accuracy record passed."""
    record = read_record(cache_dir, checkpoint_sha256)
    if record is None or record.get("passed") is not True:
        return False
    return cache_dir is not None and graph_path(cache_dir, checkpoint_sha256).is_file()


def _write_atomically(path: Path, content: bytes) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    handle, temporary = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}-", suffix=".tmp")
    try:
        with os.fdopen(handle, "wb") as file:
            file.write(content)
        os.replace(temporary, path)
    finally:
        if os.path.exists(temporary):
            os.unlink(temporary)
