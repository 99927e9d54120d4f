"""The FastAPI app: wiring only. Routers, the error handlers (service/rest/errors.py), and the request-id header."""

from __future__ import annotations

import logging

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from service.engine import PoseEngine
from service.errors import ErrorKind, ServiceError
from service.observe import REQUEST_ID_HEADER, request_id
from service.rest import health, page, poses
from service.rest.errors import error_json, error_response
from service.rest.guards import GuardMiddleware
from service.security import ApiKeys

log = logging.getLogger("aden.rest")


class RequestIdMiddleware:
    """Takes X-Request-ID (or makes one), keeps it in the request's state, and echoes it on the answer."""

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        headers = dict(scope.get("headers") or [])
        rid = request_id(headers.get(REQUEST_ID_HEADER.encode(), b"").decode("latin-1"))
        scope.setdefault("state", {})["request_id"] = rid

        async def send_with_id(message: Message) -> None:
            if message["type"] == "http.response.start":
                raw = [(k, v) for k, v in message.get("headers", []) if k.lower() != b"x-request-id"]
                message["headers"] = [*raw, (b"x-request-id", rid.encode())]
            await send(message)

        await self.app(scope, receive, send_with_id)


def create_app(engine: PoseEngine) -> FastAPI:
    app = FastAPI(
        title="ADen pose service",
        version="1",
        description=(
            "Relative camera poses of 2-10 photos of one object (ADen, ECCV 2024): per photo, the model's "
            "top hypotheses ranked by probability. Also served over gRPC (pose.v1.PoseService)."
        ),
    )
    app.state.engine = engine
    settings = engine.settings
    app.add_middleware(
        GuardMiddleware,
        keys=ApiKeys.from_settings(settings),
        max_body_bytes=settings.max_request_bytes,
        upload_timeout_s=settings.upload_timeout_s,
        on_reject=lambda reason: engine.metrics.observe_rejected("rest", reason),
    )
    app.add_middleware(RequestIdMiddleware)  # outermost: the guard's refusals carry the request id too
    app.include_router(poses.router)
    app.include_router(health.router)
    app.include_router(page.router)

    @app.exception_handler(ServiceError)
    async def _service_error(request: Request, error: ServiceError) -> JSONResponse:
        return error_response(error, getattr(request.state, "request_id", ""))

    @app.exception_handler(RequestValidationError)
    async def _validation_error(request: Request, error: RequestValidationError) -> JSONResponse:
        problems = "; ".join(f"{'.'.join(str(p) for p in e['loc'])}: {e['msg']}" for e in error.errors())
        return error_response(ServiceError(ErrorKind.INVALID_ARGUMENT, problems), request.state.request_id)

    @app.exception_handler(StarletteHTTPException)
    async def _http_error(request: Request, error: StarletteHTTPException) -> JSONResponse:
        codes = {404: "not_found", 405: "method_not_allowed"}
        return error_json(
            error.status_code,
            codes.get(error.status_code, "http_error"),
            f"{error.detail}: see /docs for the API",
            getattr(request.state, "request_id", ""),
            getattr(error, "headers", None),
        )

    return app
