"""Typed answers of the pose service, the same whichever transport (REST or gRPC) carried them.

Poses are in the project's one convention (model/geometry.py): OpenCV world-to-camera,
``X_cam = R @ X_world + t``, relative to the first photo (R_1 = I, t_1 = [0, 0, 1]), quaternions xyzw.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np


class PoseServiceError(Exception):
    """The service (or the client before sending) refused a request; `code` is the service's JSON code.

    code: e.g. invalid_argument, payload_too_large, overloaded, unavailable, deadline_exceeded, internal,
    or client-side: bad_input (caught before sending), connection (no server answered).
    """

    def __init__(
        self,
        code: str,
        message: str,
        status: int | str | None = None,
        request_id: str = "",
        retry_after_s: float | None = None,
    ) -> None:
        super().__init__(message)
        self.code = code
        self.message = message
        self.status = status  # HTTP status (int) or gRPC status name (str); None when nothing was sent
        self.request_id = request_id
        self.retry_after_s = retry_after_s

    @property
    def retryable(self) -> bool:
        return self.code in {"overloaded", "unavailable", "deadline_exceeded", "connection"}

    def __str__(self) -> str:
        where = f" [{self.status}]" if self.status is not None else ""
        rid = f" (request {self.request_id})" if self.request_id else ""
        return f"{self.code}{where}: {self.message}{rid}"


@dataclass(frozen=True)
class Hypothesis:
    """One pose hypothesis of a camera: world-to-camera R (3, 3), t (3), the ranking's probability (a photo's
    hypotheses descend by it) and the discriminator's among the M (what the modes and mass_within_15deg sum; None
    from a server before it)."""

    rotation: np.ndarray
    quaternion_xyzw: np.ndarray
    translation: np.ndarray
    probability: float
    discriminator_probability: float | None = None

    @property
    def camera_center(self) -> np.ndarray:
        """The camera's position in the world (the first camera's frame): c = -R^T t."""
        return -self.rotation.T @ self.translation

    @property
    def world_to_camera(self) -> np.ndarray:
        """4x4 [R t; 0 1] (OpenCV axes)."""
        matrix = np.eye(4)
        matrix[:3, :3], matrix[:3, 3] = self.rotation, self.translation
        return matrix

    @property
    def camera_to_world(self) -> np.ndarray:
        """4x4 inverse of `world_to_camera` (still OpenCV camera axes: x right, y down, z forward)."""
        matrix = np.eye(4)
        matrix[:3, :3], matrix[:3, 3] = self.rotation.T, self.camera_center
        return matrix

    @property
    def angle_deg(self) -> float:
        """Rotation angle of R in degrees (relative to the first camera, whose R is the identity)."""
        return rotation_angle_deg(self.rotation)

    def to_dict(self) -> dict[str, Any]:
        return {**_pose_dict(self), "discriminator_probability": self.discriminator_probability}


def rotation_angle_deg(rotation: np.ndarray) -> float:
    """The angle of a rotation matrix, degrees."""
    cos = (np.trace(rotation) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))


def _pose_dict(pose: Any) -> dict[str, Any]:
    return {
        "rotation": pose.rotation.tolist(),
        "quaternion_xyzw": pose.quaternion_xyzw.tolist(),
        "translation": pose.translation.tolist(),
        "probability": pose.probability,
    }


@dataclass(frozen=True)
class Mode:
    """A mode of one photo's pose distribution: its representative pose (R (3, 3), t (3)), the summed probability of
    its members among all M hypotheses, their probability-weighted mean angle to the representative (degrees) and
    how many they are."""

    rotation: np.ndarray
    quaternion_xyzw: np.ndarray
    translation: np.ndarray
    probability: float
    spread_deg: float
    size: int

    @property
    def camera_center(self) -> np.ndarray:
        return -self.rotation.T @ self.translation

    @property
    def angle_deg(self) -> float:
        """Rotation angle of the representative in degrees (relative to the first camera)."""
        return rotation_angle_deg(self.rotation)

    def to_dict(self) -> dict[str, Any]:
        return {
            **_pose_dict(self),
            "spread_deg": self.spread_deg,
            "size": self.size,
        }


def make_mode(
    rotation: Any, quaternion_xyzw: Any, translation: Any, probability: float, spread_deg: float, size: int
) -> Mode:
    if isinstance(size, bool) or int(size) != size or size < 1:
        raise ValueError(f"a mode's size must be a positive integer, got {size!r}")
    return Mode(
        rotation=np.asarray(rotation, dtype=np.float64).reshape(3, 3),
        quaternion_xyzw=np.asarray(quaternion_xyzw, dtype=np.float64).reshape(4),
        translation=np.asarray(translation, dtype=np.float64).reshape(3),
        probability=float(probability),
        spread_deg=float(spread_deg),
        size=int(size),
    )


def make_hypothesis(
    rotation: Any,
    quaternion_xyzw: Any,
    translation: Any,
    probability: float,
    discriminator_probability: float | None = None,
) -> Hypothesis:
    return Hypothesis(
        rotation=np.asarray(rotation, dtype=np.float64).reshape(3, 3),
        quaternion_xyzw=np.asarray(quaternion_xyzw, dtype=np.float64).reshape(4),
        translation=np.asarray(translation, dtype=np.float64).reshape(3),
        probability=float(probability),
        discriminator_probability=None if discriminator_probability is None else float(discriminator_probability),
    )


@dataclass(frozen=True)
class ImageEstimate:
    """The ranked hypotheses of one photo, best first."""

    index: int
    name: str
    hypotheses: list[Hypothesis]
    # With geometry on: the inlier matches of the pair (first photo, this photo) that the best hypothesis explains
    # (0: too few matches to trust). None with geometry off, and for the first photo.
    geometry_inliers: int | None = None
    # All M hypotheses grouped into modes, most probable first (empty from a server before modes).
    modes: list[Mode] = field(default_factory=list)
    # The probability within 15 degrees of the best hypothesis; whether a far second mode has comparable mass.
    # None from a server before modes.
    mass_within_15deg: float | None = None
    symmetric: bool | None = None
    # In a capture session with geometry (StreamPoses): whether the matches connect this frame to the first (False:
    # its pose is the model's alone). None otherwise.
    geometry_reached: bool | None = None
    # The object's box [x0, y0, x1, y1] (pixels of the photo as displayed) the model's crop was drawn around, and
    # where it came from: "client" (the box sent), "found" (the server's box finder), "centre" (no box: the centred
    # square). None from a server before boxes were answered.
    box: tuple[float, float, float, float] | None = None
    box_source: str | None = None

    @property
    def best(self) -> Hypothesis:
        return self.hypotheses[0]


@dataclass(frozen=True)
class ModelRef:
    name: str
    version: str
    preset: str


@dataclass(frozen=True)
class Timing:
    """Where the server spent the request's time, in seconds."""

    queue_s: float
    preprocess_s: float
    inference_s: float
    total_s: float


