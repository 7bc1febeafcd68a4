"""Bad requests to the v1 API: a 4xx JSON error naming the field, never a 500; the worker keeps serving."""

from __future__ import annotations

import base64
import json

import numpy as np
import pytest
from fastapi.testclient import TestClient

from service.api.app import create_app
from service.api.settings import Settings
from tests.api_fixtures import client, encode_frame, multipart, png, synthetic_frame, tiny_model

__all__ = ["client", "tiny_model"]  # fixtures
FRAME = synthetic_frame(h=60, w=80, parts=2)
FILES = encode_frame(FRAME)


def _error(response, status: int, field: str | None, contains: str = "") -> None:
    assert response.status_code == status, response.text
    error = response.json()["error"]
    assert error["field"] == field, error
    assert contains.lower() in error["message"].lower(), error


@pytest.mark.parametrize("missing", ["rgb", "depth"])
def test_missing_image_field(client, missing):
    files = {k: v for k, v in FILES.items() if k != missing}
    _error(client.post("/v1/perceive", **multipart(files)), 422, missing, "missing")


@pytest.mark.parametrize(
    ("field", "data", "contains"),
    [
        ("rgb", b"\x89PNG\r\n\x1a\n garbage", "PNG"),
        ("rgb", png(np.zeros((60, 80), np.uint16)), "8-bit"),
        ("rgb", png(np.zeros((60, 80, 4), np.uint8)), "channels"),
        ("depth", png(FRAME["depth"].astype(np.uint8)), "16-bit"),
        ("depth", png(np.dstack([FRAME["depth"]] * 3)), "1 channel"),
        ("depth", b"hello", "not a PNG"),
        ("segments", png(np.dstack([FRAME["segments"].astype(np.uint8)] * 3)), "1 channel"),
        ("segments", b"", "empty"),
    ],
)
def test_bad_images(client, field, data, contains):
    _error(client.post("/v1/perceive", **multipart(FILES | {field: data})), 422, field, contains)


def test_sizes_that_differ(client):
    _error(
        client.post("/v1/perceive", **multipart(FILES | {"rgb": png(FRAME["rgb"][:50])})),
        422,
        "rgb",
        "differs",
    )
    smaller = png(FRAME["segments"][:, :70])
    _error(client.post("/v1/perceive", **multipart(FILES | {"segments": smaller})), 422, "segments", "differs")


def test_empty_mask(client):
    empty = png(np.zeros_like(FRAME["segments"]))
    _error(client.post("/v1/perceive", **multipart(FILES | {"segments": empty})), 422, "segments", "no segments")


@pytest.mark.parametrize(
    ("options", "field", "contains"),
    [
        ({"objects": [[1, 7]]}, "options.objects", "absent"),
        ({"objects": [[1], [1, 2]]}, "options.objects", "repeats"),
        ({"objects": [[]]}, "options.objects.0", "at least 1"),
        ({"fx": 0.5}, "options.fx", "greater than or equal to 1"),
        ({"fy": -3}, "options.fy", "greater than or equal to 1"),
        ({"depth_scale": 0}, "options.depth_scale", "greater than or equal to 0.001"),
        ({"top_k": 0}, "options.top_k", "greater than or equal to 1"),
        ({"top_k": 29}, "options.top_k", "less than or equal to 28"),
        ({"unknown_below": 1.5}, "options.unknown_below", "less than or equal to 1"),
        ({"unknown_below": -0.1}, "options.unknown_below", "greater than or equal to 0"),
        ({"colour": True}, "options.colour", "extra"),
        ({"cx": "left"}, "options.cx", "number"),
        ("{not json", "options", "json"),
        ("[1, 2]", "options", "object"),
    ],
)
def test_bad_options(client, options, field, contains):
    _error(client.post("/v1/perceive", **multipart(FILES, options)), 422, field, contains)


def test_physically_meaningless_depth_scale_is_refused_before_any_arithmetic(client):
    _error(
        client.post("/v1/perceive", **multipart(FILES, {"depth_scale": 1e-300})), 422, "options.depth_scale", "0.001"
    )


