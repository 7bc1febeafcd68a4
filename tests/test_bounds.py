"""Bounded work per request (issue 18): segment limits decided from the histogram before any crop, network
inputs made in chunks, and admission control (a full queue and a passed deadline answer 503 with
``Retry-After``; readiness is answered all along)."""

from __future__ import annotations

import asyncio
import gc
import io
import time
from pathlib import Path

import httpx
import numpy as np
import pytest

from service.admission import Admission
from service.api.app import create_app
from service.api.settings import Settings
from service.errors import FieldError, OverloadedError
from service.model import PartModel
from service.pipeline import Frame, Limits, Perceiver, Prediction
from tests.api_fixtures import encode_frame, multipart, synthetic_frame


def _peak_rss_mb() -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024
    raise AssertionError("no VmHWM")


def _reset_peak_rss() -> None:
    Path("/proc/self/clear_refs").write_text("5")  # Linux: the peak RSS (VmHWM) restarts from the current RSS


def _blocks(h: int, w: int, side: int) -> np.ndarray:
    """Segments: one id per ``side`` x ``side`` block (1, 2, ...)."""
    yy, xx = np.mgrid[0:h, 0:w]
    return ((yy // side) * (w // side) + xx // side + 1).astype(np.uint16)


def _frame(segments: np.ndarray) -> Frame:
    h, w = segments.shape
    rgb = synthetic_frame(h, w)["rgb"]
    grey = rgb[..., 0]
    depth = np.full((h, w), 1500, np.uint16)
    return Frame(grey, depth, segments)


@pytest.fixture(scope="module")
def perceiver(tiny_model_path):
    return Perceiver(PartModel(tiny_model_path, intra_op_threads=1))


def test_many_segments_are_refused_before_any_crop(perceiver):
    frame = _frame(_blocks(480, 640, 4))  # 19,200 segments of 16 pixels: a buggy client's mask
    _reset_peak_rss()
    before = _peak_rss_mb()
    t0 = time.perf_counter()
    with pytest.raises(FieldError) as info:
        perceiver.perceive(frame)
    elapsed = time.perf_counter() - t0
    assert info.value.field == "segments" and info.value.status == 422
    assert "19200 segments" in info.value.message and "256" in info.value.message
    assert elapsed < 1.0
    assert _peak_rss_mb() - before < 50


def test_segments_per_object_are_bounded(perceiver):
    frame = _frame(_blocks(96, 96, 8))  # 144 segments, all one object by default
    with pytest.raises(FieldError, match="object 0 has 144 segments, more than the limit of 64 per object"):
        perceiver.perceive(frame)


def test_the_worst_frame_within_the_limits_stays_small(perceiver):
    segments = _blocks(256, 256, 16)  # 256 segments of 256 px, in four objects of 64
    objects = [list(range(1 + 64 * k, 65 + 64 * k)) for k in range(4)]
    _reset_peak_rss()
    before = _peak_rss_mb()
    response = perceiver.perceive(_frame(segments), objects=objects)
    assert sum(p.status == "classified" for o in response.objects for p in o.parts) == 256
    assert _peak_rss_mb() - before < 100


def test_chunked_inputs_give_the_same_answer(tiny_model_path):
    model = PartModel(tiny_model_path, intra_op_threads=1)
    frame = _frame(_blocks(64, 64, 8))  # 64 segments, one object
    small = Perceiver(model, limits=Limits(chunk_parts=5)).perceive(frame)
    whole = Perceiver(model, limits=Limits(chunk_parts=64)).perceive(frame)
    assert small.objects == whole.objects


def test_parts_of_several_objects_share_chunks(tiny_model_path):
    model = PartModel(tiny_model_path, intra_op_threads=1)
    frame = _frame(_blocks(64, 64, 16))  # 16 segments
    objects = [[1, 2, 3], [4], [5, 6], [7, 8, 9, 10, 11], [12, 13, 14, 15, 16]]
    perceiver = Perceiver(model, limits=Limits(chunk_parts=4))
    prepared = perceiver.preprocess(frame, objects)
    sizes = [len(chunk) for chunk in perceiver.input_chunks(prepared)]
    assert sizes == [4, 4, 4, 4]  # not one call per object (3, 1, 2, 4, 1 + 4)
    whole = Perceiver(model, limits=Limits(chunk_parts=64))
    assert np.array_equal(np.concatenate(list(perceiver.input_chunks(prepared))), whole.inputs(prepared))
    assert perceiver.perceive(frame, objects).objects == whole.perceive(frame, objects).objects


def test_a_chunk_ends_with_an_object_of_enough_parts_and_its_model_call_runs_beside_the_next_crops(tiny_model_path):
    """Objects of 5, 7 and 1 parts make chunks of 5, 7 and 1 rows (each model call beside the next object's crops);
    with a thread beside, perceive runs each of the first two model calls there while it crops the next object,
    and answers as one call of all the parts does."""
    from concurrent.futures import ThreadPoolExecutor

    model = PartModel(tiny_model_path, intra_op_threads=1)
    frame = _frame(_blocks(64, 64, 16))  # 16 segments
    objects = [[1, 2, 3, 4, 5], [6, 7, 8, 9, 10, 11, 12], [13]]
    perceiver = Perceiver(model)
    assert [len(chunk) for chunk in perceiver.input_chunks(perceiver.preprocess(frame, objects))] == [5, 7, 1]
    ran: list[str] = []

    class Beside(ThreadPoolExecutor):
        def submit(self, fn, /, *args, **kwargs):
            ran.append(fn.__name__)
            return super().submit(fn, *args, **kwargs)

    with Beside(1) as beside:
        answer = perceiver.perceive(frame, objects, beside=beside)
    assert ran == ["predict", "predict"]  # the last call has no crops left to run beside it
    whole = Perceiver(model, limits=Limits(chunk_parts=64)).inputs(perceiver.preprocess(frame, objects))
    one_call = model.predict(whole)["full_part"]
    probabilities = [p.probability for o in answer.objects for p in o.parts]
    assert np.allclose(probabilities, one_call.max(axis=1), atol=1e-5)


async def test_the_async_driver_crops_the_next_object_beside_each_model_call(tiny_model_path):
    """perceive_async hands the next chunk's crops to ``offload`` while ``predict`` runs (both in flight at once),
    and answers as perceive does."""
    model = PartModel(tiny_model_path, intra_op_threads=1)
    frame = _frame(_blocks(64, 64, 16))
    objects = [[1, 2, 3, 4, 5], [6, 7, 8, 9, 10, 11, 12], [13]]
    perceiver = Perceiver(model)
    offloaded, in_flight, overlapped = [], set(), []

    async def offload(fn, *args):
        offloaded.append(fn.__name__)
        if fn.__name__ == "_timed_next":
            overlapped.append("predict" in in_flight)
        return fn(*args)

    async def predict(inputs):
        in_flight.add("predict")
        await asyncio.sleep(0)  # let the crops beside it start
        in_flight.discard("predict")
        return Prediction(model.predict(inputs), model_ms=0.0)

    answer = await perceiver.perceive_async(frame, predict, offload, objects=objects)
    assert offloaded.count("_timed_next") == 2 and overlapped == [True, True]
    alone = perceiver.perceive(frame, objects)
    assert [o.model_dump() for o in answer.objects] == [o.model_dump() for o in alone.objects]


async def test_admission_refuses_past_the_queue_and_the_deadline():
    refused = []
    gate = Admission(max_in_flight=1, max_queue=1, timeout_ms=50, on_refuse=refused.append)
    async with gate.admit():
        waiter = asyncio.create_task(_enter(gate))  # waits for the place, then times out
        await asyncio.sleep(0.005)
        with pytest.raises(OverloadedError, match="busy") as info:
            async with gate.admit():
                pass
        assert info.value.status == 503 and info.value.retry_after_s >= 1
        with pytest.raises(OverloadedError, match="waited more than 50 ms"):
            await waiter
    assert refused == ["queue_full", "timeout"]
    await _enter(gate)  # the place is free again
    assert gate.in_flight == 0 and gate.waiting == 0


def test_refused_clients_get_turns_one_service_interval_apart():
    gate = Admission(max_in_flight=2, max_queue=0, timeout_ms=100, max_retry_after_s=3.0)
    gate._completed.extend([10.0 + k / 50 for k in range(50)])  # 50 requests a second just completed
    assert gate.throughput(now=11.0) == pytest.approx(50)
    gate.in_flight = 2  # the two places are taken: the first turn comes after them
    waits = [gate.retry_after_s(now=11.0) for _ in range(5)]
    assert waits[0] == pytest.approx(0.06)
    assert np.diff(waits) == pytest.approx([0.02] * 4)  # each one service interval behind the one before
    assert gate.retry_after_s(now=11.05) == pytest.approx(0.11)  # the turns already given still count
    assert gate.retry_after_s(now=13.0) == pytest.approx(0.06)  # and lapse once past
    assert max(gate.retry_after_s(now=12.0) for _ in range(500)) == pytest.approx(3.0)  # capped
    assert gate.throughput(now=30.0) is None  # completions older than the horizon say nothing
    # No rate yet: turns 1 / max_in_flight apart, after the two in flight.
    assert [gate.retry_after_s(now=100.0) for _ in range(2)] == pytest.approx([1.5, 2.0])


def test_the_wait_goes_out_in_seconds_rounded_up_and_in_milliseconds():
    assert OverloadedError("busy", retry_after_s=0.0614).retry_headers() == {
        "Retry-After": "1",
        "Retry-After-Ms": "61",
    }
    assert OverloadedError("busy", retry_after_s=2.2).retry_headers()["Retry-After"] == "3"


async def _enter(gate: Admission) -> None:
    async with gate.admit():
        pass


@pytest.fixture
def app(tiny_model_path):
    settings = Settings(model=tiny_model_path, max_in_flight=1, max_queue=0, request_timeout_ms=100)
    return create_app(settings, model=PartModel(tiny_model_path, intra_op_threads=1))


async def test_full_service_answers_503_with_retry_after_and_stays_ready(app):
    state = app.state.service
    transport = httpx.ASGITransport(app=app)
    async with httpx.AsyncClient(transport=transport, base_url="http://test") as client:
        files = multipart(encode_frame(synthetic_frame()))
        assert (await client.post("/v1/perceive", **files)).status_code == 200
        async with state.admission.admit():  # the one place is taken: the next request is refused
            t0 = time.perf_counter()
            response = await client.post("/v1/perceive", **files)
            assert time.perf_counter() - t0 < 0.5
            assert response.status_code == 503
            assert int(response.headers["retry-after"]) >= 1 and int(response.headers["retry-after-ms"]) >= 1
            assert response.json()["error"]["field"] is None
            assert "busy" in response.json()["error"]["message"]
            assert (await client.get("/v1/health/ready")).status_code == 200
            assert (await client.get("/v1/health/live")).status_code == 200
        metrics = (await client.get("/metrics")).text
        assert 'part_requests_refused_total{reason="queue_full"} 1.0' in metrics


async def test_a_refused_request_keeps_its_connection_unless_its_body_is_too_long(tiny_model_path):
    settings = Settings(model=tiny_model_path, max_in_flight=1, max_queue=0, max_body_mb=1)
    app = create_app(settings, model=PartModel(tiny_model_path, intra_op_threads=1))
    first, second = (httpx.ASGITransport(app=app, client=("127.0.0.1", port)) for port in (5001, 5002))
    async with app.state.service.admission.admit():  # two connections: neither resends before its turn
        async with httpx.AsyncClient(transport=first, base_url="http://test") as client:
            small = await client.post("/v1/perceive", **multipart(encode_frame(synthetic_frame(64, 64))))
        async with httpx.AsyncClient(transport=second, base_url="http://test") as client:
            large = await client.post("/v1/perceive", content=b"x" * (settings.max_body_bytes + 1))
    assert small.status_code == large.status_code == 503
    assert "connection" not in small.headers  # the body was read and dropped: the connection serves the retry
    assert large.headers["connection"] == "close"  # too long to read: the connection is closed instead


async def test_a_client_that_resends_before_its_turn_is_refused_at_its_turn(app):
    state = app.state.service
    state.admission.max_retry_after_s = 0.3  # every turn within 0.3 s: a short test
    files = multipart(encode_frame(synthetic_frame(64, 64)))
    eager, patient = (httpx.ASGITransport(app=app, client=("127.0.0.1", port)) for port in (6001, 6002))
    gc.collect()
    # The timings below are of the admission, not of a collection of the whole suite's heap: in one full run a
    # first refusal took 0.295 s, where alone it takes milliseconds.
    gc.disable()
    try:
        async with state.admission.admit(), httpx.AsyncClient(transport=eager, base_url="http://test") as client:
            t0 = time.perf_counter()
            first = await client.post("/v1/perceive", **files)
            refused_s = time.perf_counter() - t0
            turn_s = int(first.headers["retry-after-ms"]) / 1000
            t0 = time.perf_counter()
            again = await client.post("/v1/perceive", **files)  # at once, not waiting its Retry-After
            held_s = time.perf_counter() - t0
            async with httpx.AsyncClient(transport=patient, base_url="http://test") as other:
                t0 = time.perf_counter()
                other_first = await other.post("/v1/perceive", **files)
                other_s = time.perf_counter() - t0
    finally:
        gc.enable()
    assert first.status_code == again.status_code == other_first.status_code == 503
    assert 0.1 <= turn_s <= 0.3
    assert refused_s < turn_s / 2 and other_s < turn_s / 2  # a first refusal is answered at once
    assert held_s >= 0.8 * turn_s  # the early resend waited out the turn its first refusal gave
    assert "retry-after" in again.headers and int(again.headers["retry-after-ms"]) >= 1
    async with httpx.AsyncClient(transport=httpx.ASGITransport(app=app), base_url="http://test") as client:
        assert (await client.post("/v1/perceive", **files)).status_code == 200  # a free place: admitted at once
        metrics = (await client.get("/metrics")).text
    assert "part_refusals_held_total 1.0" in metrics
    assert 'part_requests_refused_total{reason="queue_full"} 3.0' in metrics


async def test_with_max_hold_0_an_early_resend_is_refused_at_once(tiny_model_path):
    settings = Settings(model=tiny_model_path, max_in_flight=1, max_queue=0, max_hold_s=0)
    app = create_app(settings, model=PartModel(tiny_model_path, intra_op_threads=1))
    files = multipart(encode_frame(synthetic_frame(64, 64)))
    transport = httpx.ASGITransport(app=app)
    async with app.state.service.admission.admit(), httpx.AsyncClient(transport=transport, base_url="http://test") as c:
        first = await c.post("/v1/perceive", **files)
        t0 = time.perf_counter()
        again = await c.post("/v1/perceive", **files)
        assert time.perf_counter() - t0 < 0.5 < int(first.headers["retry-after-ms"]) / 1000
    assert first.status_code == again.status_code == 503


async def test_a_request_past_its_deadline_answers_503(tiny_model_path):
    settings = Settings(model=tiny_model_path, max_in_flight=1, max_queue=4, request_timeout_ms=50)
    app = create_app(settings, model=PartModel(tiny_model_path, intra_op_threads=1))
    transport = httpx.ASGITransport(app=app)
    async with httpx.AsyncClient(transport=transport, base_url="http://test") as client:
        async with app.state.service.admission.admit():
            response = await client.post("/v1/perceive", **multipart(encode_frame(synthetic_frame())))
        assert response.status_code == 503 and "waited more than 50 ms" in response.json()["error"]["message"]
        assert "retry-after" in response.headers
        metrics = (await client.get("/metrics")).text
        assert 'part_requests_refused_total{reason="timeout"} 1.0' in metrics


def test_a_frame_sent_without_a_mask_keeps_within_the_limits(tiny_model_path):
    yy, xx = np.mgrid[0:480, 0:640]
    depth = (1500 + (800 * yy) // 480).astype(np.uint16)
    depth[(yy % 48 < 32) & (xx % 48 < 32)] -= 200  # 140 blocks in front of a plane: many objects and pieces
    limits = Limits(max_segments=40, max_segments_per_object=8)
    perceiver = Perceiver(PartModel(tiny_model_path, intra_op_threads=1), limits=limits)
    t0 = time.perf_counter()
    answer = perceiver.perceive(Frame(np.full((480, 640), 90, np.uint8), depth, None))  # no 422: its own segments
    assert time.perf_counter() - t0 < 2.0
    assert answer.objects and all(len(o.segment_ids) <= 8 for o in answer.objects)
    assert sum(len(o.segment_ids) for o in answer.objects) <= 40


def test_many_segments_over_http_answer_422_naming_segments(app):
    from fastapi.testclient import TestClient

    frame = synthetic_frame(480, 640)
    frame["segments"] = _blocks(480, 640, 4)
    with TestClient(app) as client:
        t0 = time.perf_counter()
        response = client.post("/v1/perceive", **multipart(encode_frame(frame)))
        assert time.perf_counter() - t0 < 2.0
    assert response.status_code == 422
    assert response.json()["error"]["field"] == "segments"


def _npy(image: np.ndarray) -> bytes:
    buffer = io.BytesIO()
    np.save(buffer, image, allow_pickle=False)
    return buffer.getvalue()


@pytest.mark.parametrize("masked", [True, False])
@pytest.mark.parametrize("encoding, h, w", [("png", 4, 1_000_000), ("npy", 3, 1_398_101)])
def test_a_long_thin_image_within_the_pixel_limit_answers_413_naming_it(app, masked, encoding, h, w):
    """4 x 1,000,000 pixels is within the 4,194,304-pixel limit, but an object across it would have a square crop
    window of 1.2 M x 1.2 M pixels: the longer side is bounded too, before anything is decoded or cropped."""
    from fastapi.testclient import TestClient

    frame = {  # a grey camera's images and 8-bit segments: the .npy body within the 20 MB limit
        "rgb": np.full((h, w), 120, np.uint8),
        "depth": np.full((h, w), 1500, np.uint16),
        "segments": np.ones((h, w), np.uint8),
    }
    if not masked:
        del frame["segments"]
    if encoding == "png":
        request = multipart(encode_frame(frame))
    else:
        request = {"files": {k: (f"{k}.npy", _npy(v), "application/x-npy") for k, v in frame.items()}}
    with TestClient(app) as client:
        response = client.post("/v1/perceive", **request)
    assert response.status_code == 413, response.text
    error = response.json()["error"]
    assert error["field"] == "rgb" and "2896" in error["message"]


def test_the_longest_side_limit_follows_max_pixels():
    from service.imaging import ImageTooLargeError, decode_depth, max_side

    assert max_side(2048 * 2048) == 2896 and max_side(640 * 480) == 783
    wide = np.zeros((1, 2897), np.uint16)
    with pytest.raises(ImageTooLargeError, match="2896"):
        decode_depth(encode_frame({"d": wide})["d"], 2048 * 2048)
    assert decode_depth(encode_frame({"d": wide[:, :2896]})["d"], 2048 * 2048).shape == (1, 2896)
