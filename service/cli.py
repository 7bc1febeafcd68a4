"""``part-serve``: run the HTTP inference service with uvicorn, or write its OpenAPI document.

Every flag has a ``PART_*`` environment variable (flags win). The resolved settings travel to the
uvicorn worker processes as those variables, where :func:`service.api.app.create_app` reads them.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path

import typer

from service.api.json_logging import log_config
from service.api.metrics import MULTIPROC_DIR_ENV
from service.api.settings import Settings, SettingsError

app = typer.Typer(
    name="part-serve",
    help="Serve part-driven object perception over HTTP (FastAPI + uvicorn).",
    add_completion=False,
    no_args_is_help=False,
)


@app.callback(invoke_without_command=True)
def serve(
    ctx: typer.Context,
    host: str = typer.Option("127.0.0.1", envvar="PART_HOST", help="Interface to listen on."),
    port: int = typer.Option(8000, envvar="PART_PORT", help="TCP port."),
    model: Path = typer.Option(Path("models/part-perception.onnx"), envvar="PART_MODEL", help="ONNX model file."),
    workers: int = typer.Option(1, envvar="PART_WORKERS", help="Worker processes."),
    max_batch: int = typer.Option(64, envvar="PART_MAX_BATCH", help="Most parts in one batched model call."),
    max_delay_ms: float = typer.Option(
        1.0, envvar="PART_MAX_DELAY_MS", help="Longest wait for more requests to join a batch, ms."
    ),
    max_body_mb: float = typer.Option(20.0, envvar="PART_MAX_BODY_MB", help="Largest request body, MB."),
    max_pixels: int = typer.Option(4096 * 4096, envvar="PART_MAX_PIXELS", help="Largest image, pixels."),
    threads: int = typer.Option(0, envvar="PART_THREADS", help="onnxruntime intra-op threads (0 = per core)."),
    log_level: str = typer.Option("info", envvar="PART_LOG_LEVEL", help="debug, info, warning, error."),
    shutdown_timeout_s: float = typer.Option(
        30.0, envvar="PART_SHUTDOWN_TIMEOUT_S", help="Longest wait for in-flight requests on shutdown, s."
    ),
) -> None:
    """Serve the model (the default command)."""
    if ctx.invoked_subcommand is not None:
        return
    import uvicorn

    try:
        settings = Settings.from_env(
            {},
            host=host,
            port=port,
            model=model,
            workers=workers,
            max_batch=max_batch,
            max_delay_ms=max_delay_ms,
            max_body_mb=max_body_mb,
            max_pixels=max_pixels,
            threads=threads,
            log_level=log_level.lower(),
            shutdown_timeout_s=shutdown_timeout_s,
        )
    except SettingsError as exc:
        raise typer.BadParameter(str(exc)) from None
    if not settings.model.is_file():
        raise typer.BadParameter(f"model file not found: {settings.model}", param_hint="--model")
    os.environ.update(settings.to_env())
    with _shared_metrics(settings.workers):
        uvicorn.run(
            "service.api.app:create_app",
            factory=True,
            host=settings.host,
            port=settings.port,
            workers=settings.workers,
            log_config=log_config(settings.log_level),
            access_log=False,
            timeout_graceful_shutdown=int(settings.shutdown_timeout_s),
            proxy_headers=False,
        )


@contextlib.contextmanager
def _shared_metrics(workers: int) -> Iterator[None]:
    """With several workers, a fresh ``PROMETHEUS_MULTIPROC_DIR`` for their shared metrics, removed at the end
    (one the caller set is used as it is and kept)."""
    if workers <= 1 or os.environ.get(MULTIPROC_DIR_ENV):
        yield
        return
    folder = tempfile.mkdtemp(prefix="part-serve-metrics-")
    os.environ[MULTIPROC_DIR_ENV] = folder
    try:
        yield
    finally:
        del os.environ[MULTIPROC_DIR_ENV]
        shutil.rmtree(folder, ignore_errors=True)


@app.command("openapi")
def openapi(
    path: Path = typer.Argument(Path("openapi/openapi.json"), help="Where to write the document."),
) -> None:
    """Write the service's OpenAPI document (the committed one is openapi/openapi.json)."""
    from service.api.app import write_openapi

    typer.echo(write_openapi(path))


if __name__ == "__main__":
    app()
