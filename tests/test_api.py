"""The v1 API through the real ASGI app: perceive (multipart and JSON), model, health, metrics, OpenAPI."""

from __future__ import annotations

import asyncio
import base64
import json
import threading

import cv2
import httpx
import numpy as np
import pytest
from fastapi.testclient import TestClient

from service.api.app import create_app, openapi_document
from service.api.routers.v1 import EXAMPLE_FRAME
from service.api.settings import Settings
from service.model import ModelError
from service.pipeline import MIN_PIXELS, Perceiver
from tests.api_fixtures import (
    client,
    encode_frame,
    jpeg,
    multipart,
    png,
    sample_files,
    synthetic_frame,
    tiny_model,
)
from tests.conftest import REPO, SAMPLE_NAMES, load_sample_frame

__all__ = ["client", "tiny_model"]  # fixtures
STAGES = {"receive", "decode", "preprocess", "queue", "model", "postprocess", "total"}


def _parts(body: dict) -> dict[int, dict]:
    return {p["segment_id"]: p for obj in body["objects"] for p in obj["parts"]}


@pytest.mark.parametrize("name", SAMPLE_NAMES)
def test_sample_frames_answer_every_segment(client, tiny_model, name):
    files, options = sample_files(name)
    response = client.post("/v1/perceive", **multipart(files, options))
    assert response.status_code == 200, response.text
    body = response.json()
    mask = cv2.imread(str(REPO.parent / "shared/data/sample-frames" / f"{name}.segments.png"), cv2.IMREAD_UNCHANGED)
    present = sorted(int(i) for i in np.unique(mask) if i)
    assert sorted(_parts(body)) == present
    assert set(body["timings_ms"]) >= STAGES
    assert body["model"] == {"name": "tiny-fixture", "version": "0.0.1"}
    # The HTTP answer is the pipeline's answer for the same decoded frame.
    frame, _ = load_sample_frame(name)
    expected = Perceiver(tiny_model).perceive(frame, top_k=3)
    assert body["objects"][0]["object_class"] == expected.objects[0].object_class.model_dump()
    for part in expected.objects[0].parts:
        got = _parts(body)[part.segment_id]
        assert got["label"] == part.label and got["status"] == part.status
        assert got["probability"] == pytest.approx(part.probability, rel=1e-5)


def test_json_and_multipart_give_the_same_answer(client):
    files = encode_frame(synthetic_frame())
    options = {"fx": 500.0, "fy": 500.0, "cx": 80, "cy": 60, "top_k": 5}
    via_form = client.post("/v1/perceive", **multipart(files, options)).json()
    payload = {k: base64.b64encode(v).decode() for k, v in files.items()} | {"options": options}
    via_json = client.post("/v1/perceive", json=payload).json()
    assert via_form["objects"] == via_json["objects"]
    assert len(via_form["objects"][0]["parts"]) == 4
    assert all(len(p["top_k"]) == 5 for p in via_form["objects"][0]["parts"])


def test_objects_grouping_unassigned_and_reasons(client):
    frame = synthetic_frame(parts=4)
    frame["segments"][2:4, 2:4] = 9  # a 4-pixel sliver
    frame["depth"][frame["segments"] == 4] = 0  # no depth at all on segment 4
    response = client.post("/v1/perceive", **multipart(encode_frame(frame), {"objects": [[1, 2], [4, 9]]}))
    assert response.status_code == 200, response.text
    body = response.json()
    assert [o["segment_ids"] for o in body["objects"]] == [[1, 2], [4, 9]]
    assert body["unassigned_segment_ids"] == [3]
    parts = _parts(body)
    assert parts[9]["status"] == "too_small" and str(MIN_PIXELS) in parts[9]["reason"]
    assert parts[4]["status"] == "no_depth" and parts[4]["label"] is None
    assert body["objects"][1]["object_class"] is None  # nothing classified in that object
    assert parts[1]["status"] == parts[2]["status"] == "classified"


def test_grey_and_jpeg_rgb_accepted(client):
    frame = synthetic_frame()
    files = encode_frame(frame)
    colour = client.post("/v1/perceive", **multipart(files)).json()
    grey = cv2.cvtColor(frame["rgb"], cv2.COLOR_BGR2GRAY)
    as_grey = client.post("/v1/perceive", **multipart(files | {"rgb": png(grey)})).json()
    assert as_grey["objects"] == colour["objects"]
    response = client.post("/v1/perceive", **multipart(files | {"rgb": jpeg(frame["rgb"])}))
    assert response.status_code == 200 and len(_parts(response.json())) == 4


def test_openapi_example_request_is_served(client):
    response = client.post("/v1/perceive", json=EXAMPLE_FRAME)
    assert response.status_code == 200, response.text
    assert [p["status"] for p in response.json()["objects"][0]["parts"]] == ["classified", "classified"]


