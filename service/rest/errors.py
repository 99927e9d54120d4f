"""The REST error format, `{"error": {"code", "message", "request_id"}}`: one place below the app and its guards."""

from __future__ import annotations

from collections.abc import Mapping

from fastapi.responses import JSONResponse

from service.errors import ServiceError


def error_json(
    status: int, code: str, message: str, request_id: str = "", headers: Mapping[str, str] | None = None
) -> JSONResponse:
    body = {"error": {"code": code, "message": message, "request_id": request_id}}
    return JSONResponse(body, status_code=status, headers=dict(headers or {}))


def error_response(error: ServiceError, request_id: str = "") -> JSONResponse:
    headers = {"X-Request-ID": request_id} if request_id else {}
    if error.retry_after_s is not None:
        headers["Retry-After"] = str(error.retry_after_s)
    return error_json(error.kind.http_status, error.kind.code, error.message, request_id, headers)
