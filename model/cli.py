"""The `aden` command line. Each subcommand lives in its own module with `configure(parser)` and `run(args)`.

Subcommands are imported only when chosen, so `aden --help` stays fast and one broken optional
dependency cannot take the others down.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from model.portable_paths import portable

# name -> (module, one-line help). Later issues add serve, train, evaluate, bench, loadtest here.
COMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("model.demo", "run the model on real photos and print ranked pose hypotheses"),
    "info": ("model.info", "print a preset's or checkpoint's configuration and parameter counts"),
    "train": ("model.training.cli", "train a preset on a CO3D v2 root (real or rendered)"),
    "evaluate": ("model.evaluation.cli", "the paper's metrics for a checkpoint on a CO3D v2 root"),
    "evaluate-capture": (
        "model.multiview.capture_eval",
        "a capture session's accuracy: dense walk-arounds streamed frame by frame (issue 30), as JSON",
    ),
    "quantize": (
        "model.quantize_cli",
        "the checkpoint's int8 backbone (ONNX Runtime QDQ, calibrated on train crops) and its accuracy record",
    ),
    "box-finder": ("model.box_finder.cli", "train the box finder (the object's box in a photo) on a render's masks"),
    "calibrate": (
        "model.evaluation.calibrate_cli",
        "fit the softmax temperature on held-out sets, store it in a checkpoint",
    ),
    "report": ("model.evaluation.report_cli", "write docs/benchmark.md from `aden evaluate` results"),
    "render": ("model.data.render_cli", "render CO3D-like captures of real scanned meshes in the CO3D v2 layout"),
    "render-ood": ("model.data.ood.cli", "render the out-of-domain validation set (issue 44) in the CO3D v2 layout"),
    "serve": ("service.cli", "start the REST + gRPC pose service"),
    "estimate": ("service.client.cli", "send photos to a running pose service; table, JSON, plot or export"),
    "box-finder-bench": ("perf.box_finder_bench", "the box finder's cost beside the served forward, as JSON"),
    "bench": ("perf.bench", "model forward, heads, preprocessing and fast-path timings, as JSON"),
    "loadtest": ("perf.loadtest", "closed- and open-loop load on a pose service (REST or gRPC), as JSON and CSV"),
    "perf-report": ("perf.report", "write docs/performance.md from `aden bench` and `aden loadtest` JSON"),
}


def build_parser(argv: list[str]) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="aden", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    chosen = next((a for a in argv if not a.startswith("-")), None)
    for name, (module_name, help_text) in COMMANDS.items():
        command_parser = sub.add_parser(name, help=help_text, description=help_text)
        if name == chosen:
            importlib.import_module(module_name).configure(command_parser)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    args = build_parser(argv).parse_args(argv)
    # The command as given, for the recipes and reports that record it (sys.argv is not it when main is called),
    # its paths spelled as they hold on any machine (model/portable_paths.py).
    args.command_line = portable("aden " + " ".join(argv))
    module = importlib.import_module(COMMANDS[args.command][0])
    return int(module.run(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
