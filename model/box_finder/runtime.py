"""The box finder as the service and the evaluator run it: weights loaded once, then one photo at a time.

ONNX Runtime runs it where installed (the service's extra): MobileNetV2's depthwise convolutions ran about 7x
faster there than in torch on one core (docs/boxes.md); torch is the fallback. Either runs on the calling thread
with one intra-op thread, so the service calls it from its decode threads beside a running model
(service/decode_threads.py). A session's run is thread-safe: one finder serves every decode thread.
"""

from __future__ import annotations

import io
import json
import logging
import warnings
from pathlib import Path

import numpy as np
import torch
from PIL import Image

from model.box_finder.locate import DEFAULT_THRESHOLD, FoundBox, box_from_logits
from model.box_finder.network import INPUT_SIZE, BoxFinderNet
from model.checkpoint import SHIPPED_FINDER
from model.preprocess import normalize

log = logging.getLogger(__name__)


def load_network(path: str | Path) -> tuple[BoxFinderNet, dict[str, str]]:
    """The trained network (eval mode) and its file's metadata (threshold, recipe)."""
    from safetensors import safe_open
    from safetensors.torch import load_file

    net = BoxFinderNet(pretrained=False)
    net.load_state_dict(load_file(str(path)), strict=True)
    with safe_open(str(path), framework="pt") as handle:
        metadata = dict(handle.metadata() or {})
    return net.eval(), metadata


def thumbnail(image: Image.Image) -> np.ndarray:
    """An upright RGB photo (any size; a drafted JPEG is fine) squashed to the finder's input, (1, 3, S, S) float."""
    small = image.resize((INPUT_SIZE, INPUT_SIZE), Image.Resampling.BILINEAR, reducing_gap=2.0)
    return normalize(small).numpy()[None]


class BoxFinder:
    """`find(image, width, height)`: the object's box in a photo displayed at width x height, or None."""

    def __init__(self, path: str | Path = SHIPPED_FINDER, runtime: str = "auto") -> None:
        self.path = Path(path)
        self.net, self.metadata = load_network(self.path)
        self.threshold = float(self.metadata.get("threshold", DEFAULT_THRESHOLD))
        self._session = None
        if runtime in ("auto", "onnxruntime"):
            try:
                self._session = _onnx_session(self.net)
            except ImportError:
                if runtime == "onnxruntime":
                    raise
        self.runtime = "onnxruntime" if self._session is not None else "torch"

    def describe(self) -> dict[str, object]:
        """GET /v1/model's box_finder: the weights, the runtime, the threshold and the validation figures."""
        validation = json.loads(self.metadata.get("validation", "{}"))
        return {
            "weights": self.path.name,
            "runtime": self.runtime,
            "input_size": INPUT_SIZE,
            "threshold": self.threshold,
            "val_iou_mean": validation.get("val_iou_mean"),
        }

    def logits(self, photos: np.ndarray) -> np.ndarray:
        """(B, 3, S, S) normalised photos -> (B, 1, S/4, S/4) mask logits."""
        if self._session is not None:
            return self._session.run(None, {"photos": photos})[0]
        with torch.inference_mode():
            return self.net(torch.from_numpy(photos)).numpy()

    def find(self, image: Image.Image, width: int, height: int) -> FoundBox | None:
        """The box of the object in `image` (upright, RGB), in pixels of the photo as displayed (width x height)."""
        return box_from_logits(self.logits(thumbnail(image))[0, 0], width, height, self.threshold)


def _onnx_session(net: BoxFinderNet):
    import onnxruntime as ort

    buffer = io.BytesIO()
    example = torch.zeros(1, 3, INPUT_SIZE, INPUT_SIZE)
    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the TorchScript exporter's deprecation notice
        torch.onnx.export(
            net,
            (example,),
            buffer,
            input_names=["photos"],
            output_names=["logits"],
            dynamic_axes={"photos": {0: "batch"}, "logits": {0: "batch"}},
            dynamo=False,
        )
    options = ort.SessionOptions()
    options.intra_op_num_threads = 1
    options.inter_op_num_threads = 1
    options.add_session_config_entry("session.intra_op.allow_spinning", "0")
    return ort.InferenceSession(buffer.getvalue(), options, providers=["CPUExecutionProvider"])
