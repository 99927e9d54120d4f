"""The JSON answer of POST /v1/poses (what /docs shows), built from the engine's `PoseAnswer`."""

from __future__ import annotations

from pydantic import BaseModel, Field

from service.engine import ModelInfo, PoseAnswer


class Hypothesis(BaseModel):
    rotation: list[list[float]] = Field(description="world-to-camera rotation R, 3x3, row-major (a list of rows)")
    quaternion_xyzw: list[float] = Field(description="R as a unit quaternion, scalar last")
    translation: list[float] = Field(description="world-to-camera translation t (3)")
    probability: float = Field(ge=0, le=1, description="probability among the model's M hypotheses")


class ImageResult(BaseModel):
    index: int = Field(description="position of the photo in the request, from 0")
    hypotheses: list[Hypothesis] = Field(description="sorted by probability, descending")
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
    model: ModelRef
    camera_convention: str
    timing: TimingSplit


class ErrorBody(BaseModel):
    code: str = Field(description="e.g. invalid_argument, payload_too_large, overloaded, deadline_exceeded")
    message: str = Field(description="what went wrong and what to change")
    request_id: str = ""


class ErrorResponse(BaseModel):
    error: ErrorBody


def poses_response(answer: PoseAnswer, info: ModelInfo) -> PosesResponse:
    images = []
    for index, image in enumerate(answer.images):
        hypotheses = [
            Hypothesis(rotation=r, quaternion_xyzw=q, translation=t, probability=min(1.0, max(0.0, p)))
            for r, q, t, p in zip(
                image.rotations.tolist(),
                image.quaternions.tolist(),
                image.translations.tolist(),
                image.probabilities.tolist(),
                strict=True,
            )
        ]
        images.append(ImageResult(index=index, hypotheses=hypotheses, geometry_inliers=image.geometry_inliers))
    t = answer.timing
    return PosesResponse(
        request_id=answer.request_id,
        images=images,
        model=ModelRef(name=info.name, version=info.version, preset=info.preset),
        camera_convention=info.camera_convention,
        timing=TimingSplit(
            queue_seconds=t.queue_s,
            preprocess_seconds=t.preprocess_s,
            inference_seconds=t.inference_s,
            total_seconds=t.total_s,
        ),
    )
