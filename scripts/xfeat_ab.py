"""Issue 29, item 4: does XFeat's frozen map help once the backbone trains? Two arms from one checkpoint, one change.

Both arms continue the learn-e2e run's ADen phase (scripts/learn_e2e.py's recipe, unchanged) from the same copy of
its checkpoint, for the same steps, side by side on one thread each:
- control: the run's model as it is;
- xfeat: the same model with `matcher_features` "xfeat", grown from the checkpoint with its new input columns at zero
  (model/training/grow.py), reading XFeat's cached maps of the same crops (scripts/matcher_feature_cache.py).
Then each arm's checkpoint is scored on the run's val sample (held-out objects, 4 sequences a category, 2 orders),
ranked as served (MM at the discriminator's top 50) and by the discriminator. Resumable: each arm continues from its
state.pt up to --steps, so a later stretch of work raises --steps and runs this again.

    python scripts/xfeat_ab.py --matcher-cache data/cache/v2_train_xfeat.safetensors --steps 1500

--init (the committed model/weights/learn_e2e.safetensors) is copied once into --work: the run goes on after.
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
    common = common_args(args.data, args.cache)
    common[common.index("--steps") + 1] = str(args.steps)
    recipe = list(RECIPES["aden"])
    out = args.work / arm
    extra = []
    if arm == "xfeat":
        model = json.loads(recipe[recipe.index("--model") + 1])
        recipe[recipe.index("--model") + 1] = json.dumps({**model, "matcher_features": "xfeat"})
        extra = ["--matcher-cache", str(args.matcher_cache)]
    resume = ["--resume"] if (out / "state.pt").is_file() else []
    return [
        sys.executable, "-m", "model.cli", "train", "--out", str(out), *common, *recipe, *extra,
        "--init", str(args.work / "init.safetensors"), *resume,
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


def evaluations(args: argparse.Namespace) -> dict[str, dict[str, Path]]:
    """Each arm's checkpoint on the val sample, every ranking: (arm, ranking) -> the results JSON."""
    outs = {arm: {r: args.work / "eval" / f"{arm}-{r}.json" for r in RANKINGS} for arm in ARMS}
    commands = {}
    for arm in ARMS:
        for ranking, flags in RANKINGS.items():
            commands[f"eval-{arm}-{ranking}"] = [
                sys.executable, "-m", "model.cli", "evaluate", "--data", str(args.data), "--split", "val",
                "--checkpoint", str(args.work / arm / "checkpoint.safetensors"), "--max-sequences",
                str(args.eval_sequences), "--orders", "2", *flags, "--out", str(outs[arm][ranking]),
            ]  # fmt: skip
    for pair in (list(commands.items())[i : i + 2] for i in range(0, len(commands), 2)):  # two at a time: 2 cores
        run_side_by_side(dict(pair), args.work / "logs")
    return outs


def summary(outs: dict[str, dict[str, Path]]) -> dict:
    rows = {}
    for arm, by_ranking in outs.items():
        row: dict = {}
        for ranking, path in by_ranking.items():
            results = json.loads(path.read_text())
            row[ranking] = {
                "well-posed": class_figure(results, "well-posed"),
                "symmetric, symmetry-aware": class_figure(results, "symmetric", "sym_rot_acc@15"),
                "symmetric prior, symmetry-aware": class_figure(results, "symmetric", "prior_sym_rot_acc@15"),
                "command": results["meta"]["command"],
            }
            row["steps"] = int(results["meta"]["trained"].get("train_steps", 0))
        rows[arm] = row
    return rows


def markdown(result: dict) -> str:
    lines = [
        "### XFeat's map in the tokens, against the same continuation without it (issue 29, item 4)",
        "",
        "Written by `scripts/xfeat_ab.py` (`make learn-xfeat-ab`): both arms continue the learn-e2e run's ADen phase"
        f" from its checkpoint at step {result['init_step']} ({result['init_hours']} h of training), with the same"
        " recipe, seed and steps on one thread each; the xfeat arm adds XFeat's frozen 64-d map pooled to 5x5 to each"
        " image's vector, its input columns starting at zero. Val sample (held-out objects, 4 sequences a category,"
        " 2 orders), top-1 Acc@15 (%), mean over N = 2..8.",
        "",
        "| arm | steps | well-posed, MM at 50 (served) | well-posed, discriminator | symmetric, symmetry-aware (MM)"
        " | its prior |",
        "|---|---|---|---|---|---|",
    ]
    for arm, row in result["arms"].items():
        mm, disc = row["mm"], row["discriminator"]
        cells = [mm["well-posed"], disc["well-posed"], mm["symmetric, symmetry-aware"]]
        cells.append(mm["symmetric prior, symmetry-aware"])
        text = " | ".join("-" if v is None else f"{v:.1f}" for v in cells)
        lines.append(f"| {arm} | {row['steps']} | {text} |")
    lines += ["", f"Measured {result['date']} on {result['hardware']}."]
    return "\n".join(lines)


def main() -> int:
    home = Path(os.environ.get("ADEN_LEARN_HOME", Path.home() / ".cache" / "aden-learn"))
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--data", type=Path, default=home / "render-v2")
    parser.add_argument("--cache", type=Path, default=home / "cache" / "v2_train_stem14x1.safetensors")
    parser.add_argument("--matcher-cache", type=Path, default=home / "cache" / "v2_train_xfeat.safetensors")
    parser.add_argument("--init", type=Path, default=ROOT / "model" / "weights" / "learn_e2e.safetensors")
    parser.add_argument("--work", type=Path, default=home / "e2e" / "xfeat-ab")
    parser.add_argument("--steps", type=int, default=1500, help="each arm's training steps in all")
    parser.add_argument("--eval-sequences", type=int, default=4)
    parser.add_argument("--json", type=Path, default=ROOT / "docs" / "learning" / "xfeat_ab.json")
    parser.add_argument("--doc", type=Path, default=ROOT / "docs" / "learning.md")
    parser.add_argument("--eval-only", action="store_true", help="score the arms' checkpoints as they are")
    args = parser.parse_args()
    start = args.work / "init.safetensors"
    if not start.is_file():  # one copy, taken once: the run goes on, and both arms must start from the same weights
        args.work.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(args.init, start)
    if not args.eval_only:
        run_side_by_side({arm: arm_command(args, arm) for arm in ARMS}, args.work / "logs")
    init = read_metadata(start)
    result = {
        "init_step": int(init.get("train_steps", 0)),
        "init_hours": init.get("train_hours", "?"),
        "arms": summary(evaluations(args)),
        "commands": {arm: " ".join(arm_command(args, arm)) for arm in ARMS},
        "date": datetime.now(timezone.utc).isoformat(timespec="minutes"),
        "hardware": f"{cpu_name()} ({available_cpus()} cores; each arm and each evaluation on 1 thread)",
    }
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(result, indent=2) + "\n")
    args.doc.write_text(splice_section(args.doc.read_text(), SECTION, markdown(result)))
    print(markdown(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
