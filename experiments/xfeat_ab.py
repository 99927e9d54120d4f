"""Issue 29, item 4: does XFeat's frozen map help once the backbone trains? Two arms from one checkpoint, one change.

Both arms continue the learn-e2e run's ADen phase (scripts/learn_e2e.py's recipe, unchanged) from the same copy of
its checkpoint, for the same steps, side by side on one thread each:
- control: the run's model as it is;
- xfeat: the same model with `matcher_features` "xfeat", grown from the checkpoint with its new input columns at zero
  (model/training/grow.py), reading XFeat's cached maps of the same crops (experiments/matcher_feature_cache.py).
With --cooldown-steps K, each arm then goes on from its checkpoint for K more steps with the learning rate decayed
(cosine, to a tenth): the constant rate's checkpoints swing by several points from one to the next, so the decayed
endpoints compare the arms with less of that noise, and the cooldown's own effect is read off the same table.
Each checkpoint is scored on the run's val sample (held-out objects, --eval-sequences a category, 2 orders), ranked
as served (MM at the discriminator's top 50) and by the discriminator. Every reading is kept in the JSON and the
table (a later one never replaces an earlier one). Resumable: each arm continues from its state.pt up to --steps, so
a later stretch of work raises --steps and runs this again.

    python experiments/xfeat_ab.py --matcher-cache data/cache/v2_train_xfeat.safetensors --steps 1500 \
        --cooldown-steps 750 --eval-sequences 16

--init (the learn-e2e run's checkpoint, in its cache folder) is copied once into --work: the run goes on after.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
from datetime import datetime, timezone
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from model.checkpoint import read_metadata  # noqa: E402
from model.evaluation.pooled import class_figure  # noqa: E402
from model.evaluation.sections import splice_section  # noqa: E402
from model.hardware import available_cpus, cpu_name  # noqa: E402
from scripts.learn_e2e import RECIPES, common_args  # noqa: E402

ARMS = ("control", "xfeat")
RANKINGS = {"mm": ["--ranking", "mm", "--candidates", "50"], "discriminator": ["--ranking", "discriminator"]}
SECTION = "xfeat-ab"


def arm_command(args: argparse.Namespace, arm: str) -> list[str]:
    """`aden train` for one arm: learn-e2e's ADen recipe, its step budget replaced, from the shared initial copy."""
    return _train_command(args, arm, args.work / arm, args.steps, args.work / "init.safetensors")


def cooldown_dir(args: argparse.Namespace, arm: str) -> Path:
    return args.work / f"{arm}-cooldown{args.cooldown_steps}-from{args.steps}"


def cooldown_command(args: argparse.Namespace, arm: str) -> list[str]:
    """The arm continued from its checkpoint at --steps for --cooldown-steps, the rate decayed (cosine, to a tenth)."""
    out = cooldown_dir(args, arm)
    command = _train_command(args, arm, out, args.cooldown_steps, args.work / arm / "checkpoint.safetensors")
    return [*command, "--lr-schedule", "cosine"]


def _train_command(args: argparse.Namespace, arm: str, out: Path, steps: int, init: Path) -> list[str]:
    common = common_args(args.data, args.cache)
    common[common.index("--steps") + 1] = str(steps)
    recipe = list(RECIPES["aden"])
    extra = []
    if arm == "xfeat":
        model = json.loads(recipe[recipe.index("--model") + 1])
        recipe[recipe.index("--model") + 1] = json.dumps({**model, "matcher_features": "xfeat"})
        extra = ["--matcher-cache", str(args.matcher_cache)]
    resume = ["--resume"] if (out / "state.pt").is_file() else []
    return [
        sys.executable, "-m", "model.cli", "train", "--out", str(out), *common, *recipe, *extra,
        "--init", str(init), *resume,
    ]  # fmt: skip


