"""docs/data.md and docs/data_contact_sheet.png from a real `aden render` output (never by hand).

    python -m model.reports.data data/render-v2-sample --out docs/data.md --sheet docs/data_contact_sheet.png

Reads the render's dataset_card.json (counts, splits, timings, the command) and its frames; the contact sheet
shows sequences of every scene style, four frames along each capture's loop and the first frame's mask.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from PIL import Image, ImageDraw

from model.data.co3d_format import SPLITS

THUMB = 112  # pixels, the long side of a thumbnail
PER_ROW = 2  # sequences side by side
MAX_BYTES = 1_000_000
FULL_POOL_SEQUENCES = 20_000


def _sample_sequences(root: Path, count: int) -> list[dict]:
    """`count` sequences drawn at random (seeded) so that the sheet shows the styles in their proportions; a third
    of them from the catalogue's meshes, which are a small share of the pool but the real scans."""
    import numpy as np

    infos = []
    for path in sorted(root.glob("*/*/render.json")):
        info = json.loads(path.read_text())
        info["dir"] = path.parent
        infos.append(info)
    order = np.random.default_rng(0).permutation(len(infos))
    catalogue = [infos[i] for i in order if "procedural" not in infos[i]][: count // 3]
    procedural = [infos[i] for i in order if "procedural" in infos[i]][: count - len(catalogue)]
    picked = catalogue + procedural
    return sorted(picked, key=lambda info: (info["category"], info["object"]))


def _thumb(path: Path) -> Image.Image:
    with Image.open(path) as img:
        image = img.convert("RGB")
    image.thumbnail((THUMB, THUMB))
    return image


def contact_sheet(root: Path, out: Path, sequences: int = 20) -> list[dict]:
    """Writes the sheet (PNG, < 1 MB); returns the sequences shown."""
    picked = _sample_sequences(root, sequences)
    rows = (len(picked) + PER_ROW - 1) // PER_ROW
    cell, label = THUMB + 2, 12
    sheet = Image.new("RGB", (PER_ROW * 5 * cell + (PER_ROW - 1) * 8, rows * (cell + label)), (255, 255, 255))
    draw = ImageDraw.Draw(sheet)
    for n, info in enumerate(picked):
        frames = sorted((info["dir"] / "images").glob("*.jpg"))
        chosen = [frames[round(i * (len(frames) - 1) / 3)] for i in range(4)]
        x0 = (n % PER_ROW) * (5 * cell + 8)
        y0 = (n // PER_ROW) * (cell + label)
        symmetry = info.get("symmetry", {}).get("object_frame", {}).get("kind", "?")
        style = info.get("scene", {}).get("style", "v1")
        text = f"{info['object'][:22]} ({info['category']}) {symmetry}, {info['split']}, {style}"
        draw.text((x0 + 2, y0), text, fill=(0, 0, 0))
        for c, frame in enumerate(chosen):
            sheet.paste(_thumb(frame), (x0 + c * cell, y0 + label))
        mask = info["dir"] / "masks" / chosen[0].name.replace(".jpg", ".png")
        sheet.paste(_thumb(mask), (x0 + 4 * cell, y0 + label))
    out.parent.mkdir(parents=True, exist_ok=True)
    sheet.save(out, optimize=True)
    if out.stat().st_size > MAX_BYTES:  # photos compress badly losslessly: 256 colours keep it small
        sheet.quantize(colors=256, method=Image.Quantize.MEDIANCUT).save(out, optimize=True)
    return picked


def _split_rows(card: dict) -> list[str]:
    lines = [
        "| split | sequences | distinct objects | procedural objects | well-posed sequences | share well-posed | "
        "styles | symmetry labels |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for split, row in card["pool"].items():
        styles = ", ".join(f"{k} {v}" for k, v in row["styles"].items())
        symmetry = ", ".join(f"{k} {v}" for k, v in row["symmetry"].items())
        share = "-" if row["well_posed_share"] is None else f"{100 * row['well_posed_share']:.1f}%"
        lines.append(
            f"| {split} | {row['sequences']} | {row['objects']} | {row['procedural_objects']} | "
            f"{row['well_posed_sequences']} | {share} | {styles} | {symmetry} |"
        )
    return lines


# What the probes read, from their code (their JSON records no box mode): the observability probe's stem caches are
# CO3DDataset's crops, at the mask box (experiments/reduced_cache.py, experiments/observability_probe.py); the
# two-view probe runs SIFT on the full frames (experiments/two_view_probe.py).
PROBE_BOXES = (
    "The observability probes read crops at the objects' mask boxes (as `aden evaluate --boxes mask`, the paper's "
    "protocol), not photos alone; the two-view probe reads the whole frames, no box."
)


def probe_section(probes: list[Path]) -> list[str]:
    """The probes' own tables (written by experiments/observability_probe.py and experiments/two_view_probe.py)."""
    if not probes:
        return []
    lines = [
        "## Is the pose observable?",
        "",
        "Probes that read the renders' pixels, each against priors that ignore them (the identity, and the best "
        "constant rotation: with cameras walking a loop, most pairs are a similar azimuth step apart). Each table "
        f"is its script's own output, with the command that made it. {PROBE_BOXES}",
        "",
    ]
    for path in probes:
        lines += [path.read_text().strip(), ""]
    return lines


def report(
    root: Path,
    card: dict,
    sheet: str,
    shown: list[dict],
    full_command: str,
    conditions: str = "",
    probes: list[Path] | None = None,
) -> str:
    render, pool = card["render"], card["pool"]
    train = pool["train"]
    frames_per_seq = card["frames_per_sequence"]
    minutes = FULL_POOL_SEQUENCES / render["sequences_per_second"] / 60
    idle = render.get("idle_sequences_per_second")
    cpu_note = (
        f"The render's processes used {render['cpu_seconds']} CPU seconds ({render['cpu_ms_per_frame']} ms a frame)."
    )
    if card["num_sequences"] >= FULL_POOL_SEQUENCES:
        idle_note = (
            f"{cpu_note} This render is the full pool (at least {FULL_POOL_SEQUENCES:,} sequences): it took "
            f"**{render['seconds'] / 60:.1f} minutes**, measured."
        )
    elif idle:
        idle_note = (
            f"{cpu_note} An estimate from that, not a measurement: with a core each, as on an idle machine, "
            f"{render['workers']} workers make **{idle} sequences/s** ({idle * frames_per_seq:.0f} frames/s), and the "
            f"full pool of {FULL_POOL_SEQUENCES:,} sequences takes about **{FULL_POOL_SEQUENCES / idle / 60:.0f} "
            f"minutes**; at this render's wall-clock rate, about {minutes:.0f} minutes. (The full pool renders 8 "
            "sequences of each catalogue mesh where this render has 2: more sequences of the bigger scanned meshes, "
            "each mesh loaded once for 8 of them; the estimate scales this render's mix.)"
        )
    else:
        idle_note = (
            f"At this rate the full pool of {FULL_POOL_SEQUENCES:,} sequences takes about {minutes:.0f} minutes."
        )
    unseen = card["categories"]["unseen (test split only)"]
    lines = [
        "# Data v2: scenes where the pose can be seen, from thousands of distinct objects",
        "",
        f"Written by `model/reports/data.py` from the render in `{root}`; do not edit by hand.",
        "",
        f"- Made by: `{card.get('command') or 'aden render ' + str(card['arguments'])}` (look {card['look']}, "
        f"seed {card['seed']}; robosuite's asset files on `PYTHONPATH` where its objects are counted).",
        f"- {card['num_sequences']} sequences, {card['num_frames']} frames ({frames_per_seq} per sequence), "
        f"image sizes (W, H) {card['cameras']['image_sizes_wh']}.",
        f"- **{train['objects']} distinct training objects** ({train['procedural_objects']} procedural), "
        f"**{100 * (train['well_posed_share'] or 0):.1f}% of the training sequences well-posed** (symmetry label "
        '"none": the relative azimuth can be seen).',
        f"- Held-out categories (test only): {', '.join(unseen)}. Held-out instances of seen categories are in "
        "test and val; no val or test object is ever in train (splits are by object, model/data/pool.py). "
        "test_seen, where present, holds new sequences of training objects (never trained on).",
        "",
        "## Splits",
        "",
        *_split_rows(card),
        "",
        "## Render speed",
        "",
        f"{render['seconds']} s wall clock with {render['workers']} worker processes on {render['machine']}: "
        f"**{render['sequences_per_second']} sequences/s, {render['frames_per_second']} frames/s** "
        f"({render['ms_per_frame_wall']} ms a frame, everything included: meshes, scenes, shadows, JPEG and PNG "
        f"files, annotations). The 1-minute load average was {render['load_average_1min_start_end'][0]} at the "
        f"start and {render['load_average_1min_start_end'][1]} at the end." + (f" {conditions}" if conditions else ""),
        "",
        idle_note + f" Its command ({frames_per_seq} frames a sequence, as here):",
        "",
        f"    {full_command}",
        "",
        "## What a sequence looks like",
        "",
        "The object stands on a support (a table top on legs, or the floor) textured with a material (LIBERO's and "
        "robosuite's wood, marble, tiles, plaster), inside a surround (a box room or a round backdrop) papered with "
        "a real photo (mirrored tiles, shown as photographed) or a material, with 2-5 procedural props on the floor "
        "beyond the cameras' path (they never hide the object). One light fixed in the room casts the object's "
        "soft shadow (a shadow map) plus a hemisphere fill; the camera renders everything, so the background "
        "moves as in a walk-around capture. A minority of sequences is the lone object over a panned photo "
        "(renderer v1's backdrop) or a flat colour. The mask is the object's alone.",
        "",
        "Objects: every usable textured mesh of the installed packages (LIBERO's five asset wheels, pybullet_data, "
        "robosuite's objects where installed; panda3d's models are kept out, for held-out evaluation) and "
        "procedural compositions of primitives (model/data/procedural.py), one distinct object per sequence. "
        "Symmetry: declared for catalogue meshes (model/data/meshes.py), known by construction for procedural ones "
        '(an off-axis detail or a printed photo makes an object "none"), stored in each sequence annotation with '
        "its axis in the annotations' world frame; `aden evaluate` reports well-posed and symmetric objects apart "
        "with a symmetry-aware rotation error and the prior's accuracy.",
        "",
        f"![contact sheet: four frames along each loop, and the first frame's mask]({sheet})",
        "",
        "Rows of the sheet: " + "; ".join(f"{s['object']} ({s['category']})" for s in shown) + ".",
        "",
        *probe_section(probes or []),
        "## Categories",
        "",
        card_table(card),
    ]
    return "\n".join(lines) + "\n"


def card_table(card: dict) -> str:
    unseen = set(card["categories"]["unseen (test split only)"])
    splits = [s for s in SPLITS if s in card["sequences"]]  # a card written before test_seen has three
    lines = ["| category | split of category | objects | " + " | ".join(splits) + " |"]
    lines.append("|---|---|---|" + "---|" * len(splits))
    for category, objects in sorted(card["objects"].items()):
        count = card["procedural_objects_per_category"].get(category)
        shown = f"{count} procedural" if count else f"{len(objects)}: " + ", ".join(objects)
        counts = " | ".join(str(card["sequences"][s].get(category, 0)) for s in splits)
        lines.append(f"| {category} | {'unseen' if category in unseen else 'seen'} | {shown} | {counts} |")
    return "\n".join(lines)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("root", type=Path, help="an `aden render` output folder")
    parser.add_argument("--out", type=Path, default=Path("docs/data.md"))
    parser.add_argument("--sheet", type=Path, default=Path("docs/data_contact_sheet.png"))
    parser.add_argument("--full-command", default="make data-v2", help="the full pool's command, quoted in the page")
    parser.add_argument(
        "--conditions", default="", help="what else ran on the machine during the render, quoted beside its speed"
    )
    parser.add_argument("--probes", type=Path, nargs="*", default=[], help="probe tables (.md) to include")
    parser.add_argument("--sequences", type=int, default=20, help="sequences on the contact sheet")
    args = parser.parse_args()
    card = json.loads((args.root / "dataset_card.json").read_text())
    shown = contact_sheet(args.root, args.sheet, args.sequences)
    sheet = Path(args.sheet).resolve().relative_to(Path(args.out).resolve().parent)
    args.out.write_text(report(args.root, card, str(sheet), shown, args.full_command, args.conditions, args.probes))
    print(f"wrote {args.out} and {args.sheet} ({args.sheet.stat().st_size // 1024} KB)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
