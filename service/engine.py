"""The one pose interface behind REST and gRPC: checks, admission, preprocessing, batching, timing.

Transports build a `PoseQuery` from what they decoded and encode the `PoseAnswer` (or the
`ServiceError`) they get back; neither sees the model, the queue or the thread pools.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import enum
import itertools
import logging
import time
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import torch

from model.inference import MAX_IMAGES, MIN_IMAGES, PosePredictor
from model.modes import MAX_MODES, MERGE_DEG, MIN_MODE_PROBABILITY, NEAR_DEG
from model.photo_crop import BoxFinding
from model.postprocess import ImagePoses
from model.preprocess import stack_crops
from model.two_view.settings import SESSION_FEATURE_MAX_SIDE, SESSION_MAX_FEATURES
from service.awaiting import within
from service.batcher import BatchFailed, DeadlinePassed, DynamicBatcher
from service.cpu_gate import CpuGate
from service.decode_threads import init_decode_thread
from service.decoding import MIN_IMAGE_SIDE, PhotoBox, PreparedPhoto, prepare_image
from service.errors import ErrorKind, ServiceError, invalid, too_large
from service.geometry import available as geometry_available
from service.geometry import match_set_pair, photo_evidence, session_features
from service.metrics import Metrics
from service.settings import ServiceSettings

log = logging.getLogger("aden.engine")
GEOMETRY_VALUES = ("off", "on")  # the REST form field's values (gRPC: a bool); off is the default


@dataclass(frozen=True)
class ModelInfo:
    """What GET /v1/model reports and every answer names."""

    name: str
    version: str
    preset: str
    num_hypotheses: int
    image_size: int
    device: str
    camera_convention: str
    quaternion_order: str
    precision: str = "fp32"  # what the model computes in: fp32, or bf16 autocast (model/fast_path.py)
    runtime: str = "torch"  # what runs the forward: torch, or onnxruntime (model/onnx_runtime.py)
    # How runtime and precision were chosen, and the measured alternatives (model/measured_choice.py Verdict.to_dict).
    runtime_choice: dict[str, Any] | None = None
    temperature: float = 1.0  # the checkpoint's softmax temperature (model/calibration.py; 1: the raw softmax)
    # Requests with a photo sent without its box: the temperature fitted on such crops (model/photos_temperature.py);
    # None: the checkpoint's serves them too.
    photos_temperature: float | None = None
    # How photos without geometry are ranked (model/postprocess.py): the discriminator, or MM at its top candidates;
    # each hypothesis carries that ranking's own probability and the discriminator's. Photos guided by geometry are
    # ranked as the geometry settings say (model/two_view/settings.py).
    ranking: str = "discriminator"
    candidates: int | None = None
    min_images: int = MIN_IMAGES
    max_images: int = MAX_IMAGES


@dataclass
class PoseQuery:
    images: Sequence[bytes]
    boxes: Sequence[Sequence[float] | None] | None = None
    top_k: int | None = None
    request_id: str = ""
    timeout_s: float | None = None  # None: the server's default
    received: float = field(default_factory=time.monotonic)
    # The photos' matches guide the ranking (service/geometry.py); each photo after the first reports
    # geometry_inliers.
    geometry: bool = False


@dataclass
class Timing:
    queue_s: float = 0.0
    preprocess_s: float = 0.0
    inference_s: float = 0.0
    total_s: float = 0.0


@dataclass
class PoseAnswer:
    request_id: str
    images: list[ImagePoses]
    timing: Timing
    batch_requests: int
    batch_images: int
    boxes: list[PhotoBox] = field(default_factory=list)  # per photo: the box its crop was drawn around


class State(enum.Enum):
    STARTING = "starting"
    READY = "ready"
    DRAINING = "draining"


@dataclass
class _Prepared:
    crops: torch.Tensor  # (N, 3, S, S)
    params: torch.Tensor  # (N, 3)
    top_k: int
    pairs: list | None = None  # with geometry: per photo its FrameEvidence (None: photo 1, or not reached)
    photos_only: bool = False  # some box was not the client's: the photos-only temperature (model/photos_temperature)


def _photos_only(photos: Sequence[PreparedPhoto]) -> bool:
    """Whether some photo's crop is not at the client's box (found, or the centred square)."""
    return any(photo.box.source != "client" for photo in photos)


class PoseEngine:
    def __init__(
        self,
        predictor: PosePredictor,
        settings: ServiceSettings,
        metrics: Metrics,
        info: ModelInfo,
        model_executor: ThreadPoolExecutor | None = None,
        finder: BoxFinding | None = None,
    ) -> None:
        """`model_executor`: the thread that loaded the model (service/model_thread.py), which then runs it;
        `finder`: what finds the object in a photo sent without a box (model/box_finder; None: the centred square)."""
        self.predictor = predictor
        self.finder = finder
        self.settings = settings
        self.metrics = metrics
        self.info = info
        self.state = State.STARTING
        self.geometry_available = geometry_available()  # OpenCV installed
        self._admitted = 0  # requests admitted and not yet answered
        self._idle = asyncio.Event()
        self._idle.set()
        gated = info.device == "cpu" if settings.cpu_gate is None else settings.cpu_gate
        self.gate = CpuGate() if gated else None
        self._pool = ThreadPoolExecutor(
            settings.resolved_preprocess_workers(),
            thread_name_prefix="aden-preprocess",
            initializer=init_decode_thread,
            initargs=(settings.preprocess_nice,),
        )
        self.batcher: DynamicBatcher[_Prepared, list[ImagePoses]] = DynamicBatcher(
            self._run_batch,
            settings.max_batch_images,
            settings.max_queue_delay_ms / 1000,
            on_batch=lambda s: metrics.observe_batch(s.requests, s.images, s.inference_s),
            on_depth=metrics.set_queue_depth,
            wait_for_incoming=settings.batch_window == "incoming",
            incoming_wait_s=settings.incoming_wait_ms / 1000 if gated else None,
            executor=model_executor,
            lanes=settings.resolved_model_lanes(info.device),
        )
        self._threads = settings.resolved_threads()

    # Lifecycle.
    @property
    def ready(self) -> bool:
        return self.state is State.READY

    @property
    def in_flight(self) -> int:
        return self._admitted

    async def start(self) -> None:
        """Starts the batcher and warms the model up; ready afterwards."""
        self.batcher.start()
        if self.settings.warmup:
            started = time.monotonic()
            loop = asyncio.get_running_loop()
            await loop.run_in_executor(self.batcher.executor, self._warm_up)
            for lane in self.batcher.other_lanes():
                await loop.run_in_executor(lane, self._warm_up_narrow)
            log.info("warm-up done", extra={"fields": {"seconds": round(time.monotonic() - started, 3)}})
        self.state = State.READY

    def _warm_up(self, set_counts: tuple[int, ...] = (1, 2)) -> None:
        """One set, then two, on the model's thread: a compiled model (ADEN_COMPILE) makes its graph for batches
        of one set and the one for every larger batch here, not under the first requests."""
        size = self.info.image_size
        crops, params = torch.zeros(MIN_IMAGES, 3, size, size), torch.tensor([[0.0, 0.0, 2.0]] * MIN_IMAGES)
        for sets in set_counts:
            self.predictor.predict_prepared([(crops, params)] * sets, top_k=1)

    def _warm_up_narrow(self) -> None:
        """The other lanes' first call, one thread each, before ready."""
        torch.set_num_threads(1)
        self._warm_up((1,))

    def begin_drain(self) -> None:
        self.state = State.DRAINING

    async def wait_idle(self, timeout_s: float) -> bool:
        """True when every admitted request was answered within `timeout_s`."""
        try:
            await asyncio.wait_for(self._idle.wait(), timeout_s)
        except asyncio.TimeoutError:
            return False
        return True

    async def close(self) -> None:
        await self.batcher.close()
        self._pool.shutdown(wait=False, cancel_futures=True)

    # The model call, on a lane of the batcher (service/batcher.py).
    def _run_batch(self, items: Sequence[_Prepared], wide: bool = True) -> list[list[ImagePoses]]:
        """wide: the batch has the CPU to itself, on every intra-op thread, with decodes held back (the gate);
        narrow: one thread, beside another lane's batch and the decodes (no OpenMP team to stall)."""
        top_k = max(item.top_k for item in items)
        sets = [(item.crops, item.params) for item in items]
        pairs = [item.pairs for item in items]
        photos_only = [item.photos_only for item in items]
        if self.batcher.lanes > 1:  # this thread's intra-op threads (OpenMP keeps the count per thread)
            torch.set_num_threads(self._threads if wide else 1)
        with self.gate.model() if self.gate and wide else contextlib.nullcontext():
            return self._call_model(items, sets, pairs, top_k, photos_only)

    def _call_model(
        self, items: Sequence[_Prepared], sets: list, pairs: list, top_k: int, photos_only: list[bool]
    ) -> list[list[ImagePoses]]:
        results = self._guided(sets, pairs, top_k, photos_only) if any(p is not None for p in pairs) else None
        if results is None:  # the call as it was before the geometry switch
            results = self.predictor.predict_prepared(sets, top_k, photos_only=photos_only)
        return [[first_k(image, item.top_k) for image in result] for item, result in zip(items, results, strict=True)]

    def _guided(self, sets: list, pairs: list, top_k: int, photos_only: list[bool]) -> list[list[ImagePoses]] | None:
        """The batch ranked with its sets' matches; None where the guidance fails, so that the batch is answered by
        the model alone (geometry_inliers null) instead of failing every request in it."""
        try:
            return self.predictor.predict_prepared(sets, top_k, geometry=pairs, photos_only=photos_only)
        except Exception:
            log.warning("the geometry's guided ranking failed: the batch is answered by the model alone", exc_info=True)
            return None

    def _gated(self, job: Callable[..., Any], *args: Any) -> Any:
        """A decode-pool job, run between model calls (service/cpu_gate.py)."""
        if self.gate is None:
            return job(*args)
        with self.gate.decode():
            return job(*args)

    # One request.
    def check(self, query: PoseQuery) -> int:
        """Validates what can be checked without decoding; returns the effective top_k."""
        count = len(query.images)
        if not MIN_IMAGES <= count <= MAX_IMAGES:
            raise invalid(f"send {MIN_IMAGES}-{MAX_IMAGES} images of one object in view order, got {count}")
        if query.boxes is not None and len(query.boxes) != count:
            raise invalid(f"got {len(query.boxes)} boxes for {count} images: give one box (or null) per image")
        top_k = self.settings.default_top_k if query.top_k is None else query.top_k
        m = self.info.num_hypotheses
        if not 1 <= top_k <= m:
            raise invalid(f"top_k must be between 1 and M = {m} (the model's hypotheses per image), got {top_k}")
        if query.geometry and not self.geometry_available:
            raise invalid("this server cannot compute geometry (OpenCV is not installed): send geometry off")
        limit = self.settings.max_image_bytes
        for index, data in enumerate(query.images):
            if len(data) > limit:
                raise too_large(f"image {index} has {len(data)} bytes, over the limit of {limit}: send a smaller file")
            if not data:
                raise invalid(f"image {index} is empty")
        return min(top_k, m)

    def check_available(self) -> None:
        """UNAVAILABLE (503) while warming up or draining."""
        if self.state is State.STARTING:
            raise ServiceError(ErrorKind.UNAVAILABLE, "the model is warming up: retry in a few seconds")
        if self.state is State.DRAINING:
            raise ServiceError(ErrorKind.UNAVAILABLE, "the server is shutting down: retry on another replica")

    def check_admission(self) -> None:
        """503 / 429 now, before a transport reads a body the engine would refuse anyway."""
        self._admit()

    def _admit(self) -> None:
        self.check_available()
        if self._admitted >= self.settings.max_queue_requests:
            raise ServiceError(
                ErrorKind.OVERLOADED,
                f"the server is at capacity ({self._admitted} requests in progress): retry after "
                f"{self.settings.retry_after_s} s",
                retry_after_s=self.settings.retry_after_s,
            )

    @contextlib.contextmanager
    def _counted(self) -> Iterator[None]:
        """Counts admitted work until it is answered: the queue's bound, and what a drain waits for."""
        self._admitted += 1
        self._idle.clear()
        try:
            yield
        finally:
            self._admitted -= 1
            if self._admitted == 0:
                self._idle.set()

    @contextlib.contextmanager
    def admitted(self) -> Iterator[None]:
        """Admits one unit of work that is not a PoseQuery (a capture session's frame, service/sessions.py) as a
        request is admitted: UNAVAILABLE or OVERLOADED now, else counted until the block ends."""
        self._admit()
        with self._counted():
            yield

    async def estimate(self, query: PoseQuery) -> PoseAnswer:
        """Poses for one request, or a ServiceError. Cancelling the caller drops work not yet computed."""
        timeout_s = self.settings.request_timeout_s if query.timeout_s is None else query.timeout_s
        deadline = query.received + timeout_s
        self._admit()
        top_k = self.check(query)
        if time.monotonic() >= deadline:
            raise _deadline_error(query, "before it was queued")
        with self._counted():
            return await self._estimate(query, top_k, deadline)

    def in_pool(self, job: Callable[..., Any], *args: Any) -> asyncio.Future:
        """`job(*args)` in the decode pool, between model calls (the CPU gate), as the request's decodes run."""
        return asyncio.get_running_loop().run_in_executor(self._pool, self._gated, job, *args)

    async def model_pair(self, first: PreparedPhoto, other: PreparedPhoto, deadline: float) -> PoseAnswer:
        """The model's answer for the set [first, other] (each a prepare_image result: crop, crop parameters, box),
        through the batcher, with all M hypotheses of `other` (its images[1]); images[0] is the reference pose.
        Admission is the caller's (`admitted`). A ServiceError when the deadline passes first or the batch fails;
        cancelling the caller drops the set if it is not computed yet."""
        item = _Prepared(
            stack_crops([first.crop, other.crop]),
            stack_crops([first.params, other.params]),
            self.info.num_hypotheses,
            photos_only=_photos_only([first, other]),
        )
        queued = time.monotonic()
        try:
            images, stats = await self.batcher.submit(item, 2, deadline)
        except DeadlinePassed as error:
            self.metrics.observe_queue_wait(time.monotonic() - queued)
            raise ServiceError(
                ErrorKind.DEADLINE_EXCEEDED,
                f"the frame waited {time.monotonic() - queued:.3f} s for the model, past its deadline; it was not "
                "computed: send frames more slowly, or retry later",
            ) from error
        except BatchFailed as error:
            raise ServiceError(ErrorKind.INTERNAL, f"{error}; the server keeps serving, retry the session") from error
        waited = time.monotonic() - queued
        queue_s = max(0.0, waited - stats.inference_s)
        self.metrics.observe_queue_wait(queue_s)
        return PoseAnswer("", images, Timing(queue_s, 0.0, stats.inference_s, waited), stats.requests, stats.images)

    async def _estimate(self, query: PoseQuery, top_k: int, deadline: float) -> PoseAnswer:
        loop = asyncio.get_running_loop()
        boxes = query.boxes or [None] * len(query.images)
        size, max_pixels = self.info.image_size, self.settings.max_image_pixels
        started = time.monotonic()
        features: list[asyncio.Future] = []
        # A batch about to be dispatched waits for these images (batch_window).
        with self.batcher.incoming(len(query.images)):
            jobs = [
                loop.run_in_executor(
                    self._pool, self._gated, prepare_image, data, box, size, max_pixels, index, self.finder
                )
                for index, (data, box) in enumerate(zip(query.images, boxes, strict=True))
            ]
            if query.geometry:  # queued after the crops, so the pool's threads take the crops first
                features = [
                    loop.run_in_executor(self._pool, self._gated, session_features, data, max_pixels, index)
                    for index, data in enumerate(query.images)
                ]
            try:
                prepared = await within(asyncio.gather(*jobs), max(0.0, deadline - time.monotonic()))
            except asyncio.TimeoutError as error:
                drop_jobs(features)
                raise _deadline_error(query, "while its images were decoded") from error
            except BaseException:  # a bad photo: reported by its crop, not again by its features
                drop_jobs(features)
                raise
        preprocess_s = time.monotonic() - started
        self.metrics.observe_preprocess(preprocess_s)
        pairs = await self._geometry_or_none(query, features, started, deadline) if query.geometry else None
        # numpy's copy, not torch's: see model/preprocess.py stack_crops (this runs on the event loop).
        item = _Prepared(
            stack_crops([p.crop for p in prepared]),
            stack_crops([p.params for p in prepared]),
            top_k,
            pairs,
            _photos_only(prepared),
        )
        queued = time.monotonic()
        try:
            images, stats = await self.batcher.submit(item, len(query.images), deadline)
        except DeadlinePassed as error:
            self.metrics.observe_queue_wait(time.monotonic() - queued)
            raise _deadline_error(query, "while it waited for a batch") from error
        except BatchFailed as error:
            raise ServiceError(ErrorKind.INTERNAL, f"{error}; the server keeps serving, retry the request") from error
        waited = time.monotonic() - queued
        queue_s = max(0.0, waited - stats.inference_s)
        self.metrics.observe_queue_wait(queue_s)
        timing = Timing(queue_s, preprocess_s, stats.inference_s, time.monotonic() - query.received)
        boxes_used = [photo.box for photo in prepared]
        return PoseAnswer(query.request_id, images, timing, stats.requests, stats.images, boxes_used)

    async def _geometry_or_none(
        self, query: PoseQuery, features: list[asyncio.Future], started: float, deadline: float
    ) -> list[Any] | None:
        """The photos' evidence (_pairs); None where OpenCV, poselib or scipy fails on them (logged): the request is
        then answered by the model alone, its geometry_inliers null, never as an internal error. A bad photo
        (a ServiceError), the deadline and a cancel end the request as without geometry."""
        try:
            return await self._pairs(query, features, started, deadline)
        except ServiceError:
            raise
        except Exception:
            log.warning(
                "geometry failed on request %s: answered by the model alone", query.request_id or "-", exc_info=True
            )
            return None

    async def _pairs(
        self, query: PoseQuery, features: list[asyncio.Future], started: float, deadline: float
    ) -> list[Any]:
        """The photos' features (already queued), then every pair (i, j), one job a pair, in the pool, each queued
        as soon as its two photos' features are found (the pool's threads match pairs while the last features are
        still being found), then one job that averages the rotations over the trusted pairs and gives each photo
        its evidence (service/geometry.py). Their time, from the features' queueing to the evidence, is the
        geometry histogram's."""
        loop = asyncio.get_running_loop()
        matched: list[asyncio.Future] = []
        averaged: list[asyncio.Future] = []

        async def pair_of(i: int, j: int) -> Any:
            a, b = await features[i], await features[j]
            return await loop.run_in_executor(self._pool, self._gated, match_set_pair, a, b)

        try:
            keys = list(itertools.combinations(range(len(features)), 2))
            matched = [asyncio.ensure_future(pair_of(i, j)) for i, j in keys]
            fitted = await within(asyncio.gather(*matched), max(0.0, deadline - time.monotonic()))
            averaged = [
                loop.run_in_executor(
                    self._pool, self._gated, photo_evidence, len(features), dict(zip(keys, fitted, strict=True))
                )
            ]
            evidence = await within(averaged[0], max(0.0, deadline - time.monotonic()))
        except BaseException as error:
            drop_jobs([*features, *matched, *averaged])
            if isinstance(error, asyncio.TimeoutError):
                raise _deadline_error(query, "while its photos were matched (geometry)") from error
            raise
        self.metrics.observe_geometry(time.monotonic() - started)
        return evidence

    def _describe_finder(self) -> dict[str, Any] | None:
        """What finds the object in photos sent without a box (None: they are cropped at their centre)."""
        if self.finder is None:
            return None
        describe = getattr(self.finder, "describe", None)
        return describe() if describe else {"name": type(self.finder).__name__}

    def describe(self) -> dict[str, Any]:
        """GET /v1/model: the model, its conventions and the limits a client must respect."""
        s = self.settings
        return {
            "name": self.info.name,
            "version": self.info.version,
            "preset": self.info.preset,
            "num_hypotheses": self.info.num_hypotheses,
            "input_size": self.info.image_size,
            "device": self.info.device,
            "precision": self.info.precision,
            "runtime": self.info.runtime,
            "runtime_choice": self.info.runtime_choice,
            "box_finder": self._describe_finder(),
            "camera_convention": self.info.camera_convention,
            "quaternion_order": self.info.quaternion_order,
            "rotation_layout": "3x3 world-to-camera, row-major",
            "limits": {
                "min_images": self.info.min_images,
                "max_images": self.info.max_images,
                "min_image_side": MIN_IMAGE_SIDE,
                "formats": ["jpeg", "png", "webp"],
                "max_image_bytes": s.max_image_bytes,
                "max_request_bytes": s.max_request_bytes,
                "max_image_pixels": s.max_image_pixels,
                "default_top_k": s.default_top_k,
                "max_top_k": self.info.num_hypotheses,
                "default_timeout_s": s.request_timeout_s,
                "max_form_parts": s.max_form_parts,
                "upload_timeout_s": s.upload_timeout_s,
            },
            "geometry": {
                "available": self.geometry_available,
                "values": list(GEOMETRY_VALUES if self.geometry_available else GEOMETRY_VALUES[:1]),
                "default": GEOMETRY_VALUES[0],
                "weight": self.predictor.geometry_settings.weight,
                # The model's veto: matches guide a photo only where this much of its belief (absolute, or as a
                # share of its densest region's) lies this near them.
                "min_model_mass": self.predictor.geometry_settings.min_model_mass,
                "model_radius_deg": self.predictor.geometry_settings.model_radius_deg,
                "min_model_ratio": self.predictor.geometry_settings.min_model_ratio,
                "feature_max_side": SESSION_FEATURE_MAX_SIDE,
                "max_features": SESSION_MAX_FEATURES,
            },
            "probabilities": {
                "ranking": self.info.ranking,
                "candidates": self.info.candidates,
                "temperature": self.info.temperature,
                "photos_temperature": self.info.photos_temperature,
                "calibrated": self.info.temperature != 1.0,
                "mode_merge_deg": MERGE_DEG,
                "max_modes": MAX_MODES,
                "min_mode_probability": MIN_MODE_PROBABILITY,
                "mass_within_deg": NEAR_DEG,
            },
            "api_key_required": bool(s.keys()),
            "batching": {
                "max_batch_images": s.max_batch_images,
                "max_queue_delay_ms": s.max_queue_delay_ms,
                "batch_window": s.batch_window,
                "max_queue_requests": s.max_queue_requests,
            },
        }


def first_k(image: ImagePoses, k: int) -> ImagePoses:
    return dataclasses.replace(
        image,
        rotations=image.rotations[:k],
        quaternions=image.quaternions[:k],
        translations=image.translations[:k],
        probabilities=image.probabilities[:k],
        discriminator_probabilities=image.discriminator_probabilities[:k],
    )


def drop_jobs(jobs: Sequence[asyncio.Future]) -> None:
    """Gives up on a failed request's other jobs: those not started never run, those running finish in the pool
    and their results (or errors: a bad photo is reported once, by its crop) are discarded."""
    for job in jobs:
        if not job.done():
            job.cancel()
        elif not job.cancelled():
            job.exception()  # read, so asyncio does not log it as never retrieved


def _deadline_error(query: PoseQuery, when: str) -> ServiceError:
    waited = time.monotonic() - query.received
    return ServiceError(
        ErrorKind.DEADLINE_EXCEEDED,
        f"the request's deadline passed {when} ({waited:.3f} s after arrival); it was not computed: "
        "allow more time (X-Request-Timeout-Ms over REST, the call's deadline over gRPC) or retry later",
    )
