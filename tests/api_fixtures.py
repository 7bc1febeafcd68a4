"""Fixtures and helpers of the API tests: apps around the tiny fixture model, PNG encoding, request files."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
from fastapi.testclient import TestClient

from service.api.app import create_app
from service.api.settings import Settings
from service.model import PartModel
from tests.conftest import SAMPLE_FRAMES


def png(image: np.ndarray) -> bytes:
    ok, data = cv2.imencode(".png", image)
    assert ok
    return data.tobytes()


def jpeg(image: np.ndarray) -> bytes:
    ok, data = cv2.imencode(".jpg", image)
    assert ok
    return data.tobytes()


def synthetic_frame(h: int = 120, w: int = 160, parts: int = 4) -> dict[str, np.ndarray]:
    """A tilted plane 1.5 m away with ``parts`` side-by-side rectangular segments (ids 1..parts)."""
    yy, xx = np.mgrid[0:h, 0:w]
    rgb = np.dstack([(40 + xx) % 256, (80 + yy) % 256, np.full((h, w), 128)]).astype(np.uint8)
    depth = (1500 + 2 * xx + yy).astype(np.uint16)
    segments = np.zeros((h, w), np.uint16)
    top, bottom, left, right = h // 4, 3 * h // 4, w // 8, 7 * w // 8
    edges = np.linspace(left, right, parts + 1).astype(int)
    for k in range(parts):
        segments[top:bottom, edges[k] : edges[k + 1]] = k + 1
    return {"rgb": rgb, "depth": depth, "segments": segments}


def encode_frame(frame: dict[str, np.ndarray]) -> dict[str, bytes]:
    return {name: png(image) for name, image in frame.items()}


def sample_files(name: str) -> tuple[dict[str, bytes], dict]:
    """The PNG files and options of a shared sample frame."""
    files = {k: (SAMPLE_FRAMES / f"{name}.{k}.png").read_bytes() for k in ("rgb", "depth", "segments")}
    return files, json.loads((SAMPLE_FRAMES / f"{name}.json").read_text())


def multipart(files: dict[str, bytes], options: dict | str | None = None) -> dict:
    """``httpx``/TestClient keyword arguments of a multipart perceive request."""
    kwargs: dict = {"files": {k: (f"{k}.png", v, "image/png") for k, v in files.items()}}
    if options is not None:
        kwargs["data"] = {"options": options if isinstance(options, str) else json.dumps(options)}
    return kwargs


@pytest.fixture(scope="session")
def tiny_model(tiny_model_path) -> PartModel:
    return PartModel(tiny_model_path, intra_op_threads=1)


@pytest.fixture
def client(tiny_model) -> TestClient:
    """A TestClient (lifespan running) of an app serving the tiny model."""
    app = create_app(Settings(max_delay_ms=1.0), model=tiny_model)
    with TestClient(app, raise_server_exceptions=True) as test_client:
        yield test_client
