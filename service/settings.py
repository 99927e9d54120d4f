"""The service's settings: `ADEN_*` environment variables, overridden by `aden serve` flags.

Every field says why it exists; limits are validated when the settings are built, with messages
that say how to fix them, so a misconfigured server refuses to start instead of failing later.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Literal

from pydantic import Field, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

from model.checkpoint import SHIPPED_CHECKPOINT
from model.inference import MAX_IMAGES

MiB = 1024 * 1024


def available_cpus() -> int:
    """Cores this process may use: the cgroup CPU quota when one is set, else the affinity mask.

    Sizing torch's threads to every core of a node under a smaller quota causes throttling
    (pytorch/serve #1138), so the quota wins.
    """
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    try:
        quota, period = Path("/sys/fs/cgroup/cpu.max").read_text().split()
        if quota != "max":
            cores = min(cores, max(1, int(int(quota) / int(period))))
    except (OSError, ValueError):
        pass
    return max(1, cores)


class ServiceSettings(BaseSettings):
    """Settings of `aden serve`. Environment: ADEN_<FIELD>, e.g. ADEN_HTTP_PORT=8080."""

    model_config = SettingsConfigDict(env_prefix="ADEN_", extra="forbid", frozen=True)

    # Network.
    host: str = Field("0.0.0.0", description="address both servers bind; 127.0.0.1 keeps them local")
    http_port: int = Field(8000, ge=0, le=65535, description="REST port (0: any free port)")
    grpc_port: int = Field(50051, ge=0, le=65535, description="gRPC port (0: any free port)")
    # Model.
    checkpoint: Path = Field(SHIPPED_CHECKPOINT, description="safetensors checkpoint to serve")
    device: str = Field("auto", description="torch device: auto (CUDA when present, else CPU), cpu, cuda, cuda:1")
    threads: int | None = Field(None, ge=1, description="torch intra-op threads (default: the CPU quota)")
    preprocess_workers: int | None = Field(None, ge=1, description="decode/crop threads (default: the CPU quota)")
    warmup: bool = Field(True, description="run one batch before reporting ready")
    # Batcher.
    max_batch_images: int = Field(32, ge=MAX_IMAGES, description="images per model call (a request is never split)")
    max_queue_delay_ms: float = Field(5.0, ge=0, description="wait after the first queued request for more")
    max_queue_requests: int = Field(64, ge=1, description="admitted, not yet computed requests; beyond: 429")
    retry_after_s: int = Field(1, ge=0, description="the Retry-After of a 429")
    # Requests.
    default_top_k: int = Field(5, ge=1, description="hypotheses per image when the request names none")
    request_timeout_s: float = Field(30.0, gt=0, description="deadline of a request that sets none")
    max_image_bytes: int = Field(10 * MiB, ge=1024, description="bytes of one encoded image")
    max_request_bytes: int = Field(64 * MiB, ge=1024, description="bytes of one request body / gRPC message")
    max_image_pixels: int = Field(40_000_000, ge=1024, description="decoded pixels of one image (bombs)")
    # Lifecycle.
    grace_period_s: float = Field(30.0, ge=0, description="on SIGTERM, time in-flight requests get to finish")
    shutdown_delay_s: float = Field(0.0, ge=0, description="on SIGTERM, answer 503 (not ready) this long first")
    log_level: Literal["debug", "info", "warning", "error"] = Field("info", description="log level")

    @model_validator(mode="after")
    def _check(self) -> ServiceSettings:
        if self.max_request_bytes < self.max_image_bytes:
            raise ValueError(
                f"max_request_bytes ({self.max_request_bytes}) is below max_image_bytes ({self.max_image_bytes}): "
                "raise ADEN_MAX_REQUEST_BYTES or lower ADEN_MAX_IMAGE_BYTES"
            )
        if self.http_port and self.http_port == self.grpc_port:
            raise ValueError(f"http_port and grpc_port are both {self.http_port}: give them different ports")
        return self

    def resolved_device(self) -> str:
        if self.device != "auto":
            return self.device
        import torch

        return "cuda" if torch.cuda.is_available() else "cpu"

    def resolved_threads(self) -> int:
        return self.threads or available_cpus()

    def resolved_preprocess_workers(self) -> int:
        return self.preprocess_workers or available_cpus()
