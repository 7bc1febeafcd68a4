"""ONNX export: onnxruntime agrees with PyTorch and the metadata round-trips through PartModel."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from service.model import PartModel
from tests.test_train import TINY, write_synthetic_shards
from training.export import OPSET, export_onnx, load_checkpoint, model_opset
from training.net import ProbabilityNet
from training.train import TrainConfig, read_checkpoint, train


@pytest.fixture(scope="module")
def synthetic_data(tmp_path_factory):
    return write_synthetic_shards(tmp_path_factory.mktemp("data"))


@pytest.fixture(scope="module", params=["binned", "regression"])
def trained(request, synthetic_data, tmp_path_factory):
    out = tmp_path_factory.mktemp(f"run-{request.param}")
    heads = ("full_part", "object_class", "reduced_part", "rotation")
    cfg = TrainConfig(
        data=str(synthetic_data), out=str(out), epochs=1, inputs=("mask", "depth", "normals"), heads=heads,
        rotation_mode=request.param, rotation_bins=24, **TINY,
    )  # fmt: skip
    train(cfg)
    model = out / "model.onnx"
    export_onnx(out / "ckpt.pt", model, name="part-test", version="1.2.3", export_command="part-train export x")
    return out / "ckpt.pt", model, request.param


def test_onnxruntime_matches_pytorch(trained):
    ckpt, model_path, _ = trained
    net, _ = load_checkpoint(ckpt)
    model = PartModel(model_path)
    x = torch.randn(7, 5, 96, 96, generator=torch.Generator().manual_seed(1))
    with torch.no_grad():
        reference = ProbabilityNet(net)(x)
    got = model.predict(x.numpy())
    assert list(got) == list(net.config.heads)
    for head, ref in zip(net.config.heads, reference, strict=True):
        assert got[head].shape == tuple(ref.shape)
        assert np.abs(got[head] - ref.numpy()).max() < 1e-4, head
    # dynamic batch axis: one sample and a different batch size run too
    assert model.predict(x[:1].numpy())["full_part"].shape == (1, 28)


def test_metadata_round_trips(trained):
    ckpt, model_path, mode = trained
    state = read_checkpoint(ckpt)
    meta = PartModel(model_path).metadata
    assert (meta.name, meta.version) == ("part-test", "1.2.3")
    assert meta.command == f"{state['config']['command']} && part-train export x"
    assert meta.channels == ["mask", "depth", "normal_x", "normal_y", "normal_z"]
    assert meta.heads == ["full_part", "object_class", "reduced_part", "rotation"]
    assert np.allclose(meta.mean, state["mean"]) and np.allclose(meta.scale, state["scale"])
    assert meta.data_hash == "synthetic-0" and meta.created
    if mode == "binned":
        assert meta.rotation == {"mode": "binned", "bins": 24, "bin_width_degrees": 15.0}
    else:
        assert meta.rotation == {"mode": "regression"}
    assert model_opset(model_path) == OPSET


def test_missing_checkpoint_is_a_clear_error(tmp_path):
    with pytest.raises(FileNotFoundError, match="checkpoint not found"):
        export_onnx(tmp_path / "nope.pt", tmp_path / "m.onnx", name="x", version="1")