def run_side_by_side(commands: dict[str, list[str]], logs: Path) -> None:
    """Each command on one thread, all at once; raises if any fails."""
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    logs.mkdir(parents=True, exist_ok=True)
    children = {}
    for name, command in commands.items():
        handle = (logs / f"{name}.log").open("w")
        children[name] = (subprocess.Popen(command, cwd=ROOT, env=env, stdout=handle, stderr=subprocess.STDOUT), handle)
    failed = []
    for name, (child, handle) in children.items():
        if child.wait() != 0:
            failed.append(name)
        handle.close()
    if failed:
        raise SystemExit(f"error: {', '.join(failed)} failed; see {logs}")


def checkpoints(args: argparse.Namespace) -> dict[tuple[str, str], tuple[Path, int]]:
    """(arm, stage) -> (its checkpoint, its steps past the shared start), each checked against its own step count."""
    out = {}
    for arm in ARMS:
        stages = {"constant": (args.work / arm, args.steps, 0)}
        if args.cooldown_steps:
            stages["cooldown"] = (cooldown_dir(args, arm), args.cooldown_steps, args.steps)
        for stage, (folder, steps, before) in stages.items():
            checkpoint = folder / "checkpoint.safetensors"
            trained = int(read_metadata(checkpoint).get("train_steps", -1))
            if trained != steps:  # e.g. --eval-only with other --steps than the arms ran
                raise SystemExit(f"error: {checkpoint} is at step {trained}, not {steps}")
            out[(arm, stage)] = (checkpoint, before + steps)
    start = int(read_metadata(args.work / "init.safetensors").get("train_steps", 0))
    for label, path in (r.split("=", 1) for r in getattr(args, "reference", None) or []):
        out[(label, "reference")] = (Path(path), int(read_metadata(Path(path)).get("train_steps", 0)) - start)
    return out


def evaluations(args: argparse.Namespace) -> list[dict]:
    """Every (arm, stage) checkpoint on the val sample under every ranking, scored two at a time (2 cores); a score
    already on disk for that checkpoint, step and sample is read, not recomputed. One reading per (arm, stage)."""
    plans, commands = [], {}
    for (arm, stage), (checkpoint, steps) in checkpoints(args).items():
        outs = {r: args.work / "eval" / f"{arm}-{stage}-{steps}-s{args.eval_sequences}-{r}.json" for r in RANKINGS}
        plans.append((arm, stage, steps, outs))
        for ranking, flags in RANKINGS.items():
            if outs[ranking].is_file():
                continue
            commands[f"eval-{arm}-{stage}-{ranking}"] = [
                sys.executable, "-m", "model.cli", "evaluate", "--data", str(args.data), "--split", "val",
                "--checkpoint", str(checkpoint), "--max-sequences", str(args.eval_sequences), "--orders", "2",
                *flags, "--out", str(outs[ranking]),
            ]  # fmt: skip
    for pair in (list(commands.items())[i : i + 2] for i in range(0, len(commands), 2)):
        run_side_by_side(dict(pair), args.work / "logs")
    return [reading(arm, stage, steps, args.eval_sequences, outs) for arm, stage, steps, outs in plans]


def reading(arm: str, stage: str, steps: int, eval_sequences: int, outs: dict[str, Path]) -> dict:
    row: dict = {"arm": arm, "stage": stage, "steps": steps, "eval_sequences": eval_sequences}
    for ranking, path in outs.items():
        results = json.loads(path.read_text())
        row[ranking] = {
            "well-posed": class_figure(results, "well-posed"),
            "symmetric, symmetry-aware": class_figure(results, "symmetric", "sym_rot_acc@15"),
            "symmetric prior, symmetry-aware": class_figure(results, "symmetric", "prior_sym_rot_acc@15"),
            "command": results["meta"]["command"],
        }
        row["date"] = results["meta"]["date"]
    return row


