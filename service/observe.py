"""What both transports do around a request: its id, and its one log line and metrics when answered."""

from __future__ import annotations

import re
import time
import uuid
from typing import Any

from service.engine import PoseAnswer
from service.errors import ServiceError
from service.logs import log_request
from service.metrics import Metrics

REQUEST_ID_HEADER = "x-request-id"
_VALID_ID = re.compile(r"^[A-Za-z0-9._:/+=@-]{1,128}$")


def request_id(candidate: str | None) -> str:
    """The caller's id when it is a sane token (<= 128 safe characters), else a new one."""
    if candidate and _VALID_ID.match(candidate):
        return candidate
    return uuid.uuid4().hex


def record_request(
    metrics: Metrics,
    transport: str,
    request_id: str,
    code: str,
    started: float,
    answer: PoseAnswer | None = None,
    error: BaseException | None = None,
    **extra: Any,
) -> None:
    """Counts and times the request, and writes its one structured log line (never raises)."""
    total = time.monotonic() - started
    metrics.observe_request(transport, code, total)
    fields: dict[str, Any] = {"request_id": request_id, "transport": transport, "code": code, **extra}
    if answer is not None:
        t = answer.timing
        fields.update(
            images=len(answer.images),
            queue_s=round(t.queue_s, 6),
            preprocess_s=round(t.preprocess_s, 6),
            inference_s=round(t.inference_s, 6),
            batch_requests=answer.batch_requests,
            batch_images=answer.batch_images,
        )
    if error is not None:
        fields["error"] = error.message if isinstance(error, ServiceError) else repr(error)
    fields["total_s"] = round(total, 6)
    log_request(fields)
