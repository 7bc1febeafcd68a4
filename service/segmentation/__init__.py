"""Bottom-up segmentation of a depth frame into support planes, objects and their parts (numpy + OpenCV).

``segment_frame(depth_m, intrinsics)`` works on a grid of ``patch_px`` square surface patches
(``patches``): support planes by RANSAC with a least-squares refit (``planes``), objects as connected
regions off the planes split at depth jumps (``objects``), pieces of one object joined by a learned merge
(``merge``), objects that are likely fragments dropped by a learned objectness (``objectness``), parts by LCCP's
convexity criterion (``parts``).
The patch labels are then carried to the pixels: a pixel takes its patch's segment when it has a reading
within the depth-jump threshold of the patch's depth, or, in a patch left out (one across an outline),
the segment of the nearest neighbouring patch with one, within that threshold; pixels that lie on a support plane
(within ``pixel_plane_distance_factor`` of its inlier distance) then drop out. Every segment keeps pixels:
a patch's depths spread over at most a quarter of the threshold (most lie within it of their mean), or the
patch stands at its smallest depth, which one of its pixels has.

Camera frame (OpenCV): x right, y down, z forward; metres. Pixels (u, v) = (column, row).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import cv2
import numpy as np

from service.camera import Intrinsics
from service.errors import FieldError
from service.segmentation import objectness
from service.segmentation.merge import default_trees, merge_objects
from service.segmentation.objects import find_objects
from service.segmentation.params import SegmenterParams
from service.segmentation.parts import split_parts
from service.segmentation.patches import PatchGrid, build_patches
from service.segmentation.planes import Plane, find_planes, is_raised, near_planes
from service.segmentation.trees import BoostedTrees

__all__ = ["BoostedTrees", "Plane", "SegmenterParams", "Segmentation", "segment_frame"]

#: Depths beyond this (metres) count as no reading.
_MAX_DEPTH_M = 1000.0
#: Patches whose centroid lies within this of a support plane (metres) may hold pixels of that plane.
_FOOT_BAND_M = 0.1


@dataclass
class Segmentation:
    """What :func:`segment_frame` found in one frame."""

    #: (H, W) uint16: 0 = no object (support surfaces, no reading, rejected regions), k = segment id 1..N.
    segments: np.ndarray
    #: The segment ids of each object found, objects largest first.
    objects: list[list[int]]
    #: The support planes found, the ground first, then in the order found (camera frame, metres).
    planes: list[Plane]
    #: Milliseconds per stage: patches, planes, objects, merge (the learned merge and objectness), parts, pixels, total.
    timings_ms: dict[str, float] = field(default_factory=dict)

    @property
    def n_segments(self) -> int:
        return sum(len(ids) for ids in self.objects)


def segment_frame(
    depth_m: np.ndarray,
    intrinsics: Intrinsics,
    params: SegmenterParams = SegmenterParams(),
    intensity: np.ndarray | None = None,
    merge: BoostedTrees | None = None,
    objectness_trees: BoostedTrees | None = None,
) -> Segmentation:
    """Segment one frame. ``depth_m``: (H, W) float camera-frame depth in metres, NaN or <= 0 = no reading.
    ``merge``, ``objectness_trees``: the learned merge's and objectness' trees (``service.segmentation.merge``,
    ``service.segmentation.objectness``; None: the ones shipped with the service).

    ``intensity`` (H, W) is accepted for callers that have it and checked for shape; the segmentation is
    geometric and does not use it. Raises ``service.errors.FieldError`` naming ``depth`` for a depth
    image that is not 2-D, too small, or has no valid reading (the API answers 422).
    """
    start = time.perf_counter()
    z = _check_depth(depth_m, params)
    if intensity is not None and np.shape(intensity)[:2] != z.shape:
        _frame_error("intensity", f"has shape {np.shape(intensity)}, depth has {z.shape}")
    timings: dict[str, float] = {}
    clock = [start]

    def lap(name: str) -> None:
        now = time.perf_counter()
        timings[name] = (now - clock[0]) * 1000.0
        clock[0] = now

    grid, planes, n_objects, objects = rule_objects(z, intrinsics, params, lap)
    trees = default_trees() if merge is None else merge
    n_objects, objects, denied = merge_objects(grid, objects, n_objects, planes, trees, params.merge_min_probability)
    keep_trees = objectness.default_trees() if objectness_trees is None else objectness_trees
    n_objects, objects = objectness.drop_unlikely(grid, objects, n_objects, planes, denied, params, keep_trees)
    lap("merge")
    patch_segments, object_ids = split_parts(grid, objects, n_objects, params, planes[0] if planes else None)
    lap("parts")
    segments = _to_pixels(patch_segments, grid, z, params.patch_px)
    if params.pixel_plane_distance_factor > 0:
        object_ids = _clear_support_pixels(segments, object_ids, patch_segments, grid, z, intrinsics, planes, params)
    lap("pixels")
    timings["total"] = (time.perf_counter() - start) * 1000.0
    return Segmentation(segments, object_ids, planes, timings)


def rule_objects(
    z: np.ndarray, intrinsics: Intrinsics, params: SegmenterParams, lap: Callable[[str], None] = lambda stage: None
) -> tuple[PatchGrid, list[Plane], int, np.ndarray]:
    """The stages before the learned merge: the patch grid of ``z`` (checked depth in metres, see ``_check_depth``),
    the support planes and the objects of the rules, (R, C) ids 1..count; ``lap(stage)`` after each stage."""
    grid = build_patches(z, intrinsics, params)
    lap("patches")
    planes, plane_label, outline = find_planes(grid, params)
    lap("planes")
    count, objects = find_objects(grid, plane_label, planes, outline, params)
    lap("objects")
    return grid, planes, count, objects


def _frame_error(field_name: str, message: str):
    raise FieldError(field_name, message)


def _check_depth(depth_m: np.ndarray, params: SegmenterParams) -> np.ndarray:
    """The depth as (H, W) float32 metres with 0 where there is no reading (NaN, inf, <= 0, > 1 km)."""
    depth = np.asarray(depth_m)
    if depth.ndim != 2:
        _frame_error("depth", f"must be a 2-D image, got shape {depth.shape}")
    if not (np.issubdtype(depth.dtype, np.floating) or np.issubdtype(depth.dtype, np.integer)):
        _frame_error("depth", f"must be numeric (metres), got dtype {depth.dtype}")
    minimum = 3 * params.patch_px
    if depth.shape[0] < minimum or depth.shape[1] < minimum:
        _frame_error("depth", f"must be at least {minimum}x{minimum} pixels, got {depth.shape[1]}x{depth.shape[0]}")
    z = np.array(depth, dtype=np.float32, order="C")  # a copy: cleaned in place
    cv2.patchNaNs(z, 0.0)
    cv2.threshold(z, _MAX_DEPTH_M, 0, cv2.THRESH_TOZERO_INV, dst=z)
    cv2.threshold(z, 0, 0, cv2.THRESH_TOZERO, dst=z)
    if cv2.countNonZero(z) == 0:
        _frame_error(
            "depth", f"has no valid reading (all zero, missing or beyond {_MAX_DEPTH_M:g} m; depth is in metres)"
        )
    return z


def _to_pixels(patch_segments: np.ndarray, grid: PatchGrid, z: np.ndarray, s: int) -> np.ndarray:
    """Full-resolution (H, W) uint16 segments from the patch labels (see the module docstring).

    A patch without a segment next to patches with one (a block across an object's outline) takes the
    segment of the nearest of them (smallest depth: the outline's foreground side); then each pixel keeps
    its patch's segment when its depth is within the patch's depth-jump threshold.
    """
    out = np.zeros(z.shape, dtype=np.uint16)
    rows, cols = np.flatnonzero(patch_segments.any(axis=1)), np.flatnonzero(patch_segments.any(axis=0))
    if len(rows) == 0:
        return out
    # The labelled patches' bounding box grown by one patch (the neighbours that may take a label).
    r0, r1 = max(rows[0] - 1, 0), min(rows[-1] + 2, patch_segments.shape[0])
    c0, c1 = max(cols[0] - 1, 0), min(cols[-1] + 2, patch_segments.shape[1])
    labels = patch_segments[r0:r1, c0:c1].astype(np.uint16)
    depth = np.where(labels > 0, grid.points[r0:r1, c0:c1, 2], np.float32(np.inf))
    jump = np.where(labels > 0, grid.jump[r0:r1, c0:c1], np.float32(0))
    missing = labels == 0
    for dr, dc in ((0, 1), (0, -1), (1, 0), (-1, 0)):
        near = _shift(depth, dr, dc, np.float32(np.inf))
        take = missing & (near < depth)
        labels[take] = _shift(labels, dr, dc, 0)[take]
        jump[take] = _shift(jump, dr, dc, np.float32(0))[take]
        depth[take] = near[take]
    unlabelled = labels == 0
    low = np.where(unlabelled, np.float32(-1), depth - jump)  # no depth lies in [-1, -2]
    high = np.where(unlabelled, np.float32(-2), depth + jump)
    window = (slice(r0 * s, r1 * s), slice(c0 * s, c1 * s))
    keep = cv2.inRange(z[window], _up(low, s), _up(high, s))
    out[window] = cv2.copyTo(_up(labels, s), keep)  # a new destination starts as zeros
    return out


def _clear_support_pixels(
    segments: np.ndarray,
    object_ids: list[list[int]],
    patch_segments: np.ndarray,
    grid: PatchGrid,
    z: np.ndarray,
    intrinsics: Intrinsics,
    planes: list[Plane],
    params: SegmenterParams,
) -> list[list[int]]:
    """Set to 0, in place, the segment pixels whose point lies within ``pixel_plane_distance_factor`` times the
    plane distance (``plane_distance_a_m + plane_distance_b_per_m z^2``) of a support plane (not a table top):
    the floor a patch across an object's foot took with it. Segments left without pixels leave their object, and
    objects without segments the list; the remaining segment ids are renumbered 1..N in order. Only pixels of
    patches within ``_FOOT_BAND_M`` of such a plane (or without a centroid) are tested."""
    support = [p for p in planes if not is_raised(p.normal, p.offset, planes[0], params)]
    if not support:
        return object_ids
    near = near_planes(grid, support, _FOOT_BAND_M) | ~grid.valid
    # Pixels with a segment lie in labelled patches and their neighbours (``_to_pixels``): test those near a plane.
    labelled = cv2.dilate((patch_segments > 0).view(np.uint8), np.ones((3, 3), np.uint8)) > 0
    rows, cols = np.nonzero(near & labelled)
    s = params.patch_px
    offsets = np.arange(s)
    v = ((rows * s)[:, None, None] + offsets[None, :, None]).repeat(s, axis=2).ravel()
    u = ((cols * s)[:, None, None] + offsets[None, None, :]).repeat(s, axis=1).ravel()
    inside = segments[v, u] > 0
    v, u = v[inside], u[inside]
    if v.size == 0:
        return object_ids
    depth = z[v, u]
    x = (u.astype(np.float32) - np.float32(intrinsics.cx)) * depth / np.float32(intrinsics.fx)
    y = (v.astype(np.float32) - np.float32(intrinsics.cy)) * depth / np.float32(intrinsics.fy)
    factor = np.float32(params.pixel_plane_distance_factor)
    tolerance = factor * (np.float32(params.plane_distance_a_m) + np.float32(params.plane_distance_b_per_m) * depth**2)
    on_plane = np.zeros(depth.shape, dtype=bool)
    for plane in support:
        n = np.asarray(plane.normal, dtype=np.float32)
        on_plane |= np.abs(x * n[0] + y * n[1] + depth * n[2] + np.float32(plane.offset)) < tolerance
    if not on_plane.any():
        return object_ids
    n_segments = max(max(ids) for ids in object_ids) + 1
    # A segment keeps pixels when it labels a patch off the band (untouched) or keeps some in the band.
    left = np.bincount(patch_segments[~near], minlength=n_segments) > 0
    left |= np.bincount(segments[v[~on_plane], u[~on_plane]], minlength=n_segments) > 0
    segments[v[on_plane], u[on_plane]] = 0
    if left[1:].all():
        return object_ids
    new_id = np.cumsum(left).astype(np.uint16) - np.uint16(left[0])
    new_id[~left] = 0
    segments[:] = new_id[segments]
    kept = [[int(new_id[i]) for i in ids if left[i]] for ids in object_ids]
    return [ids for ids in kept if ids]


def _up(a: np.ndarray, s: int) -> np.ndarray:
    """Nearest-neighbour upsampling of a patch grid to pixels."""
    return cv2.resize(a, (a.shape[1] * s, a.shape[0] * s), interpolation=cv2.INTER_NEAREST)


def _shift(a: np.ndarray, dr: int, dc: int, fill) -> np.ndarray:
    """``out[r, c] = a[r + dr, c + dc]`` (``fill`` outside)."""
    out = np.full_like(a, fill)
    rows, cols = a.shape
    out[max(-dr, 0) : rows - max(dr, 0), max(-dc, 0) : cols - max(dc, 0)] = a[
        max(dr, 0) : rows - max(-dr, 0), max(dc, 0) : cols - max(-dc, 0)
    ]
    return out
