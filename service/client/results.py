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
    """One pose hypothesis of a camera: world-to-camera R (3, 3), t (3), its probability among the M."""

    rotation: np.ndarray
    quaternion_xyzw: np.ndarray
    translation: np.ndarray
    probability: float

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
        cos = (np.trace(self.rotation) - 1.0) / 2.0
        return float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))

    def to_dict(self) -> dict[str, Any]:
        return {
            "rotation": self.rotation.tolist(),
            "quaternion_xyzw": self.quaternion_xyzw.tolist(),
            "translation": self.translation.tolist(),
            "probability": self.probability,
        }


def make_hypothesis(rotation: Any, quaternion_xyzw: Any, translation: Any, probability: float) -> Hypothesis:
    return Hypothesis(
        rotation=np.asarray(rotation, dtype=np.float64).reshape(3, 3),
        quaternion_xyzw=np.asarray(quaternion_xyzw, dtype=np.float64).reshape(4),
        translation=np.asarray(translation, dtype=np.float64).reshape(3),
        probability=float(probability),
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

    def best_poses(self) -> list[Hypothesis]:
        return [image.best for image in self.images]

    def to_dict(self) -> dict[str, Any]:
        """The REST answer's layout (plus each image's name and the transport), for `--json`."""
        return {
            "request_id": self.request_id,
            "transport": self.transport,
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
                }
                for i in self.images
            ],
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


def from_json(answer: dict[str, Any], names: list[str] | None = None) -> PoseEstimate:
    """A PoseEstimate from the JSON of POST /v1/poses."""
    try:
        labels = _names(names, len(answer["images"]))
        images = [
            ImageEstimate(
                index=int(image["index"]),
                name=labels[n],
                hypotheses=[
                    make_hypothesis(h["rotation"], h["quaternion_xyzw"], h["translation"], h["probability"])
                    for h in image["hypotheses"]
                ],
                geometry_inliers=_count(image.get("geometry_inliers")),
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
                make_hypothesis(h.rotation, h.quaternion_xyzw, h.translation, h.probability) for h in image.hypotheses
            ],
            geometry_inliers=int(image.geometry_inliers) if image.HasField("geometry_inliers") else None,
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
    )
