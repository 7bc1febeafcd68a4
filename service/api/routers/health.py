"""Probes (``/v1/health/live``, ``/v1/health/ready``) and Prometheus metrics (``/metrics``)."""

from __future__ import annotations

from fastapi import APIRouter, Depends, Response
from fastapi.responses import JSONResponse
from prometheus_client import CONTENT_TYPE_LATEST

from service.api.descriptions import Liveness, Readiness
from service.api.state import ServiceState, get_state

router = APIRouter(tags=["health"])

_METRICS_EXAMPLE = (
    "# HELP part_http_requests_total HTTP requests by endpoint (route template), method and status code.\n"
    "# TYPE part_http_requests_total counter\n"
    'part_http_requests_total{endpoint="/v1/perceive",method="POST",status="200"} 42.0\n'
)


@router.get(
    "/v1/health/live",
    response_model=Liveness,
    summary="Liveness: the process serves HTTP",
    responses={200: {"content": {"application/json": {"example": {"status": "live"}}}}},
)
async def live() -> Liveness:
    return Liveness()


@router.get(
    "/v1/health/ready",
    response_model=Readiness,
    summary="Readiness: the model is loaded (503 until then)",
    responses={
        200: {"content": {"application/json": {"example": {"status": "ready", "model": "part-perception"}}}},
        503: {
            "model": Readiness,
            "description": "The model is loading or failed to load.",
            "content": {"application/json": {"example": {"status": "loading", "model": None, "detail": None}}},
        },
    },
)
async def ready(state: ServiceState = Depends(get_state)) -> Readiness | JSONResponse:
    if state.model is None:
        body = Readiness(status=state.status, detail=state.error)
        return JSONResponse(body.model_dump(), status_code=503)
    return Readiness(status="ready", model=state.model.metadata.name)


@router.get(
    "/metrics",
    summary="Prometheus metrics",
    response_class=Response,
    responses={200: {"content": {CONTENT_TYPE_LATEST.split(";")[0]: {"example": _METRICS_EXAMPLE}}}},
)
async def metrics(state: ServiceState = Depends(get_state)) -> Response:
    return Response(state.metrics.exposition(), media_type=CONTENT_TYPE_LATEST)
