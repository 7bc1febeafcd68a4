"""Learned merge of neighbouring objects: pieces of one object that the rules of ``objects`` left apart.

The rules join pieces with one kind of evidence each (a leg under a top, a post under a belly, two halves behind an
occluder); what remains apart are pieces whose evidence is spread over several cues at once. For every pair of
objects within ``MERGE_REACH_PATCHES`` of each other in the image, :func:`pair_features` measures those cues (sizes,
3-D gap, heights above the ground, footprints on it, depth order, how level their surfaces are, image overlap), and
a small gradient-boosted tree ensemble (``service.segmentation.trees.BoostedTrees``, fitted on room frames of
instances seen in training by ``training.merge_fit``) gives the probability that both lie on one truth object. Pairs
at or above ``SegmenterParams.merge_min_probability`` join (transitively). The threshold travels in the model file's
metadata with the other parameters; the trees ship with the service (``merge_trees.json``), as the rules' code does,
and ``segment_frame(..., merge=...)`` takes others.

Camera frame (OpenCV, metres); heights are distances above the ground plane (the first plane), metres.
"""

from __future__ import annotations

import functools
import json
from pathlib import Path

import numpy as np

from service.segmentation.graph import relabel
from service.segmentation.objects import _closest_distance, _groups, _neighbour_pairs, _plane_axes
from service.segmentation.patches import PatchGrid
from service.segmentation.planes import Plane
from service.segmentation.trees import BoostedTrees

#: Pairs of objects within this many patches of each other in the image are candidates.
MERGE_REACH_PATCHES = 8
#: Points per object the 3-D gap is measured over (evenly spaced patches).
GAP_POINTS = 150
#: Margin the larger object's footprint box is grown by before the smaller one's is tested against it, metres.
FOOTPRINT_MARGIN_M = 0.05
#: The pair features, in the order the trees index them (a: the larger object by pixels, b: the smaller).
FEATURES = (
    "log_pixels_a",  # natural log of a's pixels
    "log_pixels_b",
    "gap_m",  # smallest 3-D distance between their patch centroids
    "top_b_over_bottom_a_m",  # b's highest point above the ground minus a's lowest
    "footprint_inside",  # share of b's footprint box (on the ground) inside a's, grown by FOOTPRINT_MARGIN_M
    "footprint_distance_m",  # distance between the centres of their footprint boxes on the ground
    "depth_b_minus_a_m",  # mean depth of b minus a's (> 0: b behind a)
    "level_a",  # mean |n . ground normal| of a's patches (1: all level surfaces, 0: all upright)
    "level_b",
    "columns_inside",  # share of b's image columns within a's
    "top_row_offset",  # (b's top row - a's top row) / a's height in rows
    "top_a_over_top_b_m",  # a's highest point above the ground minus b's highest
    "height_m",  # from the lower one's lowest point to the higher one's highest: how tall both are together
)
_DEFAULT_FILE = Path(__file__).with_name("merge_trees.json")


@functools.cache
def default_trees() -> BoostedTrees:
    """The trees shipped with the service (``merge_trees.json``)."""
    return BoostedTrees.from_dict(json.loads(_DEFAULT_FILE.read_text()), FEATURES, "merge")


