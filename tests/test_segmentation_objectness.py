"""The segmenter's learned objectness (``service.segmentation.objectness``) and its fit (``training.merge_fit``)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from service.segmentation import SegmenterParams, _check_depth, rule_objects, segment_frame
from service.segmentation.objectness import FEATURES, default_trees, object_features
from service.segmentation.scoring import object_ids, score_objects
from service.segmentation.trees import BoostedTrees
from tests.test_segmentation import BOX, INTR, noisy, render
from tests.test_segmentation_merge import _write_frame

#: A second box, beside BOX on the floor.
OTHER = ((0.5, 1.6, 0.0), (0.8, 1.9, 0.25))


def stump(feature: str, threshold: float, low: float, high: float) -> BoostedTrees:
    """One tree of one split: log-odds ``low`` when ``feature`` <= ``threshold``, else ``high``."""
    tree = {"feature": [FEATURES.index(feature), -1, -1], "threshold": [threshold, -2.0, -2.0]}
    tree |= {"left": [1, -1, -1], "right": [2, -1, -1], "value": [0.0, low, high]}
    data = {"features": list(FEATURES), "init": 0.0, "rate": 1.0, "depth": 1, "trees": [tree]}
    return BoostedTrees.from_dict(data, FEATURES, "objectness")


def test_features_measure_each_object():
    depth, _ = render([BOX, OTHER])
    params = SegmenterParams()
    grid, planes, count, labels = rule_objects(_check_depth(noisy(depth), params), INTR, params)
    x = object_features(grid, labels, count, planes, np.zeros(count + 1), params)
    assert x.shape == (count, len(FEATURES)) == (2, len(FEATURES)) and np.isfinite(x).all()
    f = {name: x[:, k] for k, name in enumerate(FEATURES)}
    pixels = np.bincount(labels.ravel(), weights=grid.pixel_count.ravel())[1:]
    assert np.allclose(f["log_pixels"], np.log(pixels))
    assert np.allclose(f["top_m"], [BOX[1][2], OTHER[1][2]], atol=0.03)  # heights above the floor
    assert (f["bottom_m"] < 0.06).all() and (f["near_support"] < 0.5).all()  # they stand on it, rise off it
    assert ((f["log_neighbour_ratio"] >= 0) & (f["outline_share"] == 0)).all()  # mid-frame; BOX the larger
    assert ((f["fill"] > 0) & (f["fill"] <= 1) & (f["top_row_share"] < f["bottom_row_share"])).all()


@pytest.mark.parametrize(
    ("trees", "threshold", "found"),
    [
        (stump("top_m", 0.27, -6.0, 6.0), 0.5, [1]),  # only the taller box (BOX is 0.35 m high, OTHER 0.25)
        (stump("top_m", 0.27, 6.0, 6.0), 0.5, [1, 2]),  # the trees keep both
        (stump("top_m", 0.27, -6.0, -6.0), 0.0, [1, 2]),  # the objectness off
    ],
)
def test_objects_under_the_threshold_are_dropped(trees, threshold, found):
    depth, which = render([BOX, OTHER])
    params = SegmenterParams(min_object_probability=threshold)
    seg = segment_frame(noisy(depth), INTR, params, objectness_trees=trees)
    assert len(seg.objects) == len(found)
    for box in (1, 2):
        scores = score_objects(object_ids(seg.segments, seg.objects), (which == box).astype(np.int32))
        assert scores.found == (box in found)
    assert seg.segments.max() == sum(len(ids) for ids in seg.objects)  # ids renumbered 1..N


def test_the_shipped_trees_keep_boxes_on_a_floor():
    trees = default_trees()
    assert trees.features == FEATURES and trees.feature.shape[0] > 1
    assert SegmenterParams().min_object_probability > 0  # on by default
    depth, which = render([BOX, OTHER])
    seg = segment_frame(noisy(depth), INTR)
    assert score_objects(object_ids(seg.segments, seg.objects), which).found == 2


def test_fit_objectness_cli_labels_whole_objects_and_writes_trees_the_segmenter_loads(tmp_path):
    from service.frame_folders import list_frames
    from training.cli import app
    from training.merge_fit import frame_objects

    frames = tmp_path / "frames"
    frames.mkdir()
    depth, which = render([BOX, OTHER])
    _write_frame(frames, "two-boxes", noisy(depth), which)  # two whole objects
    _write_frame(frames, "one-box", noisy(depth, 1), which == 1)  # the second box is no object of the truth
    x, whole = frame_objects(list_frames(frames)[1], SegmenterParams())
    assert x.shape == (2, len(FEATURES)) and whole.tolist() == [True, True]
    x, whole = frame_objects(list_frames(frames)[0], SegmenterParams())
    assert whole.tolist() == [True, False]
    out = tmp_path / "trees.json"
    args = ["fit-objectness", "--frames", str(frames), "--out", str(out), "--trees", "3", "--min-leaf", "1"]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    assert "4 objects (3 whole objects)" in result.output
    trees = BoostedTrees.from_dict(json.loads(out.read_text()), FEATURES, "objectness")
    assert trees.feature.shape[0] == 3
    with pytest.raises(ValueError, match="objectness trees are for features"):
        BoostedTrees.from_dict(json.loads(out.read_text()) | {"features": ["x"]}, FEATURES, "objectness")