def trained_seconds(*folders: Path) -> float:
    """Training seconds of the runs in `folders`: each `aden train` process logs its own seconds since it started
    (TensorBoard `train/seconds`), so the last value of each process's event file, summed. Steps a killed process
    did after its last state.pt were done again by the next one and are not counted twice: only the logged ones."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    total = 0.0
    for folder in folders:
        for events in sorted((folder / "tensorboard").glob("events.out.tfevents.*")):
            accumulator = EventAccumulator(str(events), size_guidance={"scalars": 0})
            accumulator.Reload()
            if "train/seconds" in accumulator.Tags()["scalars"]:
                total += accumulator.Scalars("train/seconds")[-1].value
    return total


def adopt(args: argparse.Namespace, arm: str, stage: str, readings: list[dict]) -> None:
    """The (arm, stage) checkpoint becomes the learn-e2e run's next point (scripts/learn_e2e.py `adopt`)."""
    import scripts.learn_e2e as learn_e2e
    from model.training.long_run import Ledger

    checkpoint, steps = checkpoints(args)[(arm, stage)]
    folders = [args.work / arm] + ([cooldown_dir(args, arm)] if stage == "cooldown" else [])
    seconds = trained_seconds(*folders)
    mine = [r for r in readings if (r["arm"], r["stage"], r["steps"]) == (arm, stage, steps)]
    if not mine:
        raise SystemExit(f"error: no reading of {arm} {stage} at {steps} steps to adopt it by")
    figures = ", ".join(
        f"{r['mm']['well-posed']:.1f} % (MM) and {r['discriminator']['well-posed']:.1f} % (discriminator) on"
        f" {r['eval_sequences']} val sequences a category"
        for r in mine
    )
    others = [r for r in readings if r["stage"] == stage and r["steps"] == steps and r["arm"] != arm]
    against = "; ".join(
        f"{r['arm']}: {r['mm']['well-posed']:.1f} / {r['discriminator']['well-posed']:.1f} % on {r['eval_sequences']}"
        for r in others
    )
    note = (
        f"the run adopts experiments/xfeat_ab.py's {arm} arm, {stage} stage ({steps} ADen steps after step"
        f" {read_metadata(args.work / 'init.safetensors').get('train_steps')}, {seconds / 3600:.2f} h on one thread"
        f" beside the other arm): val well-posed top-1 {figures}, against {against or 'no other arm'}"
    )
    run_args = learn_e2e.build_parser().parse_args(["--data", str(args.data), "--cache", str(args.cache)])
    ledger = Ledger.load(run_args.ledger)
    start = int(read_metadata(args.work / "init.safetensors").get("train_steps", -1))
    if ledger.phase != "done" or start != ledger.steps.get("aden"):  # the arms must continue the run's last point
        raise SystemExit(f"error: the arms start at ADen step {start}; the run is at {ledger.steps} ({ledger.phase})")
    learn_e2e.adopt(run_args, ledger, checkpoint, f"{arm}-{stage}", steps, seconds, note)


def merged(previous: dict, readings: list[dict]) -> list[dict]:
    """The earlier readings kept (the first layout, one reading per arm, read as the constant stage at 4
    sequences), each (arm, stage, steps, sample) once, the newest reading of it winning."""
    old = list(previous.get("readings", []))
    for arm, row in previous.get("arms", {}).items():
        old.append({"arm": arm, "stage": "constant", "eval_sequences": 4, **row})
    key = lambda r: (r["arm"], r["stage"], r["steps"], r["eval_sequences"])  # noqa: E731
    by_key = {key(r): r for r in old + readings}
    return sorted(by_key.values(), key=lambda r: (r["eval_sequences"], r["steps"], r["stage"], _order(r["arm"])))


def _order(arm: str) -> int:
    return ARMS.index(arm) if arm in ARMS else len(ARMS)


