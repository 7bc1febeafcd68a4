"""``part-serve``: run the HTTP inference service with uvicorn, or write its OpenAPI document.

The flags are made from the fields of :class:`service.api.settings.Settings` (one source for names,
defaults, ranges and help): field ``max_batch`` is ``--max-batch`` and ``PART_MAX_BATCH`` (flags win).
The resolved settings travel to the uvicorn worker processes as those variables, where
:func:`service.api.app.create_app` reads them.
"""

from __future__ import annotations

import contextlib
import inspect
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Annotated, get_args

import typer

from service.api.json_logging import log_config
from service.api.metrics import MULTIPROC_DIR_ENV
from service.api.settings import Settings, SettingsError, env_name

app = typer.Typer(
    name="part-serve",
    help="Serve part-driven object perception over HTTP (FastAPI + uvicorn).",
    add_completion=False,
    no_args_is_help=False,
)


def _flag_type(annotation: object) -> type:
    """The command-line type of a settings field (a ``Literal`` of strings is read as a string)."""
    return str if get_args(annotation) and all(isinstance(a, str) for a in get_args(annotation)) else annotation


def _settings_parameters() -> list[inspect.Parameter]:
    """One keyword parameter per settings field: its type, its default, ``PART_*`` as its environment variable."""
    params = []
    for name, info in Settings.model_fields.items():
        option = typer.Option(envvar=env_name(name), help=info.description, show_default=True)
        annotation = Annotated[_flag_type(info.annotation), option]
        params.append(
            inspect.Parameter(name, inspect.Parameter.KEYWORD_ONLY, default=info.default, annotation=annotation)
        )
    return params


def serve(ctx: typer.Context, **values: object) -> None:
    """Serve the model (the default command)."""
    if ctx.invoked_subcommand is not None:
        return
    import uvicorn

    try:
        settings = Settings.from_env({}, **values)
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


serve.__signature__ = inspect.Signature(  # type: ignore[attr-defined]
    [inspect.Parameter("ctx", inspect.Parameter.POSITIONAL_OR_KEYWORD, annotation=typer.Context)]
    + _settings_parameters()
)
app.callback(invoke_without_command=True)(serve)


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
