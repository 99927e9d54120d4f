from google.protobuf.internal import containers as _containers
from google.protobuf.internal import enum_type_wrapper as _enum_type_wrapper
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class BoxSource(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    BOX_SOURCE_UNSPECIFIED: _ClassVar[BoxSource]
    BOX_SOURCE_CLIENT: _ClassVar[BoxSource]
    BOX_SOURCE_FOUND: _ClassVar[BoxSource]
    BOX_SOURCE_CENTRE: _ClassVar[BoxSource]

class FrameStatus(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    FRAME_STATUS_UNSPECIFIED: _ClassVar[FrameStatus]
    FRAME_STATUS_ADDED: _ClassVar[FrameStatus]
    FRAME_STATUS_NOT_REACHED: _ClassVar[FrameStatus]
    FRAME_STATUS_REJECTED: _ClassVar[FrameStatus]
BOX_SOURCE_UNSPECIFIED: BoxSource
BOX_SOURCE_CLIENT: BoxSource
BOX_SOURCE_FOUND: BoxSource
BOX_SOURCE_CENTRE: BoxSource
FRAME_STATUS_UNSPECIFIED: FrameStatus
FRAME_STATUS_ADDED: FrameStatus
FRAME_STATUS_NOT_REACHED: FrameStatus
FRAME_STATUS_REJECTED: FrameStatus

class Box(_message.Message):
    __slots__ = ("x0", "y0", "x1", "y1")
    X0_FIELD_NUMBER: _ClassVar[int]
    Y0_FIELD_NUMBER: _ClassVar[int]
    X1_FIELD_NUMBER: _ClassVar[int]
    Y1_FIELD_NUMBER: _ClassVar[int]
    x0: float
    y0: float
    x1: float
    y1: float
    def __init__(self, x0: _Optional[float] = ..., y0: _Optional[float] = ..., x1: _Optional[float] = ..., y1: _Optional[float] = ...) -> None: ...

class InputImage(_message.Message):
    __slots__ = ("data", "box")
    DATA_FIELD_NUMBER: _ClassVar[int]
    BOX_FIELD_NUMBER: _ClassVar[int]
    data: bytes
    box: Box
    def __init__(self, data: _Optional[bytes] = ..., box: _Optional[_Union[Box, _Mapping]] = ...) -> None: ...

class EstimatePosesRequest(_message.Message):
    __slots__ = ("images", "top_k", "geometry")
    IMAGES_FIELD_NUMBER: _ClassVar[int]
    TOP_K_FIELD_NUMBER: _ClassVar[int]
    GEOMETRY_FIELD_NUMBER: _ClassVar[int]
    images: _containers.RepeatedCompositeFieldContainer[InputImage]
    top_k: int
    geometry: bool
    def __init__(self, images: _Optional[_Iterable[_Union[InputImage, _Mapping]]] = ..., top_k: _Optional[int] = ..., geometry: _Optional[bool] = ...) -> None: ...

class Hypothesis(_message.Message):
    __slots__ = ("rotation", "quaternion_xyzw", "translation", "probability", "discriminator_probability")
    ROTATION_FIELD_NUMBER: _ClassVar[int]
    QUATERNION_XYZW_FIELD_NUMBER: _ClassVar[int]
    TRANSLATION_FIELD_NUMBER: _ClassVar[int]
    PROBABILITY_FIELD_NUMBER: _ClassVar[int]
    DISCRIMINATOR_PROBABILITY_FIELD_NUMBER: _ClassVar[int]
    rotation: _containers.RepeatedScalarFieldContainer[float]
    quaternion_xyzw: _containers.RepeatedScalarFieldContainer[float]
    translation: _containers.RepeatedScalarFieldContainer[float]
    probability: float
    discriminator_probability: float
    def __init__(self, rotation: _Optional[_Iterable[float]] = ..., quaternion_xyzw: _Optional[_Iterable[float]] = ..., translation: _Optional[_Iterable[float]] = ..., probability: _Optional[float] = ..., discriminator_probability: _Optional[float] = ...) -> None: ...

class PoseMode(_message.Message):
    __slots__ = ("rotation", "quaternion_xyzw", "translation", "probability", "spread_deg", "size")
    ROTATION_FIELD_NUMBER: _ClassVar[int]
    QUATERNION_XYZW_FIELD_NUMBER: _ClassVar[int]
    TRANSLATION_FIELD_NUMBER: _ClassVar[int]
    PROBABILITY_FIELD_NUMBER: _ClassVar[int]
    SPREAD_DEG_FIELD_NUMBER: _ClassVar[int]
    SIZE_FIELD_NUMBER: _ClassVar[int]
    rotation: _containers.RepeatedScalarFieldContainer[float]
    quaternion_xyzw: _containers.RepeatedScalarFieldContainer[float]
    translation: _containers.RepeatedScalarFieldContainer[float]
    probability: float
    spread_deg: float
    size: int
    def __init__(self, rotation: _Optional[_Iterable[float]] = ..., quaternion_xyzw: _Optional[_Iterable[float]] = ..., translation: _Optional[_Iterable[float]] = ..., probability: _Optional[float] = ..., spread_deg: _Optional[float] = ..., size: _Optional[int] = ...) -> None: ...

class ImagePoses(_message.Message):
    __slots__ = ("index", "hypotheses", "geometry_inliers", "modes", "mass_within_15deg", "symmetric", "geometry_reached", "box", "box_source")
    INDEX_FIELD_NUMBER: _ClassVar[int]
    HYPOTHESES_FIELD_NUMBER: _ClassVar[int]
    GEOMETRY_INLIERS_FIELD_NUMBER: _ClassVar[int]
    MODES_FIELD_NUMBER: _ClassVar[int]
    MASS_WITHIN_15DEG_FIELD_NUMBER: _ClassVar[int]
    SYMMETRIC_FIELD_NUMBER: _ClassVar[int]
    GEOMETRY_REACHED_FIELD_NUMBER: _ClassVar[int]
    BOX_FIELD_NUMBER: _ClassVar[int]
    BOX_SOURCE_FIELD_NUMBER: _ClassVar[int]
    index: int
    hypotheses: _containers.RepeatedCompositeFieldContainer[Hypothesis]
    geometry_inliers: int
    modes: _containers.RepeatedCompositeFieldContainer[PoseMode]
    mass_within_15deg: float
    symmetric: bool
    geometry_reached: bool
    box: Box
    box_source: BoxSource
    def __init__(self, index: _Optional[int] = ..., hypotheses: _Optional[_Iterable[_Union[Hypothesis, _Mapping]]] = ..., geometry_inliers: _Optional[int] = ..., modes: _Optional[_Iterable[_Union[PoseMode, _Mapping]]] = ..., mass_within_15deg: _Optional[float] = ..., symmetric: _Optional[bool] = ..., geometry_reached: _Optional[bool] = ..., box: _Optional[_Union[Box, _Mapping]] = ..., box_source: _Optional[_Union[BoxSource, str]] = ...) -> None: ...

class ModelInfo(_message.Message):
    __slots__ = ("name", "version", "preset", "camera_convention")
    NAME_FIELD_NUMBER: _ClassVar[int]
    VERSION_FIELD_NUMBER: _ClassVar[int]
    PRESET_FIELD_NUMBER: _ClassVar[int]
    CAMERA_CONVENTION_FIELD_NUMBER: _ClassVar[int]
    name: str
    version: str
    preset: str
    camera_convention: str
    def __init__(self, name: _Optional[str] = ..., version: _Optional[str] = ..., preset: _Optional[str] = ..., camera_convention: _Optional[str] = ...) -> None: ...

class Timing(_message.Message):
    __slots__ = ("queue_seconds", "preprocess_seconds", "inference_seconds", "total_seconds")
    QUEUE_SECONDS_FIELD_NUMBER: _ClassVar[int]
    PREPROCESS_SECONDS_FIELD_NUMBER: _ClassVar[int]
    INFERENCE_SECONDS_FIELD_NUMBER: _ClassVar[int]
    TOTAL_SECONDS_FIELD_NUMBER: _ClassVar[int]
    queue_seconds: float
    preprocess_seconds: float
    inference_seconds: float
    total_seconds: float
    def __init__(self, queue_seconds: _Optional[float] = ..., preprocess_seconds: _Optional[float] = ..., inference_seconds: _Optional[float] = ..., total_seconds: _Optional[float] = ...) -> None: ...

class EstimatePosesResponse(_message.Message):
    __slots__ = ("request_id", "images", "model", "timing", "confidence")
    REQUEST_ID_FIELD_NUMBER: _ClassVar[int]
    IMAGES_FIELD_NUMBER: _ClassVar[int]
    MODEL_FIELD_NUMBER: _ClassVar[int]
    TIMING_FIELD_NUMBER: _ClassVar[int]
    CONFIDENCE_FIELD_NUMBER: _ClassVar[int]
    request_id: str
    images: _containers.RepeatedCompositeFieldContainer[ImagePoses]
    model: ModelInfo
    timing: Timing
    confidence: float
    def __init__(self, request_id: _Optional[str] = ..., images: _Optional[_Iterable[_Union[ImagePoses, _Mapping]]] = ..., model: _Optional[_Union[ModelInfo, _Mapping]] = ..., timing: _Optional[_Union[Timing, _Mapping]] = ..., confidence: _Optional[float] = ...) -> None: ...

class Intrinsics(_message.Message):
    __slots__ = ("fx", "fy", "cx", "cy")
    FX_FIELD_NUMBER: _ClassVar[int]
    FY_FIELD_NUMBER: _ClassVar[int]
    CX_FIELD_NUMBER: _ClassVar[int]
    CY_FIELD_NUMBER: _ClassVar[int]
    fx: float
    fy: float
    cx: float
    cy: float
    def __init__(self, fx: _Optional[float] = ..., fy: _Optional[float] = ..., cx: _Optional[float] = ..., cy: _Optional[float] = ...) -> None: ...

class StreamPosesRequest(_message.Message):
    __slots__ = ("image", "intrinsics", "top_k", "geometry")
    IMAGE_FIELD_NUMBER: _ClassVar[int]
    INTRINSICS_FIELD_NUMBER: _ClassVar[int]
    TOP_K_FIELD_NUMBER: _ClassVar[int]
    GEOMETRY_FIELD_NUMBER: _ClassVar[int]
    image: InputImage
    intrinsics: Intrinsics
    top_k: int
    geometry: bool
    def __init__(self, image: _Optional[_Union[InputImage, _Mapping]] = ..., intrinsics: _Optional[_Union[Intrinsics, _Mapping]] = ..., top_k: _Optional[int] = ..., geometry: _Optional[bool] = ...) -> None: ...

class StreamPosesResponse(_message.Message):
    __slots__ = ("poses", "frame_count", "changed_frames", "frame_index", "status", "status_message")
    POSES_FIELD_NUMBER: _ClassVar[int]
    FRAME_COUNT_FIELD_NUMBER: _ClassVar[int]
    CHANGED_FRAMES_FIELD_NUMBER: _ClassVar[int]
    FRAME_INDEX_FIELD_NUMBER: _ClassVar[int]
    STATUS_FIELD_NUMBER: _ClassVar[int]
    STATUS_MESSAGE_FIELD_NUMBER: _ClassVar[int]
    poses: EstimatePosesResponse
    frame_count: int
    changed_frames: _containers.RepeatedScalarFieldContainer[int]
    frame_index: int
    status: FrameStatus
    status_message: str
    def __init__(self, poses: _Optional[_Union[EstimatePosesResponse, _Mapping]] = ..., frame_count: _Optional[int] = ..., changed_frames: _Optional[_Iterable[int]] = ..., frame_index: _Optional[int] = ..., status: _Optional[_Union[FrameStatus, str]] = ..., status_message: _Optional[str] = ...) -> None: ...
