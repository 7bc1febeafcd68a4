"""Evaluation: metrics on known outputs, the split report of an exported model, frames through the pipeline."""

from __future__ import annotations

import json

import numpy as np
import pytest

from service.accuracy import ConfusionMatrix, rotation_summary
from service.labels import CLASSES, FULL_TO_CLASS
from service.pipeline import MIN_PIXELS
from tests.conftest import SAMPLE_FRAMES
from tests.test_train import TINY, write_synthetic_shards
from training.evaluate import (
    classification_summary,
    evaluate_frames,
    evaluate_split,
    split_metrics,
)
from training.export import export_onnx
from training.part_dataset import PartsDataset
from training.symmetry import CONTINUOUS
from training.train import TrainConfig, train

BINNED = {"mode": "binned", "bins": 36, "bin_width_degrees": 10.0}


@pytest.fixture(scope="module")
def synthetic_data(tmp_path_factory):
    return write_synthetic_shards(tmp_path_factory.mktemp("data"))


def test_classification_summary_of_a_known_matrix():
    cm = ConfusionMatrix.from_indices(["a", "b", "c"], np.array([0, 0, 0, 1, 1, 2]), np.array([0, 0, 1, 1, 1, 1]))
    assert cm.counts.tolist() == [[2, 1, 0], [0, 2, 0], [0, 1, 0]]
    s = classification_summary(cm)
    assert s["accuracy"] == pytest.approx(4 / 6)
    assert s["per_class"]["a"] == {"precision": 1.0, "recall": pytest.approx(2 / 3), "f1": 0.8, "support": 3}
    assert s["per_class"]["b"]["precision"] == pytest.approx(0.5) and s["per_class"]["b"]["recall"] == 1.0
    assert s["per_class"]["c"] == {"precision": None, "recall": 0.0, "f1": None, "support": 1}


def test_rotation_summary_and_curve():
    s = rotation_summary(np.array([0.0, 5.0, 20.0, 90.0]), curve_step=10)
    assert s["auc"] == pytest.approx(1 - 28.75 / 180)
    assert (s["share_under_10"], s["share_under_25"]) == (0.5, 0.75)
    assert s["curve"]["degrees"][:3] == [0.0, 10.0, 20.0]
    assert s["curve"]["fraction"][:3] == [0.25, 0.5, 0.75] and s["curve"]["fraction"][-1] == 1.0


def test_perfect_outputs_score_perfectly(synthetic_data):
    ds = PartsDataset.from_dir(synthetic_data, "test", ("mask",))
    t = ds.targets
    outputs = {
        "full_part": np.eye(28, dtype=np.float32)[t["full_part"]],
        "object_class": np.eye(8, dtype=np.float32)[t["object_class"]],
        "rotation": np.eye(36, dtype=np.float32)[t["rotation_bin"]],
    }
    r = split_metrics(outputs, ds, BINNED)
    for key in ("full_part", "object_class", "object_class_vote", "full_part_as_class", "full_part_as_reduced"):
        assert r[key]["accuracy"] == 1.0, key
    assert "reduced_part" not in r
    # decoding a bin gives its centre: errors are at most half a bin
    assert r["rotation"]["parts"]["mean_error_degrees"] <= 5.0 and r["rotation"]["parts"]["share_under_10"] == 1.0
    assert r["objects"] == len(np.unique(ds.scene))


def test_models_without_full_parts_are_scored_on_what_they_have(synthetic_data):
    ds = PartsDataset.from_dir(synthetic_data, "test", ("mask",))
    t = ds.targets
    outputs = {"rotation": np.eye(36, dtype=np.float32)[t["rotation_bin"]]}
    r = split_metrics(outputs, ds, BINNED)
    assert "full_part" not in r and "object_class_vote" not in r
    assert r["rotation"]["objects"]["share_under_10"] == 1.0


