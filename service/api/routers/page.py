"""The page at ``GET /``: try the service in a browser (plain HTML, CSS and JavaScript of ``service/api/static``).

The page sends a bundled sample frame (``static/samples``: two of the shared COSEG chair frames, the rgb stored as
its one grey channel) or the user's own PNGs to ``POST /v1/perceive`` and draws the answer. ``GET /samples.json``
lists the bundled frames. Nothing is fetched from outside the service.
"""

from __future__ import annotations

from pathlib import Path

from fastapi import APIRouter, FastAPI
from fastapi.responses import FileResponse
from fastapi.staticfiles import StaticFiles

STATIC = Path(__file__).resolve().parents[1] / "static"
SAMPLES = STATIC / "samples"
#: Where the page's own files are served.
STATIC_URL = "/static"
#: Where fastapi-offline serves the Swagger UI and ReDoc files of /docs and /redoc.
DOCS_ASSETS_URL = "/docs-assets"

router = APIRouter(include_in_schema=False)


@router.get("/")
async def index() -> FileResponse:
    return FileResponse(STATIC / "index.html", media_type="text/html")


@router.get("/samples.json")
async def samples() -> list[dict[str, str]]:
    """The bundled frames: ``{"name", "rgb", "depth", "segments", "options", "truth"}`` (URLs; ``truth`` only
    where the frame has a truth file)."""
    frames = []
    for rgb in sorted(SAMPLES.glob("*.rgb.png")):
        name = rgb.name.removesuffix(".rgb.png")
        urls = {k: f"{STATIC_URL}/samples/{name}.{k}.png" for k in ("rgb", "depth", "segments")}
        urls["options"] = f"{STATIC_URL}/samples/{name}.json"
        if (SAMPLES / f"{name}.truth.json").is_file():
            urls["truth"] = f"{STATIC_URL}/samples/{name}.truth.json"
        frames.append({"name": name, **urls})
    return frames


def install(app: FastAPI) -> None:
    """Add the page's routes and its static files to ``app``."""
    app.include_router(router)
    app.mount(STATIC_URL, StaticFiles(directory=STATIC), name="page-static")
