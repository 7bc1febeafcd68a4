"""End to end: scenes the data engine renders from held-out instances, sent as PNGs through the real app
serving the shipped model. Guards the model file, the shared preprocessing and the API together."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from service.api.app import create_app
from service.api.settings import Settings
from service.labels import CLASSES
from service.model import PartModel
from tests.conftest import REPO

SHIPPED = REPO / "models" / "part-perception.onnx"


@pytest.fixture(scope="module")
def frames_dir(tmp_path_factory) -> Path:
    from training.data_engine import Settings as DataSettings
    from training.data_engine import make_scene, split_instances, write_frame
    from training.render import prepare
    from training.segmenter import SegmenterConfig
    from training.shapes import build

    out = tmp_path_factory.mktemp("frames")
    test_instances = split_instances(DataSettings(seed=0))["test"]
    for class_name in CLASSES:
        spec = next(s for s in test_instances if s.class_name == class_name)
        sample = make_scene(prepare(build(spec), spec.instance_id), seed=7, segmenter=SegmenterConfig.clean())
        write_frame(out, class_name, sample)
    return out


def test_shipped_model_is_self_describing():
    model = PartModel(SHIPPED)
    assert model.metadata.name == "part-perception"
    assert set(model.metadata.heads) == {"object_class", "full_part", "reduced_part", "rotation"}
    assert model.metadata.knows_unknown  # since 1.3.0: the open taxonomy
    assert all(len(h) == 64 for h in model.metadata.data_hash.split("+"))  # one sha256 per training folder
    assert model.metadata.segmenter  # the parameters of the segmenter its training masks came from


def test_held_out_instances_are_recognised_through_the_api(frames_dir):
    app = create_app(Settings(), model=PartModel(SHIPPED))
    right_class = right_parts = parts = 0
    with TestClient(app) as client:
        for class_name in CLASSES:
            files = {k: (f"{k}.png", (frames_dir / f"{class_name}.{k}.png").read_bytes(), "image/png")
                     for k in ("rgb", "depth", "segments")}  # fmt: skip
            options = (frames_dir / f"{class_name}.json").read_text()
            truth = json.loads((frames_dir / f"{class_name}.truth.json").read_text())
            response = client.post("/v1/perceive", files=files, data={"options": options})
            assert response.status_code == 200, response.text
            (obj,) = response.json()["objects"]
            assert sorted(p["segment_id"] for p in obj["parts"]) == sorted(int(k) for k in truth["parts"])
            right_class += obj["object_class"]["label"] == truth["class"]
            for part in obj["parts"]:
                if part["status"] == "classified":
                    parts += 1
                    right_parts += part["label"] == truth["parts"][str(part["segment_id"])]
    # On the test split the model votes 99.5% of objects and labels 91% of parts right.
    assert right_class >= 7, f"{right_class}/8 objects right"
    assert parts >= 16 and right_parts / parts >= 0.7, f"{right_parts}/{parts} parts right"
