"""KServe V2 (Open Inference Protocol) REST endpoints through the real ASGI app."""

from __future__ import annotations

import numpy as np
import pytest

from tests.api_fixtures import client, tiny_model

__all__ = ["client", "tiny_model"]  # fixtures
NAME = "tiny-fixture"


def _request(rows: np.ndarray, **extra) -> dict:
    tensor = {"name": "input", "shape": list(rows.shape), "datatype": "FP32", "data": rows.ravel().tolist()}
    return {"inputs": [tensor], **extra}


def test_server_and_model_metadata(client, tiny_model):
    assert client.get("/v2").json()["name"] == "part-perception"
    assert client.get("/v2/health/live").json() == {"live": True}
    assert client.get("/v2/health/ready").json() == {"ready": True}
    meta = client.get(f"/v2/models/{NAME}").json()
    assert meta["name"] == NAME and meta["versions"] == ["0.0.1"] and meta["platform"] == "onnx"
    assert meta["inputs"] == [{"name": "input", "datatype": "FP32", "shape": [-1, 6, 96, 96]}]
    assert [o["name"] for o in meta["outputs"]] == tiny_model.metadata.heads
    assert client.get(f"/v2/models/{NAME}/ready").json() == {"name": NAME, "ready": True}


def test_infer_matches_onnxruntime(client, tiny_model):
    rows = np.random.default_rng(1).normal(size=(3, 6, 96, 96)).astype(np.float32)
    response = client.post(f"/v2/models/{NAME}/infer", json=_request(rows, id="req-1"))
    assert response.status_code == 200, response.text
    body = response.json()
    assert body["model_name"] == NAME and body["model_version"] == "0.0.1" and body["id"] == "req-1"
    expected = tiny_model.predict(rows)
    assert [o["name"] for o in body["outputs"]] == tiny_model.metadata.heads
    for out in body["outputs"]:
        assert out["datatype"] == "FP32" and out["shape"] == list(expected[out["name"]].shape)
        np.testing.assert_allclose(np.reshape(out["data"], out["shape"]), expected[out["name"]], rtol=1e-5)


def test_infer_selected_outputs(client):
    rows = np.zeros((1, 6, 96, 96), np.float32)
    body = client.post(f"/v2/models/{NAME}/infer", json=_request(rows, outputs=[{"name": "rotation"}])).json()
    assert [o["name"] for o in body["outputs"]] == ["rotation"] and body["outputs"][0]["shape"] == [1, 36]


@pytest.mark.parametrize("path", ["/v2/models/resnet", "/v2/models/resnet/ready"])
def test_unknown_model_is_404(client, path):
    response = client.get(path)
    assert response.status_code == 404 and response.json()["error"]["field"] == "name"


def test_infer_unknown_model_is_404(client):
    response = client.post("/v2/models/resnet/infer", json=_request(np.zeros((1, 6, 96, 96), np.float32)))
    assert response.status_code == 404


@pytest.mark.parametrize(
    ("change", "field"),
    [
        ({"shape": [1, 5, 96, 96]}, "inputs.0.shape"),
        ({"shape": [0, 6, 96, 96], "data": []}, "inputs.0.shape"),
        ({"shape": [6, 96, 96]}, "inputs.0.shape"),
        ({"datatype": "INT64"}, "inputs.0.datatype"),
        ({"name": "image"}, "inputs.0.name"),
        ({"data": [0.0, 1.0]}, "inputs.0.data"),
        ({"data": "zeros"}, "inputs.0.data"),
        ({"data": None}, "inputs.0.data"),
        ({"data": [1e300] * (6 * 96 * 96)}, "inputs.0.data"),
    ],
)
def test_bad_tensors_are_400(client, change, field):
    tensor = _request(np.zeros((1, 6, 96, 96), np.float32))["inputs"][0] | change
    response = client.post(f"/v2/models/{NAME}/infer", json={"inputs": [tensor]})
    assert response.status_code == 400, response.text
    assert response.json()["error"]["field"] == field


def test_bad_request_structure_is_400(client):
    rows = np.zeros((1, 6, 96, 96), np.float32)
    for body, field in [
        ({"inputs": []}, "inputs"),
        ({}, "inputs"),
        (_request(rows, outputs=[{"name": "nope"}]), "outputs.0.name"),
        (_request(rows) | {"inputs": _request(rows)["inputs"] * 2}, "inputs"),
    ]:
        response = client.post(f"/v2/models/{NAME}/infer", json=body)
        assert response.status_code == 400 and response.json()["error"]["field"] == field, response.text
    response = client.post(f"/v2/models/{NAME}/infer", content=b"{", headers={"content-type": "application/json"})
    assert response.status_code == 400 and response.json()["error"]["field"] == "body"
