"""Fit the segmenter's learned steps on frames with per-pixel object truth: the merge of neighbouring objects
(``service.segmentation.merge``) and the objectness of each object (``service.segmentation.objectness``).

Every frame of the given folders (``part-train generate --frames``: ``NAME.instances.png`` object ids) is
segmented up to the objects of the rules (``service.segmentation.rule_objects``, with ``params``). For the merge,
each pair of neighbouring objects gets :func:`service.segmentation.merge.pair_features` and the label "one object":
both objects' majority truth id (over their patches' centre pixels) is the same object, holding more than half of
each. For the objectness, the rules' objects go through the learned merge first (the shipped trees, at ``params``'
threshold), and each object gets :func:`service.segmentation.objectness.object_features` and the label "a whole
object": it matches a truth object at IoU >= 0.5 over the patches' centre pixels. A scikit-learn
``GradientBoostingClassifier`` (log-loss, shallow trees) is fitted on them and exported as
:class:`~service.segmentation.trees.BoostedTrees`, checked to give scikit-learn's probabilities.

Fit on frames of instances seen in training (a validation split: ``--scenes 0 --val-scenes N``), never on the
test split the mask-free evaluation scores.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from service.camera import depth_to_metres
from service.frame_folders import list_frames, load_options
from service.options import parse_options
from service.segmentation import SegmenterParams, _check_depth, objectness, rule_objects
from service.segmentation.merge import FEATURES, default_trees, merge_objects, pair_features
from service.segmentation.scoring import iou_of_overlap, overlap_by_id
from service.segmentation.trees import BoostedTrees
from training.segmentation_eval import MATCH_IOU

#: The features of each kind of trees.
_FEATURES = {"merge": FEATURES, "objectness": objectness.FEATURES}


def _rule_objects_and_truth(files, params: SegmenterParams):
    """(grid, planes, count, labels, truth at the patches' centre pixels) of one frame; None without instance truth."""
    truth_png = files.folder / f"{files.name}.instances.png"
    if not truth_png.is_file():
        return None
    options = parse_options({k: v for k, v in load_options(files).items() if k != "objects"})
    depth = cv2.imread(str(files.depth), cv2.IMREAD_UNCHANGED)
    z = _check_depth(depth_to_metres(depth, options.depth_scale), params)
    grid, planes, count, labels = rule_objects(z, options.intrinsics(), params)
    s = params.patch_px
    truth = cv2.imread(str(truth_png), cv2.IMREAD_UNCHANGED).astype(np.int64)
    centre = truth[s // 2 :: s, s // 2 :: s][: labels.shape[0], : labels.shape[1]]
    return grid, planes, count, labels, centre


def frame_pairs(files, params: SegmenterParams) -> tuple[np.ndarray, np.ndarray] | None:
    """(features (P, F), labels (P,) bool) of one frame's candidate pairs; None without instance truth."""
    found = _rule_objects_and_truth(files, params)
    if found is None:
        return None
    grid, planes, count, labels, centre = found
    if count < 2 or not planes:
        return None
    pairs, x = pair_features(grid, labels, count, planes[0])
    if len(pairs) == 0:
        return None
    counts = overlap_by_id(labels, centre)  # (count + 1, truth ids + 1) patches of each object on each truth id
    major, share = counts.argmax(axis=1), counts.max(axis=1) / np.maximum(counts.sum(axis=1), 1)
    a, b = pairs[:, 0], pairs[:, 1]
    same = (major[a] == major[b]) & (major[a] > 0) & (share[a] > 0.5) & (share[b] > 0.5)
    return x, same


def frame_objects(files, params: SegmenterParams) -> tuple[np.ndarray, np.ndarray] | None:
    """(features (N, F), labels (N,) bool) of one frame's objects after the learned merge; None without instance
    truth, objects or a ground plane."""
    found = _rule_objects_and_truth(files, params)
    if found is None:
        return None
    grid, planes, count, labels, centre = found
    count, labels, denied = merge_objects(grid, labels, count, planes, default_trees(), params.merge_min_probability)
    if count == 0 or not planes:
        return None
    iou = iou_of_overlap(overlap_by_id(labels, centre))  # (count + 1, truth ids + 1), over patches
    whole = iou[1:, 1:].max(axis=1, initial=0.0) >= MATCH_IOU
    return objectness.object_features(grid, labels, count, planes, denied, params), whole


def collect(folders: list[Path], params: SegmenterParams, kind: str = "merge") -> tuple[np.ndarray, np.ndarray]:
    """Features and labels of every frame of ``folders``: of pairs (``kind`` "merge") or objects ("objectness")."""
    per_frame = frame_pairs if kind == "merge" else frame_objects
    xs, ys = [np.zeros((0, len(_FEATURES[kind])))], [np.zeros(0, bool)]
    for folder in folders:
        for files in list_frames(folder):
            found = per_frame(files, params)
            if found is not None:
                xs.append(found[0])
                ys.append(found[1])
    return np.concatenate(xs), np.concatenate(ys)


def fit_trees(
    x: np.ndarray,
    y: np.ndarray,
    trees: int = 150,
    depth: int = 4,
    min_leaf: int = 20,
    seed: int = 0,
    kind: str = "merge",
) -> BoostedTrees:
    """A ``GradientBoostingClassifier`` of ``trees`` trees of ``depth`` (leaves of at least ``min_leaf`` rows)
    fitted on (x, y), as BoostedTrees for the features of ``kind`` ("merge" or "objectness")."""
    from sklearn.ensemble import GradientBoostingClassifier

    if y.all() or not y.any():
        raise ValueError(f"the frames gave {kind} rows of one label only; the fit needs both labels")
    features = _FEATURES[kind]
    clf = GradientBoostingClassifier(
        n_estimators=trees, max_depth=depth, min_samples_leaf=min_leaf, learning_rate=0.1, random_state=seed
    )
    clf.fit(x, y)
    exported = BoostedTrees.from_dict(
        {
            "features": list(features),
            "init": float(clf._raw_predict_init(x[:1])[0, 0]),
            "rate": clf.learning_rate,
            "depth": depth,
            "trees": [
                {
                    "feature": np.where(t.children_left >= 0, t.feature, -1).tolist(),
                    "threshold": t.threshold.tolist(),
                    "left": t.children_left.tolist(),
                    "right": t.children_right.tolist(),
                    "value": t.value[:, 0, 0].tolist(),
                }
                for t in (est[0].tree_ for est in clf.estimators_)
            ],
        },
        features,
        kind,
    )
    if not np.allclose(exported.probability(x), clf.predict_proba(x)[:, 1], atol=1e-9):
        raise AssertionError("the exported trees do not reproduce scikit-learn's probabilities")
    return exported