def test_served_accuracy_counts_only_segments_the_service_classifies(synthetic_data):
    ds = PartsDataset.from_dir(synthetic_data, "test", ("mask",))
    t = ds.targets
    ds.pixels[: len(ds) // 2] = MIN_PIXELS - 1  # the first half are slivers now
    small = ds.pixels < MIN_PIXELS
    full = np.eye(28, dtype=np.float32)[np.where(small, (t["full_part"] + 1) % 28, t["full_part"])]
    r = split_metrics({"full_part": full}, ds, BINNED)
    assert r["full_part"]["accuracy"] == pytest.approx(1 - small.mean())
    assert r["full_part_served"]["accuracy"] == 1.0 and r["full_part_served"]["count"] == (~small).sum()
    assert r["full_part_served"]["share_of_parts"] == pytest.approx((~small).mean())


def test_symmetry_aware_rotation_forgives_symmetric_flips(synthetic_data):
    ds = PartsDataset.from_dir(synthetic_data, "test", ("mask",))
    flipped = (ds.targets["rotation_bin"] + 18) % 36  # every answer 180 degrees off
    outputs = {"full_part": np.eye(28, dtype=np.float32)[ds.targets["full_part"]], "rotation": np.eye(36)[flipped]}
    orders = np.where(ds.scene % 3 == 0, CONTINUOUS, 2)  # two-fold, a third of the scenes continuous
    r = split_metrics(outputs, ds, BINNED, orders)
    assert r["rotation"]["parts"]["mean_error_degrees"] > 170
    sym = r["rotation"]["symmetry_aware"]
    assert sym["parts"]["mean_error_degrees"] <= 5.0 and sym["objects"]["share_under_10"] == 1.0
    assert sym["left_out_parts"] == (orders == CONTINUOUS).sum() and sym["parts"]["count"] == (orders == 2).sum()
    assert set(sym["objects_by_order"]) == {"continuous", "2"}


def test_part_vote_follows_the_parts(synthetic_data):
    ds = PartsDataset.from_dir(synthetic_data, "test", ("mask",))
    wrong_class = (np.asarray(FULL_TO_CLASS)[ds.targets["full_part"]] + 1) % len(CLASSES)
    # every part says "the first full part of the next class": the vote must pick the next class
    first_part = {c: FULL_TO_CLASS.index(c) for c in range(len(CLASSES))}
    full = np.eye(28, dtype=np.float32)[[first_part[c] for c in wrong_class]]
    r = split_metrics({"full_part": full}, ds, BINNED)
    assert r["object_class_vote"]["accuracy"] == 0.0
    cm = np.asarray(r["object_class_vote"]["confusion"]["matrix"])
    assert all(cm[i, (i + 1) % 8] == cm[i].sum() for i in range(8))


def test_parts_are_also_scored_as_answered_within_the_voted_class(synthetic_data):
    ds = PartsDataset.from_dir(synthetic_data, "test", ("mask",))
    truth = ds.targets["full_part"]
    classes = np.asarray(FULL_TO_CLASS)
    # Each part's head ranks a part of the next class first (0.35), its own part second (0.3); its class's other
    # parts share 0.25 and the rest 0.1: the class's share (0.55) wins the vote, and within it the own part.
    full = np.zeros((len(ds), 28))
    for row, part in enumerate(truth):
        own = np.flatnonzero(classes == classes[part])
        rest = np.flatnonzero(classes != classes[part])
        full[row, rest] = 0.1 / len(rest)
        full[row, own] = 0.25 / (len(own) - 1)
        full[row, part] = 0.3
        full[row, FULL_TO_CLASS.index((classes[part] + 1) % len(CLASSES))] += 0.35
    r = split_metrics({"full_part": full}, ds, BINNED)
    assert r["full_part"]["accuracy"] == 0.0
    assert r["object_class_vote"]["accuracy"] == 1.0
    assert r["full_part_answered"]["accuracy"] == 1.0


def test_evaluate_an_exported_model(synthetic_data, tmp_path):
    train(TrainConfig(data=str(synthetic_data), out=str(tmp_path / "run"), epochs=1, **TINY))
    model = tmp_path / "model.onnx"
    export_onnx(tmp_path / "run" / "ckpt.pt", model, name="eval-test", version="0")
    results = evaluate_split(model, synthetic_data, "test", tmp_path / "eval", symmetry=False)
    files = {p.name for p in (tmp_path / "eval").iterdir()}
    assert {"results.json", "report.md", "rotation_curve.png", "confusion_full_part.png"} <= files
    assert {"confusion_object_class_vote.png", "confusion_reduced_part.png", "confusion_object_class.png"} <= files
    saved = json.loads((tmp_path / "eval" / "results.json").read_text())
    assert saved["full_part"]["accuracy"] == results["full_part"]["accuracy"]
    assert np.asarray(saved["full_part"]["confusion"]["matrix"]).sum() == results["parts"]
    assert set(saved["rotation"]["per_class"]) == set(CLASSES)
    report = (tmp_path / "eval" / "report.md").read_text()
    assert "Object class by part vote" in report and "classified by the service" in report


@pytest.mark.skipif(not SAMPLE_FRAMES.is_dir(), reason="shared sample frames not present")
def test_evaluate_frames_through_the_pipeline(tiny_model_path, tmp_path):
    report = evaluate_frames(tiny_model_path, SAMPLE_FRAMES, tmp_path)
    assert report["frames"] == len(report["names"]) >= 1
    assert report["object_class"]["count"] == report["frames"]
    assert report["full_part"]["count"] + report["full_part"]["unclassified"] > 0
    assert (tmp_path / "frames.md").is_file() and (tmp_path / "frames_confusion_full_part.png").is_file()
