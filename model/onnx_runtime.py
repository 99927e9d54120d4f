"""ONNX Runtime as the model's runtime: the fp32 forward exported once, then run by its CPU provider.

One of the candidates the service measures at start with runtime and precision auto, its defaults
(model/measured_choice.py); `--runtime onnxruntime` serves it without measuring. On the earlier Intel host (AMX) one
set ran 1.1-1.6x faster than the torch path with ORT's spin-waiting on, and about as fast without it (spinning
starved the decode threads under load); batches of several sets ran slower (docs/performance.md). The export is made
from the loaded checkpoint, so it can never drift from the weights it serves; tests compare it with the torch forward.

A graph takes (B, N, 3, S, S) crops, (B, N, 3) crop parameters and the (B, N) mask of real images. B is dynamic; N
is not: the TorchScript tracer bakes the sequence length into nn.MultiheadAttention's reshapes (an export with N
dynamic, made at N=3, refused N=5), so there is one graph per N the service accepts, about 2 s of export each for
the shipped model, nine of them. So the graphs are cached on disk
(`cache_dir`, by the server next to the checkpoint) under a key of everything they are made from: the weights as
folded, the config, the model package's source and torch's version. A server on an unchanged checkpoint is ready in
seconds; a changed one exports anew. Unlike ADen.encode a graph runs the backbone on padded slots too (a bool-
indexed gather is not worth its export risk): each image's feature depends on that image alone and the fusion never
attends to padded keys, so the real images' outputs are unchanged.
"""

from __future__ import annotations

import contextlib
import hashlib
import logging
import os
import tempfile
import warnings
from collections.abc import Iterable
from pathlib import Path
from typing import Literal

import torch
from torch import nn

from model.aden import ADen

log = logging.getLogger(__name__)
MODEL_SOURCE = Path(__file__).resolve().parent  # the model package: its code shapes the traced graph

# Spin-waiting of ORT's intra-op threads: off (the default), or within runs only, stopped when the last concurrent run
# returns (session.force_spinning_stop): the decode threads, gated off during model calls (service/cpu_gate.py),
# still find the cores free between them.
OnnxSpin = Literal["off", "within-runs"]
SPIN_CONFIG: dict[str, dict[str, str]] = {
    "off": {},
    "within-runs": {"session.intra_op.allow_spinning": "1", "session.force_spinning_stop": "1"},
}
ONNX_SPIN = tuple(SPIN_CONFIG)

# The fused features G too: geometry-guided ranking (model/two_view/guidance.py) scores its proposal with them.
OUTPUTS = ("pred_quaternions", "pred_rotations", "pred_translations", "pred_logits", "features")


class _ExportedForward(nn.Module):
    def __init__(self, model: ADen) -> None:
        super().__init__()
        self.model = model

    def forward(self, images: torch.Tensor, crop_params: torch.Tensor, mask: torch.Tensor):
        batch, views = images.shape[:2]
        features = self.model.backbone(images.flatten(0, 1))
        features = features.view(batch, views, *features.shape[1:])
        out = self.model.heads(self.model.fuse(features, crop_params, mask))
        return tuple(out[name] for name in OUTPUTS)


@contextlib.contextmanager
def exporting():
    """How the model's graphs are exported (here and model/onnx_int8.py). The TorchScript exporter: torch 2.13's
    torch.export-based one failed to decompose this graph. Its warnings (it is deprecated; tracing turns shape
    checks into constants) are expected: the tests compare the outputs. Grad off for the factored / folded heads;
    the transformer's fused fast path off, as ONNX has no such op."""
    fastpath = torch.backends.mha.get_fastpath_enabled()
    torch.backends.mha.set_fastpath_enabled(False)
    try:
        with torch.no_grad(), warnings.catch_warnings():
            warnings.simplefilter("ignore")
            yield
    finally:
        torch.backends.mha.set_fastpath_enabled(fastpath)


def export_onnx(model: ADen, path: Path, views: int) -> Path:
    """Writes the fp32 forward of `model` on sets of `views` images (eval mode, norms folded or not) to `path`."""
    size = model.config.image_size
    images = torch.zeros(1, views, 3, size, size)
    params = torch.tensor([0.0, 0.0, 2.0]).expand(1, views, 3).contiguous()
    mask = torch.ones(1, views, dtype=torch.bool)
    with exporting():
        torch.onnx.export(
            _ExportedForward(model).eval(),
            (images, params, mask),
            str(path),
            dynamo=False,
            input_names=["images", "crop_params", "mask"],
            output_names=list(OUTPUTS),
            dynamic_axes={name: {0: "sets"} for name in ("images", "crop_params", "mask")},
        )
    return path


