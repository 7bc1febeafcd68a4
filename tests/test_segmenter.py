"""Segment-mask corruption: labels are majority parts, corruptions do what they say."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from training.segmenter import SegmenterConfig, segment

LEG, SEAT, BACK = 1, 2, 3  # full-part index + 1, as in a rendered part_index


def _chair_image() -> np.ndarray:
    """A frontal chair-like part image: back, seat, two separate legs."""
    img = np.zeros((200, 200), dtype=np.int16)
    img[20:90, 50:150] = BACK
    img[90:110, 40:160] = SEAT
    img[110:190, 45:55] = LEG
    img[110:190, 145:155] = LEG
    return img


def _no_corruption(**kw) -> SegmenterConfig:
    return dataclasses.replace(SegmenterConfig.clean(), **kw)


def _check_invariants(parts: np.ndarray, segments: np.ndarray, labels: dict[int, int]) -> None:
    ids = set(np.unique(segments[segments > 0]).tolist())
    assert ids == set(labels)
    assert segments.dtype == np.uint16
    assert not (segments[parts == 0] > 0).any()  # segments stay on the object
    for sid, label in labels.items():
        counts = np.bincount(parts[segments == sid], minlength=parts.max() + 1)
        assert label == int(np.argmax(counts[1:])), "label must be the segment's majority part"


def test_clean_mode_gives_one_segment_per_part():
    parts = _chair_image()
    segments, labels = segment(parts, seed=0, config=SegmenterConfig.clean())
    _check_invariants(parts, segments, labels)
    assert sorted(labels.values()) == [LEG - 1, SEAT - 1, BACK - 1]
    for sid, label in labels.items():
        assert np.array_equal(segments == sid, parts == label + 1)  # both legs in one segment


@pytest.mark.parametrize("seed", range(12))
def test_default_corruption_keeps_majority_labels(seed):
    parts = _chair_image()
    segments, labels = segment(parts, seed=seed)
    _check_invariants(parts, segments, labels)
    assert len(labels) >= 1


def test_split_makes_each_leg_a_segment():
    parts = _chair_image()
    segments, labels = segment(parts, seed=0, config=_no_corruption(p_split_components=1.0))
    legs = [sid for sid, label in labels.items() if label == LEG - 1]
    assert len(legs) == 2
    assert {int((segments == sid).sum()) for sid in legs} == {800}


def test_cut_splits_large_parts_in_two():
    parts = _chair_image()
    segments, labels = segment(parts, seed=1, config=_no_corruption(p_cut=1.0, cut_min_pixels=5000))
    backs = [sid for sid, label in labels.items() if label == BACK - 1]
    assert len(backs) == 2 and sum(int((segments == s).sum()) for s in backs) == 7000


def test_merge_joins_a_small_part_with_its_neighbour():
    parts = _chair_image()
    config = _no_corruption(p_merge=1.0, merge_max_fraction=0.25)
    segments, labels = segment(parts, seed=0, config=config)
    _check_invariants(parts, segments, labels)
    assert len(labels) < 3
    assert (segments > 0).sum() == (parts > 0).sum()


def test_slivers_are_small_border_segments():
    parts = _chair_image()
    config = _no_corruption(p_slivers=1.0, max_slivers=4)
    sizes = []
    for seed in range(5):
        segments, labels = segment(parts, seed=seed, config=config)
        _check_invariants(parts, segments, labels)
        sizes += [int((segments == sid).sum()) for sid in labels]
    assert min(sizes) <= 30 and len(sizes) > 5 * 3


def test_ragged_borders_move_pixels_between_segments():
    parts = _chair_image()
    ragged, ragged_labels = segment(parts, seed=0, config=_no_corruption(p_ragged=1.0))
    _check_invariants(parts, ragged, ragged_labels)
    as_parts = np.zeros_like(parts)
    for sid, label in ragged_labels.items():
        as_parts[ragged == sid] = label + 1
    changed = (as_parts != parts) & (parts > 0)
    assert 0 < changed.sum() < 0.1 * (parts > 0).sum()


def test_drop_removes_segments_but_never_all():
    parts = _chair_image()
    kept = []
    for seed in range(10):
        segments, labels = segment(parts, seed=seed, config=_no_corruption(p_drop=0.6))
        _check_invariants(parts, segments, labels)
        kept.append(len(labels))
        assert BACK - 1 in labels.values()  # large segments (the back: 64% of the object) are kept
    assert min(kept) >= 1 and min(kept) < 3
    _, labels = segment(parts, seed=0, config=_no_corruption(p_drop=1.0))
    assert len(labels) == 1


def test_invalid_depth_is_left_out():
    parts = _chair_image()
    valid = np.ones(parts.shape, dtype=bool)
    valid[:, :100] = False
    segments, _ = segment(parts, seed=0, config=SegmenterConfig(), valid_depth=valid)
    assert not segments[:, :100].any()


def test_seeded_and_shuffled_ids():
    parts = _chair_image()
    a, la = segment(parts, seed=3)
    b, lb = segment(parts, seed=3)
    assert np.array_equal(a, b) and la == lb
    ids = set()
    for seed in range(5):
        ids |= set(segment(parts, seed=seed, config=SegmenterConfig.clean())[1])
    assert len(ids) > 3  # ids vary from frame to frame, unrelated to part indices
    empty, labels = segment(np.zeros((10, 10), np.int16), seed=0)
    assert labels == {} and not empty.any()
