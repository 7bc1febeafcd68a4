"""The answer ``unknown`` end to end: open-taxonomy training on single-object and room scenes together,
export, the service's vote with an ``unknown`` share, room evaluation, warm start from an ONNX model, and
models of the 8 classes (1.2.0) served as before."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from service import labels
from service.api.descriptions import describe_model
from service.frame_folders import encoded_frame, list_frames, load_request
from service.fusion import part_weights, vote_object_class
from service.model import ModelError, ModelMetadata, PartModel
from service.pipeline import Perceiver
from tests.test_train import TINY
from training import data_engine
from training.config import NetConfig
from training.evaluate import evaluate_split
from training.export import export_onnx, load_checkpoint
from training.net import PartNet, ProbabilityNet
from training.part_dataset import UNKNOWN_CLASS, PartsDataset, data_hashes, load_parts, manifest_data_hash
from training.train import TrainConfig, head_losses, read_checkpoint, train
from training.warm_start import read_onnx_weights, warm_start

SHIPPED = Path(__file__).resolve().parents[1] / "models" / "part-perception.onnx"
SINGLE = data_engine.Settings(seed=5, counts={"train": 4, "val": 2, "test": 1}, classes=("chair", "vase"), shard_size=4)
ROOM = data_engine.Settings(
    seed=6, counts={"train": 3, "val": 1, "test": 2}, shard_size=3, scenes_kind="room", instances_per_kind=10
)


@pytest.fixture(scope="module")
def datasets(tmp_path_factory) -> tuple[Path, Path]:
    root = tmp_path_factory.mktemp("unknown-data")
    assert data_engine.generate(root / "single", SINGLE, workers=1, progress=False) is not None
    assert data_engine.generate(root / "room", ROOM, workers=1, frames=True, progress=False) is not None
    return root / "single", root / "room"


@pytest.fixture(scope="module")
def open_model(datasets, tmp_path_factory) -> tuple[Path, Path]:
    """A tiny open-taxonomy model trained a few epochs on both folders, and its export."""
    single, room = datasets
    out = tmp_path_factory.mktemp("run-open")
    cfg = TrainConfig(data=str(single), room_data=(str(room),), out=str(out), epochs=2, lr=3e-3, **TINY)
    train(cfg)
    model = out / "open.onnx"
    export_onnx(out / "ckpt.pt", model, name="part-open", version="0.0.1", export_command="part-train export x")
    return out / "ckpt.pt", model


@pytest.fixture(scope="module")
def closed_model(datasets, tmp_path_factory) -> Path:
    """A model of the 8 classes with the default (shipped) architecture, as 1.2.0 is: one epoch on the
    single-object folder, exported."""
    single, _ = datasets
    out = tmp_path_factory.mktemp("run-closed")
    train(TrainConfig(data=str(single), out=str(out), epochs=1, taxonomy="closed", stat_samples=200, threads=1))
    model = out / "closed.onnx"
    export_onnx(out / "ckpt.pt", model, name="part-closed", version="0.0.1", export_command="part-train export x")
    return model


def test_open_taxonomy_appends_unknown_and_keeps_indices():
    assert labels.OPEN.classes[:8] == labels.CLASSES and labels.OPEN.classes[8] == labels.UNKNOWN
    assert labels.FULL_PARTS_OPEN[:28] == labels.FULL_PARTS and labels.FULL_PARTS_OPEN[28] == labels.UNKNOWN
    assert labels.REDUCED_PARTS_OPEN[:16] == labels.REDUCED_PARTS and labels.REDUCED_PARTS_OPEN[16] == labels.UNKNOWN
    assert labels.FULL_TO_CLASS_OPEN[28] == 8 and labels.FULL_TO_REDUCED_OPEN[28] == 16
    assert labels.OPEN.knows_unknown and not labels.CLOSED.knows_unknown
    assert labels.OPEN.sizes() == {"object_class": 9, "full_part": 29, "reduced_part": 17}
    with pytest.raises(ValueError, match="unknown"):
        labels.part_classes(labels.CLASSES, labels.FULL_PARTS_OPEN)


def test_vote_gives_unknown_its_share_from_the_models_lists():
    probs = np.zeros((3, 29))
    probs[0, 28], probs[1, 28], probs[2, 0] = 1.0, 0.9, 1.0  # two unknown parts, one chair leg
    probs[1, 3] = 0.1
    weights = part_weights(np.array([400, 400, 100]), probs)
    votes = vote_object_class(probs, weights)
    assert votes.shape == (9,) and votes.argmax() == 8 and votes.sum() == pytest.approx(1)
    explicit = vote_object_class(probs, weights, labels.part_classes(labels.CLASSES_OPEN, labels.FULL_PARTS_OPEN))
    assert np.array_equal(votes, explicit)
    assert vote_object_class(probs[:, :28], weights).shape == (8,)  # a model of the 8 classes votes among 8
    with pytest.raises(ValueError, match="part_classes"):
        vote_object_class(np.ones((1, 5)), np.ones(1))


def test_metadata_accepts_either_taxonomy_but_not_a_mix():
    base = {"name": "m", "version": "1", "channels": ["mask"], "mean": [0.0], "scale": [1.0], "heads": ["full_part"]}
    assert not ModelMetadata(**base).knows_unknown
    open_meta = ModelMetadata(
        **base, classes=list(labels.CLASSES_OPEN), full_parts=list(labels.FULL_PARTS_OPEN),
        reduced_parts=list(labels.REDUCED_PARTS_OPEN),
    )  # fmt: skip
    open_meta.validate()
    assert open_meta.knows_unknown and open_meta.output_width("full_part") == 29
    mixed = ModelMetadata(**base, classes=list(labels.CLASSES_OPEN))
    with pytest.raises(ModelError, match="'full_parts' matches neither"):
        mixed.validate()


def test_a_model_of_the_8_classes_still_loads_without_unknown(closed_model):
    model = PartModel(closed_model)  # as 1.2.0, the model shipped before 1.3.0
    assert not model.metadata.knows_unknown and model.metadata.classes == list(labels.CLASSES)
    assert describe_model(model).knows_unknown is False
    assert describe_model(PartModel(SHIPPED)).knows_unknown is True


def test_joined_folders_and_visible_fraction_filter(datasets):
    single, room = datasets
    joined = load_parts([single, room], "train")
    one, two = data_engine.load_split(single, "train"), data_engine.load_split(room, "train")
    assert len(joined["scene_class"]) == len(one["scene_class"]) + len(two["scene_class"])
    assert np.array_equal(joined["part_scene"][: len(one["part_scene"])], one["part_scene"])
    assert np.array_equal(joined["part_scene"][len(one["part_scene"]) :], two["part_scene"] + len(one["scene_class"]))
    assert (joined["object_visible_fraction"][: len(one["scene_class"])] == 1).all()
    threshold = float(np.median(two["object_visible_fraction"]))
    kept = load_parts([room], "train", min_visible_fraction=threshold)
    assert (kept["object_visible_fraction"] >= threshold).all()
    assert len(kept["scene_class"]) == int((two["object_visible_fraction"] >= threshold).sum())
    keep = two["object_visible_fraction"] >= threshold
    assert np.array_equal(kept["part_label"], two["part_label"][keep[two["part_scene"]]])
    assert np.array_equal(
        kept["scene_class"][kept["part_scene"]], two["scene_class"][two["part_scene"]][keep[two["part_scene"]]]
    )
    ds = PartsDataset(joined, ["mask"])
    assert ds.has_unknown and (ds.targets["rotation_weight"] == (ds.targets["object_class"] != UNKNOWN_CLASS)).all()
    assert (ds.targets["reduced_part"][ds.targets["full_part"] == 28] == 16).all()


def test_rotation_loss_leaves_unknown_objects_out():
    cfg = NetConfig(in_channels=1, heads=("full_part", "rotation"), knows_unknown=True)
    logits = {"full_part": torch.randn(4, 29), "rotation": torch.randn(4, 36)}
    targets = {
        "full_part": torch.tensor([0, 28, 3, 28]),
        "rotation": torch.tensor([5.0, 100.0, 200.0, 300.0]),
        "rotation_bin": torch.tensor([0, 10, 20, 30]),
        "rotation_weight": torch.tensor([1.0, 0.0, 1.0, 0.0]),
    }
    loss = head_losses(logits, targets, cfg)["rotation"]
    moved = dict(targets, rotation_bin=torch.tensor([0, 3, 20, 7]))
    assert head_losses(logits, moved, cfg)["rotation"] == loss
    known = torch.nn.functional.cross_entropy(logits["rotation"][[0, 2]], targets["rotation_bin"][[0, 2]])
    assert loss == pytest.approx(known.item())


def test_open_model_trains_exports_and_answers_unknown(datasets, open_model):
    single, room = datasets
    ckpt, model_path = open_model
    state = read_checkpoint(ckpt)
    assert state["net_config"]["knows_unknown"] is True
    assert (
        state["data_hash"] == data_hashes([single, room]) == f"{manifest_data_hash(single)}+{manifest_data_hash(room)}"
    )
    model = PartModel(model_path)
    meta = model.metadata
    assert meta.knows_unknown and meta.classes == list(labels.CLASSES_OPEN) and meta.data_hash == state["data_hash"]
    assert describe_model(model).knows_unknown is True
    net, _ = load_checkpoint(ckpt)  # onnxruntime agrees with PyTorch on the grown heads
    x = torch.randn(5, len(meta.channels), 96, 96, generator=torch.Generator().manual_seed(0))
    with torch.no_grad():
        expected = ProbabilityNet(net)(x)
    for head, want in zip(meta.heads, expected, strict=True):
        np.testing.assert_allclose(model.predict(x.numpy())[head], want.numpy(), atol=1e-5)

    perceiver = Perceiver(model)
    frames = [f for f in list_frames(room / "frames") if f.name.startswith("test-")]
    answered = [o for f in frames for o in perceiver.perceive(encoded_frame(load_request(f))).objects if o.object_class]
    assert answered
    for obj in answered:
        assert set(obj.object_class.votes) == set(labels.CLASSES_OPEN)
        assert obj.object_class.votes[labels.UNKNOWN] > 0
        assert sum(obj.object_class.votes.values()) == pytest.approx(1)
        for part in obj.parts:
            if part.label is not None:
                assert part.label in labels.FULL_PARTS_OPEN


def test_room_evaluation_scores_unknown(datasets, open_model, closed_model, tmp_path):
    _, room = datasets
    _, model_path = open_model
    results = evaluate_split(model_path, room, "test", tmp_path, threads=1)
    vote = results["object_class_vote"]
    assert vote["confusion"]["labels"] == list(labels.CLASSES_OPEN)
    assert set(vote["per_class"][labels.UNKNOWN]) >= {"precision", "recall"}
    room_figures = results["room"]
    assert room_figures["objects_known"] + room_figures["objects_unknown"] == results["objects"]
    assert sum(b["objects"] for b in room_figures["vote_by_visible_fraction"]) == results["objects"]
    assert (
        room_figures["vote_by_cut"]["cut"]["objects"] + room_figures["vote_by_cut"]["not_cut"]["objects"]
        == (results["objects"])
    )
    assert results["rotation"]["parts"]["count"] == room_figures["parts_known"]
    assert 0 <= room_figures["full_part_known_answered"] <= 1
    assert results["full_part_answered"]["count"] == results["parts"]
    # the fused rotation's AUC by visible fraction: its bins, weighted by their objects of the 8 classes, give the
    # AUC of all of them
    fused = results["rotation"]["objects"]
    bins = [b for b in room_figures["vote_by_visible_fraction"] if b["rotation_auc"] is not None]
    assert bins and sum(b["objects_known"] for b in bins) == fused["count"] == room_figures["objects_known"]
    weighted = sum(b["objects_known"] * b["rotation_auc"] for b in bins) / fused["count"]
    assert weighted == pytest.approx(fused["auc"], abs=1e-9)
    report = (tmp_path / "report.md").read_text()
    assert "## Room scenes" in report and "| rotation AUC |" in report
    assert (tmp_path / "confusion_object_class_vote.png").is_file()
    closed = evaluate_split(closed_model, room, "test", threads=1, symmetry=False)  # never answers unknown
    assert closed["room"]["unknown_answered_unknown"] in (0.0, None)
    assert closed["object_class_vote"]["confusion"]["labels"] == list(labels.CLASSES_OPEN)


def test_warm_start_from_onnx_answers_as_the_source_before_training(closed_model):
    source = read_onnx_weights(closed_model)
    x = torch.randn(16, len(source.metadata.channels), 96, 96, generator=torch.Generator().manual_seed(2))
    reference = PartModel(closed_model).predict(x.numpy())
    for knows_unknown in (False, True):
        net = PartNet(NetConfig(in_channels=len(source.metadata.channels), knows_unknown=knows_unknown)).eval()
        grown = warm_start(net, source)
        assert bool(grown) == knows_unknown
        with torch.no_grad():
            outputs = dict(zip(net.config.heads, ProbabilityNet(net)(x), strict=True))
        for head, want in reference.items():
            got = outputs[head].numpy()
            assert got.shape[1] == want.shape[1] + (knows_unknown and head != "rotation")
            np.testing.assert_allclose(got[:, : want.shape[1]], want, atol=2e-3 if knows_unknown else 1e-5)
            assert (got.argmax(1) == want.argmax(1)).mean() > 0.9
    with pytest.raises(ValueError, match="rotation"):
        warm_start(PartNet(NetConfig(in_channels=6, rotation_bins=72)), source)


def test_unknown_below_answers_unknown_for_a_weak_vote_and_keeps_the_votes(closed_model):
    """``options.unknown_below``: an object whose winning vote share is under it is answered ``unknown``."""
    import dataclasses

    from service.errors import FieldError

    files = next(f for f in list_frames(Path(__file__).parent / "data" / "real") if f.name == "pcl-office-chair")
    request = load_request(files)
    perceiver = Perceiver(PartModel(SHIPPED))
    plain = perceiver.perceive(encoded_frame(request)).objects[0].object_class
    assert plain.label == "chair" and plain.probability < 1.0

    def answer(threshold: float):
        frame = encoded_frame(dataclasses.replace(request, options={**request.options, "unknown_below": threshold}))
        return perceiver.perceive(frame).objects[0]

    kept = answer(plain.probability - 1e-6).object_class
    assert (kept.label, kept.probability) == (plain.label, plain.probability)
    weak_object = answer(min(plain.probability + 1e-6, 1.0))
    weak = weak_object.object_class
    assert weak.label == "unknown" and weak.votes == plain.votes and weak.probability == plain.votes["unknown"]
    # the parts of an object answered unknown keep their own best part (here the chair's)
    classified = [p for p in weak_object.parts if p.status == "classified"]
    assert classified and all(p.label == p.top_k[0].label for p in classified)
    assert any(p.label.startswith("chair.") for p in classified)
    with pytest.raises(FieldError, match="unknown_below"):  # a model of the 8 classes cannot answer it
        Perceiver(PartModel(closed_model)).perceive(
            encoded_frame(dataclasses.replace(request, options={**request.options, "unknown_below": 0.5}))
        )
