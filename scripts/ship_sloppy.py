"""The sloppy-box fine-tune's chosen checkpoint as a shippable file (issue 43, item 3): its trained tensors without
the frozen stem (the ImageNet wheel's), with where it came from: the step chosen on val
(scripts/finetune_sloppy_report.py's JSON), the checkpoint it was fine-tuned from and that file's SHA-256, the
shipped model's training hours plus the fine-tune's. `make ship-sloppy` runs it, then calibrates and scores the file.

    python scripts/ship_sloppy.py --curve docs/boxes/finetune_sloppy.json --init model/weights/aden_cpu.safetensors \\
        --out runs/finetune-sloppy/ship.safetensors
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from model.checkpoint import FROZEN_STEM_KEY, load_checkpoint, read_metadata, save_trained_checkpoint  # noqa: E402
from model.portable_paths import portable, resolved  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--curve", type=Path, required=True, help="scripts/finetune_sloppy_report.py --json")
    parser.add_argument("--init", type=Path, required=True, help="the checkpoint the fine-tune started from")
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args(argv)
    curve = json.loads(args.curve.read_text())
    step = curve["chosen"]["step"]
    if step == 0:
        raise SystemExit("error: val chose step 0, the shipped model itself: nothing to ship")
    (run,) = (run for run in curve["runs"] if run["run"] == curve["chosen"]["run"])
    trained = Path(resolved(run["run"])) / f"step-{step}.safetensors"
    trained_meta, init_meta = read_metadata(trained), read_metadata(args.init)
    seconds = sum(point["chunk_seconds"] for point in run["points"] if point["step"] <= step)
    hours = float(init_meta.get("train_hours", 0)) + seconds / 3600
    metadata = {
        "recipe": trained_meta["recipe"],
        "loss_config": trained_meta["loss_config"],
        "phase": "aden, fine-tuned on sloppy-box crops",
        "train_steps": str(int(init_meta.get("train_steps", 0)) + step),
        "train_hours": f"{hours:.3f}",
        "fine_tuned_from": json.dumps(
            {
                "checkpoint": portable(str(args.init)),
                "sha256": hashlib.sha256(args.init.read_bytes()).hexdigest(),
                "steps": step,
                "chosen_on": portable(str(args.curve)),
            }
        ),
    }
    blocks = int(init_meta[FROZEN_STEM_KEY])
    save_trained_checkpoint(args.out, load_checkpoint(trained), blocks, metadata)
    print(f"wrote {args.out}: step {step} of {trained}, {hours:.2f} h of training in all")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
