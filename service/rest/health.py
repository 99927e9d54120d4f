"""Operations endpoints: liveness, readiness, model metadata, Prometheus metrics."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Request, Response
from fastapi.responses import JSONResponse

from service.engine import PoseEngine

router = APIRouter(tags=["operations"])


def _engine(request: Request) -> PoseEngine:
    return request.app.state.engine


@router.get("/healthz", summary="Alive: the process answers")
async def healthz() -> dict[str, str]:
    return {"status": "alive"}


@router.get("/readyz", summary="Ready: 200 only once the model is loaded and warmed up, 503 while draining")
async def readyz(request: Request) -> JSONResponse:
    engine = _engine(request)
    if engine.ready:
        return JSONResponse({"status": "ready"})
    state = engine.state.value
    message = "the model is warming up" if state == "starting" else "the server is shutting down"
    rid = getattr(request.state, "request_id", "")
    return JSONResponse(
        {"status": state, "error": {"code": "unavailable", "message": message, "request_id": rid}}, status_code=503
    )


@router.get("/v1/model", tags=["poses"], summary="The model: name, version, preset, M, input size, limits")
async def model_info(request: Request) -> dict[str, Any]:
    return _engine(request).describe()


@router.get("/metrics", summary="Prometheus metrics (histograms in seconds)")
async def metrics(request: Request) -> Response:
    body, content_type = _engine(request).metrics.exposition()
    return Response(body, media_type=content_type)
