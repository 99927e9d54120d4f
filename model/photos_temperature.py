"""The temperature of photos sent without boxes: a small record beside the checkpoint.

A checkpoint's own temperature (model/checkpoint.py) was fitted on crops at the objects' mask boxes, what a client
that sends boxes gets. Photos sent alone are cropped at the box finder's boxes (model/box_finder), where the model
is right less often: its softmax at that temperature claims more than it delivers there. `aden calibrate --boxes
none --photos-record` fits a second temperature on those crops and writes it here, beside the checkpoint
(`<stem>.photos.json`), instead of a new copy of the checkpoint (every committed copy is 24 MB a clone pays for).
The record names the SHA-256 of the checkpoint it was fitted on; for any other file it is ignored (logged), and the
checkpoint's temperature serves every request.
"""

from __future__ import annotations

import json
import logging
import math
from pathlib import Path

from model.file_digest import file_sha256

log = logging.getLogger(__name__)

FORMAT = "aden-photos-temperature/1"


def record_path(checkpoint: str | Path) -> Path:
    """Where the record of `checkpoint` lives: `<stem>.photos.json` beside it."""
    checkpoint = Path(checkpoint)
    return checkpoint.with_name(f"{checkpoint.stem}.photos.json")


def write_photos_temperature(checkpoint: str | Path, temperature: float, calibration: dict) -> Path:
    """Writes the record of `checkpoint`: the photos-only `temperature` and how it was fitted."""
    if not (math.isfinite(temperature) and temperature > 0):
        raise ValueError(f"temperature must be a finite number > 0, got {temperature}")
    record = {
        "format": FORMAT,
        "checkpoint": Path(checkpoint).name,
        "checkpoint_sha256": file_sha256(checkpoint),
        "temperature": float(temperature),
        "calibration": calibration,
    }
    path = record_path(checkpoint)
    path.write_text(json.dumps(record, indent=2) + "\n")
    return path


def read_photos_temperature(checkpoint: str | Path) -> float | None:
    """The photos-only temperature recorded for `checkpoint`; None when there is no record or it is another
    checkpoint's (logged). ValueError for a record that is not one."""
    path = record_path(checkpoint)
    if not path.is_file():
        return None
    try:
        record = json.loads(path.read_text())
        made_for, temperature = record["checkpoint_sha256"], float(record["temperature"])
        valid = record.get("format") == FORMAT and math.isfinite(temperature) and temperature > 0
    except (ValueError, KeyError, TypeError) as error:
        raise ValueError(f"{path} is not a photos-temperature record: {error}") from error
    if not valid:
        raise ValueError(f"{path} is not a {FORMAT} record with a finite temperature > 0")
    if made_for != file_sha256(checkpoint):
        log.warning("%s was fitted on another checkpoint than %s: ignored", path.name, Path(checkpoint).name)
        return None
    return temperature
