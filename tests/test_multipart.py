"""service.api.requests.parse_multipart: a perceive form read as it streams in, whatever the chunking, with the
form's errors naming the field (the API's 4xx)."""

from __future__ import annotations

import asyncio

import cv2
import httpx
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from service.api.requests import parse_multipart
from service.errors import FieldError
from tests.api_fixtures import client, encode_frame, multipart, synthetic_frame, tiny_model
from tests.conftest import SHARED
from tests.test_imaging import npy

__all__ = ["client", "tiny_model"]  # fixtures

rng = np.random.default_rng(3)
REAL = SHARED / "data" / "real"
BOUNDARY = "b0undary"
#: Bytes a part's data may hold that look like the start of its boundary.
TRICKY = b"\r\n--b0und\r\n-\r\r\n--b0undar\r\n" * 3


def _body(files: dict[str, bytes] | list, data: dict | None = None) -> tuple[str, bytes]:
    """(Content-Type, body) of the form as httpx encodes it (a fixed boundary); ``files`` a dict of field ->
    .npy bytes, or httpx's list of ``(field, (filename, bytes, media type))`` (a field may repeat)."""
    if isinstance(files, dict):
        files = [(k, (f"{k}.npy", v, "application/x-npy")) for k, v in files.items()]
    headers = {"content-type": f"multipart/form-data; boundary={BOUNDARY}"}
    request = httpx.Request("POST", "http://x/", headers=headers, files=files, data=data)
    return request.headers["content-type"], request.read()


async def _chunks(body: bytes, size: int):
    for i in range(0, len(body), size):
        yield body[i : i + size]


def _parse(content_type: str, body: bytes, size: int = 65536, max_parts: int = 8):
    return asyncio.run(parse_multipart(content_type, _chunks(body, size), max_parts))


def _frame() -> dict[str, bytes]:
    return {
        "rgb": npy(rng.integers(0, 256, (48, 64, 3), dtype=np.uint8)),
        "depth": npy(rng.integers(0, 5000, (48, 64), dtype=np.uint16)),
        "segments": npy(rng.integers(0, 4, (48, 64), dtype=np.uint8)),
    }


@pytest.mark.parametrize("size", [1, 7, 37, 4096, 1 << 20])
def test_parts_come_out_byte_for_byte_whatever_the_chunking(size):
    files = _frame()
    files["rgb"] = files["rgb"][: -len(TRICKY)] + TRICKY  # data that looks like the boundary, split anywhere
    content_type, body = _body(files, {"options": '{"top_k": 2}'})
    frame = _parse(content_type, body, size)
    assert (frame.rgb, frame.depth, frame.segments) == (files["rgb"], files["depth"], files["segments"])
    assert type(frame.rgb) is bytes and frame.options.top_k == 2


def test_segments_and_options_are_optional_and_options_may_be_a_file():
    files = _frame()
    frame = _parse(*_body({k: files[k] for k in ("rgb", "depth")}))
    assert frame.segments is None and frame.options.top_k == 3
    content_type, body = _body(files | {"options": b'{"top_k": 1}'})
    assert _parse(content_type, body).options.top_k == 1


@pytest.mark.parametrize(
    ("content_type", "body", "field", "status", "message"),
    [
        ("multipart/form-data", b"--x--\r\n", "content-type", 400, "without a boundary"),
        (f"multipart/form-data; boundary={BOUNDARY}", b"garbage", "body", 400, "not valid multipart"),
        (
            f"multipart/form-data; boundary={BOUNDARY}",
            f"--{BOUNDARY}\r\nContent-Type: text/plain\r\n\r\nx\r\n--{BOUNDARY}--\r\n".encode(),
            "body",
            400,
            "without a Content-Disposition name",
        ),
    ],
)
def test_malformed_forms_are_400(content_type, body, field, status, message):
    with pytest.raises(FieldError, match=message) as info:
        _parse(content_type, body)
    assert (info.value.field, info.value.status) == (field, status)


