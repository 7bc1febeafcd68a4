"""Property-based fuzzing of the API: schemathesis against the committed OpenAPI document, and hypothesis
frames/options for ``/v1/perceive``. Nothing may answer 5xx; every error has the API's error shape."""

from __future__ import annotations

import json

import numpy as np
import schemathesis
from fastapi.testclient import TestClient
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from service.api.app import create_app
from service.api.settings import Settings
from service.model import PartModel
from tests.api_fixtures import encode_frame, multipart, png, synthetic_frame
from tests.conftest import REPO
from tests.fixture_model import build_tiny_model

schema = schemathesis.openapi.from_path(REPO / "openapi" / "openapi.json")
_APP = None


def _app():
    """One app for the whole module (schemathesis keeps its lifespan running), serving the tiny model."""
    global _APP
    if _APP is None:
        import tempfile
        from pathlib import Path

        path = build_tiny_model(Path(tempfile.mkdtemp()) / "tiny.onnx")
        model = PartModel(path, intra_op_threads=1)
        # The documented model name is the fixture's, so generated /v2/models/{name} paths mostly 404.
        _APP = create_app(Settings(max_body_mb=2), model=model)
    return _APP


def _check(response) -> None:
    assert response.status_code < 500, response.text
    content_type = response.headers.get("content-type", "")
    content_type = content_type[0] if isinstance(content_type, list) else content_type  # schemathesis: lists
    if response.status_code >= 400 and content_type.startswith("application/json"):
        assert set(response.json()["error"]) == {"field", "message"}


@schema.parametrize()
@settings(max_examples=6, deadline=None, suppress_health_check=list(HealthCheck))
def test_schemathesis_no_server_errors(case):
    response = case.call(app=_app())
    _check(response)


_SHAPES = st.tuples(st.integers(1, 40), st.integers(1, 40))


@given(
    size=_SHAPES,
    other=_SHAPES,
    same_size=st.booleans(),
    depth_dtype=st.sampled_from([np.uint16, np.uint8]),
    rgb_channels=st.sampled_from([1, 3, 4]),
    n_ids=st.integers(0, 4),
    options=st.fixed_dictionaries(
        {},
        optional={
            "fx": st.floats(-10, 2e6, allow_nan=False),
            "cx": st.floats(allow_nan=True, allow_infinity=True),
            "depth_scale": st.floats(0, 1e7),
            "top_k": st.integers(-2, 40),
            "objects": st.lists(st.lists(st.integers(-1, 6), max_size=3), max_size=3),
            "extra": st.just(1),
        },
    ),
    seed=st.integers(0, 2**16),
)
@settings(max_examples=40, deadline=None, suppress_health_check=list(HealthCheck))
def test_random_frames_and_options_never_500(size, other, same_size, depth_dtype, rgb_channels, n_ids, options, seed):
    rng = np.random.default_rng(seed)
    h, w = size
    dh, dw = size if same_size else other
    rgb = rng.integers(0, 256, (h, w, rgb_channels) if rgb_channels > 1 else (h, w), dtype=np.uint8)
    depth = rng.integers(0, 3000, (dh, dw)).astype(depth_dtype)
    segments = rng.integers(0, n_ids + 1, (dh, dw)).astype(np.uint8)
    files = {"rgb": png(rgb), "depth": png(depth), "segments": png(segments)}
    client = TestClient(_app())
    response = client.post("/v1/perceive", **multipart(files, json.dumps(options)))
    _check(response)
    if response.status_code == 200:
        body = response.json()
        answered = sorted(p["segment_id"] for o in body["objects"] for p in o["parts"])
        present = sorted(int(i) for i in np.unique(segments) if i)
        assert sorted(answered + body["unassigned_segment_ids"]) == present


def test_valid_frame_through_the_fuzz_app():
    response = TestClient(_app()).post("/v1/perceive", **multipart(encode_frame(synthetic_frame())))
    assert response.status_code == 200
