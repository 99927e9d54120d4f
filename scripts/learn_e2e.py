"""Issue 29's training run, which outlives one stretch of work: start it, or resume it where it stopped.

`make learn-e2e` runs this. The run trains MobileNetV2's blocks 14-18 (a 1x1 conv on the 320-channel map, kept
whole, instead of the 1280-channel head), the fusion and the heads, on data v2's training split, reading the frozen
first 14 blocks' maps from a stem cache (docs/learning.md, "The budget": the most training images an hour here).
Two phases, as the stage-1 recipe proved: pose regression (M = 1) as a warm start, then ADen from it.

It trains in chunks of `--chunk-minutes`. After each chunk it
- scores the checkpoint on a fixed small sample: held-out objects (val) and training sequences, by symmetry class;
- writes the trained tensors (not the frozen stem, which loads from the weights wheel) to --checkpoint, in the
  run's cache folder (ADEN_LEARN_HOME), never in the work tree;
- appends the point to the ledger docs/learning/e2e_run.json and the curve to docs/learning.md;
- commits those two paths (only those: `git commit -- PATHS`), unless --no-commit. A stretch of work that ends
  before the run does persists the checkpoint once, with `--record-only --persist PATH`: one path in the work tree,
  replaced each time, to be `git rm`-ed when the run ships (every chunk's 24 MB in git is what issue 46 stopped);
- moves from the warm start to ADen, and from ADen to done, when the phase's val top-1 (well-posed) rose by less
  than 1 point over its last 2 hours of training (model/training/long_run.py).

Resuming: the phase's `state.pt` in --work when this machine still has it (Adam's moments too), else --checkpoint,
else the persisted one (--persist), and the ledger's step count (Adam starts afresh). The threads of each chunk:
--work/threads if that file exists (so a session can give the run one core while it benchmarks or tests on the
other), else --threads.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import shutil
import signal
import subprocess
import sys
import time
from datetime import datetime, timezone
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from model.checkpoint import load_checkpoint, read_metadata, save_trained_checkpoint  # noqa: E402
from model.evaluation.sections import splice_section  # noqa: E402
from model.hardware import available_cpus, cpu_name  # noqa: E402
from model.training.long_run import CurvePoint, Ledger, curve_markdown, plateaued, rise_over_window  # noqa: E402

log = logging.getLogger("learn_e2e")

STEM_BLOCKS = 14
MODEL = '"feature_norm": true, "reference_concat": true, "pooling": "spatial"'
SMOOTH = '"include_reference_image": false, "smooth_below_deg": 5.0, "smooth_below_translation": 0.05'
RECIPES = {
    "warmup": [
        "--model", f'{{{MODEL}, "num_hypotheses": 1}}',
        "--loss", f'{{"objective": "regression", {SMOOTH}}}',
        "--batch-size", "64", "--lr", "3e-4", "--warmup-steps", "50",
    ],
    "aden": [
        "--model", f"{{{MODEL}}}",
        "--loss", f'{{{SMOOTH}, "num_negatives": 256, "negatives": "noisy+clean", "negative_exclusion_deg": 10.0}}',
        "--batch-size", "16", "--lr", "1e-4", "--warmup-steps", "50",
    ],
}  # fmt: skip
ROWS = ("well-posed", "symmetric", "symmetric, symmetry-aware", "symmetric prior, symmetry-aware")
SECTION = "e2e"


def common_args(data: Path, cache: Path) -> list[str]:
    return [
        "--data", str(data), "--preset", "cpu", "--stem-blocks", str(STEM_BLOCKS), "--variants", "1",
        "--cache", str(cache), "--n-range", "2", "8", "--bf16", "auto", "--checkpoint-every", "250",
        "--workers", "2", "--steps", "100000000",
    ]  # fmt: skip


def split_figures():
    from model.reports.learning import split_figures

    return split_figures


def figures(results_path: Path) -> dict[str, float]:
    results = json.loads(results_path.read_text())
    figures_of = split_figures()
    out = {}
    group = "seen" if "seen" in results else "unseen"
    for cls in ("well-posed", "symmetric"):
        if cls not in results["symmetry"][group]:  # a sample without that class's objects
            continue
        row = figures_of(results, group, cls)
        out[cls] = row["top1"]
        if cls == "symmetric" and row["top1_sym"] is not None:
            out["symmetric, symmetry-aware"] = row["top1_sym"]
            out["symmetric prior, symmetry-aware"] = row["prior_sym"]
    return out


def threads(work: Path, default: int) -> int:
    control = work / "threads"
    return int(control.read_text().strip()) if control.is_file() else default


def prepare_resume(ledger: Ledger, phase_dir: Path, checkpoint: Path) -> list[str]:
    """The `aden train` arguments that continue the phase: its state.pt, the run's checkpoint, or a fresh start."""
    state = phase_dir / "state.pt"
    if state.is_file():
        return ["--resume"]
    if checkpoint.is_file():
        meta = read_metadata(checkpoint)
        if meta.get("phase") == ledger.phase:
            phase_dir.mkdir(parents=True, exist_ok=True)
            model = load_checkpoint(checkpoint)
            torch.save({"model": model.state_dict(), "step": ledger.steps.get(ledger.phase, 0)}, state)
            ledger.events.append(
                f"{now()}: {ledger.phase} resumed from the run's checkpoint at step "
                f"{ledger.steps.get(ledger.phase, 0)} (a fresh machine: Adam's moments start afresh)"
            )
            return ["--resume"]
        if ledger.phase == "aden" and meta.get("phase") == "warmup":
            return ["--init", str(checkpoint)]
    if ledger.phase == "aden":
        raise SystemExit(
            "error: the ADen phase needs the warm start's checkpoint (--checkpoint or --persist), and there is none"
        )
    return []


