"""The segmenter's learned merge (``service.segmentation.merge``) and its fit (``training.merge_fit``)."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from service.segmentation import SegmenterParams, segment_frame
from service.segmentation.merge import FEATURES, default_trees
from service.segmentation.scoring import object_ids, score_objects
from service.segmentation.trees import BoostedTrees
from tests.test_segmentation import BOX, INTR, TABLE, _real_frame, noisy, render

#: A box behind BOX and beside it, 4 cm apart in 3-D: two objects the depth jump between them separates.
BOX_BEHIND = ((0.24, 2.4, 0.0), (0.6, 2.8, 0.3))
OFF = 2.0  # merge_min_probability above 1: the learned merge off


def merge_trees(data: dict) -> BoostedTrees:
    return BoostedTrees.from_dict(data, FEATURES, "merge")


def stump(feature: str, threshold: float, low: float, high: float) -> dict:
    """One tree of one split: ``low`` when ``feature`` <= ``threshold``, else ``high`` (log-odds)."""
    tree = {"feature": [FEATURES.index(feature), -1, -1], "threshold": [threshold, -2.0, -2.0]}
    tree |= {"left": [1, -1, -1], "right": [2, -1, -1], "value": [0.0, low, high]}
    return {"features": list(FEATURES), "init": 0.0, "rate": 1.0, "depth": 1, "trees": [tree]}


def test_trees_give_the_sigmoid_of_their_leaves_and_round_trip():
    trees = merge_trees(stump("gap_m", 0.1, 4.0, -4.0))
    x = np.zeros((2, len(FEATURES)))
    x[:, FEATURES.index("gap_m")] = [0.05, 0.2]
    assert np.allclose(trees.probability(x), 1 / (1 + np.exp([-4.0, 4.0])))
    again = merge_trees(json.loads(json.dumps(trees.to_dict())))
    assert np.array_equal(again.probability(x), trees.probability(x))


@pytest.mark.parametrize(
    "spoil",
    [
        lambda d: d.update(features=d["features"][:-1]),  # trees for other features
        lambda d: d["trees"][0]["left"].__setitem__(0, 7),  # a child that does not exist
        lambda d: d["trees"][0]["threshold"].__setitem__(0, float("nan")),
        lambda d: d.pop("trees"),
        lambda d: d["trees"][0].pop("value"),
    ],
)
def test_malformed_trees_are_refused(spoil):
    data = stump("gap_m", 0.1, 4.0, -4.0)
    spoil(data)
    with pytest.raises(ValueError, match="merge trees"):
        merge_trees(data)


@pytest.mark.parametrize(
    ("trees", "threshold", "objects"),
    [
        (stump("gap_m", 0.1, 6.0, -6.0), 0.5, 1),  # near in 3-D: one object
        (stump("gap_m", 0.1, -6.0, 6.0), 0.5, 2),  # the trees say apart
        (stump("gap_m", 0.1, 6.0, -6.0), OFF, 2),  # the merge off
    ],
)
def test_two_boxes_join_when_the_trees_give_their_pair_the_threshold(trees, threshold, objects):
    depth, which = render([BOX, BOX_BEHIND])
    params = SegmenterParams(merge_min_probability=threshold)
    seg = segment_frame(noisy(depth), INTR, params, merge=merge_trees(trees))
    assert len(seg.objects) == objects
    largest = object_ids(seg.segments, seg.objects) == 1
    assert (largest[which == 2].mean() > 0.8) == (objects == 1)  # the box behind is in the first object or not
    assert "merge" in seg.timings_ms


def test_the_shipped_trees_keep_two_boxes_apart_and_join_the_real_office_chair():
    trees = default_trees()
    assert trees.features == FEATURES and trees.feature.shape[0] > 1
    depth, which = render([BOX, ((0.5, 1.6, 0.0), (0.8, 1.9, 0.25))])
    seg = segment_frame(noisy(depth), INTR)
    assert score_objects(object_ids(seg.segments, seg.objects), which).found == 2
    # The office chair seen from behind: base and seat meet nowhere in view. With the overhang rule off the
    # learned merge alone joins seat, back and base (test_segmentation: with both off, two pieces).
    z, intr, _ = _real_frame("pcl-office-chair")
    labelled = cv2.imread("tests/data/real/pcl-office-chair.segments.png", cv2.IMREAD_UNCHANGED) > 0
    seg = segment_frame(z, intr, SegmenterParams(overhang_gap_m=0.0))
    assert score_objects(object_ids(seg.segments, seg.objects), labelled.astype(np.int32)).found == 1


def _write_frame(folder, name: str, depth_m: np.ndarray, instances: np.ndarray) -> None:
    cv2.imwrite(str(folder / f"{name}.rgb.png"), np.zeros(depth_m.shape, np.uint8))
    cv2.imwrite(str(folder / f"{name}.depth.png"), np.round(depth_m * 1000).astype(np.uint16))
    cv2.imwrite(str(folder / f"{name}.instances.png"), instances.astype(np.uint16))
    options = {"fx": INTR.fx, "fy": INTR.fy, "cx": INTR.cx, "cy": INTR.cy, "depth_scale": 1000}
    (folder / f"{name}.json").write_text(json.dumps(options))


@pytest.fixture
def cut_table(tmp_path):
    """A frame folder: a table that a slim pole in front cuts in two (instance 1) and the pole (instance 2)."""
    pole = ((-0.03, 1.5, 0.0), (0.03, 1.56, 1.6))  # about 5 patches wide: the halves are candidates
    depth, which = render([*TABLE, pole])
    instances = np.isin(which, range(1, len(TABLE) + 1)) + 2 * (which == len(TABLE) + 1)
    _write_frame(tmp_path, "cut-table", noisy(depth), instances)
    return tmp_path


def test_pairs_are_labelled_one_object_when_both_lie_on_one_truth_object(cut_table):
    from service.frame_folders import list_frames
    from training.merge_fit import frame_pairs

    # Without the hidden-halves rule the table's halves either side of the pole are objects of their own.
    x, same = frame_pairs(list_frames(cut_table)[0], SegmenterParams(hidden_gap_m=0.0))
    assert x.shape == (len(same), len(FEATURES)) and np.isfinite(x).all()
    assert same.sum() == 1 and (~same).sum() >= 2  # the halves; each half with the pole


def test_fit_reproduces_scikit_learn_and_learns_a_rule():
    from training.merge_fit import fit_trees

    rng = np.random.default_rng(0)
    x = rng.uniform(0, 1, (600, len(FEATURES)))
    y = (x[:, FEATURES.index("gap_m")] < 0.3) & (x[:, FEATURES.index("level_a")] > 0.4)
    trees = fit_trees(x, y, trees=30, depth=3)  # raises unless it gives scikit-learn's probabilities
    probe = np.full((2, len(FEATURES)), 0.5)
    probe[:, FEATURES.index("gap_m")] = [0.1, 0.9]
    p = trees.probability(probe)
    assert p[0] > 0.8 and p[1] < 0.2
    with pytest.raises(ValueError, match="both"):
        fit_trees(x, np.zeros(len(x), bool))


def test_fit_merge_cli_writes_trees_the_segmenter_loads(tmp_path):
    from training.cli import app

    frames = tmp_path / "frames"
    frames.mkdir()
    depth, which = render([BOX, BOX_BEHIND])
    _write_frame(frames, "one-object", noisy(depth), which > 0)  # truth: the two boxes are one object
    _write_frame(frames, "two-objects", noisy(depth, 1), which)
    out = tmp_path / "trees.json"
    result = CliRunner().invoke(app, ["fit-merge", "--frames", str(frames), "--out", str(out), "--trees", "5"])
    assert result.exit_code == 0, result.output
    trees = merge_trees(json.loads(out.read_text()))
    assert trees.feature.shape[0] == 5
    missing = CliRunner().invoke(app, ["fit-merge", "--frames", str(tmp_path / "nowhere"), "--out", str(out)])
    assert missing.exit_code != 0 and "not a folder of frames" in missing.output


def test_the_merge_reports_how_nearly_each_object_joined_a_neighbour():
    from service.segmentation import _check_depth, rule_objects
    from service.segmentation.merge import merge_objects

    depth, _ = render([BOX, BOX_BEHIND])
    params = SegmenterParams()
    grid, planes, count, labels = rule_objects(_check_depth(noisy(depth), params), INTR, params)
    assert count == 2
    apart = merge_trees(stump("gap_m", 0.1, -1.0, -1.0))  # every pair: sigmoid(-1), under the threshold
    n, merged, denied = merge_objects(grid, labels, count, planes, apart, 0.5)
    assert n == 2 and np.array_equal(merged, labels)
    assert denied[1:] == pytest.approx([1 / (1 + np.e)] * 2) and denied[0] == 0
    joined = merge_trees(stump("gap_m", 0.1, 6.0, 6.0))
    n, merged, denied = merge_objects(grid, labels, count, planes, joined, 0.5)
    assert n == 1 and (merged[labels > 0] == 1).all() and not denied.any()  # nothing left apart
