"""Perceive processes (``Settings.perceive_processes``): the same answers and errors as in-process, readiness,
and a service that survives a perceive process dying."""

from __future__ import annotations

import os
import pickle
import shutil
import signal
import threading
from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient

from service.api.app import create_app
from service.api.settings import Settings
from service.errors import FieldError, OverloadedError, TooLargeError
from service.model import PartModel
from tests.api_fixtures import encode_frame, multipart, sample_files, synthetic_frame, tiny_model
from tests.conftest import SAMPLE_NAMES

__all__ = ["tiny_model"]  # fixtures


def _without_timings(answer: dict) -> dict:
    return {k: v for k, v in answer.items() if k != "timings_ms"}


@pytest.fixture(scope="module")
def two_apps(tiny_model_path):
    """(in-process client, client whose frames go to one perceive process), both serving the tiny model."""
    settings = Settings(model=tiny_model_path)
    with (
        TestClient(create_app(settings)) as in_process,
        TestClient(create_app(settings.model_copy(update={"perceive_processes": 1}))) as pooled,
    ):
        for client in (in_process, pooled):
            _wait_until_ready(client)
        yield in_process, pooled


def _wait_until_ready(client: TestClient) -> None:
    for _ in range(600):
        if client.get("/v1/health/ready").status_code == 200:
            return
        threading.Event().wait(0.05)


def test_field_errors_keep_their_field_status_and_retry_across_pickling():
    for error in (
        FieldError("depth", "is not a PNG file"),
        TooLargeError("rgb", "too big"),
        FieldError(None, "x", 400),
    ):
        again = pickle.loads(pickle.dumps(error))
        assert type(again) is type(error) and str(again) == str(error)
        assert (again.field, again.message, again.status) == (error.field, error.message, error.status)
    busy = pickle.loads(pickle.dumps(OverloadedError("busy", retry_after_s=2.5)))
    assert busy.status == 503 and busy.retry_after_s == 2.5 and busy.retry_headers()["Retry-After-Ms"] == "2500"


def test_a_perceive_process_answers_as_the_worker_does(two_apps):
    in_process, pooled = two_apps
    assert pooled.app.state.service.pool.pids and os.getpid() not in pooled.app.state.service.pool.pids
    requests = [multipart(*sample_files(name)) for name in SAMPLE_NAMES[:2]]
    files, options = sample_files(SAMPLE_NAMES[2])
    del files["segments"]
    requests.append(multipart(files, options))  # the service segments it
    classifying = 0  # frames with a part to classify: a model call each
    for request in requests:
        here, there = in_process.post("/v1/perceive", **request), pooled.post("/v1/perceive", **request)
        assert here.status_code == there.status_code == 200, there.text
        assert _without_timings(there.json()) == _without_timings(here.json())
        assert {"receive", "decode", "preprocess", "model", "postprocess", "total"} <= set(there.json()["timings_ms"])
        classifying += any(p["status"] == "classified" for o in there.json()["objects"] for p in o["parts"])
    assert classifying == 3
    metrics = pooled.get("/metrics").text
    assert 'part_stage_duration_seconds_count{stage="model"} 3.0' in metrics
    assert f"part_model_duration_seconds_count {classifying}.0" in metrics  # each frame its own batch


def _shared_blocks() -> set[str]:
    """Names of the POSIX shared-memory blocks now on this machine (``multiprocessing.shared_memory``'s ``psm_``)."""
    return {p.name for p in Path("/dev/shm").glob("psm_*")}


def test_bad_input_in_a_perceive_process_names_its_field(two_apps):
    _, pooled = two_apps
    frame = encode_frame(synthetic_frame())
    frame["depth"] = b"\x89PNG\r\n\x1a\n not a png"
    bad = pooled.post("/v1/perceive", **multipart(frame))
    assert bad.status_code == 422 and bad.json()["error"]["field"] == "depth"
    small = synthetic_frame()
    small["segments"] = small["segments"][:60]
    wrong = pooled.post("/v1/perceive", **multipart(encode_frame(small)))
    assert wrong.status_code == 422 and wrong.json()["error"]["field"] == "segments"


def _shared_blocks() -> set[str]:
    """Names of the POSIX shared-memory blocks now on this machine (``multiprocessing.shared_memory``'s ``psm_``)."""
    return {p.name for p in Path("/dev/shm").glob("psm_*")}


