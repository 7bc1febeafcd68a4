"""Learned objectness: objects that are likely not a whole object are dropped after the learned merge.

What the rules and the merge leave as an object is not always one: a table's legs under a top cut off by the image
border, an animal's leg apart from its body, a strip of floor or wall the plane fit missed. For every object
:func:`object_features` measures its size, how it lies in the frame and above the ground (the ground plane: the
first plane), how level and how thick it is, how much larger its largest neighbour is and how nearly the learned
merge joined it to one, and a gradient-boosted tree ensemble (:class:`~service.segmentation.trees.BoostedTrees`,
fitted by ``training.merge_fit`` on room frames of instances seen in training) gives the probability that it matches
a truth object (IoU >= 0.5). Objects under ``SegmenterParams.min_object_probability`` are dropped (0 = none). The
threshold travels in the model file's metadata with the other parameters; the trees ship with the service
(``objectness_trees.json``), as the merge's do, and ``segment_frame(..., objectness_trees=...)`` takes others.

Camera frame (OpenCV, metres); heights are distances above the ground plane, metres; sizes in pixels of the frame.
"""

from __future__ import annotations

import functools
import json
from pathlib import Path

import cv2
import numpy as np

from service.segmentation.graph import relabel
from service.segmentation.objects import _groups, _plane_axes, _thickness_px
from service.segmentation.params import SegmenterParams
from service.segmentation.patches import PatchGrid
from service.segmentation.planes import Plane, is_raised, near_planes, outline_mask
from service.segmentation.trees import BoostedTrees

#: The largest object within this many patches of an object (in the image) is its neighbour.
NEIGHBOUR_REACH_PATCHES = 8
#: The object features, in the order the trees index them.
FEATURES = (
    "log_pixels",  # natural log of its pixels
    "log_neighbour_ratio",  # log of the pixels of the largest object within the reach (itself included) over its own
    "outline_share",  # share of its patches on the frame's outline (within outline_band_px of the image border)
    "top_m",  # its highest patch above the ground
    "bottom_m",  # its lowest
    "extent_long_m",  # the longer side of its footprint's box on the ground
    "extent_short_m",  # the shorter
    "depth_m",  # mean camera-frame depth of its patches
    "level",  # mean |n . ground normal| of its patches (1: all level, 0: all upright or without a normal)
    "near_support",  # share of its patches within sliver_distance_m of a support plane that is not a table top
    "thickness_px",  # twice its largest inscribed radius, pixels
    "fill",  # its patches over its image box's
    "rows_share",  # its image box's rows over the frame's
    "cols_share",  # ... columns
    "top_row_share",  # its first row over the frame's rows
    "bottom_row_share",  # one past its last row over the frame's rows
    "denied_merge",  # the highest probability the learned merge gave it with an object it did not join
)
_DEFAULT_FILE = Path(__file__).with_name("objectness_trees.json")


@functools.cache
def default_trees() -> BoostedTrees:
    """The trees shipped with the service (``objectness_trees.json``)."""
    return BoostedTrees.from_dict(json.loads(_DEFAULT_FILE.read_text()), FEATURES, "objectness")


def object_features(
    grid: PatchGrid,
    labels: np.ndarray,
    count: int,
    planes: list[Plane],
    denied: np.ndarray,
    params: SegmenterParams,
) -> np.ndarray:
    """(count, len(FEATURES)) float64 features of the objects 1..count of ``labels`` (R, C), each with patches;
    ``planes``: the support planes, the ground first (at least one); ``denied``: the merge's denied merges
    (``merge.merge_objects``), (count + 1,)."""
    rows, cols = labels.shape
    order, starts = _groups(labels, count)
    cells = order[starts[1] : starts[count + 1]]  # the objects' patches, object by object
    first = starts[1 : count + 1] - starts[1]
    sizes = np.diff(starts[1 : count + 2]).astype(np.float64)
    pixels = np.bincount(labels.ravel(), weights=grid.pixel_count.ravel(), minlength=count + 1)[1:]
    ground = planes[0]
    normal = np.asarray(ground.normal, dtype=np.float64)
    p = grid.points.reshape(-1, 3)[cells].astype(np.float64)
    height = p @ normal + ground.offset
    uv = p @ _plane_axes(ground.normal).astype(np.float64)
    level = np.abs(grid.normals.reshape(-1, 3)[cells].astype(np.float64) @ normal)
    outline = outline_mask(grid.valid, params.outline_band_px // params.patch_px).ravel()[cells]
    support = [q for q in planes if not is_raised(q.normal, q.offset, ground, params)]
    near = near_planes(grid, support, params.sliver_distance_m).ravel()[cells]
    log_pixels = np.log(np.maximum(pixels, 1.0))
    size_map = np.zeros(labels.shape, dtype=np.float64)
    inside = labels > 0
    size_map[inside] = log_pixels[labels[inside] - 1]
    reach = np.ones((2 * NEIGHBOUR_REACH_PATCHES + 1,) * 2, np.uint8)
    largest = cv2.dilate(size_map, reach).ravel()[cells]
    r, c = np.divmod(cells, cols)
    lo, hi = np.minimum.reduceat(uv, first), np.maximum.reduceat(uv, first)
    extent = hi - lo
    row0, row1 = np.minimum.reduceat(r, first), np.maximum.reduceat(r, first) + 1
    col0, col1 = np.minimum.reduceat(c, first), np.maximum.reduceat(c, first) + 1
    x = np.stack(
        [
            log_pixels,
            np.maximum.reduceat(largest, first) - log_pixels,
            np.add.reduceat(outline.astype(np.float64), first) / sizes,
            np.maximum.reduceat(height, first),
            np.minimum.reduceat(height, first),
            extent.max(axis=1),
            extent.min(axis=1),
            np.add.reduceat(p[:, 2], first) / sizes,
            np.add.reduceat(level, first) / sizes,
            np.add.reduceat(near.astype(np.float64), first) / sizes,
            _thickness_px(labels, (order, starts), params.patch_px)[1:],
            sizes / ((row1 - row0) * (col1 - col0)),
            (row1 - row0) / rows,
            (col1 - col0) / cols,
            row0 / rows,
            row1 / rows,
            denied[1:],
        ],
        axis=1,
    )
    return np.nan_to_num(x)


def drop_unlikely(
    grid: PatchGrid,
    labels: np.ndarray,
    count: int,
    planes: list[Plane],
    denied: np.ndarray,
    params: SegmenterParams,
    trees: BoostedTrees,
) -> tuple[int, np.ndarray]:
    """(count, (R, C) object ids 1..count) without the objects the trees give under ``min_object_probability``;
    unchanged at 0, without objects or without a ground plane. ``denied``: the merge's denied merges."""
    if params.min_object_probability <= 0 or count == 0 or not planes:
        return count, labels
    x = object_features(grid, labels, count, planes, denied, params)
    keep = trees.probability(x) >= params.min_object_probability
    if keep.all():
        return count, labels
    return relabel(labels, np.concatenate([[0], np.where(keep, np.arange(1, count + 1), 0)]))
