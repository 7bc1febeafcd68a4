"""Property-based fuzzing of the API: schemathesis against the committed OpenAPI document, and hypothesis
frames/options for ``/v1/perceive``. Nothing may answer 5xx; every error has the API's error shape."""

from __future__ import annotations

import base64
import io
import json

import numpy as np
import pytest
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
from tests.test_imaging import npy, npy_with_header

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


def _npy_frame(frame: dict[str, np.ndarray]) -> dict[str, bytes]:
    """The frame as .npy files; colour in RGB order (the fixtures' arrays are OpenCV's BGR)."""
    return {"rgb": npy(frame["rgb"][..., ::-1]), "depth": npy(frame["depth"]), "segments": npy(frame["segments"])}


def _npy_multipart(files: dict[str, bytes], media_type: str = "application/x-npy") -> dict:
    return {"files": {k: (f"{k}.npy", v, media_type) for k, v in files.items()}}


def test_npy_frame_answers_as_its_png_twin_in_multipart_and_json():
    client = TestClient(_app())
    frame = synthetic_frame()
    expected = client.post("/v1/perceive", **multipart(encode_frame(frame))).json()
    files = _npy_frame(frame)
    for media_type in ("application/x-npy", "application/octet-stream"):  # recognised by the magic bytes
        response = client.post("/v1/perceive", **_npy_multipart(files, media_type))
        assert response.status_code == 200, response.text
        assert response.json()["objects"] == expected["objects"]
    body = {k: base64.b64encode(v).decode() for k, v in files.items()}
    response = client.post("/v1/perceive", json=body)
    assert response.status_code == 200, response.text
    assert response.json()["objects"] == expected["objects"]
    mixed = {**encode_frame(frame), "depth": files["depth"]}  # .npy and PNG fields in one request
    assert client.post("/v1/perceive", **multipart(mixed)).json()["objects"] == expected["objects"]


def _pickled() -> bytes:
    buffer = io.BytesIO()
    np.save(buffer, np.array([{"a": 1}], dtype=object), allow_pickle=True)
    return buffer.getvalue()


@pytest.mark.parametrize(
    ("field", "data", "status", "message"),
    [
        ("segments", _pickled(), 422, "got dtype object"),
        ("depth", npy(np.zeros((120, 160), np.float32)), 422, "uint16, got dtype float32"),
        ("rgb", npy(np.zeros((120, 160, 4), np.uint8)), 422, "got (120, 160, 4)"),
        ("depth", npy(np.zeros((120, 160), np.uint16))[:-7], 422, "bytes of .npy array data"),
        (
            "rgb",
            npy_with_header("{'descr': '|u1', 'fortran_order': False, 'shape': (200000, 180000, 3)}", b"\0" * 8),
            413,
            "more than the limit",
        ),
        ("segments", b"\x93NUMPY\x01\x00\xff\xff{", 422, "unreadable .npy header"),
    ],
)
def test_bad_npy_answers_4xx_naming_the_field(field, data, status, message):
    files = {**_npy_frame(synthetic_frame()), field: data}
    for kwargs in (_npy_multipart(files), {"json": {k: base64.b64encode(v).decode() for k, v in files.items()}}):
        response = TestClient(_app()).post("/v1/perceive", **kwargs)
        assert response.status_code == status, response.text
        error = response.json()["error"]
        assert error["field"] == field and message in error["message"]


_NPY_DTYPES = st.sampled_from(["|u1", "<u2", ">u2", "<u4", "<i2", "<f4", "|b1", "|O", "<U3", "|V4"])


@given(
    field=st.sampled_from(["rgb", "depth", "segments"]),
    dtype=_NPY_DTYPES,
    shape=st.lists(st.integers(-1, 40), min_size=0, max_size=4).map(tuple),
    fortran=st.booleans(),
    cut=st.integers(-3, 64),
    header_text=st.none() | st.text(st.characters(max_codepoint=255), max_size=80),
)
@settings(max_examples=60, deadline=None, suppress_health_check=list(HealthCheck))
def test_random_npy_fields_never_500(field, dtype, shape, fortran, cut, header_text):
    """Hand-made .npy headers (any dtype, rank, order, possibly a garbage header) and bodies cut or padded by
    ``cut`` bytes: always a 2xx or a 4xx naming the field."""
    header = f"{{'descr': {dtype!r}, 'fortran_order': {fortran}, 'shape': {shape}}}"
    header = header if header_text is None else header_text
    itemsize = 4 if dtype == "|O" else np.dtype(dtype).itemsize
    size = itemsize * int(np.prod([max(d, 0) for d in shape]))
    body = bytes(max(size - cut, 0)) if cut >= 0 else bytes(size + -cut)
    files = {**_npy_frame(synthetic_frame(40, 40, 2)), field: npy_with_header(header, body)}
    response = TestClient(_app()).post("/v1/perceive", **_npy_multipart(files))
    _check(response)
    if response.status_code >= 400:  # the app's 2 MB body limit answers 413 for the whole body
        error = response.json()["error"]
        if response.status_code == 413:
            assert error["field"] in {field, "body"}
        elif field == "depth" and "differs from depth" in error["message"]:  # a valid depth of another size
            assert error["field"] in {"rgb", "segments"}  # the frame's size check names the other image
        else:
            assert error["field"] == field