def test_health_model_and_request_id(client, tiny_model):
    assert client.get("/v1/health/live").json() == {"status": "live"}
    ready = client.get("/v1/health/ready")
    assert ready.status_code == 200 and ready.json()["model"] == "tiny-fixture"
    model = client.get("/v1/model").json()
    assert model["labels"]["full_parts"] == tiny_model.metadata.full_parts
    assert model["inputs"] == [{"name": "input", "datatype": "FP32", "shape": [-1, 6, 96, 96]}]
    assert {o["name"] for o in model["outputs"]} == set(tiny_model.metadata.heads)
    assert model["metadata"]["data_hash"] == "fixture"
    given = client.get("/v1/health/live", headers={"X-Request-ID": "robot-7.42"})
    assert given.headers["x-request-id"] == "robot-7.42"
    made = client.get("/v1/health/live", headers={"X-Request-ID": "bad id\twith spaces"})
    assert len(made.headers["x-request-id"]) == 32


def test_metrics_count_requests_batches_and_parts(client):
    client.post("/v1/perceive", **multipart(encode_frame(synthetic_frame(parts=3))))
    client.post("/v1/perceive", content=b"x", headers={"content-type": "text/plain"})
    text = client.get("/metrics").text
    assert 'part_http_requests_total{endpoint="/v1/perceive",method="POST",status="200"} 1.0' in text
    assert 'part_http_requests_total{endpoint="/v1/perceive",method="POST",status="415"} 1.0' in text
    assert "part_parts_per_request_sum 3.0" in text
    assert "part_batch_parts_sum 3.0" in text
    assert 'part_http_request_duration_seconds_count{endpoint="/v1/perceive"} 2.0' in text


def test_ready_is_503_until_the_model_is_loaded(tiny_model):
    release = threading.Event()

    def slow_loader(settings):
        release.wait(10)
        return tiny_model

    with TestClient(create_app(Settings(), loader=slow_loader)) as client:
        assert client.get("/v1/health/ready").status_code == 503
        assert client.get("/v2/health/ready").json() == {"ready": False}
        refused = client.post("/v1/perceive", **multipart(encode_frame(synthetic_frame())))
        assert refused.status_code == 503 and "loading" in refused.json()["error"]["message"]
        release.set()
        for _ in range(200):
            if client.get("/v1/health/ready").status_code == 200:
                break
            threading.Event().wait(0.01)
        assert client.get("/v1/health/ready").json()["status"] == "ready"


def test_failed_model_load_stays_unready(tmp_path):
    def broken(settings):
        raise ModelError("model file not found: nowhere.onnx")

    with TestClient(create_app(Settings(), loader=broken)) as client:
        threading.Event().wait(0.05)
        ready = client.get("/v1/health/ready")
        assert ready.status_code == 503 and ready.json()["status"] == "failed"
        assert "nowhere.onnx" in ready.json()["detail"]
        assert client.get("/v1/model").status_code == 503


async def test_concurrent_requests_are_batched_and_kept_apart(tiny_model):
    """Frames with different part counts sent at once share model calls and each gets its own answer."""
    app = create_app(Settings(max_delay_ms=50, max_batch=64), model=tiny_model)
    frames = [synthetic_frame(h=96 + 8 * k, w=128 + 8 * k, parts=1 + k % 4) for k in range(8)]
    transport = httpx.ASGITransport(app=app)
    async with httpx.AsyncClient(transport=transport, base_url="http://test") as http:
        alone = [(await http.post("/v1/perceive", **multipart(encode_frame(f)))).json() for f in frames]
        together = await asyncio.gather(*(http.post("/v1/perceive", **multipart(encode_frame(f))) for f in frames))
        metrics = (await http.get("/metrics")).text
    for single, response in zip(alone, together, strict=True):
        assert response.status_code == 200
        assert response.json()["objects"] == single["objects"]
    batches = float(metrics.split("part_batch_requests_count ")[1].split()[0])
    assert batches < 2 * len(frames), "the concurrent requests should have shared model calls"
    app.state.service.close()


def test_committed_openapi_document_is_current():
    committed = json.loads((REPO / "openapi" / "openapi.json").read_text())
    assert committed == openapi_document(), "regenerate with: python -m service.api.cli openapi openapi/openapi.json"


def test_openapi_documents_both_media_types_and_examples():
    doc = openapi_document()
    content = doc["paths"]["/v1/perceive"]["post"]["requestBody"]["content"]
    assert set(content) == {"multipart/form-data", "application/json"}
    assert content["multipart/form-data"]["schema"]["required"] == ["rgb", "depth"]
    assert "PerceiveOptions" in doc["components"]["schemas"]
    for path, operations in doc["paths"].items():
        for method, operation in operations.items():
            ok = operation["responses"]["200"]["content"]
            assert any("example" in media or "examples" in media for media in ok.values()), (method, path)