def test_image_sent_as_text_field_and_unknown_field(client):
    files = {k: v for k, v in FILES.items() if k != "rgb"}
    response = client.post("/v1/perceive", **multipart(files), data={"rgb": "not a file"})
    _error(response, 422, "rgb", "file part")
    response = client.post("/v1/perceive", **multipart(FILES), data={"colour": "1"})
    _error(response, 422, "colour", "unknown")


def test_json_body_errors(client):
    good = {k: base64.b64encode(v).decode() for k, v in FILES.items()}
    _error(
        client.post("/v1/perceive", content=b"{oops", headers={"content-type": "application/json"}),
        400,
        "body",
    )
    _error(client.post("/v1/perceive", json={"rgb": good["rgb"]}), 422, "depth", "required")
    _error(client.post("/v1/perceive", json=good | {"depth": "%%%not-base64"}), 422, "depth", "base64")
    _error(client.post("/v1/perceive", json=good | {"extra": 1}), 422, "extra", "extra")
    _error(client.post("/v1/perceive", json=good | {"options": {"top_k": 99}}), 422, "options.top_k")
    _error(client.post("/v1/perceive", json=good | {"options": {"fx": "NaN"}}), 422, "options.fx", "finite")


@pytest.mark.parametrize("content_type", ["text/plain", "application/x-www-form-urlencoded", None])
def test_unsupported_media_type(client, content_type):
    headers = {"content-type": content_type} if content_type else {}
    _error(client.post("/v1/perceive", content=b"rgb=1", headers=headers), 415, "content-type", "multipart")


def test_body_limit_by_content_length_and_by_stream(tiny_model):
    with TestClient(create_app(Settings(max_body_mb=0.05), model=tiny_model)) as small:
        big = png(np.random.default_rng(0).integers(0, 255, (300, 300, 3), dtype=np.uint8))  # ~270 kB
        _error(small.post("/v1/perceive", **multipart(FILES | {"rgb": big})), 413, "body", "limit")

        def chunks():  # no Content-Length: the streamed size counts
            for _ in range(10):
                yield b"x" * 10_000

        response = small.post("/v1/perceive", content=chunks(), headers={"content-type": "application/json"})
        _error(response, 413, "body", "limit")
        assert small.post("/v1/perceive", **multipart(FILES)).status_code == 200


def test_pixel_limit(tiny_model):
    with TestClient(create_app(Settings(max_pixels=60 * 80 - 1), model=tiny_model)) as limited:
        _error(limited.post("/v1/perceive", **multipart(FILES)), 413, "rgb", "more than the limit")


def test_unknown_route_and_method_use_the_error_shape(client):
    _error(client.get("/v1/nothing"), 404, None, "not found")
    _error(client.get("/v1/perceive"), 405, None, "method not allowed")


def test_a_genuine_bug_is_a_500_and_the_worker_keeps_serving(tiny_model):
    app = create_app(Settings(), model=tiny_model)
    with TestClient(app) as client:
        state = app.state.service
        original = state.perceiver.postprocess

        def broken(*args, **kwargs):
            raise RuntimeError("a bug")

        state.perceiver.postprocess = broken
        response = client.post("/v1/perceive", **multipart(FILES), headers={"X-Request-ID": "r-1"})
        _error(response, 500, None, "internal")
        assert response.headers["x-request-id"] == "r-1"
        state.perceiver.postprocess = original
        assert client.post("/v1/perceive", **multipart(FILES)).status_code == 200
        assert 'status="500"} 1.0' in client.get("/metrics").text


def test_errors_do_not_leak_into_the_next_request(client):
    ok = client.post("/v1/perceive", **multipart(FILES)).json()
    client.post("/v1/perceive", **multipart(FILES | {"depth": b"junk"}))
    client.post("/v1/perceive", **multipart(FILES, {"objects": [[5]]}))
    again = client.post("/v1/perceive", **multipart(FILES)).json()
    assert again["objects"] == ok["objects"]
    assert json.dumps(again).count('segment_id"') == 2


def test_unknown_below_with_a_model_of_the_8_classes_is_refused_naming_the_option(client):
    # the client serves the tiny model of the 8 classes: it has no `unknown` to answer
    _error(client.post("/v1/perceive", **multipart(FILES, {"unknown_below": 0.5})), 422, "options.unknown_below", "8")
