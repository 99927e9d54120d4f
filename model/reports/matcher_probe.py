"""docs/learning.md's section on geometry-aware frozen features (issue 29, item 4): the observability probe
(experiments/observability_probe.py) on the ImageNet maps, XFeat's and DISK's, each row read from the probe's JSON.

A matcher's features join the model's tokens only if its spatial probe beats the ImageNet maps' on the same
training crops and test pairs (the whole training split: 17.2 % Acc@15 on held-out objects, well-posed).

    python -m model.reports.matcher_probe --markdown docs/learning.md
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from model.evaluation.sections import splice_section

ROOT = Path(__file__).resolve().parents[2]
PROBES = ROOT / "docs" / "learning"
SECTION = "matchers"
# (comparison, features, probe JSON): rows of one comparison share their training crops and test pairs.
RUNS = (
    ("whole training split", "ImageNet MobileNetV2, 5x5 maps, PCA 64", "observability_probe_full_test.json"),
    ("whole training split", "XFeat 64-d dense map, pooled to 5x5", "observability_probe_xfeat.json"),
    ("first 20 sequences a category", "ImageNet MobileNetV2, 5x5 maps", "observability_probe_subset20_imagenet.json"),
    ("first 20 sequences a category", "XFeat 64-d dense map, pooled to 5x5", "observability_probe_subset20_xfeat.json"),
    ("first 20 sequences a category", "DISK 128-d dense map, pooled to 5x5", "observability_probe_subset20_disk.json"),
)
REFERENCE = "ImageNet"


def rows(probes: Path) -> list[dict]:
    found = []
    for comparison, features, name in RUNS:
        path = probes / name
        if path.is_file():
            record = json.loads(path.read_text())
            found.append({"comparison": comparison, "features": features, "file": name, **record})
    return found


def verdicts(found: list[dict]) -> list[str]:
    """Per comparison, each matcher's spatial Acc@15 against the ImageNet row's: kept only if above it."""
    lines = []
    for comparison in dict.fromkeys(r["comparison"] for r in found):
        group = [r for r in found if r["comparison"] == comparison]
        reference = next((r for r in group if r["features"].startswith(REFERENCE)), None)
        if reference is None:
            continue
        bar = reference["summary"]["well-posed"]["probe, spatial"]["15"]
        for r in group:
            if r is reference:
                continue
            score = r["summary"]["well-posed"]["probe, spatial"]["15"]
            verdict = "beats it: keep" if score > bar else "does not beat it: not kept"
            lines.append(f"- {comparison}: {r['features']} {score:.1f} % against ImageNet's {bar:.1f} %, {verdict}.")
    return lines


def section(found: list[dict]) -> str:
    out = [
        "### Geometry-aware frozen features: the observability probe on matchers' maps (issue 29)",
        "",
        "The probe of docs/data.md (a small MLP classifying the relative rotation of an ordered pair of frames "
        "among 96 anchors from the two crops' frozen maps), on the same crops and test pairs (held-out objects, the "
        "first 20 sequences a category of the test split) for every features row of a comparison. Caches: "
        "`experiments/matcher_feature_cache.py`; commands: `make probe-xfeat`, `make probe-disk`. Acc@15 / Acc@30 in % "
        "of ordered test pairs.",
        "",
        "| comparison | features | training sequences | test pairs (well-posed) | pooled Acc@15 | spatial Acc@15 "
        "| spatial Acc@30 | symmetric: spatial Acc@15 | machine |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in found:
        well, symmetric = r["summary"]["well-posed"], r["summary"]["symmetric"]
        out.append(
            f"| {r['comparison']} | {r['features']} | {r['meta']['train_sequences']:,} | {well['pairs']:,} | "
            f"{well['probe, pooled']['15']:.1f} | {well['probe, spatial']['15']:.1f} | "
            f"{well['probe, spatial']['30']:.1f} | {symmetric['probe, spatial']['15']:.1f} | {r['meta']['machine']} |"
        )
    out += ["", *verdicts(found), "", "Commands:", ""]
    out += [f"- `{r['meta']['command']}`" for r in found]
    return "\n".join(out)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--markdown", type=Path, required=True)
    parser.add_argument("--probes", type=Path, default=PROBES, help="where the probes' JSON files are")
    args = parser.parse_args()
    found = rows(args.probes)
    if not found:
        raise SystemExit(f"error: no probe JSON of {[name for *_, name in RUNS]} in {args.probes}")
    args.markdown.write_text(splice_section(args.markdown.read_text(), SECTION, section(found)))
    print(f"wrote section {SECTION!r} of {args.markdown}: {len(found)} probes")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