def now() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="minutes")


def run_chunk(args: argparse.Namespace, ledger: Ledger) -> Path:
    phase_dir = args.work / ledger.phase
    command = [
        sys.executable, "-m", "model.cli", "train", "--out", str(phase_dir),
        *common_args(args.data, args.cache), *RECIPES[ledger.phase],
        *prepare_resume(ledger, phase_dir, resume_checkpoint(args)), "--max-minutes", str(args.chunk_minutes),
    ]  # fmt: skip
    env = {**os.environ, "OMP_NUM_THREADS": str(threads(args.work, args.threads))}
    log.info("chunk: %s (threads %s)", " ".join(command), env["OMP_NUM_THREADS"])
    with subprocess.Popen(command, cwd=ROOT, env=env) as child:
        try:
            if child.wait() != 0:
                raise SystemExit(f"error: aden train exited {child.returncode}")
        except BaseException:
            child.send_signal(signal.SIGTERM)
            raise
    return phase_dir / "checkpoint.safetensors"


def evaluate(args: argparse.Namespace, checkpoint: Path, split: str, step: int, phase: str) -> dict[str, float]:
    out = args.work / "eval" / f"{phase}-{step}-{split}.json"
    command = [
        sys.executable, "-m", "model.cli", "evaluate", "--data", str(args.data), "--split", split,
        "--checkpoint", str(checkpoint), "--max-sequences", str(args.eval_sequences), "--orders", "2",
        "--out", str(out),
    ]  # fmt: skip
    env = {**os.environ, "OMP_NUM_THREADS": str(threads(args.work, args.threads))}
    subprocess.run(command, cwd=ROOT, env=env, check=True, stdout=subprocess.DEVNULL)
    return figures(out)


def record(args: argparse.Namespace, ledger: Ledger, trained: Path) -> None:
    meta = read_metadata(trained)
    phase = ledger.phase
    ledger.steps[phase] = int(meta["train_steps"])
    ledger.seconds[phase] = ledger.seconds.get(phase, 0.0) + float(meta["train_seconds"])
    val = evaluate(args, trained, "val", ledger.steps[phase], phase)
    train = evaluate(args, trained, "train", ledger.steps[phase], phase)
    ledger.curve.append(
        CurvePoint(phase, ledger.steps[phase], round(ledger.train_hours, 3), val, train, now(), cpu_name())
    )
    commit_checkpoint(args, trained, phase, ledger.steps[phase], ledger.train_hours)
    if plateaued(ledger.curve, phase):
        gained, hours = rise_over_window(ledger.curve, phase)
        following = "aden" if phase == "warmup" else "done"
        ledger.events.append(
            f"{now()}: {phase} stopped at step {ledger.steps[phase]}: val top-1 (well-posed) rose {gained:+.1f} "
            f"points over its last {hours:.1f} h of training (rule: at least 1 point per 2 h); next: {following}"
        )
        ledger.phase = following


def resume_checkpoint(args: argparse.Namespace) -> Path:
    """The run's checkpoint where this machine has it, else the one a stretch persisted in the work tree."""
    if not args.checkpoint.is_file() and args.persist is not None and args.persist.is_file():
        return args.persist
    return args.checkpoint


def committed_paths(args: argparse.Namespace) -> list[Path]:
    """What a chunk commits: the ledger and the page; the checkpoint only where --persist names its one path."""
    if args.persist is None:
        return [args.ledger, args.doc]
    args.persist.parent.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(args.checkpoint, args.persist)
    return [args.persist, args.ledger, args.doc]


def commit_checkpoint(args: argparse.Namespace, trained: Path, phase: str, steps: int, hours: float) -> None:
    """The trained tensors (not the frozen stem's) at --checkpoint, with the run's phase, steps and hours."""
    meta = read_metadata(trained)
    keep = {k: meta[k] for k in ("recipe", "loss_config") if k in meta}
    extra = {"phase": phase, "train_steps": str(steps), "train_hours": f"{hours:.3f}"}
    save_trained_checkpoint(args.checkpoint, load_checkpoint(trained), STEM_BLOCKS, {**keep, **extra})


