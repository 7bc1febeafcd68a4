import numpy as np
import pytest

from service.model import ModelError, ModelMetadata, PartModel
from tests.fixture_model import build_tiny_model


def test_loads_fixture_and_predicts_batched(tiny_model_path):
    model = PartModel(tiny_model_path, intra_op_threads=1)
    meta = model.metadata
    assert meta.name == "tiny-fixture" and len(meta.channels) == 6
    x = np.random.default_rng(0).normal(size=(5, 6, 96, 96)).astype(np.float32)
    out = model.predict(x)
    assert out["full_part"].shape == (5, 28) and out["rotation"].shape == (5, 36)
    assert np.allclose(out["object_class"].sum(axis=1), 1, atol=1e-5)
    # Different inputs give different answers: a real graph, not a constant.
    assert not np.allclose(out["full_part"][0], out["full_part"][1])
    empty = model.predict(np.zeros((0, 6, 96, 96), np.float32))
    assert empty["full_part"].shape == (0, 28)


def test_metadata_roundtrip():
    meta = ModelMetadata(name="m", version="1", channels=["mask"], mean=[0.5], scale=[1.5], heads=["full_part"])
    again = ModelMetadata.from_properties(meta.to_properties())
    assert again == meta


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ({"part_perception.format": "9"}, "part_perception.format"),
        ({"channels": '["mask", "colour", "depth", "normal_x", "normal_y", "normal_z"]'}, "channels"),
        ({"mean": "[0]"}, "mean"),
        ({"classes": '["a"]'}, "classes"),
        ({"heads": "[]"}, "heads"),
        ({"heads": '["colour"]'}, "heads"),
        ({"rotation": '{"mode": "binned", "bins": 35, "bin_width_degrees": 10}'}, "rotation"),
        ({"scale": "not json"}, "scale"),
    ],
)
def test_refuses_inconsistent_metadata(tmp_path, override, message):
    path = build_tiny_model(tmp_path / "bad.onnx", metadata_overrides=override)
    with pytest.raises(ModelError, match=message):
        PartModel(path)


def test_refuses_graph_that_disagrees_with_metadata(tmp_path):
    path = build_tiny_model(tmp_path / "bad.onnx", bins=36, metadata_overrides={
        "rotation": '{"mode": "binned", "bins": 72, "bin_width_degrees": 5}'})  # fmt: skip
    with pytest.raises(ModelError, match="rotation"):
        PartModel(path)


def test_refuses_missing_and_garbage_files(tmp_path):
    with pytest.raises(ModelError, match="not found"):
        PartModel(tmp_path / "nope.onnx")
    garbage = tmp_path / "garbage.onnx"
    garbage.write_bytes(b"not a model")
    with pytest.raises(ModelError, match="cannot load"):
        PartModel(garbage)


def test_refuses_model_without_metadata(tmp_path):
    path = build_tiny_model(tmp_path / "bare.onnx", metadata_overrides={"part_perception.format": ""})
    with pytest.raises(ModelError):
        PartModel(path)


def test_runner_serves_any_head_set_but_the_pipeline_needs_full_parts(tmp_path):
    from service.pipeline import Perceiver

    model = PartModel(build_tiny_model(tmp_path / "rot.onnx", channels=("mask",), heads=("rotation",)))
    assert model.predict(np.zeros((2, 1, 96, 96), np.float32))["rotation"].shape == (2, 36)
    with pytest.raises(ModelError, match="full_part"):
        Perceiver(model)
