"""The object pool of a data-v2 render and its splits: which objects, which sequences, train / val / test.

Objects are the catalogue's meshes (model/data/meshes.py) and procedural ones (model/data/procedural.py).
Splits are by object, never by sequence, so no test or val object is ever trained on:

- every object of a held-out (unseen) category goes to "test";
- of the seen categories, held-out instances go to "test" and others to "val" (calibration, early stopping):
  for the catalogue, per category, round(test_fraction * n) objects (at least one where a category has three
  or more) and round(val_fraction * n) (at least one where it has five or more), chosen by the seed; each
  procedural object draws its split with those probabilities;
- "test_seen" holds new sequences of training objects (issue 16's stage 2: seen objects, new sequences): the
  last of a training catalogue mesh's K >= 2 sequences, and a second sequence of a `seen_fraction` share of the
  training procedural objects. Their objects are trained on; these sequences never are.
"""

from __future__ import annotations

import zlib
from collections import defaultdict
from dataclasses import dataclass

import numpy as np

from model.data.meshes import CatalogueEntry
from model.data.procedural import UNSEEN_CATEGORIES, procedural_category, procedural_name


@dataclass(frozen=True)
class PoolObject:
    """One distinct object: a catalogue mesh (`entry`) or procedural object number `procedural`."""

    name: str
    category: str
    unseen: bool
    entry: CatalogueEntry | None = None
    procedural: int | None = None


@dataclass(frozen=True)
class SceneJob:
    """One sequence to render: its object, its name and its split."""

    obj: PoolObject
    name: str
    split: str


def catalogue_objects(entries: list[CatalogueEntry]) -> list[PoolObject]:
    return [PoolObject(e.name, e.category, e.unseen, entry=e) for e in entries]


def procedural_objects(seed: int, count: int) -> list[PoolObject]:
    """Procedural objects 0..count-1 of `seed` (their categories are drawn without building a mesh)."""
    out = []
    for index in range(count):
        category = procedural_category(seed, index)
        out.append(PoolObject(procedural_name(index), category, category in UNSEEN_CATEGORIES, procedural=index))
    return out


def assign_splits(
    objects: list[PoolObject], seed: int, val_fraction: float = 0.05, test_fraction: float = 0.1
) -> dict[str, str]:
    """Object name -> "train" | "val" | "test" (see the module doc)."""
    splits: dict[str, str] = {}
    catalogue: dict[str, list[PoolObject]] = defaultdict(list)
    for obj in objects:
        if obj.unseen:
            splits[obj.name] = "test"
        elif obj.procedural is not None:
            u = np.random.default_rng([seed, zlib.crc32(obj.name.encode()), 17]).uniform()
            splits[obj.name] = "test" if u < test_fraction else "val" if u < test_fraction + val_fraction else "train"
        else:
            catalogue[obj.category].append(obj)
    for category, members in catalogue.items():
        n = len(members)
        n_test = max(1, round(test_fraction * n)) if n >= 3 else 0
        n_val = max(1, round(val_fraction * n)) if n >= 5 else 0
        order = np.random.default_rng([seed, zlib.crc32(category.encode())]).permutation(n)
        for rank, i in enumerate(order):
            splits[members[i].name] = "test" if rank < n_test else "val" if rank < n_test + n_val else "train"
    return splits


def plan_scene_jobs(
    objects: list[PoolObject],
    splits: dict[str, str],
    sequences_per_object: int,
    seen_fraction: float = 0.0,
    seed: int = 0,
) -> list[SceneJob]:
    """K sequences of each catalogue object (named NAME_0000...), one of each procedural object (two for the
    `seen_fraction` share of training ones), in pool order (a worker given consecutive jobs keeps one catalogue
    mesh loaded). With `seen_fraction` > 0, training objects' extra sequences go to "test_seen" (module doc)."""
    jobs = []
    for obj in objects:
        split = splits[obj.name]
        if obj.procedural is None:
            count = sequences_per_object
            seen = count >= 2 and split == "train" and seen_fraction > 0
        else:
            u = np.random.default_rng([seed, zlib.crc32(obj.name.encode()), 29]).uniform()
            seen = split == "train" and u < seen_fraction
            count = 2 if seen else 1
        for k in range(count):
            job_split = "test_seen" if seen and k == count - 1 else split
            jobs.append(SceneJob(obj, f"{obj.name}_{k:04d}", job_split))
    return jobs