def test_frames_reach_the_processes_in_one_reused_block_gone_at_shutdown(tiny_model_path, monkeypatch):
    """One request after another, answered or refused, reuse one shared-memory block; a frame over the kept size
    gets its own, unlinked once answered; the service's shutdown unlinks the kept one."""
    before = _shared_blocks()
    good = multipart(encode_frame(synthetic_frame()))
    bad = encode_frame(synthetic_frame())
    bad["depth"] = b"\x89PNG\r\n\x1a\n not a png"
    with TestClient(create_app(Settings(model=tiny_model_path, perceive_processes=1))) as client:
        _wait_until_ready(client)
        for request in (good, multipart(bad), good):
            assert client.post("/v1/perceive", **request).status_code in (200, 422)
        assert len(_shared_blocks() - before) == 1
        monkeypatch.setattr(client.app.state.service.pool._blocks, "largest_kept", 1 << 20)  # the kept block's size
        large = encode_frame(synthetic_frame())
        large["rgb"] = np.random.default_rng(0).integers(0, 256, (1024, 1024), np.uint8).tobytes()  # not an image
        refused = client.post("/v1/perceive", **multipart(large))
        assert refused.status_code == 422 and refused.json()["error"]["field"] == "rgb"
        assert len(_shared_blocks() - before) == 1
    assert _shared_blocks() <= before


def test_without_shared_memory_frames_go_through_the_pipe(tiny_model_path, monkeypatch):
    """A machine whose /dev/shm has no room for a block still gets its answers (the pool's pipe carries them)."""
    from service.api.processes import SharedBlocks

    def no_room(self, size):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(SharedBlocks, "take", no_room)
    frame = multipart(encode_frame(synthetic_frame()))
    with TestClient(create_app(Settings(model=tiny_model_path, perceive_processes=1))) as client:
        _wait_until_ready(client)
        assert client.post("/v1/perceive", **frame).status_code == 200
        bad = encode_frame(synthetic_frame())
        bad["depth"] = b"\x89PNG\r\n\x1a\n not a png"
        refused = client.post("/v1/perceive", **multipart(bad))
        assert refused.status_code == 422 and refused.json()["error"]["field"] == "depth"


def test_an_app_given_its_model_starts_the_processes_with_the_first_request(tiny_model):
    with TestClient(create_app(Settings(perceive_processes=1), model=tiny_model)) as client:
        pool = client.app.state.service.pool
        assert pool is not None and not pool.pids  # nothing started yet
        answer = client.post("/v1/perceive", **multipart(encode_frame(synthetic_frame())))
        assert answer.status_code == 200, answer.text
        assert len(pool.pids) == 1 and os.getpid() not in pool.pids


def test_a_dead_perceive_process_costs_one_503_then_a_fresh_one_serves(tmp_path, tiny_model_path):
    model = tmp_path / "model.onnx"
    shutil.copy(tiny_model_path, model)
    settings = Settings(model=model, perceive_processes=1)
    request = multipart(encode_frame(synthetic_frame()))
    with TestClient(create_app(settings)) as client:
        for _ in range(600):
            if client.get("/v1/health/ready").status_code == 200:
                break
            threading.Event().wait(0.05)
        pool = client.app.state.service.pool
        assert client.post("/v1/perceive", **request).status_code == 200
        (pid,) = pool.pids
        os.kill(pid, signal.SIGKILL)
        threading.Event().wait(0.5)
        model.write_bytes(b"not onnx")  # and the fresh process cannot load the model at first
        lost = client.post("/v1/perceive", **request)
        assert lost.status_code == 503 and "perceive process stopped" in lost.json()["error"]["message"]
        assert "Retry-After" in lost.headers
        unstarted = client.post("/v1/perceive", **request)
        assert unstarted.status_code == 503 and "could not be started" in unstarted.json()["error"]["message"]
        shutil.copy(tiny_model_path, model)
        again = client.post("/v1/perceive", **request)
        assert again.status_code == 200, again.text
        assert pool.pids and pool.pids != [pid]


def test_a_model_that_does_not_load_in_the_processes_leaves_the_service_unready(tmp_path, tiny_model_path):
    def loader(settings):  # the worker's copy loads, then the file breaks before the processes read it
        path = tmp_path / "model.onnx"
        shutil.copy(tiny_model_path, path)
        model = PartModel(path, intra_op_threads=1)
        path.write_bytes(b"not onnx")
        return model

    with TestClient(create_app(Settings(perceive_processes=1), loader=loader)) as client:
        for _ in range(600):
            ready = client.get("/v1/health/ready")
            if ready.json()["status"] != "loading":
                break
            threading.Event().wait(0.05)
        assert ready.status_code == 503 and ready.json()["status"] == "failed"
        assert client.post("/v1/perceive", **multipart(encode_frame(synthetic_frame()))).status_code == 503