class OnnxRuntimeForward:
    """The exported forward in ONNX Runtime sessions, one per set size in `views`: (images, crop_params, mask)
    -> the prediction dict.

    Needs onnxruntime (`pip install -e .[serve]`); `threads`: its intra-op threads (the CPU quota); `cache_dir`:
    where the graphs are kept between starts (None, or a folder that cannot be written: exported each time).
    """

    def __init__(
        self,
        model: ADen,
        threads: int,
        views: Iterable[int],
        cache_dir: Path | None = None,
        spin: OnnxSpin = "off",
    ) -> None:
        try:
            import onnxruntime
        except ImportError as error:
            raise RuntimeError("the onnxruntime runtime needs onnxruntime: pip install -e '.[serve]'") from error
        if spin not in ONNX_SPIN:
            raise ValueError(f"unknown onnx spin {spin!r}; choose one of {ONNX_SPIN}")
        options = served_session_options(threads, SPIN_CONFIG[spin])
        self.sessions = {}
        self.exported: list[int] = []  # the set sizes exported now (not read from the cache)
        key = graph_key(model)
        with tempfile.TemporaryDirectory() as scratch:  # a session keeps its graph in memory
            folder = _writable(cache_dir) or Path(scratch)
            for n in views:
                path = folder / f"aden-{key}-{n}.onnx"
                if not path.is_file():
                    _export_atomically(model, path, n)
                    self.exported.append(n)
                self.sessions[n] = onnxruntime.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])

    def __call__(self, images: torch.Tensor, crop_params: torch.Tensor, mask: torch.Tensor) -> dict:
        views = images.shape[1]
        if views not in self.sessions:
            raise ValueError(f"no exported graph for sets of {views} images; exported: {sorted(self.sessions)}")
        feed = {
            "images": images.float().contiguous().numpy(),
            "crop_params": crop_params.float().contiguous().numpy(),
            "mask": mask.contiguous().numpy(),
        }
        outputs = self.sessions[views].run(list(OUTPUTS), feed)
        return {name: torch.from_numpy(value) for name, value in zip(OUTPUTS, outputs, strict=True)}


def served_session_options(threads: int, config: dict[str, str] | None = None):
    """The service's ONNX Runtime session options: `threads` intra-op threads, one inter-op, no spin-waiting; with
    `config`, session config entries on top (perf/ort_options.py tries others against these)."""
    import onnxruntime

    options = onnxruntime.SessionOptions()
    options.intra_op_num_threads = threads
    options.inter_op_num_threads = 1
    # No spin-waiting by default: spinning threads kept the cores from the service's low-priority decode threads,
    # so batches shrank to one request under load (measured: c=16 ran 9-image batches). Spinning within runs only
    # is opt-in until a load test weighs its one-set gain (docs/performance.md, "ONNX Runtime options").
    for key, value in {"session.intra_op.allow_spinning": "0", **(config or {})}.items():
        options.add_session_config_entry(key, value)
    return options


def default_cache_dir(checkpoint: Path) -> Path:
    """Where the server (and `aden bench`'s service reference) keep a checkpoint's graphs: beside it."""
    return Path(checkpoint).parent / ".onnx-cache"


def graph_key(model: ADen) -> str:
    """A digest of what the exported graphs are made from: the model's tensors (as folded), its config, the model
    package's source and torch's version."""
    digest = hashlib.sha256(f"{torch.__version__} {model.config!r}".encode())
    for name, tensor in model.state_dict().items():
        digest.update(name.encode())
        digest.update(tensor.detach().cpu().contiguous().view(-1).view(torch.uint8).numpy().tobytes())
    for source in sorted(MODEL_SOURCE.rglob("*.py")):
        digest.update(source.relative_to(MODEL_SOURCE).as_posix().encode())
        digest.update(source.read_bytes())
    return digest.hexdigest()[:16]


def _writable(folder: Path | None) -> Path | None:
    if folder is None:
        return None
    try:
        folder.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=folder, prefix=".probe-"):
            return folder
    except OSError as error:
        log.warning("ONNX graph cache %s is not writable (%s): exporting without it", folder, error)
        return None


def _export_atomically(model: ADen, path: Path, views: int) -> None:
    """Exports to a temporary name in the same folder, then renames: a reader never sees half a graph, and two
    servers starting at once each write a whole one."""
    handle, temporary = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}-", suffix=".tmp")
    os.close(handle)
    try:
        export_onnx(model, Path(temporary), views)
        os.replace(temporary, path)
    finally:
        if os.path.exists(temporary):
            os.unlink(temporary)