def markdown(result: dict) -> str:
    lines = [
        "### XFeat's map in the tokens, against the same continuation without it (issue 29, item 4)",
        "",
        "Written by `experiments/xfeat_ab.py` (`make learn-xfeat-ab`): both arms continue the learn-e2e run's ADen"
        f" phase from its checkpoint at step {result['init_step']} ({result['init_hours']} h of training), with the"
        " same recipe, seed and steps on one thread each; the xfeat arm adds XFeat's frozen 64-d map pooled to 5x5 to"
        " each image's vector, its input columns starting at zero. Stage `constant`: the run's learning rate (1e-4);"
        " `cooldown`: from the constant stage's last checkpoint, the rate decayed over the extra steps (cosine, to a"
        " tenth); `reference`: a checkpoint of the run itself, its steps counted from the arms' start. Val sample"
        " (held-out objects, the given sequences a category, 2 orders), top-1 Acc@15 (%), mean over N = 2..8.",
        "",
        "| arm | stage | steps past the start | val sequences a category | well-posed, MM at 50 (served)"
        " | well-posed, discriminator | symmetric, symmetry-aware (MM) | its prior |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for row in result["readings"]:
        mm, disc = row["mm"], row["discriminator"]
        cells = [mm["well-posed"], disc["well-posed"], mm["symmetric, symmetry-aware"]]
        cells.append(mm["symmetric prior, symmetry-aware"])
        text = " | ".join("-" if v is None else f"{v:.1f}" for v in cells)
        lines.append(f"| {row['arm']} | {row['stage']} | {row['steps']} | {row['eval_sequences']} | {text} |")
    lines += ["", f"Last measured {result['date']} on {result['hardware']}."]
    return "\n".join(lines)


def main() -> int:
    home = Path(os.environ.get("ADEN_LEARN_HOME", Path.home() / ".cache" / "aden-learn"))
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--data", type=Path, default=home / "render-v2")
    parser.add_argument("--cache", type=Path, default=home / "cache" / "v2_train_stem14x1.safetensors")
    parser.add_argument("--matcher-cache", type=Path, default=home / "cache" / "v2_train_xfeat.safetensors")
    parser.add_argument("--init", type=Path, default=home / "e2e" / "run.safetensors")
    parser.add_argument("--work", type=Path, default=home / "e2e" / "xfeat-ab")
    parser.add_argument("--steps", type=int, default=1500, help="each arm's training steps in all")
    parser.add_argument("--cooldown-steps", type=int, default=0, help="then this many, the rate decayed (0: none)")
    parser.add_argument("--eval-sequences", type=int, default=4)
    parser.add_argument("--json", type=Path, default=ROOT / "docs" / "learning" / "xfeat_ab.json")
    parser.add_argument("--doc", type=Path, default=ROOT / "docs" / "learning.md")
    parser.add_argument(
        "--reference",
        action="append",
        metavar="LABEL=CHECKPOINT",
        help="also score this checkpoint of the run (e.g. the shipped model's), its steps counted from the start",
    )
    parser.add_argument("--eval-only", action="store_true", help="score the arms' checkpoints as they are")
    parser.add_argument(
        "--adopt",
        metavar="ARM-STAGE",
        help="then make that checkpoint the run's, e.g. xfeat-cooldown",
    )
    args = parser.parse_args()
    start = args.work / "init.safetensors"
    if not start.is_file():  # one copy, taken once: the run goes on, and both arms must start from the same weights
        args.work.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(args.init, start)
    if not args.eval_only:
        run_side_by_side({arm: arm_command(args, arm) for arm in ARMS}, args.work / "logs")
        if args.cooldown_steps:
            run_side_by_side({f"{arm}-cooldown": cooldown_command(args, arm) for arm in ARMS}, args.work / "logs")
    init = read_metadata(start)
    previous = json.loads(args.json.read_text()) if args.json.is_file() else {}
    result = {
        "init_step": int(init.get("train_steps", 0)),
        "init_hours": init.get("train_hours", "?"),
        "readings": merged(previous, evaluations(args)),
        "commands": {arm: " ".join(arm_command(args, arm)) for arm in ARMS},
        "date": datetime.now(timezone.utc).isoformat(timespec="minutes"),
        "hardware": f"{cpu_name()} ({available_cpus()} cores; each arm and each evaluation on 1 thread)",
    }
    if args.cooldown_steps:
        result["cooldown_commands"] = {arm: " ".join(cooldown_command(args, arm)) for arm in ARMS}
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(result, indent=2) + "\n")
    args.doc.write_text(splice_section(args.doc.read_text(), SECTION, markdown(result)))
    print(markdown(result))
    if args.adopt:
        arm, _, stage = args.adopt.partition("-")
        adopt(args, arm, stage, result["readings"])
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
