"""The typed clients against fake servers (httpx.MockTransport, a socket that never answers, a closed port) and
against the real service app (in-process and as a ``part-serve`` process)."""

from __future__ import annotations

import json
import socket
import time

import cv2
import httpx
import numpy as np
import pytest

from service.api.local_server import free_port
from service.client import (
    AsyncPerceptionClient,
    PerceptionClient,
    PerceptionError,
    ServiceUnavailable,
    encode_image,
)
from service.results import PerceptionResponse
from tests.conftest import SAMPLE_FRAMES

URL = "http://perception.test"

ANSWER = {
    "model": {"name": "fake", "version": "1"},
    "objects": [
        {
            "segment_ids": [1],
            "bbox": [0, 0, 10, 10],
            "centroid_m": [0.0, 0.0, 1.5],
            "object_class": {"label": "chair", "probability": 0.9, "votes": {"chair": 0.9, "lamp": 0.1}},
            "rotation": None,
            "parts": [
                {
                    "segment_id": 1,
                    "pixels": 100,
                    "status": "classified",
                    "label": "chair.leg",
                    "probability": 0.8,
                    "reduced_label": "leg",
                    "reduced_probability": 0.9,
                    "top_k": [{"label": "chair.leg", "probability": 0.8}],
                    "weight": 8.0,
                }
            ],
        }
    ],
    "timings_ms": {"model": 1.0},
}


def _images() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 256, (12, 16, 3), dtype=np.uint8)
    depth = rng.integers(0, 5000, (12, 16), dtype=np.uint16)
    segments = np.zeros((12, 16), np.uint16)
    segments[2:8, 3:9] = 1
    return rgb, depth, segments


def parse_multipart(request: httpx.Request) -> tuple[dict[str, bytes], dict]:
    """The files and the options of a multipart request, parsed with the standard library."""
    from email.parser import BytesParser
    from email.policy import HTTP

    head = f"Content-Type: {request.headers['content-type']}\r\n\r\n".encode()
    message = BytesParser(policy=HTTP).parsebytes(head + request.content)
    parts = {p.get_param("name", header="content-disposition"): p.get_payload(decode=True) for p in message.walk()}
    parts.pop(None, None)
    return {k: v for k, v in parts.items() if k != "options"}, json.loads(parts["options"])


class Recorder:
    """A MockTransport handler answering from a list of (status, body, headers), recording the requests."""

    def __init__(self, *answers: tuple[int, object, dict] | Exception):
        self.answers = list(answers)
        self.requests: list[httpx.Request] = []

    def __call__(self, request: httpx.Request) -> httpx.Response:
        self.requests.append(request)
        answer = self.answers.pop(0) if len(self.answers) > 1 else self.answers[0]
        if isinstance(answer, Exception):
            raise answer
        status, body, headers = answer
        return httpx.Response(status, json=body, headers=headers)


def _client(recorder: Recorder, retries: int = 3, backoff: float = 0.0) -> PerceptionClient:
    return PerceptionClient(URL, retries=retries, backoff=backoff, transport=httpx.MockTransport(recorder))


def test_perceive_sends_the_images_and_options_and_parses_the_answer():
    recorder = Recorder((200, ANSWER, {}))
    rgb, depth, segments = _images()
    with _client(recorder) as client:
        response = client.perceive(rgb, depth, segments, fx=500.0, depth_scale=5000, objects=[[1]], top_k=2)
    assert isinstance(response, PerceptionResponse)
    assert response.objects[0].parts[0].label == "chair.leg"
    (request,) = recorder.requests
    assert request.method == "POST" and request.url.path == "/v1/perceive"
    files, options = parse_multipart(request)
    assert options == {"fx": 500.0, "depth_scale": 5000, "objects": [[1]], "top_k": 2}
    for name, sent in zip(("rgb", "depth", "segments"), (rgb, depth, segments), strict=True):
        assert files[name].startswith(b"\x89PNG")
        decoded = cv2.imdecode(np.frombuffer(files[name], np.uint8), cv2.IMREAD_UNCHANGED)
        np.testing.assert_array_equal(decoded, sent)  # lossless, dtype kept


def test_images_as_paths_and_bytes_are_sent_unchanged():
    recorder = Recorder((200, ANSWER, {}))
    paths = [SAMPLE_FRAMES / f"coseg001.{k}.png" for k in ("rgb", "depth", "segments")]
    with _client(recorder) as client:
        client.perceive(paths[0], str(paths[1]), paths[2].read_bytes())
    files, options = parse_multipart(recorder.requests[0])
    assert options == {}
    assert [files[k] for k in ("rgb", "depth", "segments")] == [p.read_bytes() for p in paths]


