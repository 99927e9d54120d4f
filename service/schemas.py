"""The JSON answer of POST /v1/poses (what /docs shows), built from the engine's `PoseAnswer`."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, Field

from model.modes import MAX_MODES, MERGE_DEG, MIN_MODE_PROBABILITY, set_confidence
from service.decoding import PhotoBox
from service.engine import ModelInfo, PoseAnswer


class Hypothesis(BaseModel):
    rotation: list[list[float]] = Field(description="world-to-camera rotation R, 3x3, row-major (a list of rows)")
    quaternion_xyzw: list[float] = Field(description="R as a unit quaternion, scalar last")
    translation: list[float] = Field(description="world-to-camera translation t (3)")
    probability: float = Field(
        ge=0,
        le=1,
        description="the ranking's own probability (GET /v1/model: probabilities.ranking): for the discriminator's, "
        "its softmax among the M; for a density ranking (mm, kde), the hypothesis's share of the density over the "
        "hypotheses it scored (its candidates; 0 for the others). The list descends by it and sums to at most 1",
    )
    discriminator_probability: float = Field(
        ge=0,
        le=1,
        description="the discriminator's softmax among the M at the checkpoint's temperature: the belief the modes "
        "and mass_within_15deg sum (the same number as probability under the discriminator's ranking)",
    )


class Mode(BaseModel):
    rotation: list[list[float]] = Field(description="the representative's world-to-camera rotation, 3x3, row-major")
    quaternion_xyzw: list[float] = Field(description="the representative's rotation as a unit quaternion, scalar last")
    translation: list[float] = Field(description="the representative's world-to-camera translation t (3)")
    probability: float = Field(
        ge=0, le=1, description="the summed discriminator_probability of the mode's members among all M hypotheses"
    )
    spread_deg: float = Field(
        ge=0, description="probability-weighted mean angle (degrees) of the members to the representative"
    )
    size: int = Field(ge=1, description="how many of the M hypotheses the mode holds")


class ImageResult(BaseModel):
    index: int = Field(description="position of the photo in the request, from 0")
    hypotheses: list[Hypothesis] = Field(
        description="the top_k, best first, in the model's ranking (GET /v1/model: probabilities.ranking), so by "
        "probability, descending: the first is the answer"
    )
    modes: list[Mode] = Field(
        default_factory=list,
        description=f"all M hypotheses grouped greedily: the most probable unassigned one takes every unassigned "
        f"one within {MERGE_DEG:g} degrees, repeated; sorted by probability, at most {MAX_MODES}, those of "
        f"probability >= {MIN_MODE_PROBABILITY:g} (the first always); their probabilities sum to <= 1. The first "
        "photo has one mode, its identity pose, of probability 1",
    )
    mass_within_15deg: float = Field(
        1.0,
        ge=0,
        le=1,
        description="the discriminator_probability of the hypotheses within 15 degrees of the top one: how much of "
        "the model's belief backs its best answer (calibrated: the checkpoint's temperature where every box was sent, "
        "else the one fitted on photos sent without boxes, GET /v1/model's probabilities; 1 for the first photo)",
    )
    symmetric: bool = Field(
        False,
        description="true when a second mode holds at least half the first's probability and at least 0.1, at least "
        "45 degrees from it: the photo allows two or more distinct answers (a symmetric or ambiguous object)",
    )
    box: list[float] | None = Field(
        None,
        description="the object's box [x0, y0, x1, y1] the model's crop was drawn around (a square 1.15 times its "
        "longer side, centred on it), in pixels of the photo as displayed; for box_source centre, the centred square",
    )
    box_source: Literal["client", "found", "centre"] | None = Field(
        None,
        description="where the box came from: client (the request's boxes), found (the server's box finder found "
        "the object), centre (no box: the largest centred square, when the finder found nothing)",
    )
    geometry_inliers: int | None = Field(
        None,
        ge=0,
        description="with geometry=on: how many inlier matches of the pair (first photo, this photo) the top "
        "hypothesis explains (0 when the photos share too few matches for the geometry to be trusted; then the "
        "model's ranking stands). null with geometry off, and for the first photo",
    )


class ModelRef(BaseModel):
    name: str
    version: str
    preset: str


class TimingSplit(BaseModel):
    queue_seconds: float
    preprocess_seconds: float
    inference_seconds: float = Field(description="the model call of the batch that held this request")
    total_seconds: float


class PosesResponse(BaseModel):
    request_id: str
    images: list[ImageResult] = Field(description="one entry per input photo, in order; image 0 is the reference")
    confidence: float = Field(
        1.0,
        ge=0,
        le=1,
        description="the set's confidence: the smallest mass_within_15deg over the photos after the first, a figure "
        "to threshold (accept the poses, or ask for another photo)",
    )
    model: ModelRef
    camera_convention: str
    timing: TimingSplit


class ErrorBody(BaseModel):
    code: str = Field(description="e.g. invalid_argument, payload_too_large, overloaded, deadline_exceeded")
    message: str = Field(description="what went wrong and what to change")
    request_id: str = ""


class ErrorResponse(BaseModel):
    error: ErrorBody


def _unit(value: float) -> float:
    return min(1.0, max(0.0, float(value)))  # float32 sums can overshoot 1 by an ulp


def _modes(modes) -> list[Mode]:
    if modes is None:
        return []
    return [
        Mode(rotation=r, quaternion_xyzw=q, translation=t, probability=_unit(p), spread_deg=max(0.0, s), size=n)
        for r, q, t, p, s, n in zip(
            modes.rotations.tolist(),
            modes.quaternions.tolist(),
            modes.translations.tolist(),
            modes.probabilities.tolist(),
            modes.spreads_deg.tolist(),
            modes.sizes.tolist(),
            strict=True,
        )
    ]


def poses_response(answer: PoseAnswer, info: ModelInfo) -> PosesResponse:
    images = []
    boxes: list[PhotoBox | None] = list(answer.boxes) or [None] * len(answer.images)
    for index, (image, box) in enumerate(zip(answer.images, boxes, strict=True)):
        hypotheses = [
            Hypothesis(
                rotation=r, quaternion_xyzw=q, translation=t, probability=_unit(p), discriminator_probability=_unit(d)
            )
            for r, q, t, p, d in zip(
                image.rotations.tolist(),
                image.quaternions.tolist(),
                image.translations.tolist(),
                image.probabilities.tolist(),
                image.discriminator_probabilities.tolist(),
                strict=True,
            )
        ]
        images.append(
            ImageResult(
                index=index,
                hypotheses=hypotheses,
                modes=_modes(image.modes),
                mass_within_15deg=_unit(image.mass_within_15deg),
                symmetric=image.symmetric,
                box=None if box is None else [float(v) for v in box.box],
                box_source=None if box is None else box.source,
                geometry_inliers=image.geometry_inliers,
            )
        )
    t = answer.timing
    return PosesResponse(
        request_id=answer.request_id,
        images=images,
        confidence=_unit(set_confidence([image.mass_within_15deg for image in answer.images])),
        model=ModelRef(name=info.name, version=info.version, preset=info.preset),
        camera_convention=info.camera_convention,
        timing=TimingSplit(
            queue_seconds=t.queue_s,
            preprocess_seconds=t.preprocess_s,
            inference_seconds=t.inference_s,
            total_seconds=t.total_s,
        ),
    )
