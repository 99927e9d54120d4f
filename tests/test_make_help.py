"""`make` alone prints the menu (issue 46): the newcomer's two commands first, and only targets that exist."""

from __future__ import annotations

import re
import shlex
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_make_alone_prints_the_menu_of_existing_targets():
    if shutil.which("make") is None:
        pytest.skip("no make on this machine")
    menu = subprocess.run(["make", "-s"], cwd=ROOT, capture_output=True, text=True, check=True, timeout=60).stdout
    lines = menu.splitlines()
    assert lines[0].startswith("make serve ")
    assert lines[1].startswith("make test ")
    defined = set(re.findall(r"^([A-Za-z0-9][A-Za-z0-9_.-]*):", (ROOT / "Makefile").read_text(), flags=re.M))
    listed = {name for line in lines if line.startswith("make ") for name in line.split("  ")[0][5:].split(" | ")}
    assert listed - defined == set()
    assert len(listed) >= 10


# The targets that ship: the model (ship-e2e, shipped-model, ship-sloppy: the fine-tune's chosen step), its
# temperature for photos sent alone (ship-photos-temperature) and the box finder's weights (box-finder). No other
# target may write model/weights/ (issue 46).
SHIPPING = {"ship-e2e", "shipped-model", "ship-sloppy", "ship-photos-temperature", "box-finder"}
# Options whose value a command only reads; every other mention of model/weights/ counts as a write.
READ_OPTIONS = {"--checkpoint", "--init"}
# `git show REV:model/weights/...` reads a committed blob.
_GIT_BLOB = re.compile(r"^[\w.~^-]+:model/weights/")


def weights_written(command: str) -> list[str]:
    """The model/weights/ paths a shell command may write: all it names but the values of READ_OPTIONS (unless
    `--photos-record` asks aden calibrate to write beside its --checkpoint) and the blobs `git show` reads."""
    try:
        tokens = shlex.split(command)
    except ValueError:  # an unbalanced quote in an odd line: words are enough here
        tokens = command.split()
    writes_beside_input = "--photos-record" in tokens
    found = []
    for before, token in zip(["", *tokens[:-1]], tokens, strict=True):
        path = re.sub(r"^[^/=]*=", "", token).lstrip(">")  # --out=PATH, VAR=PATH, >PATH
        if _GIT_BLOB.match(path) or not path.startswith("model/weights/"):
            continue
        if before in READ_OPTIONS and not writes_beside_input:
            continue
        found.append(path)
    return found


def targets(root: Path) -> list[str]:
    text = "".join(path.read_text() for path in (root / "Makefile", root / "experiments.mk") if path.is_file())
    return sorted(set(re.findall(r"^([A-Za-z0-9][A-Za-z0-9_-]*):(?!=)", text, flags=re.M)))


def weights_writers(root: Path) -> dict[str, list[str]]:
    """target -> the model/weights/ paths its dry run (`make -n`: its prerequisites and sub-makes included, every
    variable expanded) may write."""
    writers = {}
    for target in targets(root):
        run = subprocess.run(
            ["make", "-n", "--no-print-directory", target], cwd=root, capture_output=True, text=True, timeout=60
        )
        assert run.returncode == 0, f"make -n {target}: {run.stderr}"
        written = [path for line in run.stdout.replace("\\\n", " ").splitlines() for path in weights_written(line)]
        if written:
            writers[target] = written
    return writers


def test_no_target_but_the_shipping_ones_writes_model_weights():
    if shutil.which("make") is None:
        pytest.skip("no make on this machine")
    writers = weights_writers(ROOT)
    assert "ship-e2e" in writers  # the check sees the one write it must allow
    assert set(writers) - SHIPPING == set(), {t: w for t, w in writers.items() if t not in SHIPPING}


def test_the_weights_check_tells_writes_from_reads(tmp_path):
    if shutil.which("make") is None:
        pytest.skip("no make on this machine")
    (tmp_path / "Makefile").write_text(
        "SHIPPED := model/weights/aden_cpu.safetensors\n"
        "reads:\n\taden evaluate --checkpoint $(SHIPPED) --out runs/x.json\n"
        "\tgit show HEAD~1:$(SHIPPED) > runs/previous.safetensors\n"
        "\tprintf '%s\\n' \"make ship  writes $(SHIPPED)\"\n"
        "copies:\n\tcp runs/x.safetensors $(SHIPPED)\n"
        "calibrates:\n\taden calibrate --checkpoint runs/x.safetensors --out=$(SHIPPED)\n"
        "records:\n\taden calibrate --photos-record --checkpoint $(SHIPPED)\n"
        "redirects:\n\tgit show HEAD:x >$(SHIPPED)\n"
        "include experiments.mk\n"
    )
    (tmp_path / "experiments.mk").write_text("quantizes:\n\taden box-finder quantize --weights model/weights/f.st\n")
    assert sorted(weights_writers(tmp_path)) == ["calibrates", "copies", "quantizes", "records", "redirects"]