@dataclass(frozen=True)
class PoseEstimate:
    """The service's answer for one set of photos."""

    request_id: str
    images: list[ImageEstimate]
    model: ModelRef
    camera_convention: str
    timing: Timing
    transport: str
    extra: dict[str, Any] = field(default_factory=dict)
    # The smallest mass_within_15deg over the photos after the first: a figure to threshold. None from a server
    # before modes.
    confidence: float | None = None

    def best_poses(self) -> list[Hypothesis]:
        return [image.best for image in self.images]

    def to_dict(self) -> dict[str, Any]:
        """The REST answer's layout (plus each image's name and the transport), for `--json`."""
        return {
            "request_id": self.request_id,
            "transport": self.transport,
            "confidence": self.confidence,
            "model": vars(self.model),
            "camera_convention": self.camera_convention,
            "timing": {
                "queue_seconds": self.timing.queue_s,
                "preprocess_seconds": self.timing.preprocess_s,
                "inference_seconds": self.timing.inference_s,
                "total_seconds": self.timing.total_s,
            },
            "images": [
                {
                    "index": i.index,
                    "name": i.name,
                    "hypotheses": [h.to_dict() for h in i.hypotheses],
                    "geometry_inliers": i.geometry_inliers,
                    "modes": [m.to_dict() for m in i.modes],
                    "mass_within_15deg": i.mass_within_15deg,
                    "symmetric": i.symmetric,
                    **({"geometry_reached": i.geometry_reached} if i.geometry_reached is not None else {}),
                    "box": list(i.box) if i.box is not None else None,
                    "box_source": i.box_source,
                }
                for i in self.images
            ],
        }


FRAME_STATUSES = ("added", "not_reached", "rejected")


@dataclass(frozen=True)
class StreamUpdate:
    """The answer to one frame of a capture session (gRPC StreamPoses): what became of the frame, and the poses of
    every frame added so far (`estimate`, its images named after the frames, relative to the first frame)."""

    frame_index: int  # the index the frame got, or would have got when rejected
    name: str  # the frame's name (its file name, or the video's name and frame number)
    status: str  # added, not_reached (added; the matches do not connect it to frame 0), rejected (not added)
    message: str  # the status in words, with what to do about it
    frame_count: int  # frames the session holds now
    changed_frames: list[int]  # frames whose top rotation moved by more than 1 degree, the new frame included
    estimate: PoseEstimate

    @property
    def added(self) -> bool:
        return self.status != "rejected"

    def to_dict(self) -> dict[str, Any]:
        return {
            "frame_index": self.frame_index,
            "name": self.name,
            "status": self.status,
            "message": self.message,
            "frame_count": self.frame_count,
            "changed_frames": self.changed_frames,
        }


def _names(names: list[str] | None, count: int) -> list[str]:
    if names is not None and len(names) == count:
        return list(names)
    return [f"image{i}" for i in range(count)]


