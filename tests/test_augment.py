"""Training augmentation: crop jitter moves and scales samples as stated; mirror images; soft rotation targets."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from tests.test_train import write_synthetic_shards
from training.augment import jitter_crops, jitter_indices, mirror_crops, mirror_rotation, soft_rotation_targets
from training.data_engine import load_split
from training.net import NetConfig
from training.part_dataset import PartsDataset
from training.train import TrainConfig, head_losses


def _dot(size: int = 96, row: int = 40, col: int = 50) -> np.ndarray:
    raw = np.zeros((1, 2, size, size), np.float32)
    raw[0, :, row, col] = (2.0, 0.5)
    return raw


def test_no_jitter_is_the_identity():
    raw = np.random.default_rng(0).random((3, 6, 96, 96)).astype(np.float32)
    out = jitter_crops(raw, np.random.default_rng(1), 0.0, 0.0)
    assert np.array_equal(out, raw) and out is not raw


def test_a_shift_moves_the_content_by_that_many_pixels():
    rows, inside = jitter_indices(96, np.array([3.0, -2.0]), np.array([1.0, 1.0]))
    assert np.array_equal(rows[0, 3:], np.arange(93)) and not inside[0, :3].any() and inside[0, 3:].all()
    assert np.array_equal(rows[1, :94], np.arange(2, 96)) and not inside[1, 94:].any()


def test_a_zoom_scales_about_the_centre_and_fills_outside_with_zero():
    raw = np.ones((1, 1, 96, 96), np.float32)
    rows, inside = jitter_indices(96, np.array([0.0]), np.array([0.5]))
    kept = np.flatnonzero(inside[0])  # half size, centred: the whole crop squeezed into rows 24-71
    assert kept.min() == 24 and kept.max() == 71 and rows[0, kept].min() == 0 and rows[0, kept].max() >= 94
    rows, inside = jitter_indices(96, np.array([0.0]), np.array([2.0]))
    assert inside[0].all() and rows[0].min() == 24 and rows[0].max() == 71  # the centre half, doubled
    # zooming out leaves a zero border, never wraps content around
    rng = np.random.default_rng(0)
    out = jitter_crops(raw, rng, 0.0, 1.0)
    assert set(np.unique(out)) <= {0.0, 1.0}


def test_jitter_draws_each_sample_its_own_shift_within_the_bound():
    raw = np.repeat(_dot(), 64, axis=0)
    out = jitter_crops(raw, np.random.default_rng(3), 4.0, 0.0)
    where = np.array([np.argwhere(o[0])[0] for o in out])  # the dot stays inside: 4 px from 40, 50
    assert np.abs(where - [40, 50]).max() <= 4
    assert len({tuple(w) for w in where}) > 10


def test_an_aspect_jitter_stretches_rows_against_columns():
    raw = np.zeros((1, 1, 96, 96), np.float32)
    raw[0, 0, 28:68, 28:68] = 1.0  # a 40 x 40 square about the centre
    out = jitter_crops(np.repeat(raw, 32, axis=0), np.random.default_rng(0), 0.0, 0.0, 0.3)
    heights = (out[:, 0].sum(axis=1) > 0).sum(axis=1)  # rows the square covers
    widths = (out[:, 0].sum(axis=2) > 0).sum(axis=1)
    ratio = heights / widths
    assert ratio.min() < 0.9 and ratio.max() > 1.1 and (ratio <= 1.3 * 1.05).all() and (ratio >= 1 / 1.3 / 1.05).all()
    assert np.array_equal(jitter_crops(raw, np.random.default_rng(0), 0.0, 0.0, 0.0), raw)


def test_a_mirror_image_reverses_columns_and_the_camera_x_of_normals():
    raw = np.random.default_rng(0).random((3, 3, 96, 96)).astype(np.float32)  # channels: mask, normal_x, normal_y
    out = mirror_crops(raw.copy(), np.array([True, False, True]), normal_x=1)
    assert np.array_equal(out[1], raw[1])
    assert np.array_equal(out[0, 0], raw[0, 0, :, ::-1]) and np.array_equal(out[2, 2], raw[2, 2, :, ::-1])
    assert np.array_equal(out[0, 1], -raw[0, 1, :, ::-1])
    assert mirror_rotation(np.array([0.0, 90.0, 180.0, 350.0])).tolist() == [180.0, 90.0, 0.0, 190.0]


def test_the_dataset_mirrors_half_a_batch_with_its_rotation_targets(tmp_path):
    arrays = load_split(write_synthetic_shards(tmp_path, {"train": 8}), "train")
    plain = PartsDataset(arrays, ("mask", "intensity"))
    mirrored = PartsDataset(arrays, ("mask", "intensity"), mirror=True, seed=3)
    idx = list(range(len(plain)))
    flags = mirrored.mirrored(idx)
    assert 0 < flags.sum() < len(idx) and np.array_equal(flags, mirrored.mirrored(idx))
    x, targets = mirrored[idx]
    x0, targets0 = plain[idx]
    assert torch.equal(x[~flags], x0[~flags]) and torch.equal(x[flags], x0[flags].flip(-1))
    expected = np.where(flags, (180.0 - targets0["rotation"].numpy()) % 360.0, targets0["rotation"].numpy())
    assert np.allclose(targets["rotation"].numpy(), expected)
    assert np.array_equal(targets["rotation_bin"].numpy(), np.floor(expected / 10).astype(np.int64) % 36)
    assert torch.equal(targets["full_part"], targets0["full_part"])


def test_the_dataset_jitters_reproducibly_per_epoch(tmp_path):
    arrays = load_split(write_synthetic_shards(tmp_path, {"train": 8}), "train")
    plain = PartsDataset(arrays, ("mask", "intensity"))
    jittered = PartsDataset(arrays, ("mask", "intensity"), jitter=(4.0, 0.1), seed=7)
    idx = [0, 1, 2, 3]
    first = jittered.inputs(idx)
    assert not np.array_equal(first, plain.inputs(idx))
    assert np.array_equal(first, jittered.inputs(idx))  # the same epoch draws the same jitter
    jittered.set_epoch(1)
    assert not np.array_equal(first, jittered.inputs(idx))
    assert np.array_equal(jittered.raw(idx), plain.raw(idx))  # statistics are taken unjittered


def test_soft_rotation_targets_peak_at_the_true_bin_and_wrap_around():
    soft = soft_rotation_targets(torch.tensor([5.0, 10.0, 359.0]), 36, 5.0)
    assert torch.allclose(soft.sum(1), torch.ones(3))
    assert soft[0].argmax() == 0 and torch.isclose(soft[0, 1], soft[0, 35])  # centred in bin 0
    assert torch.isclose(soft[1, 0], soft[1, 1]) and soft[1, 0] > 0.45  # on the 0/1 edge: split
    assert soft[2].argmax() == 35 and soft[2, 0] > soft[2, 34]  # 359 deg is next to bin 0


def test_soft_targets_change_the_rotation_loss_only_when_asked():
    cfg = NetConfig(in_channels=1, heads=("rotation",))
    logits = {"rotation": torch.randn(4, 36)}
    targets = {
        "rotation": torch.tensor([5.0, 95.0, 185.0, 355.0]),
        "rotation_bin": torch.tensor([0, 9, 18, 35]),
        "rotation_weight": torch.ones(4),  # every part of one of the 8 classes
    }
    hard = head_losses(logits, targets, cfg)["rotation"]
    assert torch.isclose(hard, torch.nn.functional.cross_entropy(logits["rotation"], targets["rotation_bin"]))
    assert not torch.isclose(head_losses(logits, targets, cfg, rotation_sigma=5.0)["rotation"], hard)


def test_negative_augmentation_settings_are_refused():
    with pytest.raises(ValueError, match="jitter_shift"):
        TrainConfig(data="x", jitter_shift=-1)
