"""service.api.batching.MicroBatcher: waiting for company only while requests are announced."""

import asyncio
import time

import numpy as np
from fastapi.testclient import TestClient

from service.api.app import create_app
from service.api.batching import MicroBatcher
from service.api.settings import Settings
from tests.api_fixtures import encode_frame, multipart, synthetic_frame, tiny_model

__all__ = ["tiny_model"]  # fixture


def _predict(calls: list[int]):
    def predict(inputs: np.ndarray) -> dict[str, np.ndarray]:
        calls.append(len(inputs))
        return {"out": inputs.reshape(len(inputs), -1)[:, :1] * 2}

    return predict


async def test_lone_request_does_not_wait_for_the_delay():
    calls: list[int] = []
    batcher = MicroBatcher(_predict(calls), max_batch=64, max_delay_ms=2000)
    t0 = time.perf_counter()
    result = await batcher.submit(np.ones((3, 1, 2, 2), np.float32))
    assert time.perf_counter() - t0 < 1.0
    assert calls == [3] and result.outputs["out"].shape == (3, 1) and np.all(result.outputs["out"] == 2)
    batcher.close()


async def test_announced_request_joins_the_waiting_batch():
    calls: list[int] = []
    batcher = MicroBatcher(_predict(calls), max_batch=64, max_delay_ms=2000)

    async def late() -> None:
        with batcher.announce():
            await asyncio.sleep(0.2)  # "decoding and preprocessing"
        await batcher.submit(np.full((2, 1, 2, 2), 5, np.float32))

    task = asyncio.create_task(late())
    await asyncio.sleep(0)  # the late request announces itself first
    first = await batcher.submit(np.ones((3, 1, 2, 2), np.float32))
    await task
    assert calls == [5], "the first request should have waited for the announced one"
    assert first.batch_rows == 5 and np.all(first.outputs["out"] == 2)
    batcher.close()


async def test_a_request_does_not_wait_for_its_own_announcement():
    calls: list[int] = []
    batcher = MicroBatcher(_predict(calls), max_batch=64, max_delay_ms=2000)
    t0 = time.perf_counter()
    with batcher.announce() as announcement:
        announcement.withdraw()  # as the perceive handler does when it submits its parts
        announcement.withdraw()  # a second time: nothing
        await batcher.submit(np.ones((3, 1, 2, 2), np.float32))
    assert time.perf_counter() - t0 < 1.0 and calls == [3]
    with batcher.announce():  # the mark ended once, not twice: a later announced request is waited for again
        assert batcher._announced == 1
    batcher.close()


def test_a_lone_perceive_request_does_not_queue_for_the_batch_delay(tiny_model):
    with TestClient(create_app(Settings(max_delay_ms=1000), model=tiny_model)) as client:
        for _ in range(3):
            response = client.post("/v1/perceive", **multipart(encode_frame(synthetic_frame())))
            assert response.status_code == 200 and response.json()["timings_ms"]["queue"] < 500
