"""The finder in int8: ONNX Runtime's static quantization (QDQ, per-channel weights), `aden box-finder quantize`.

Calibrated on thumbnails of the training split (never val), then judged on val: the file records the val IoU of
both, and the service serves it only where it exists beside the weights it was made from (its metadata names their
SHA-256). Its val IoU and time a photo beside fp32's, as the service runs both: docs/boxes/finder_int8.json.
"""

from __future__ import annotations

import io
import tempfile
import warnings
from pathlib import Path

import numpy as np
import torch

from model.box_finder.augment import plain
from model.box_finder.data import MaskedPhotos
from model.box_finder.network import INPUT_SIZE, BoxFinderNet

CALIBRATION_PHOTOS = 96


def int8_path(weights: Path) -> Path:
    """Where the int8 graph of `weights` lives: beside it, `<stem>_int8.onnx`."""
    return weights.with_name(f"{weights.stem}_int8.onnx")


def export_onnx(net: BoxFinderNet) -> bytes:
    buffer = io.BytesIO()
    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the TorchScript exporter's deprecation notice
        torch.onnx.export(
            net,
            (torch.zeros(1, 3, INPUT_SIZE, INPUT_SIZE),),
            buffer,
            input_names=["photos"],
            output_names=["logits"],
            dynamic_axes={"photos": {0: "batch"}, "logits": {0: "batch"}},
            dynamo=False,
        )
    return buffer.getvalue()


def calibration_photos(train: MaskedPhotos, count: int = CALIBRATION_PHOTOS) -> np.ndarray:
    """`count` photos spread evenly over the training split, as the finder sees them."""
    picks = torch.linspace(0, len(train) - 1, count).round().long()
    return plain(train.photos[picks], INPUT_SIZE).numpy()


def quantize(net: BoxFinderNet, calibration: np.ndarray, metadata: dict[str, str]) -> bytes:
    """The int8 QDQ graph of `net`, its activations' ranges from `calibration`, `metadata` in its properties."""
    import onnx
    from onnxruntime.quantization import CalibrationDataReader, QuantFormat, QuantType, quantize_static
    from onnxruntime.quantization.shape_inference import quant_pre_process

    class Photos(CalibrationDataReader):
        def __init__(self) -> None:
            self._left = iter([{"photos": calibration[i : i + 1]} for i in range(len(calibration))])

        def get_next(self):
            return next(self._left, None)

    with tempfile.TemporaryDirectory() as folder:
        plain_graph, prepared, quantized = (Path(folder) / name for name in ("f.onnx", "p.onnx", "q.onnx"))
        plain_graph.write_bytes(export_onnx(net))
        quant_pre_process(str(plain_graph), str(prepared))
        quantize_static(
            str(prepared),
            str(quantized),
            Photos(),
            quant_format=QuantFormat.QDQ,
            per_channel=True,
            weight_type=QuantType.QInt8,
            activation_type=QuantType.QUInt8,
        )
        model = onnx.load(str(quantized))
    for key, value in metadata.items():
        model.metadata_props.add(key=key, value=value)
    return model.SerializeToString()