def test_bad_image_arguments_are_refused_before_sending(tmp_path):
    with pytest.raises(ValueError, match="depth: arrays must be uint8 or uint16"):
        encode_image(np.zeros((4, 4), np.float32), "depth")
    with pytest.raises(FileNotFoundError, match="rgb: no such image file"):
        encode_image(tmp_path / "missing.png", "rgb")
    with pytest.raises(TypeError, match="segments: expected bytes"):
        encode_image([1, 2], "segments")


def test_503_is_retried_with_backoff_then_succeeds():
    recorder = Recorder((503, {"error": {"field": None, "message": "loading"}}, {}), (503, {}, {}), (200, ANSWER, {}))
    t0 = time.perf_counter()
    with _client(recorder, retries=3, backoff=0.05) as client:
        response = client.perceive(*_images())
    assert response.model.name == "fake"
    assert len(recorder.requests) == 3
    assert time.perf_counter() - t0 >= 0.05 + 0.1  # waited backoff * 2**0 then backoff * 2**1


def test_retry_after_header_sets_the_wait():
    recorder = Recorder((503, {}, {"Retry-After": "0.3"}), (200, ANSWER, {}))
    t0 = time.perf_counter()
    with _client(recorder, backoff=0.0) as client:
        client.perceive(*_images())
    assert time.perf_counter() - t0 >= 0.3


def test_retry_after_ms_wins_over_the_whole_seconds():
    recorder = Recorder((503, {}, {"Retry-After": "5", "Retry-After-Ms": "200"}), (200, ANSWER, {}))
    t0 = time.perf_counter()
    with _client(recorder, backoff=0.0) as client:
        client.perceive(*_images())
    assert 0.2 <= time.perf_counter() - t0 < 2.0


def test_persistent_503_raises_service_unavailable_with_the_server_message():
    recorder = Recorder((503, {"error": {"field": None, "message": "model not loaded"}}, {}))
    with _client(recorder, retries=2) as client, pytest.raises(ServiceUnavailable) as info:
        client.perceive(*_images())
    assert len(recorder.requests) == 3
    assert (info.value.status, info.value.field, info.value.message) == (503, None, "model not loaded")


@pytest.mark.parametrize("status", [400, 413, 422, 500])
def test_client_errors_and_server_bugs_are_not_retried(status):
    recorder = Recorder((status, {"error": {"field": "options.fx", "message": "must be positive"}}, {}))
    with _client(recorder) as client, pytest.raises(PerceptionError) as info:
        client.perceive(*_images(), fx=1.0)
    assert len(recorder.requests) == 1
    assert not isinstance(info.value, ServiceUnavailable)
    assert info.value.to_dict() == {"status": status, "field": "options.fx", "message": "must be positive"}
    assert "options.fx" in str(info.value)


def test_error_without_the_service_error_shape_keeps_the_text():
    def handler(request: httpx.Request) -> httpx.Response:
        return httpx.Response(404, text="no such route")

    client = PerceptionClient(URL, transport=httpx.MockTransport(handler))
    with client, pytest.raises(PerceptionError) as info:
        client.model_info()
    assert (info.value.status, info.value.field, info.value.message) == (404, None, "no such route")


def test_an_answer_that_is_not_a_perception_response_is_an_error():
    client = _client(Recorder((200, {"objects": "nope"}, {})))
    with client, pytest.raises(PerceptionError, match="unexpected"):
        client.perceive(*_images())


def test_connection_errors_are_retried_then_raise_service_unavailable():
    recorder = Recorder(httpx.ConnectError("refused"), httpx.ConnectError("refused"), (200, ANSWER, {}))
    with _client(recorder) as client:
        assert client.perceive(*_images()).model.name == "fake"
    assert len(recorder.requests) == 3
    recorder = Recorder(httpx.ReadTimeout("slow"))
    with _client(recorder, retries=1) as client, pytest.raises(ServiceUnavailable, match="timed out") as info:
        client.perceive(*_images())
    assert len(recorder.requests) == 2 and info.value.status is None


def test_a_server_that_is_down():
    url = f"http://127.0.0.1:{free_port()}"  # nothing listens there
    with PerceptionClient(url, timeout=2, retries=1, backoff=0.01) as client:
        assert client.ready() is False
        with pytest.raises(ServiceUnavailable, match="cannot reach") as info:
            client.perceive(*_images())
        with pytest.raises(ServiceUnavailable, match="not ready after"):
            client.wait_until_ready(timeout_s=0.2)
    assert info.value.status is None


def test_a_server_that_never_answers_times_out():
    with socket.socket() as server:  # accepts connections (backlog) but never reads or answers
        server.bind(("127.0.0.1", 0))
        server.listen(8)
        url = f"http://127.0.0.1:{server.getsockname()[1]}"
        t0 = time.perf_counter()
        with PerceptionClient(url, timeout=0.2, retries=1, backoff=0.0) as client, pytest.raises(ServiceUnavailable):
            client.perceive(*_images())
        elapsed = time.perf_counter() - t0
    assert 0.4 <= elapsed < 3  # two attempts of one 0.2 s timeout each