def pair_features(grid: PatchGrid, labels: np.ndarray, count: int, ground: Plane) -> tuple[np.ndarray, np.ndarray]:
    """Candidate pairs (P, 2) of object ids (a, b; a the larger by pixels) of ``labels`` (R, C) (ids 1..count) and
    their (P, len(FEATURES)) float64 features."""
    pairs = sorted(_neighbour_pairs(labels, MERGE_REACH_PATCHES))
    if not pairs:
        return np.zeros((0, 2), dtype=np.int64), np.zeros((0, len(FEATURES)))
    ids = np.array(pairs, dtype=np.int64)
    pixels = np.bincount(labels.ravel(), weights=grid.pixel_count.ravel(), minlength=count + 1)
    swap = pixels[ids[:, 0]] < pixels[ids[:, 1]]
    ids[swap] = ids[swap][:, ::-1]
    # The patches of the objects in some pair, grouped by object: per-object reductions over slices of them.
    order, starts = _groups(labels, count)
    used = np.unique(ids)
    cells = np.concatenate([order[starts[k] : starts[k + 1]] for k in used])
    bounds = np.concatenate([[0], np.cumsum(starts[used + 1] - starts[used])])
    slot = np.zeros(count + 1, dtype=np.int64)
    slot[used] = np.arange(len(used))
    normal = np.asarray(ground.normal, dtype=np.float64)
    p = grid.points.reshape(-1, 3)[cells].astype(np.float64)
    height = p @ normal + ground.offset
    level = np.abs(grid.normals.reshape(-1, 3)[cells].astype(np.float64) @ normal)
    uv = p @ _plane_axes(ground.normal).astype(np.float64)
    rows, cols = np.divmod(cells, labels.shape[1])
    first = bounds[:-1]
    top, bottom = np.maximum.reduceat(height, first), np.minimum.reduceat(height, first)
    lo, hi = np.minimum.reduceat(uv, first), np.maximum.reduceat(uv, first)
    col0, col1 = np.minimum.reduceat(cols, first), np.maximum.reduceat(cols, first)
    row0, row1 = np.minimum.reduceat(rows, first), np.maximum.reduceat(rows, first)
    mean_level = np.add.reduceat(level, first) / np.diff(bounds)
    depth = np.add.reduceat(p[:, 2], first) / np.diff(bounds)
    spans = zip(first, bounds[1:], strict=True)
    sample = [p[np.linspace(i, j - 1, min(j - i, GAP_POINTS)).astype(np.int64)] for i, j in spans]
    a, b = slot[ids[:, 0]], slot[ids[:, 1]]
    gap = np.array([_closest_distance(sample[i], sample[j]) for i, j in zip(a, b, strict=True)])
    overlap = np.minimum(hi[a] + FOOTPRINT_MARGIN_M, hi[b]) - np.maximum(lo[a] - FOOTPRINT_MARGIN_M, lo[b])
    inside = np.prod(np.clip(overlap, 0, None), axis=1) / np.maximum(np.prod(hi[b] - lo[b], axis=1), 1e-4)
    shared_columns = np.clip(np.minimum(col1[a], col1[b]) - np.maximum(col0[a], col0[b]) + 1, 0, None)
    x = np.stack(
        [
            np.log(pixels[ids[:, 0]]),
            np.log(pixels[ids[:, 1]]),
            gap,
            top[b] - bottom[a],
            inside,
            np.linalg.norm((lo[a] + hi[a] - lo[b] - hi[b]) / 2, axis=1),
            depth[b] - depth[a],
            mean_level[a],
            mean_level[b],
            shared_columns / (col1[b] - col0[b] + 1),
            (row0[b] - row0[a]) / (row1[a] - row0[a] + 1),
            top[a] - top[b],
            np.maximum(top[a], top[b]) - np.minimum(bottom[a], bottom[b]),
        ],
        axis=1,
    )
    return ids, x


def merge_objects(
    grid: PatchGrid, labels: np.ndarray, count: int, planes: list[Plane], trees: BoostedTrees, min_probability: float
) -> tuple[int, np.ndarray, np.ndarray]:
    """(count, (R, C) object ids 1..count, the denied merges) with the pairs the trees give at least
    ``min_probability`` joined; unchanged without a ground plane, with fewer than two objects, or at
    ``min_probability`` > 1. The denied merges: per object id (count + 1,) the highest probability the trees gave a
    pair of its pieces with pieces of another object (0 without such a pair): how nearly it joined a neighbour."""
    if count < 2 or not planes or min_probability > 1:
        return count, labels, np.zeros(count + 1)
    pairs, x = pair_features(grid, labels, count, planes[0])
    if len(pairs) == 0:
        return count, labels, np.zeros(count + 1)
    p = trees.probability(x)
    parent = np.arange(count + 1)

    def root(k: int) -> int:
        while parent[k] != k:
            k = parent[k]
        return k

    for a, b in pairs[p >= min_probability]:
        ra, rb = root(int(a)), root(int(b))
        parent[max(ra, rb)] = min(ra, rb)
    count, merged = relabel(labels, np.array([root(k) for k in range(len(parent))]))
    new_id = np.zeros(len(parent), dtype=np.int64)
    new_id[labels.ravel()] = merged.ravel()  # each piece's object (0 stays 0)
    a, b = new_id[pairs[:, 0]], new_id[pairs[:, 1]]
    apart = a != b
    denied = np.zeros(count + 1)
    np.maximum.at(denied, a[apart], p[apart])
    np.maximum.at(denied, b[apart], p[apart])
    return count, merged, denied
