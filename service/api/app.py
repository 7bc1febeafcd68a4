"""The FastAPI application: :func:`create_app` (the factory uvicorn runs) and its lifespan.

The lifespan loads the model in a worker thread after startup (``/v1/health/ready`` answers 503 until
it is loaded) and, on shutdown, after uvicorn has finished the in-flight requests, drains the
micro-batcher and stops the threads. ``part-serve openapi`` writes the committed OpenAPI
document (:func:`write_openapi`).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
from collections.abc import AsyncIterator, Callable
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path

from fastapi import FastAPI
from fastapi.openapi.utils import get_openapi
from fastapi_offline import FastAPIOffline

from service.api.errors import install_error_handlers
from service.api.json_logging import get_logger
from service.api.middleware import AdmissionMiddleware, RequestMiddleware
from service.api.processes import PerceiverPool
from service.api.requests import PerceiveJSONRequest
from service.api.routers import health, page, v1, v2
from service.api.settings import Settings
from service.api.state import ServiceState
from service.memory import trim
from service.model import ModelError, PartModel

TITLE = "Part perception"
DESCRIPTION = (
    "Recognises objects through their parts in RGB-D frames with a segment mask (Gressmann et al., "
    "VISAPP 2017): every segment gets a full-part label, each object a class by the parts' vote and a "
    "rotation about the vertical axis. Errors are "
    '`{"error": {"field", "message"}}` naming the field at fault.'
)
_log = get_logger("app")

ModelLoader = Callable[[Settings], PartModel]


def load_model(settings: Settings) -> PartModel:
    """The default loader: ``settings.model`` with ``settings.threads`` onnxruntime threads."""
    return PartModel(settings.model, intra_op_threads=settings.threads, spinning=False)


async def _load(state: ServiceState, loader: ModelLoader) -> None:
    """Load the model (and start the perceive processes with it), then mark the service ready."""
    settings = state.settings
    try:
        model = await asyncio.to_thread(loader, settings)
        if settings.perceive_processes:
            state.pool = _perceiver_pool(settings, model)
            await asyncio.to_thread(state.pool.start)
    except (ModelError, OSError, BrokenProcessPool, TimeoutError) as exc:
        state.set_failed(str(exc) or type(exc).__name__)
        _log.error("model failed to load", extra={"model": str(settings.model), "error": str(exc)})
        return
    state.set_model(model)
    _log.info("model loaded", extra={"model_name": model.metadata.name, "model_version": model.metadata.version})


def _perceiver_pool(settings: Settings, model: PartModel) -> PerceiverPool:
    """The perceive processes of ``settings.perceive_processes`` (not started), serving ``model``'s file."""
    return PerceiverPool(
        model.path,
        settings.perceive_processes,
        settings.limits,
        settings.threads,
        settings.opencv_threads,
        in_flight=settings.max_in_flight,
    )


async def _trim_when_idle(state: ServiceState, every_s: float = 0.5) -> None:
    """After requests were served, once nothing is in flight or waiting, give freed memory back to the OS
    (:func:`service.memory.trim`), so that RSS comes back near its idle level after a burst."""
    trimmed_at = state.served
    while True:
        await asyncio.sleep(every_s)
        admission = state.admission
        if state.served != trimmed_at and admission.in_flight == 0 and admission.waiting == 0:
            trimmed_at = state.served
            await asyncio.to_thread(trim)


def _validation_errors_as_400(schema: dict) -> None:
    """FastAPI documents a 422 ``HTTPValidationError`` for validated bodies; the V2 routes answer those with a
    400 in the API's error shape (see ``service.api.errors``), so document that instead."""
    for operations in schema["paths"].values():
        for operation in operations.values():
            responses = operation.get("responses", {})
            if "HTTPValidationError" in json.dumps(responses.get("422", {})):
                del responses["422"]
                responses.setdefault(
                    "400",
                    {
                        "description": "Invalid request.",
                        "content": {"application/json": {"schema": {"$ref": "#/components/schemas/ErrorResponse"}}},
                    },
                )
    components = schema["components"]["schemas"]
    if "HTTPValidationError" not in json.dumps(schema["paths"]):
        components.pop("HTTPValidationError", None)
        components.pop("ValidationError", None)


def _openapi(app: FastAPI) -> Callable[[], dict]:
    """The schema generator: FastAPI's, plus the request models only ``openapi_extra`` refers to."""

    def openapi() -> dict:
        if app.openapi_schema is None:
            schema = get_openapi(title=app.title, version=app.version, description=app.description, routes=app.routes)
            extra = PerceiveJSONRequest.model_json_schema(ref_template="#/components/schemas/{model}")
            components = schema.setdefault("components", {}).setdefault("schemas", {})
            components.update(extra.pop("$defs", {}))
            components["PerceiveJSONRequest"] = extra
            _validation_errors_as_400(schema)
            schema["components"]["schemas"] = dict(sorted(components.items()))
            app.openapi_schema = schema
        return app.openapi_schema

    return openapi


def create_app(settings: Settings | None = None, model: PartModel | None = None, loader: ModelLoader = load_model):
    """The app. ``settings`` default to the ``PART_*`` environment; a given ``model`` is served at once
    (no loading, no lifespan needed), otherwise ``loader(settings)`` runs in a thread at startup."""
    settings = settings or Settings.from_env()
    state = ServiceState(settings)
    if model is not None:
        state.set_model(model)
        if settings.perceive_processes:
            state.pool = _perceiver_pool(settings, model)  # started by the first request

    @contextlib.asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        loading = asyncio.create_task(_load(state, loader)) if state.model is None else None
        trimming = asyncio.create_task(_trim_when_idle(state))
        yield
        trimming.cancel()
        if loading is not None and not loading.done():
            loading.cancel()
        await asyncio.to_thread(state.close)
        state.metrics.worker_exited()
        _log.info("shut down")

    app = FastAPIOffline(  # /docs and /redoc with the Swagger UI and ReDoc assets of fastapi-offline, no CDN
        title=TITLE,
        description=DESCRIPTION,
        version=v2.SERVER_VERSION,
        lifespan=lifespan,
        static_url=page.DOCS_ASSETS_URL,
        swagger_ui_parameters={"validatorUrl": None},  # no badge fetched from the public validator
    )
    app.state.service = state
    app.add_middleware(RequestMiddleware, metrics=state.metrics, max_body_bytes=settings.max_body_bytes)
    # The outermost: refusals cost least.
    app.add_middleware(
        AdmissionMiddleware,
        admission=state.admission,
        max_body_bytes=settings.max_body_bytes,
        max_hold_s=settings.max_hold_s,
        on_hold=state.metrics.observe_held_refusal,
    )
    install_error_handlers(app)
    app.include_router(v1.router)
    app.include_router(v2.router)
    app.include_router(health.router)
    page.install(app)
    app.openapi = _openapi(app)
    return app


def openapi_document() -> dict:
    """The OpenAPI document of the app (independent of settings and model)."""
    return create_app(Settings()).openapi()


def write_openapi(path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(openapi_document(), indent=2, ensure_ascii=False) + "\n")
    return path
