"""Perceiving a raw RGB-D frame (issue 14): without ``segments`` the service segments the frame itself and
answers every object with its box, centroid and parts, and its own ``segmentation``."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
from fastapi.testclient import TestClient

from service.api.app import create_app
from service.api.settings import Settings
from service.model import PartModel
from service.results import PerceptionResponse
from tests.api_fixtures import png
from tests.conftest import SHARED

REAL = SHARED / "data" / "real"


def _real_files(name: str) -> tuple[dict, dict]:
    files = {k: (f"{k}.png", (REAL / f"{name}.{k}.png").read_bytes(), "image/png") for k in ("rgb", "depth")}
    return files, json.loads((REAL / f"{name}.json").read_text())


@pytest.fixture(scope="module")
def client(tiny_model_path):
    app = create_app(Settings(model=tiny_model_path), model=PartModel(tiny_model_path, intra_op_threads=1))
    with TestClient(app) as c:
        yield c


def test_a_real_frame_without_segments_gets_every_object_and_the_segmentation(client):
    files, options = _real_files("mosd-learn40")
    response = client.post("/v1/perceive", files=files, data={"options": json.dumps(options)})
    assert response.status_code == 200, response.text
    answer = PerceptionResponse.model_validate(response.json())
    assert "segment" in answer.timings_ms
    segments = answer.segmentation.to_array()
    assert segments.shape == (480, 640)
    truth = cv2.imread(str(REAL / "mosd-learn40.objects.png"), cv2.IMREAD_UNCHANGED)
    assert len(answer.objects) >= 2
    for obj in answer.objects:
        ids = np.isin(segments, obj.segment_ids)
        rows, cols = np.nonzero(ids)
        assert obj.bbox == [cols.min(), rows.min(), cols.max() + 1, rows.max() + 1]
        assert sorted(p.segment_id for p in obj.parts) == sorted(obj.segment_ids)
        assert obj.centroid_m is not None and 0.3 < obj.centroid_m[2] < 3.0
        assert (truth[ids] != 1).mean() > 0.8  # objects, not the table (truth id 1)


def test_a_frame_of_only_floor_answers_no_objects(client):
    h, w = 120, 160
    yy = np.mgrid[0:h, 0:w][0]
    depth = (4000 - 20 * yy).astype(np.uint16)  # a plane receding upwards, as a floor seen by a tilted camera
    files = {"rgb": ("rgb.png", png(np.full((h, w), 90, np.uint8)), "image/png")}
    files["depth"] = ("depth.png", png(depth), "image/png")
    response = client.post("/v1/perceive", files=files)
    assert response.status_code == 200, response.text
    assert response.json()["objects"] == []
    assert response.json()["segmentation"]["width"] == w


def test_depth_without_any_reading_is_422_naming_depth(client):
    files = {"rgb": ("rgb.png", png(np.zeros((60, 80), np.uint8)), "image/png")}
    files["depth"] = ("depth.png", png(np.zeros((60, 80), np.uint16)), "image/png")
    response = client.post("/v1/perceive", files=files)
    assert response.status_code == 422
    assert response.json()["error"]["field"] == "depth"


def test_given_segments_answer_the_segmentation_only_on_request(client):
    files, options = _real_files("mosd-learn0")
    truth = cv2.imread(str(REAL / "mosd-learn0.objects.png"), cv2.IMREAD_UNCHANGED)
    segments = np.where(truth >= 2, truth, 0).astype(np.uint16)
    files["segments"] = ("segments.png", png(segments), "image/png")
    plain = client.post("/v1/perceive", files=files, data={"options": json.dumps(options)}).json()
    assert plain["segmentation"] is None and "segment" not in plain["timings_ms"]
    asked = client.post(
        "/v1/perceive", files=files, data={"options": json.dumps({**options, "return_segmentation": True})}
    )
    echoed = PerceptionResponse.model_validate(asked.json()).segmentation.to_array()
    assert np.array_equal(echoed, segments)


def test_the_segmenter_parameters_travel_from_the_data_to_the_served_model(tmp_path, tiny_model_path):
    import dataclasses

    from service.model import ModelMetadata
    from service.pipeline import Perceiver
    from service.segmentation import SegmenterParams
    from training.part_dataset import segmenter_settings

    params = dataclasses.replace(SegmenterParams(), min_part_px=99).to_dict()
    for name, stored in (("a", params), ("b", params), ("c", None)):
        (tmp_path / name).mkdir()
        (tmp_path / name / "manifest.json").write_text(json.dumps({"settings": {"segmenter_masks": stored}}))
    assert segmenter_settings([tmp_path / "a", tmp_path / "b", tmp_path / "c"]) == params
    assert segmenter_settings([tmp_path / "c"]) == {}
    (tmp_path / "d").mkdir()
    other = dataclasses.replace(SegmenterParams(), min_part_px=5).to_dict()
    (tmp_path / "d" / "manifest.json").write_text(json.dumps({"settings": {"segmenter_masks": other}}))
    with pytest.raises(ValueError, match="different segmenter parameters"):
        segmenter_settings([tmp_path / "a", tmp_path / "d"])

    model = PartModel(tiny_model_path)
    meta = ModelMetadata.from_properties({**model.metadata.to_properties(), "segmenter": json.dumps(params)})
    model.metadata = meta
    assert Perceiver(model).segmenter_params.min_part_px == 99


def test_training_on_folders_with_different_segmenter_parameters_fails_before_the_first_epoch(tmp_path):
    import dataclasses

    from service.segmentation import SegmenterParams
    from training.config import TrainConfig
    from training.train import load_data

    for name, min_part_px in (("a", 99), ("b", 5)):
        (tmp_path / name).mkdir()
        stored = dataclasses.replace(SegmenterParams(), min_part_px=min_part_px).to_dict()
        (tmp_path / name / "manifest.json").write_text(json.dumps({"settings": {"segmenter_masks": stored}}))
    cfg = TrainConfig(data=str(tmp_path / "a"), room_data=(str(tmp_path / "b"),), out=str(tmp_path / "run"))
    with pytest.raises(ValueError, match="different segmenter parameters"):
        load_data(cfg, rank=0, world=1)  # before reading any shard: these folders have none
