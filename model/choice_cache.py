"""runtime auto's verdict (model/measured_choice.py), kept beside the ONNX graph cache: a restart measures nothing.

One small JSON per key: the CPU's model name and the checkpoint's SHA-256, which the choice is about, and what else
changes the timings under them (the device, the threads, torch's and onnxruntime's versions and the model package's
code, as the graphs' key has it: an upgrade can reverse a choice). A different key is another file name, so hosts
that share the folder keep their own. A file that cannot be read, or that names another key, is ignored with a log
line and measured anew: a cache never stops a start.
"""

from __future__ import annotations

import hashlib
import importlib.metadata
import json
import logging
import os
import tempfile
from collections.abc import Sequence
from datetime import datetime, timezone
from pathlib import Path

import torch

from model.file_digest import file_sha256
from model.hardware import cpu_name
from model.measured_choice import Candidate, Verdict
from model.onnx_runtime import MODEL_SOURCE

log = logging.getLogger(__name__)
FORMAT = "aden-runtime-choice/1"


def model_code_digest() -> str:
    """A digest of the model package's source: what the forward of every candidate runs."""
    digest = hashlib.sha256()
    for source in sorted(MODEL_SOURCE.rglob("*.py")):
        digest.update(source.relative_to(MODEL_SOURCE).as_posix().encode())
        digest.update(source.read_bytes())
    return digest.hexdigest()[:16]


def _version(package: str) -> str:
    try:
        return importlib.metadata.version(package)
    except importlib.metadata.PackageNotFoundError:
        return "absent"


def cache_key(checkpoint: str | Path, device: str | torch.device, threads: int) -> dict[str, str]:
    """What a verdict holds for: this CPU (and GPU) model, this checkpoint, these threads, library versions and code."""
    device = torch.device(device)
    gpu = torch.cuda.get_device_name(device) if device.type == "cuda" else ""
    return {
        "cpu": cpu_name(),
        "device": f"{device} {gpu}".strip(),
        "checkpoint_sha256": file_sha256(checkpoint),
        "threads": str(threads),
        "torch": torch.__version__,
        "onnxruntime": _version("onnxruntime"),
        "model_code": model_code_digest(),
    }


class VerdictCache:
    """The verdict file of one key in `folder` (the graph cache's: settings.onnx_cache, or `.onnx-cache` beside the
    checkpoint)."""

    def __init__(self, folder: str | Path, key: dict[str, str]) -> None:
        self.key = key
        digest = hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:16]
        self.path = Path(folder) / f"runtime-choice-{digest}.json"

    def read(self, candidates: Sequence[Candidate]) -> Verdict | None:
        """The cached verdict, if it is this key's and its choice can serve among `candidates`; else None."""
        if not self.path.is_file():
            return None
        try:
            record = json.loads(self.path.read_text())
            if record.get("format") != FORMAT:
                raise ValueError(f"not a {FORMAT} record")
            if record.get("key") != self.key:
                raise ValueError("measured for another CPU, checkpoint, thread count or library version")
            verdict = Verdict.from_dict(record["verdict"], by="cache")
            if verdict.chosen not in candidates:
                raise ValueError(f"its choice {verdict.chosen.name} cannot serve here")
        except Exception as error:  # whatever is wrong with the file, measuring again is the answer
            log.warning("runtime choice cache %s ignored (%s): measuring again", self.path, error)
            return None
        return verdict

    def write(self, verdict: Verdict) -> None:
        """Writes the verdict (atomically: a reader never sees half a file); a folder that cannot be written is
        logged, and the next start measures again."""
        record = {
            "format": FORMAT,
            "key": self.key,
            "written": datetime.now(timezone.utc).isoformat(timespec="seconds"),
            "verdict": verdict.to_dict(),
        }
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            handle, temporary = tempfile.mkstemp(dir=self.path.parent, prefix=f".{self.path.name}-", suffix=".tmp")
            try:
                with os.fdopen(handle, "w") as file:
                    file.write(json.dumps(record, indent=2) + "\n")
                os.replace(temporary, self.path)
            finally:
                if os.path.exists(temporary):
                    os.unlink(temporary)
        except OSError as error:
            log.warning("runtime choice cache %s not written (%s): the next start measures again", self.path, error)