def _count(value: Any) -> int | None:
    """A JSON count that may be null (or absent, from a server before the geometry switch)."""
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, int):
        raise ValueError(f"geometry_inliers must be an integer or null, got {value!r}")
    return value


def _fraction(value: Any, name: str) -> float | None:
    """A JSON probability that may be absent (a server before modes)."""
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ValueError(f"{name} must be a number or null, got {value!r}")
    return float(value)


def _flag(value: Any) -> bool | None:
    if value is None or isinstance(value, bool):
        return value
    raise ValueError(f"symmetric must be true, false or null, got {value!r}")


BOX_SOURCES = ("client", "found", "centre")
_PROTO_BOX_SOURCES = {1: "client", 2: "found", 3: "centre"}  # pose.v1.BoxSource's values


def _box(value: Any) -> tuple[float, float, float, float] | None:
    if value is None:
        return None
    if not isinstance(value, list) or len(value) != 4:
        raise ValueError(f"box must be [x0, y0, x1, y1] or null, got {value!r}")
    x0, y0, x1, y1 = (float(v) for v in value)
    return x0, y0, x1, y1


def _box_source(value: Any) -> str | None:
    if value is None or value in BOX_SOURCES:
        return value
    raise ValueError(f"box_source must be one of {BOX_SOURCES} or null, got {value!r}")


def from_json(answer: dict[str, Any], names: list[str] | None = None) -> PoseEstimate:
    """A PoseEstimate from the JSON of POST /v1/poses."""
    try:
        labels = _names(names, len(answer["images"]))
        images = [
            ImageEstimate(
                index=int(image["index"]),
                name=labels[n],
                hypotheses=[
                    make_hypothesis(
                        h["rotation"],
                        h["quaternion_xyzw"],
                        h["translation"],
                        h["probability"],
                        _fraction(h.get("discriminator_probability"), "discriminator_probability"),
                    )
                    for h in image["hypotheses"]
                ],
                geometry_inliers=_count(image.get("geometry_inliers")),
                modes=[
                    make_mode(
                        mode["rotation"],
                        mode["quaternion_xyzw"],
                        mode["translation"],
                        mode["probability"],
                        mode["spread_deg"],
                        mode["size"],
                    )
                    for mode in image.get("modes") or []
                ],
                mass_within_15deg=_fraction(image.get("mass_within_15deg"), "mass_within_15deg"),
                symmetric=_flag(image.get("symmetric")),
                box=_box(image.get("box")),
                box_source=_box_source(image.get("box_source")),
            )
            for n, image in enumerate(answer["images"])
        ]
        t, m = answer["timing"], answer["model"]
        return PoseEstimate(
            request_id=str(answer["request_id"]),
            images=images,
            model=ModelRef(name=m["name"], version=m["version"], preset=m["preset"]),
            camera_convention=str(answer.get("camera_convention", "")),
            timing=Timing(t["queue_seconds"], t["preprocess_seconds"], t["inference_seconds"], t["total_seconds"]),
            transport="rest",
            confidence=_fraction(answer.get("confidence"), "confidence"),
        )
    except (KeyError, TypeError, ValueError) as error:
        message = f"the server's answer does not have the expected layout: {error!r}"
        raise PoseServiceError("bad_response", message) from error


def from_proto(answer: Any, names: list[str] | None = None) -> PoseEstimate:
    """A PoseEstimate from a pose.v1.EstimatePosesResponse."""
    labels = _names(names, len(answer.images))
    images = [
        ImageEstimate(
            index=int(image.index),
            name=labels[n],
            hypotheses=[
                make_hypothesis(
                    h.rotation,
                    h.quaternion_xyzw,
                    h.translation,
                    h.probability,
                    h.discriminator_probability if h.HasField("discriminator_probability") else None,
                )
                for h in image.hypotheses
            ],
            geometry_inliers=int(image.geometry_inliers) if image.HasField("geometry_inliers") else None,
            modes=[
                make_mode(m.rotation, m.quaternion_xyzw, m.translation, m.probability, m.spread_deg, m.size)
                for m in image.modes
            ],
            mass_within_15deg=float(image.mass_within_15deg) if image.HasField("mass_within_15deg") else None,
            symmetric=bool(image.symmetric) if image.HasField("symmetric") else None,
            geometry_reached=bool(image.geometry_reached) if image.HasField("geometry_reached") else None,
            box=(image.box.x0, image.box.y0, image.box.x1, image.box.y1) if image.HasField("box") else None,
            box_source=_PROTO_BOX_SOURCES.get(image.box_source),
        )
        for n, image in enumerate(answer.images)
    ]
    t = answer.timing
    return PoseEstimate(
        request_id=answer.request_id,
        images=images,
        model=ModelRef(name=answer.model.name, version=answer.model.version, preset=answer.model.preset),
        camera_convention=answer.model.camera_convention,
        timing=Timing(t.queue_seconds, t.preprocess_seconds, t.inference_seconds, t.total_seconds),
        transport="grpc",
        confidence=float(answer.confidence) if answer.HasField("confidence") else None,
    )
