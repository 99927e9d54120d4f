"""A capture session: frames arrive one at a time, each is matched with a few earlier ones, and every frame's
rotation is re-averaged.

Which pairs a new frame is matched in (COLMAP's sequential matching, with loop closure by pose instead of a
vocabulary tree):
- the last `neighbours` frames: in a walk-around they overlap most;
- up to `loop_closures` keyframes (every `keyframe_every`-th frame) outside that window whose averaged rotation
  is within `loop_max_angle_deg` of the new frame's provisional one (chained from its best neighbour pair), the
  closest first: where the walk comes back near where it passed, these pairs tie the loop and stop the drift.
A frame that no trusted pair connects to the first frame's component (its neighbours are lost too, or their
pairs too weak: a dark, textureless object) gets no provisional rotation; it is matched instead with that
component's keyframes in turn, `loop_closures` a frame, so the frames after a gap rejoin the first frame as soon as
one of them overlaps a keyframe (on a walk-around at the latest where it comes back to its start).

A loop-closure pair must be stronger than a neighbour pair (`loop_min_inliers`): it is often a bridge that no loop
of three checks, and on a planar or symmetric object the far side of the walk matches the near side with a few
inliers and a rotation 180 degrees off (a black book on data v2: 16 and 18 inliers, 172 and 178 degrees off, which
turned every later frame around).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from model.multiview.so3 import angle_deg
from model.multiview.view_graph import ViewGraph
from model.two_view.epipolar import MIN_INLIERS
from model.two_view.features import ImageFeatures


@dataclass(frozen=True)
class SessionPolicy:
    neighbours: int = 3
    keyframe_every: int = 3
    loop_closures: int = 2
    loop_max_angle_deg: float = 60.0
    loop_min_inliers: int = 2 * MIN_INLIERS


@dataclass(frozen=True)
class FrameUpdate:
    """After one frame: its index, the pairs it was matched in (earlier frame, inliers, trusted) and the frames
    whose rotation moved by more than 1 degree (bool, (F,))."""

    frame: int
    matched: list[tuple[int, int, bool]]
    moved: np.ndarray


class CaptureSession:
    def __init__(self, policy: SessionPolicy | None = None, graph: ViewGraph | None = None) -> None:
        self.policy = policy or SessionPolicy()
        self.graph = graph or ViewGraph()
        self._next_rejoin = 0  # the round robin over the first component's keyframes, for lost frames

    def __len__(self) -> int:
        return len(self.graph.frames)

    def add(self, features: ImageFeatures) -> FrameUpdate:
        graph, policy = self.graph, self.policy
        new = graph.add_frame(features)
        window = list(range(max(0, new - policy.neighbours), new))
        matched = [(i, graph.match(i, new)) for i in reversed(window)]
        provisional = self._provisional(new, matched)
        for k in self._loop_candidates(new, window, provisional):
            matched.append((k, graph.match(k, new, min_inliers=policy.loop_min_inliers)))
        moved = graph.solve()
        return FrameUpdate(new, [(i, p.inliers, p.trusted) for i, p in matched], moved)

    def _provisional(self, new: int, matched) -> np.ndarray | None:
        """The new frame's rotation chained from its best-supported trusted neighbour that is reached."""
        graph = self.graph
        best = None
        for i, pair in matched:
            reached = pair.trusted and i < len(graph.reached) and graph.reached[i]
            if reached and (best is None or pair.inliers > best[1].inliers):
                best = (i, pair)
        if best is None:
            return None
        return best[1].rotation @ graph.rotations[best[0]]

    def _loop_candidates(self, new: int, window: list[int], provisional: np.ndarray | None) -> list[int]:
        graph, policy = self.graph, self.policy
        keyframes = [k for k in range(0, new, policy.keyframe_every) if k not in window]
        if not keyframes or policy.loop_closures <= 0:
            return []
        reached = [k for k in keyframes if graph.reached[k]]
        if not reached:
            return []
        if provisional is None:  # lost: the first component's keyframes in turn
            count = min(policy.loop_closures, len(reached))
            picked = [reached[(self._next_rejoin + n) % len(reached)] for n in range(count)]
            self._next_rejoin = (self._next_rejoin + count) % len(reached)
            return picked
        angles = angle_deg(graph.rotations[reached], np.broadcast_to(provisional, (len(reached), 3, 3)))
        order = np.argsort(angles)
        return [reached[o] for o in order[: policy.loop_closures] if angles[o] <= policy.loop_max_angle_deg]
