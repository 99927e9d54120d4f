"""A file of scripts/ or experiments/ imported as a module by its path (neither folder is a package)."""

from __future__ import annotations

import importlib.util
from pathlib import Path
from types import ModuleType

ROOT = Path(__file__).resolve().parents[1]


def _load(path: Path) -> ModuleType:
    spec = importlib.util.spec_from_file_location(path.stem, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def load_script(name: str) -> ModuleType:
    """scripts/<name>.py: the long training run's driver and its kin."""
    return _load(ROOT / "scripts" / f"{name}.py")


def load_experiment(name: str) -> ModuleType:
    """experiments/<name>.py: a one-off study."""
    return _load(ROOT / "experiments" / f"{name}.py")
