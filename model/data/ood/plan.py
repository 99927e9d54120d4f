"""Which sequences the OOD set holds: objects per column, their half (select / report), their backdrop style, and the
2 x 2 cells each is rendered into.

A column of the grid holds `objects` objects, one sequence each: the training column half catalogue meshes, half
procedural objects of data v2's train split; the held-out column assimp's objects (at most a quarter) and YCB
shapes for the rest. Within each group the objects are drawn by a seeded permutation; ranks alternate between the
halves, and within a half between the two backdrop styles, so that every group is balanced over both. Each scene
is rendered by every renderer asked for, into the category of its cell.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass

import numpy as np

from model.data.ood.sources import HELD_OUT_GROUPS, OODObject, held_out_objects, training_objects

RENDERERS = ("moderngl", "mitsuba")
COLUMNS = {"train_objects": ("catalogue", "procedural"), "new_objects": HELD_OUT_GROUPS}
# The halves and the set-list splits that hold them: `aden evaluate --split val` scores select, `--split test` report.
HALVES = {"select": "val", "report": "test"}
STYLES = ("room", "photo")


def category(renderer: str, held_out: bool) -> str:
    """The category (a cell of the grid) of a renderer and an object column."""
    return f"{renderer}_{'new' if held_out else 'train'}_objects"


@dataclass(frozen=True)
class Scene:
    """One scene: an object, its half and backdrop style; `name` keys every random draw of the scene."""

    obj: OODObject
    name: str
    half: str
    style: str


@dataclass(frozen=True)
class Job:
    """One sequence to render: a scene by a renderer."""

    scene: Scene
    renderer: str

    @property
    def category(self) -> str:
        return category(self.renderer, self.scene.obj.held_out)

    @property
    def split(self) -> str:
        return HALVES[self.scene.half]


def group_counts(objects: int, assimp_available: int) -> dict[str, int]:
    """Objects of each group for `objects` per column (module doc)."""
    if objects < 2:
        raise ValueError("need at least 2 objects per column: one in each half")
    assimp = min(assimp_available, max(1, objects // 4))
    return {"catalogue": objects // 2, "procedural": objects - objects // 2, "assimp": assimp, "ycb": objects - assimp}


def plan_scenes(seed: int, objects: int) -> list[Scene]:
    """The scenes of a render: per group, a seeded draw of its objects, halves and styles alternating by rank."""
    pool = list(training_objects()) + list(held_out_objects())
    by_group = {g: [o for o in pool if o.group == g] for g in ("catalogue", "procedural", "ycb", "assimp")}
    counts = group_counts(objects, len(by_group["assimp"]))
    scenes = []
    for group, members in by_group.items():
        if counts[group] > len(members):
            raise ValueError(f"{counts[group]} {group} objects asked for, {len(members)} available")
        order = np.random.default_rng([seed, zlib.crc32(group.encode())]).permutation(len(members))
        for rank, index in enumerate(order[: counts[group]]):
            obj = members[int(index)]
            half = ("select", "report")[rank % 2]
            style = STYLES[(rank // 2) % 2]
            scenes.append(Scene(obj, f"ood_{obj.name}", half, style))
    return scenes


def plan_jobs(scenes: list[Scene], renderers: tuple[str, ...] = RENDERERS) -> list[Job]:
    """Every scene by every renderer, grouped by renderer (a worker keeps one renderer's state)."""
    unknown = sorted(set(renderers) - set(RENDERERS))
    if unknown:
        raise ValueError(f"unknown renderers {unknown}; choose from {RENDERERS}")
    return [Job(scene, renderer) for renderer in renderers for scene in scenes]
