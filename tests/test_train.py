"""Training loop on small synthetic shards written in the dataset's exact shard format."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from service.crops import CROP_SIZE, ObjectCrop, normalise, part_inputs
from service.labels import CLASS_PARTS, CLASSES, FULL_PART_INDEX
from training.part_dataset import PartsDataset
from training.train import TrainConfig, lr_sweep, read_checkpoint, train

SPLITS = {"train": 48, "val": 16, "test": 16}
#: A small, fast network for tests.
TINY = {"conv_channels": (4, 8), "hidden": 32, "batch_size": 32, "stat_samples": 200, "threads": 1}


def write_synthetic_shards(root: Path, scenes: dict[str, int] = SPLITS, seed: int = 0, per_shard: int = 20) -> Path:
    """Write ``root/shards/{split}-{k:05d}.npz`` and ``root/manifest.json`` in the dataset's format.

    Learnable on purpose: a part's mask is a block at a grid cell fixed by its full-part label, the
    intensity encodes the class and the depth ramp and normals encode the rotation.
    """
    rng = np.random.default_rng(seed)
    (root / "shards").mkdir(parents=True, exist_ok=True)
    v, u = np.mgrid[0:CROP_SIZE, 0:CROP_SIZE].astype(np.float32) / CROP_SIZE - 0.5
    for split, n in scenes.items():
        for k, start in enumerate(range(0, n, per_shard)):
            s_count = min(per_shard, n - start)
            dense = np.zeros((s_count, 5, CROP_SIZE, CROP_SIZE), np.float32)
            obj = np.zeros((s_count, CROP_SIZE, CROP_SIZE), bool)
            masks, p_scene, p_label, p_seg, p_pix = [], [], [], [], []
            cls = rng.integers(0, len(CLASSES), s_count)
            rot = rng.uniform(0, 360, s_count).astype(np.float32)
            for s in range(s_count):
                name = CLASSES[cls[s]]
                for j, part in enumerate(CLASS_PARTS[name]):
                    full = FULL_PART_INDEX[f"{name}.{part}"]
                    row, col = divmod(full, 7)
                    m = np.zeros((CROP_SIZE, CROP_SIZE), bool)
                    m[row * 24 + 2 : row * 24 + 22, col * 13 + 2 : col * 13 + 12] = True
                    masks.append(m)
                    p_scene.append(s)
                    p_label.append(full)
                    p_seg.append(j + 1)
                    p_pix.append(int(m.sum()))
                    obj[s] |= m
                r = np.deg2rad(rot[s])
                dense[s, 0] = obj[s] * (0.2 + 0.08 * cls[s])
                dense[s, 1] = obj[s] * 0.1 * (np.cos(r) * u + np.sin(r) * v)
                dense[s, 2:5] = obj[s] * np.array([np.sin(r), np.cos(r), -1.0], np.float32)[:, None, None] / 1.5
            np.savez_compressed(
                root / "shards" / f"{split}-{k:05d}.npz",
                dense=dense.astype(np.float16),
                object_mask=obj,
                part_masks=np.stack(masks),
                part_scene=np.asarray(p_scene, np.int32),
                part_label=np.asarray(p_label, np.int16),
                part_segment_id=np.asarray(p_seg, np.int32),
                part_pixels=np.asarray(p_pix, np.int32),
                scene_class=cls.astype(np.int16),
                scene_rotation=rot,
                scene_instance=np.asarray([f"{CLASSES[c]}/{i:03d}" for i, c in enumerate(cls)]),
                scene_seed=np.arange(start, start + s_count, dtype=np.int64),
            )
    (root / "manifest.json").write_text(json.dumps({"data_hash": f"synthetic-{seed}"}))
    return root


@pytest.fixture(scope="session")
def synthetic_data(tmp_path_factory) -> Path:
    return write_synthetic_shards(tmp_path_factory.mktemp("data"))


def _weights(ckpt: Path, key: str = "best_model") -> dict[str, torch.Tensor]:
    return read_checkpoint(ckpt)[key]


def test_parts_dataset_targets_follow_the_scene(synthetic_data):
    ds = PartsDataset.from_dir(synthetic_data, "train", ("mask", "intensity"))
    x, y = ds[5]
    assert x.shape == (2, CROP_SIZE, CROP_SIZE)
    # mask channel: 2 on the part, 1 on the rest of the object, 0 elsewhere
    assert set(torch.unique(x[0]).tolist()) == {0.0, 1.0, 2.0}
    assert ds.targets["object_class"][5] == ds.targets["object_class"][ds.scene == ds.scene[5]][0]
    assert y["rotation_bin"] == int(y["rotation"] // 10)
    mean, scale = ds.statistics(samples=50)
    assert mean.shape == scale.shape == (2,) and np.all(scale > 0)


def test_parts_dataset_matches_the_serving_functions(synthetic_data):
    """Inputs are ``part_inputs`` of the stored crop, normalised exactly like ``service.crops.normalise``."""
    channels = ("mask", "intensity", "depth", "normal_x", "normal_y", "normal_z")
    ds = PartsDataset.from_dir(synthetic_data, "val", channels)
    ds.mean, ds.scale = ds.statistics(samples=100)
    rows = np.flatnonzero(ds.scene == ds.scene[7])  # every part of one object
    crop = ObjectCrop(
        dense=ds.dense[ds.scene[7]].astype(np.float32), object_mask=ds.object_mask[ds.scene[7]],
        part_masks=ds.part_masks[rows], segment_ids=ds.segment_id[rows], box=(0, 0, CROP_SIZE),
    )  # fmt: skip
    expected = normalise(part_inputs(crop, channels), ds.mean, ds.scale)
    x, y = ds[rows.tolist()]
    assert np.array_equal(x.numpy(), expected)
    assert torch.equal(ds[int(rows[1])][0], x[1]) and y["full_part"].shape == (len(rows),)


def test_training_learns_and_checkpoints(synthetic_data, tmp_path):
    cfg = TrainConfig(data=str(synthetic_data), out=str(tmp_path), epochs=6, lr=3e-3, **TINY)
    summary = train(cfg)
    state = read_checkpoint(tmp_path / "ckpt.pt")
    assert {"model", "best_model", "optimizer", "scheduler", "mean", "scale", "config"} <= set(state)
    assert state["epoch"] == summary["epochs"] == 6 and summary["stopped"] == "epochs"
    assert state["data_hash"] == "synthetic-0"
    history = [json.loads(line) for line in (tmp_path / "log.jsonl").read_text().splitlines()]
    assert len(history) == 6 and history[-1]["train_loss"] < history[0]["train_loss"]
    # chance is 1/8 for the class (coded in the intensity) and 1/28 for the part
    assert max(h["val_object_class"] for h in history) > 0.9
    assert max(h["val_full_part"] for h in history) > 0.15
    assert summary["best_val_loss"] == min(h["val_loss"] for h in history)
    assert state["history"] == history  # the checkpoint (loaded weights_only) keeps the same records
    assert (tmp_path / "curves.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_training_is_reproducible_and_resumable(synthetic_data, tmp_path):
    """Two epochs in one go equal one epoch, then a resumed second one, bit for bit (same seed)."""
    base = dict(data=str(synthetic_data), epochs=2, **TINY)
    whole = train(TrainConfig(out=str(tmp_path / "a"), **base))
    train(TrainConfig(out=str(tmp_path / "b"), **(base | {"epochs": 1})))
    resumed = train(TrainConfig(out=str(tmp_path / "b"), **base), resume=True)
    assert resumed["epochs"] == 2 and whole["weights_sha256"] == resumed["weights_sha256"]
    a, b = (_weights(tmp_path / d / "ckpt.pt", "model") for d in "ab")
    assert all(torch.equal(a[key], b[key]) for key in a)
    differs = train(TrainConfig(out=str(tmp_path / "c"), **(base | {"seed": 1})))
    assert differs["weights_sha256"] != whole["weights_sha256"]


def test_augmented_training_is_reproducible_and_changes_the_run(synthetic_data, tmp_path):
    base = dict(data=str(synthetic_data), epochs=2, **TINY)
    augment = {"jitter_shift": 3.0, "jitter_zoom": 0.1, "rotation_sigma": 5.0}
    runs = [train(TrainConfig(out=str(tmp_path / d), **(base | augment))) for d in "ab"]
    plain = train(TrainConfig(out=str(tmp_path / "c"), **base))
    assert runs[0]["weights_sha256"] == runs[1]["weights_sha256"] != plain["weights_sha256"]
    assert read_checkpoint(tmp_path / "a" / "ckpt.pt")["config"]["jitter_shift"] == 3.0
    mirrored = train(TrainConfig(out=str(tmp_path / "d"), **(base | augment | {"mirror": True, "jitter_aspect": 0.15})))
    assert mirrored["weights_sha256"] not in (runs[0]["weights_sha256"], plain["weights_sha256"])


def test_time_limit_stops_gracefully(synthetic_data, tmp_path):
    cfg = TrainConfig(data=str(synthetic_data), out=str(tmp_path), epochs=50, time_limit_min=1e-4, **TINY)
    summary = train(cfg)
    assert summary["stopped"] == "time_limit" and summary["epochs"] == 1
    assert math.isfinite(read_checkpoint(tmp_path / "ckpt.pt")["best_val"])


def test_regression_rotation_head(synthetic_data, tmp_path):
    cfg = TrainConfig(
        data=str(synthetic_data), out=str(tmp_path), epochs=1, heads=("full_part", "rotation"),
        rotation_mode="regression", **TINY,
    )  # fmt: skip
    summary = train(cfg)
    assert math.isfinite(summary["best_val_loss"])
    history = json.loads((tmp_path / "log.jsonl").read_text().splitlines()[0])
    assert 0 <= history["val_loss_rotation"] <= 1  # angular error / 180
    assert 0 <= history["val_rotation_error"] <= 180


def test_lr_sweep_picks_the_lowest_validation_loss(synthetic_data, tmp_path):
    cfg = TrainConfig(data=str(synthetic_data), out=str(tmp_path), **TINY)
    result = lr_sweep(cfg, lrs=(1e-2, 1e-6))
    saved = json.loads((tmp_path / "sweep.json").read_text())
    assert saved["best_lr"] == result["best_lr"]
    losses = {r["lr"]: r["best_val_loss"] for r in result["runs"]}
    assert result["best_lr"] == min(losses, key=losses.get)
    assert (tmp_path / "sweep" / "lr-1e-02" / "ckpt.pt").is_file()


def test_bad_config_is_refused():
    with pytest.raises(ValueError, match="optimizer"):
        TrainConfig(data="x", optimizer="rmsprop")
    with pytest.raises(ValueError, match="unknown input group"):
        TrainConfig(data="x", inputs=("colour",)).net_config()