def test_ready_reports_the_readiness_endpoint():
    for status, expected in ((200, True), (503, False)):
        recorder = Recorder((status, {}, {}))
        with _client(recorder) as client:
            assert client.ready() is expected
        assert recorder.requests[0].url.path == "/v1/health/ready"


async def test_async_client_retries_503_and_does_not_retry_4xx():
    recorder = Recorder((503, {}, {}), (200, ANSWER, {}))
    async with AsyncPerceptionClient(URL, backoff=0.0, transport=httpx.MockTransport(recorder)) as client:
        response = await client.perceive(*_images(), top_k=1)
        assert response.objects[0].object_class.label == "chair"
        assert await client.ready() is True
    assert len(recorder.requests) == 3
    assert parse_multipart(recorder.requests[0])[1] == {"top_k": 1}

    recorder = Recorder((422, {"error": {"field": "segments", "message": "must be 8- or 16-bit"}}, {}))
    async with AsyncPerceptionClient(URL, backoff=0.0, transport=httpx.MockTransport(recorder)) as client:
        with pytest.raises(PerceptionError) as info:
            await client.perceive(*_images())
    assert len(recorder.requests) == 1 and info.value.field == "segments"


async def test_async_client_against_a_down_server():
    async with AsyncPerceptionClient(f"http://127.0.0.1:{free_port()}", retries=2, backoff=0.0) as client:
        assert await client.ready() is False
        with pytest.raises(ServiceUnavailable):
            await client.perceive(*_images())


# --- the real service app, in-process ---------------------------------------------------------------------------


@pytest.fixture(scope="module")
def service_app(tiny_model_path):
    from service.api.app import create_app
    from service.api.settings import Settings
    from service.model import PartModel

    return create_app(Settings(model=tiny_model_path), model=PartModel(tiny_model_path))


async def test_async_client_against_the_app_gives_the_pipeline_answer(service_app, tiny_model_path):
    from service.model import PartModel
    from service.pipeline import Perceiver
    from tests.conftest import load_sample_frame

    name = "coseg004"
    frame, _ = load_sample_frame(name)
    expected = Perceiver(PartModel(tiny_model_path)).perceive(frame, top_k=2)
    paths = [SAMPLE_FRAMES / f"{name}.{k}.png" for k in ("rgb", "depth", "segments")]
    options = json.loads((SAMPLE_FRAMES / f"{name}.json").read_text())
    async with AsyncPerceptionClient("http://app", transport=httpx.ASGITransport(service_app)) as client:
        assert await client.ready() is True
        assert (await client.model_info())["name"] == "tiny-fixture"
        response = await client.perceive(*paths, top_k=2, **options)
    assert response.model.name == "tiny-fixture"
    got, want = response.objects[0], expected.objects[0]
    assert [(p.segment_id, p.label, len(p.top_k)) for p in got.parts] == [
        (p.segment_id, p.label, len(p.top_k)) for p in want.parts
    ]
    assert got.object_class.label == want.object_class.label
    assert got.object_class.probability == pytest.approx(want.object_class.probability, rel=1e-5)
    assert got.rotation.degrees == pytest.approx(want.rotation.degrees, abs=1e-3)


async def test_app_errors_carry_the_field_and_message(service_app):
    rgb, depth, segments = _images()
    async with AsyncPerceptionClient("http://app", transport=httpx.ASGITransport(service_app)) as client:
        with pytest.raises(PerceptionError) as info:
            await client.perceive(rgb, depth.astype(np.uint8), segments)
        assert (info.value.status, info.value.field) == (422, "depth") and "16-bit" in info.value.message
        with pytest.raises(PerceptionError) as info:
            await client.perceive(rgb, depth, segments, fx=-1.0)
        assert (info.value.status, info.value.field) == (422, "options.fx")
        with pytest.raises(PerceptionError) as info:
            await client.perceive(rgb, depth, segments, objects=[[7]])
        assert info.value.field == "options.objects" and "absent" in info.value.message


async def test_a_loading_app_answers_503_which_the_client_retries(tiny_model_path):
    import threading

    from service.api.app import create_app
    from service.api.settings import Settings
    from service.model import PartModel

    loaded = threading.Event()

    def slow_loader(settings: Settings) -> PartModel:
        loaded.wait(10)
        return PartModel(settings.model)

    app = create_app(Settings(model=tiny_model_path), loader=slow_loader)
    client = AsyncPerceptionClient("http://app", retries=2, backoff=0.01, transport=httpx.ASGITransport(app))
    async with app.router.lifespan_context(app), client:
        assert await client.ready() is False
        with pytest.raises(ServiceUnavailable) as info:
            await client.perceive(*_images())
        assert info.value.status == 503 and "loading" in info.value.message
        loaded.set()
        await client.wait_until_ready(timeout_s=10)
        response = await client.perceive(*_images())
    assert response.objects[0].segment_ids == [1]
