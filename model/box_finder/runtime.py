"""The box finder as the service and the evaluator run it: weights loaded once, then one photo at a time.

ONNX Runtime runs it where installed (the service's extra): MobileNetV2's depthwise convolutions ran about 7x
faster there than in torch on one core (docs/boxes.md); torch is the fallback. Either runs on the calling thread
with one intra-op thread, so the service calls it from its decode threads beside a running model
(service/decode_threads.py). A session's run is thread-safe: one finder serves every decode thread.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

import cv2
import numpy as np
import torch
from PIL import Image

from model.box_finder.locate import DEFAULT_THRESHOLD, FoundBox, box_from_logits
from model.box_finder.network import INPUT_SIZE, BoxFinderNet
from model.checkpoint import SHIPPED_FINDER
from model.preprocess import IMAGENET_MEAN, IMAGENET_STD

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


def _normalising_blob() -> cv2.dnn.Image2BlobParams:
    """OpenCV's one call from HWC uint8 to ImageNet-normalised NCHW float: 18 us a thumbnail against numpy's 136
    (five array passes, measured here), equal to 1e-6."""
    params = cv2.dnn.Image2BlobParams()
    params.scalefactor = (*(1.0 / (255.0 * s) for s in IMAGENET_STD), 0.0)
    params.mean = (*(255.0 * m for m in IMAGENET_MEAN), 0.0)
    params.size = (INPUT_SIZE, INPUT_SIZE)
    params.ddepth = cv2.CV_32F
    params.swapRB = False
    return params


_BLOB = _normalising_blob()


def thumbnail(image: Image.Image) -> np.ndarray:
    """An upright RGB photo (any size; a drafted JPEG is fine) squashed to the finder's input, (1, 3, S, S) float.

    Bilinear to twice the input, then OpenCV's area filter by 2 (its fast integer path): an antialiased downscale
    within 2.6 grey levels (mean) of PIL's antialiased bilinear, training's, at 0.13 ms a 320 x 240 photo against
    PIL's 0.43 ms and the area filter's 0.37 ms at a fractional ratio (measured here). Pillow's nearest pixels at
    twice the input instead (never copying the whole photo: 0.08 against 0.26 ms at 640 x 480) was tried: val IoU
    0.840 against 0.842 on 150 frames, and the photos-only accuracy on the test split fell 0.6 points, so it was not
    kept."""
    double = cv2.resize(np.asarray(image), (2 * INPUT_SIZE, 2 * INPUT_SIZE), interpolation=cv2.INTER_LINEAR)
    small = cv2.resize(double, (INPUT_SIZE, INPUT_SIZE), interpolation=cv2.INTER_AREA)
    return cv2.dnn.blobFromImageWithParams(small, _BLOB)


class BoxFinder:
    """`find(image, width, height)`: the object's box in a photo displayed at width x height, or None."""

    def __init__(self, path: str | Path = SHIPPED_FINDER, runtime: str = "auto", precision: str = "auto") -> None:
        """`precision` auto: the int8 graph beside the weights where it was made from them (`aden box-finder
        quantize`), else fp32; int8 insists on it, fp32 never takes it. torch runs fp32 only."""
        self.path = Path(path)
        self.net, self.metadata = load_network(self.path)
        self.threshold = float(self.metadata.get("threshold", DEFAULT_THRESHOLD))
        self._session, self.precision = None, "fp32"
        if runtime in ("auto", "onnxruntime"):
            try:
                self._session, self.precision = _onnx_session(self.net, self.path, precision)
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
            "precision": self.precision,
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


def one_thread_session(graph: bytes | str):
    """An ONNX Runtime session of a finder graph (its bytes or its file) as the service runs it: on the calling
    thread alone, no spinning."""
    import onnxruntime as ort

    options = ort.SessionOptions()
    options.intra_op_num_threads = 1
    options.inter_op_num_threads = 1
    options.add_session_config_entry("session.intra_op.allow_spinning", "0")
    return ort.InferenceSession(graph, options, providers=["CPUExecutionProvider"])


def _onnx_session(net: BoxFinderNet, weights: Path, precision: str):
    """The finder's session and its precision ("int8" or "fp32")."""
    from model.box_finder.quantize import export_onnx, int8_path
    from model.file_digest import file_sha256

    quantized = int8_path(weights)
    if precision != "fp32" and quantized.is_file():
        session = one_thread_session(str(quantized))
        made_from = session.get_modelmeta().custom_metadata_map.get("source_sha256")
        if made_from == file_sha256(weights):
            return session, "int8"
        log.warning("%s was made from other weights than %s: serving fp32", quantized.name, weights.name)
    if precision == "int8":
        raise FileNotFoundError(f"no int8 graph of {weights} at {quantized}: run `aden box-finder quantize`")
    return one_thread_session(export_onnx(net)), "fp32"