def adopt(
    args: argparse.Namespace, ledger: Ledger, trained: Path, label: str, steps: int, seconds: float, note: str
) -> CurvePoint:
    """A follow-up's checkpoint, trained from the run's last one (e.g. experiments/xfeat_ab.py's arm), recorded as the
    run's next point: scored on the same val and training samples, its `steps` counted after the ADen phase's and
    its `seconds` into the hours, the checkpoint committed as the run's, `note` in the events; then docs and commit."""
    step = ledger.steps.get("aden", 0) + steps
    ledger.steps[label], ledger.seconds[label] = steps, seconds
    val, train = (evaluate(args, trained, split, step, label) for split in ("val", "train"))
    point = CurvePoint(label, step, round(ledger.train_hours, 3), val, train, now(), cpu_name())
    ledger.curve.append(point)
    commit_checkpoint(args, trained, label, step, ledger.train_hours)
    ledger.events.append(f"{now()}: {note}")
    write_docs(args, ledger)
    if not args.no_commit:
        commit(
            committed_paths(args),
            f"Issue 29: learn-e2e adopts {label} (ADen step {step}, {point.train_hours:.2f} h): val top-1 well-posed "
            f"{val.get('well-posed', float('nan')):.1f} %, train {train.get('well-posed', float('nan')):.1f} %",
        )
    return point


def write_docs(args: argparse.Namespace, ledger: Ledger) -> None:
    ledger.save(args.ledger)
    body = [
        "### The end-to-end run's learning curve (issue 29)",
        "",
        "Written by `scripts/learn_e2e.py` (`make learn-e2e`) after every chunk of training: top-1 Acc@15 (%, N ="
        f" 2..8, {args.eval_sequences} sequences a category, 2 orders) on val (held-out objects of the training"
        " categories) and on training sequences (the same protocol), by symmetry class. The ledger:"
        " `docs/learning/e2e_run.json`.",
        "",
        curve_markdown(ledger, ROWS),
        "",
        f"Phase now: **{ledger.phase}**; training hours in all: {ledger.train_hours:.2f}.",
    ]
    if ledger.events:
        body += ["", "Events:", ""] + [f"- {event}" for event in ledger.events]
    args.doc.write_text(splice_section(args.doc.read_text(), SECTION, "\n".join(body)))


def commit(paths: list[Path], message: str) -> None:
    relative = [str(p.resolve().relative_to(ROOT)) for p in paths]
    for attempt in range(10):  # another git command of the session may hold the index lock for a moment
        added = subprocess.run(["git", "add", "--", *relative], cwd=ROOT)
        if added.returncode == 0:
            committed = subprocess.run(["git", "commit", "-q", "-m", message, "--", *relative], cwd=ROOT)
            if committed.returncode == 0:
                return
        time.sleep(5 * (attempt + 1))
    log.warning("could not commit %s", relative)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    # Outside the work tree, which a new stretch of work may lay anew: the render (an hour here) and the stem cache
    # (40 minutes) survive there while the machine is kept.
    home = Path(os.environ.get("ADEN_LEARN_HOME", Path.home() / ".cache" / "aden-learn"))
    parser.add_argument("--data", type=Path, default=home / "render-v2")
    parser.add_argument("--cache", type=Path, default=home / "cache" / "v2_train_stem14x1.safetensors")
    parser.add_argument("--work", type=Path, default=home / "e2e", help="state, logs, evaluations (local)")
    parser.add_argument("--checkpoint", type=Path, default=home / "e2e" / "run.safetensors", help="the run's own")
    parser.add_argument(
        "--persist",
        type=Path,
        default=None,
        help="also copy the checkpoint to this path in the work tree and commit it (once a stretch: --record-only)",
    )
    parser.add_argument("--ledger", type=Path, default=ROOT / "docs" / "learning" / "e2e_run.json")
    parser.add_argument("--doc", type=Path, default=ROOT / "docs" / "learning.md", help="gets the curve's section")
    parser.add_argument("--chunk-minutes", type=float, default=30.0)
    parser.add_argument("--eval-sequences", type=int, default=4, help="sequences a category in each evaluation")
    parser.add_argument("--threads", type=int, default=available_cpus())
    parser.add_argument("--chunks", type=int, default=0, help="stop after this many chunks (0: until done)")
    parser.add_argument("--no-commit", action="store_true")
    parser.add_argument(
        "--record-only",
        action="store_true",
        help="train nothing: record the phase's last checkpoint (a chunk stopped early, before a stretch ends)",
    )
    return parser


def main() -> int:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    args = build_parser().parse_args()
    ledger = Ledger.load(args.ledger)
    chunks = 0
    while ledger.phase != "done" and (args.chunks == 0 or chunks < args.chunks):
        phase = ledger.phase
        trained = args.work / phase / "checkpoint.safetensors" if args.record_only else run_chunk(args, ledger)
        record(args, ledger, trained)
        write_docs(args, ledger)
        point = ledger.curve[-1]
        val, fit = point.val.get("well-posed", float("nan")), point.train.get("well-posed", float("nan"))
        if not args.no_commit:
            commit(
                committed_paths(args),
                f"Issue 29: learn-e2e {phase} step {point.step} ({point.train_hours:.2f} h): val top-1 well-posed "
                f"{val:.1f} %, train {fit:.1f} %",
            )
        chunks += 1
        if args.record_only:
            break
    log.info("phase %s; %d chunks this time", ledger.phase, chunks)
    return 0


if __name__ == "__main__":
    sys.exit(main())
