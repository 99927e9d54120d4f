"""The service's settings: `ADEN_*` environment variables, overridden by `aden serve` flags.

Every field says why it exists; limits are validated when the settings are built, with messages
that say how to fix them, so a misconfigured server refuses to start instead of failing later.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import Field, SecretStr, field_validator, model_validator
from pydantic_settings import BaseSettings, NoDecode, SettingsConfigDict

from model import hardware
from model.checkpoint import SHIPPED_CHECKPOINT, SHIPPED_FINDER
from model.inference import MAX_IMAGES

MiB = 1024 * 1024
MIN_API_KEY_CHARS = 16
_KEY_CHARS = re.compile(r"^[A-Za-z0-9._~+/=-]+$")  # what fits a header and a bearer token unquoted
# Groups of endpoints that may be opened to callers without a key (ADEN_AUTH_EXEMPT=health,metrics).
ExemptGroup = Literal["health", "metrics", "docs", "page"]


def available_cpus() -> int:
    """Cores this process may use: the cgroup CPU quota (v2 or v1) when one is set, else the affinity mask."""
    return hardware.available_cpus()


class ServiceSettings(BaseSettings):
    """Settings of `aden serve`. Environment: ADEN_<FIELD>, e.g. ADEN_HTTP_PORT=8080."""

    model_config = SettingsConfigDict(env_prefix="ADEN_", extra="forbid", frozen=True)

    # Network.
    host: str = Field("0.0.0.0", description="address both servers bind; 127.0.0.1 keeps them local")
    http_port: int = Field(8000, ge=0, le=65535, description="REST port (0: any free port)")
    grpc_port: int = Field(50051, ge=0, le=65535, description="gRPC port (0: any free port)")
    # Model.
    checkpoint: Path = Field(SHIPPED_CHECKPOINT, description="safetensors checkpoint to serve")
    box_finder: Path = Field(
        SHIPPED_FINDER, description="weights of the box finder: the object's box in a photo sent without one"
    )
    find_boxes: bool = Field(
        True, description="find the object in photos sent without a box (false: crop their centred square)"
    )
    device: str = Field("auto", description="torch device: auto (CUDA when present, else CPU), cpu, cuda, cuda:1")
    threads: int | None = Field(None, ge=1, description="torch intra-op threads (default: the CPU quota)")
    preprocess_workers: int | None = Field(None, ge=1, description="decode/crop threads (default: the CPU quota)")
    model_lanes: int | None = Field(
        None,
        ge=1,
        le=2,
        description="model calls at once (default: 2 on a CPU with 2+ threads, else 1): under load two batches run "
        "side by side on one intra-op thread each, which computes more a second than one batch on all of them; a "
        "batch alone still gets every thread",
    )
    preprocess_nice: int = Field(
        19,
        ge=0,
        le=19,
        description="nice value of the decode threads (Linux; 0: the model's own priority): low, so the model's "
        "threads keep their cores and decoding fills the gaps (faster under load, docs/performance.md)",
    )
    warmup: bool = Field(True, description="run the warm-up batches (one set, then two) before reporting ready")
    precision: Literal["auto", "fp32", "bf16", "int8"] = Field(
        "auto",
        description="auto: with runtime auto, chosen by measurement at start (see runtime); with an explicit runtime, "
        "bf16 autocast where the CPU (AMX / AVX512-BF16) or GPU has it natively, else fp32; int8 (runtime "
        "onnxruntime): the backbone's int8 graph that `aden quantize` wrote into the graph cache, fusion and heads "
        "fp32 (model/onnx_int8.py)",
    )
    channels_last: bool = Field(True, description="channels-last backbone layout (faster with oneDNN on CPUs)")
    compile: bool = Field(
        False,
        description="torch.compile the model with dynamic shapes: a faster forward (docs/performance.md) for about "
        "a minute of compiling during the warm-up, before the server reports ready",
    )
    runtime: Literal["auto", "torch", "onnxruntime"] = Field(
        "auto",
        description="what runs the forward: torch (bf16 where native), onnxruntime (the fp32 forward exported "
        "at start, or read from the graph cache, CPU only; measured against torch in docs/performance.md), or auto: "
        "with precision auto, every runtime and precision that can serve here (torch fp32, torch bf16 where native, "
        "onnxruntime fp32) is timed at start and the fastest that agrees with fp32 serves, the verdict cached beside "
        "the graph cache (model/measured_choice.py); with an explicit precision, onnxruntime on a CPU without native "
        "bf16 where it is measured faster than torch, torch elsewhere",
    )
    onnx_cache: str | None = Field(
        None,
        description="where the onnxruntime runtime keeps its exported graphs, and runtime auto its verdict, between "
        "starts (default: '.onnx-cache' next to the checkpoint; a folder that cannot be written: exported and "
        "measured at every start)",
    )
    onnx_spin: Literal["off", "within-runs"] = Field(
        "off",
        description="spin-waiting of onnxruntime's threads: off, or within a model call only (stopped when it "
        "returns, so the decode threads find the cores free between calls; measured in docs/performance.md)",
    )
    # Batcher.
    loop: Literal["asyncio", "uvloop"] = Field(
        "asyncio",
        description="the event loop: asyncio's own, or uvloop (measured against each other in docs/performance.md)",
    )
    cpu_gate: bool | None = Field(
        None,
        description="decode between model calls, not during them (service/cpu_gate.py); default: on when the "
        "model runs on the CPU, off on a GPU (there the decodes overlap the GPU's work); off: decode beside the "
        "model at the decode threads' nice value",
    )
    incoming_wait_ms: float = Field(
        100.0,
        ge=0,
        description="with the CPU gate and the incoming window: how long a batch may wait for requests whose images "
        "are being decoded and would fit it",
    )
    max_batch_images: int = Field(32, ge=MAX_IMAGES, description="images per model call (a request is never split)")
    max_queue_delay_ms: float = Field(5.0, ge=0, description="wait after the first queued request for more")
    batch_window: Literal["incoming", "fixed"] = Field(
        "incoming",
        description="incoming: the window waits only while other requests' images are being decoded (alone, a "
        "request is computed at once); fixed: it always waits max_queue_delay_ms (Triton's rule)",
    )
    max_queue_requests: int = Field(64, ge=1, description="admitted, not yet computed requests; beyond: 429")
    retry_after_s: int = Field(1, ge=0, description="the Retry-After of a 429")
    # Requests.
    default_top_k: int = Field(5, ge=1, description="hypotheses per image when the request names none")
    request_timeout_s: float = Field(30.0, gt=0, description="deadline of a request that sets none")
    max_image_bytes: int = Field(10 * MiB, ge=1024, description="bytes of one encoded image")
    max_request_bytes: int = Field(64 * MiB, ge=1024, description="bytes of one request body / gRPC message")
    max_image_pixels: int = Field(40_000_000, ge=1024, description="decoded pixels of one image (bombs)")
    max_form_parts: int = Field(32, ge=3, description="parts of one multipart form (10 images, boxes, top_k)")
    upload_timeout_s: float = Field(
        60.0,
        gt=0,
        description="time a request body (REST) or a unary call's request message (gRPC, from the call's start) "
        "may take to arrive; beyond: 408 / DEADLINE_EXCEEDED",
    )
    # Capture sessions (gRPC StreamPoses).
    stream_max_frames: int = Field(
        200, ge=2, description="frames one capture session may hold; the next ends the stream (RESOURCE_EXHAUSTED)"
    )
    stream_max_sessions: int = Field(
        8,
        ge=1,
        description="capture sessions open at once (each holds its frames' features and answers); one more is "
        "refused (RESOURCE_EXHAUSTED)",
    )
    stream_idle_timeout_s: float = Field(
        30.0,
        gt=0,
        description="time a capture session waits for its next frame (from the stream's start, then from each "
        "answer); beyond: the stream ends (DEADLINE_EXCEEDED) and its slot is freed",
    )
    stream_rate_window_s: float = Field(
        60.0,
        gt=0,
        description="with stream_rate_min_frames, the slowest rate a capture session may stream at: after its first "
        "frame, at least that many frames in the window after each frame; slower: the stream ends "
        "(DEADLINE_EXCEEDED), so a client dripping frames just inside the idle timeout cannot hold a slot",
    )
    stream_rate_min_frames: int = Field(
        4, ge=1, description="the frames a capture session must send in each stream_rate_window_s (see there)"
    )
    stream_max_session_s: float = Field(
        600.0,
        gt=0,
        description="the longest a capture session may last, from the stream's start; beyond: the stream ends "
        "(DEADLINE_EXCEEDED) and its slot is freed",
    )
    stream_max_frame_bytes: int | None = Field(
        None,
        ge=1024,
        description="bytes of one encoded frame of a capture session (default: max_image_bytes); a larger frame is "
        "rejected and the session goes on",
    )
    # Connections.
    http_keep_alive_s: float = Field(5.0, gt=0, description="an idle HTTP connection is closed after this long")
    http_header_timeout_s: float = Field(10.0, gt=0, description="time a client has to send a request's headers")
    http_linger_s: float = Field(
        30.0,
        ge=0,
        description="an answer sent before its request's body arrived (413, 401, 429...) closes the connection, "
        "after reading and dropping the rest of the body for up to this long, so that clients which send their "
        "whole body before reading (urllib, requests) read the answer instead of a reset (0: close at once)",
    )
    http_linger_bytes: int = Field(
        128 * MiB, ge=0, description="the most bytes of such a body read and dropped before closing (0: close at once)"
    )
    grpc_idle_timeout_s: float = Field(300.0, gt=0, description="an idle gRPC connection is closed (GOAWAY) after")
    grpc_max_connections: int = Field(
        512,
        ge=1,
        description="open gRPC connections; one past the cap is closed as it is accepted (clients see UNAVAILABLE "
        "and retry). A client needs one (a channel multiplexes its calls); keep it below the open-files limit",
    )
    grpc_max_streams_per_connection: int = Field(
        100,
        ge=1,
        description="calls in flight on one gRPC connection (HTTP/2 max_concurrent_streams); a client queues more",
    )
    # Security.
    api_keys: Annotated[tuple[SecretStr, ...], NoDecode] = Field(
        (), description="comma-separated API keys; when any is set, every call needs one (401 / UNAUTHENTICATED)"
    )
    api_keys_file: Path | None = Field(None, description="a file of API keys, one a line (e.g. a mounted secret)")
    auth_exempt: Annotated[tuple[ExemptGroup, ...], NoDecode] = Field(
        (), description="endpoint groups open without a key: health, metrics, docs (OpenAPI, reflection), page (GET /)"
    )
    tls_cert_file: Path | None = Field(None, description="PEM certificate chain: HTTPS and gRPC over TLS")
    tls_key_file: Path | None = Field(None, description="PEM private key of tls_cert_file")
    tls_client_ca_file: Path | None = Field(None, description="PEM CA bundle: require client certificates (mTLS)")
    # Lifecycle.
    grace_period_s: float = Field(30.0, ge=0, description="on SIGTERM, time in-flight requests get to finish")
    shutdown_delay_s: float = Field(0.0, ge=0, description="on SIGTERM, answer 503 (not ready) this long first")
    log_level: Literal["debug", "info", "warning", "error"] = Field("info", description="log level")

    @field_validator("api_keys", "auth_exempt", mode="before")
    @classmethod
    def _split(cls, value: Any) -> Any:
        if isinstance(value, str):  # ADEN_API_KEYS=key1,key2
            return tuple(part.strip() for part in value.split(",") if part.strip())
        return value

    @model_validator(mode="after")
    def _check(self) -> ServiceSettings:
        for key in self.keys():
            if len(key) < MIN_API_KEY_CHARS or not _KEY_CHARS.match(key):
                raise ValueError(
                    f"an API key must be at least {MIN_API_KEY_CHARS} characters of A-Z a-z 0-9 . _ ~ + / = -: "
                    "make one with `python -c 'import secrets; print(secrets.token_urlsafe(32))'`"
                )
        if self.auth_exempt and not self.keys():
            raise ValueError("auth_exempt is set but no API keys are: set ADEN_API_KEYS or ADEN_API_KEYS_FILE")
        if (self.tls_cert_file is None) != (self.tls_key_file is None):
            raise ValueError("TLS needs both tls_cert_file and tls_key_file (PEM): give both, or neither")
        if self.tls_client_ca_file is not None and self.tls_cert_file is None:
            raise ValueError("tls_client_ca_file (mutual TLS) needs the server's own tls_cert_file and tls_key_file")
        for name in ("tls_cert_file", "tls_key_file", "tls_client_ca_file", "api_keys_file"):
            path = getattr(self, name)
            if path is not None and not Path(path).is_file():
                raise ValueError(f"{name} {path} is not a readable file: give the path of an existing PEM/text file")
        if self.max_request_bytes < self.max_image_bytes:
            raise ValueError(
                f"max_request_bytes ({self.max_request_bytes}) is below max_image_bytes ({self.max_image_bytes}): "
                "raise ADEN_MAX_REQUEST_BYTES or lower ADEN_MAX_IMAGE_BYTES"
            )
        if self.stream_max_frame_bytes is not None and self.stream_max_frame_bytes > self.max_request_bytes:
            raise ValueError(
                f"stream_max_frame_bytes ({self.stream_max_frame_bytes}) is above max_request_bytes "
                f"({self.max_request_bytes}), the bound of one gRPC message: lower ADEN_STREAM_MAX_FRAME_BYTES"
            )
        if self.http_port and self.http_port == self.grpc_port:
            raise ValueError(f"http_port and grpc_port are both {self.http_port}: give them different ports")
        return self

    def keys(self) -> tuple[str, ...]:
        """The API keys, from api_keys and api_keys_file (blank lines and # comments skipped)."""
        keys = [key.get_secret_value() for key in self.api_keys]
        if self.api_keys_file is not None and Path(self.api_keys_file).is_file():
            for line in Path(self.api_keys_file).read_text().splitlines():
                if line.strip() and not line.lstrip().startswith("#"):
                    keys.append(line.strip())
        return tuple(keys)

    @property
    def tls(self) -> bool:
        return self.tls_cert_file is not None

    def resolved_device(self) -> str:
        if self.device != "auto":
            return self.device
        import torch

        return "cuda" if torch.cuda.is_available() else "cpu"

    def resolved_threads(self) -> int:
        return self.threads or available_cpus()

    def resolved_model_lanes(self, device: str) -> int:
        """Batches computed at once (service/batcher.py lanes): 2 on a CPU of 2 or more cores, else 1."""
        if self.model_lanes is not None:
            return self.model_lanes
        return 2 if device == "cpu" and self.resolved_threads() >= 2 else 1

    def resolved_stream_max_frame_bytes(self) -> int:
        return self.stream_max_frame_bytes or self.max_image_bytes

    def resolved_preprocess_workers(self) -> int:
        return self.preprocess_workers or available_cpus()