def test_form_errors_name_the_field():
    files = _frame()
    with pytest.raises(FieldError, match="unknown form field") as info:
        _parse(*_body(files, data={"colour": "1"}))
    assert info.value.field == "colour"
    twice = [(k, (f"{k}.npy", files[k], "application/x-npy")) for k in ("rgb", "depth", "rgb")]
    with pytest.raises(FieldError, match="more than once") as info:
        _parse(*_body(twice))
    assert info.value.field == "rgb"
    with pytest.raises(FieldError, match="file part") as info:
        _parse(*_body({k: files[k] for k in ("depth", "segments")}, data={"rgb": "not a file"}))
    assert info.value.field == "rgb"
    with pytest.raises(FieldError, match="missing") as info:
        _parse(*_body({k: files[k] for k in ("rgb", "segments")}))
    assert info.value.field == "depth"
    with pytest.raises(FieldError, match="more than 2 form parts") as info:
        _parse(*_body(files), max_parts=2)
    assert (info.value.field, info.value.status) == ("body", 400)


def _npy_files(frame: dict[str, np.ndarray]) -> dict:
    return {"files": {k: (f"{k}.npy", npy(v), "application/x-npy") for k, v in frame.items()}}


def test_grey_rgb_and_8_bit_segments_as_npy_answer_as_their_png_twins(client):
    """A grey camera's (H, W) uint8 rgb and uint8 segments: read-only views of the body all through the pipeline."""
    frame = synthetic_frame()
    grey = {"rgb": frame["rgb"][..., 0], "depth": frame["depth"], "segments": frame["segments"].astype(np.uint8)}
    expected = client.post("/v1/perceive", **multipart(encode_frame(grey))).json()
    response = client.post("/v1/perceive", **_npy_files(grey))
    assert response.status_code == 200, response.text
    assert response.json()["objects"] == expected["objects"] and len(expected["objects"][0]["parts"]) == 4


def test_npy_frame_without_a_mask_is_segmented_as_its_png_twin(client):
    """A real 640x480 frame (1.5 MB as .npy) sent without segments: the segmenter works on the read-only views."""
    files = {k: (REAL / f"mosd-learn40.{k}.png").read_bytes() for k in ("rgb", "depth")}
    options = {"data": {"options": (REAL / "mosd-learn40.json").read_text()}}
    expected = client.post("/v1/perceive", files={k: (f"{k}.png", v) for k, v in files.items()}, **options).json()
    arrays = {k: cv2.imdecode(np.frombuffer(v, np.uint8), cv2.IMREAD_UNCHANGED) for k, v in files.items()}
    arrays["rgb"] = arrays["rgb"][..., ::-1]  # .npy colour is RGB
    response = client.post("/v1/perceive", **_npy_files(arrays), **options)
    assert response.status_code == 200, response.text
    assert len(expected["objects"]) >= 2 and response.json()["objects"] == expected["objects"]
    assert response.json()["segmentation"] == expected["segmentation"]


@given(
    cut=st.integers(0, 10_000),
    flips=st.lists(st.tuples(st.integers(0, 10_000), st.integers(0, 255)), max_size=6),
    insert=st.binary(max_size=40),
    size=st.integers(1, 600),
)
@settings(max_examples=150, deadline=None)
def test_damaged_forms_parse_or_name_a_field(cut, flips, insert, size):
    """A valid form truncated, with bytes changed and inserted, read in any chunking: a frame or a FieldError."""
    files = {k: v[:200] for k, v in _frame().items()}
    content_type, body = _body(files, {"options": "{}"})
    data = bytearray(body[: len(body) - cut % len(body)])
    for at, value in flips:
        if data:
            data[at % len(data)] = value
    at = cut % (len(data) + 1)
    data[at:at] = insert
    try:
        frame = _parse(content_type, bytes(data), size)
    except FieldError as exc:
        assert exc.field and 400 <= exc.status < 500
    else:
        assert frame.rgb is not None and frame.depth is not None
