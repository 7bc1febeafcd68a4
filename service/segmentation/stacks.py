"""Stacked objects: the parts of one region that stand on each other's flat tops become objects of their own.

A box lying on another box or a can on a can is one region for the object rules (``objects``): the depth runs on
without a jump from one to the other. The part cut (``parts``) already separates them at the concave edge where
they meet; this step decides that such a part is an object of its own. A part *stands on* a neighbouring part
of its object when, with heights measured above the ground (the first support plane) and patches *facing up*
when their normal lies within ``stack_up_deg`` of the ground's:

- both parts have at least ``stack_min_part_px`` pixels;
- the lower part has a flat top: at least ``stack_min_top_px`` pixels of patches facing up, at the median
  height ``t`` of those patches;
- that top is the lower part's highest surface (the 95th percentile of its patches' heights lies at most
  ``stack_gap_m`` above ``t``), the upper part reaches no lower (its 5th percentile at most ``stack_gap_m``
  below), and it meets the lower part at that height: the median height of the upper part's patches linked to
  the lower part's (neighbours without a depth jump between them, not an outline over what lies behind) lies
  within ``stack_gap_m`` of ``t``, or above it by up to ``convexity_stride_patches`` more of those links' lengths
  (the part cut can lie that far up the upper part from the concave edge);
- the upper part has a top of its own, at least ``stack_min_top_px`` pixels and ``stack_min_top_share`` of its
  pixels facing up, ``stack_min_rise_m`` or more above ``t``;
- its footprint on the ground (the minimum-area rectangle of its patch centroids) is at least
  ``stack_min_width_m`` wide: a chair's back on its seat, a lamp's stand on its base or a candle on its
  holder is thin;
- its top lies over the lower part: at least ``stack_min_over_share`` of its pixels facing up lie within the
  lower part's footprint (the convex hull of its patch centroids on the ground) grown by ``stack_gap_m``. A tall
  box right behind a low one, both on the floor (an L), looks from the front as if it stood on the low one,
  but its top lies beyond the low one's footprint (under a sixth of it within). The lower part's footprint is
  what is seen of it, and it stops where the upper part hides it: a can on a can of the same size shows about
  half of the upper top over it, hence a share well under one half.

Those links are cut. A part may stand on several neighbouring parts whose tops lie within ``stack_gap_m`` of each
other (a box on a larger box whose visible top shows on both sides of it): they are judged as one lower part, and
stay one object. The parts of at least ``stack_min_part_px`` then group by their other borders; smaller parts go
with the neighbouring large part they share the longest border with.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from service.segmentation.params import SegmenterParams
from service.segmentation.planes import Plane


def split_stacks(
    pieces: np.ndarray,
    owner: np.ndarray,
    n_objects: int,
    borders: dict[tuple[int, int], int],
    links: tuple[np.ndarray, np.ndarray],
    points: np.ndarray,
    normals: np.ndarray,
    has_normal: np.ndarray,
    counts: np.ndarray,
    ground: Plane | None,
    params: SegmenterParams,
) -> tuple[np.ndarray, int]:
    """The object of every part after stacked parts are split off: (owner (P + 1,) int64, object count).

    ``pieces``: (R, C) part id per patch (0 = none; ids index ``owner``, the object 1..``n_objects`` of each
    part). ``borders``: links between neighbouring parts of one object, per pair (a < b); ``links``: (R, C - 1)
    and (R - 1, C) bool, neighbouring patches joined without a depth jump. ``points``,
    ``normals``, ``has_normal``, ``counts``: the patches' centroids and normals (camera frame, metres;
    normals towards the camera), where the normals are defined, and their pixel counts. ``ground``: the first
    support plane (None: nothing is split). New objects take the ids after ``n_objects``."""
    if ground is None or params.stack_gap_m <= 0:
        return owner, n_objects
    owner = owner.copy()
    sizes = np.bincount(pieces.ravel(), weights=counts.ravel(), minlength=len(owner))
    big = sizes >= params.stack_min_part_px
    pairs = [(a, b) for a, b in borders if big[a] and big[b]]  # borders join parts of one object only
    if not pairs:
        return owner, n_objects
    up = np.asarray(ground.normal, dtype=np.float32)
    facing_up = has_normal & (normals @ up > np.float32(np.cos(np.radians(params.stack_up_deg)))) & (counts > 0)
    # Only pairs whose tops could pass (both large enough, one a large enough share of its part) are looked at.
    up_px = np.bincount(pieces[facing_up], weights=counts[facing_up], minlength=len(owner))
    topped = (up_px >= params.stack_min_top_px) & (up_px >= params.stack_min_top_share * np.maximum(sizes, 1))
    pairs = [(a, b) for a, b in pairs if min(up_px[a], up_px[b]) >= params.stack_min_top_px and topped[[a, b]].any()]
    if not pairs:
        return owner, n_objects
    involved = np.array(sorted({k for pair in pairs for k in pair}))
    at = np.flatnonzero(np.isin(pieces, involved) & (counts > 0))  # the involved parts' patches, one sort for all
    label = pieces.ravel()[at]
    order = np.argsort(label, kind="stable")
    patches = dict(
        zip(involved.tolist(), np.split(at[order], np.searchsorted(label[order], involved[1:])), strict=True)
    )
    height = ground.distance(points)
    # Flat copies, once: the grids are views into the frame's, and flattening a view copies all of it.
    flat = (height.ravel(), facing_up.ravel(), points.reshape(-1, 3), counts.ravel())
    basis = _ground_axes(up)
    shape = {k: _Shape.of(patches[k], *flat, basis) for k in patches}
    neighbours: dict[int, set[int]] = {}
    for a, b in pairs:
        neighbours.setdefault(a, set()).add(b)
        neighbours.setdefault(b, set()).add(a)
    cut, levels = set(), []
    for upper in sorted(neighbours):
        for level in _levels(neighbours[upper], shape, params.stack_gap_m):
            lower = _Shape.union([shape[k] for k in level])
            if _stands_on(shape[upper], lower, params) and _meets_at(
                *_within(_box([patches[k] for k in (upper, *level)], pieces.shape[1]), pieces, links, points, height),
                upper,
                level,
                lower.top,
                params,
            ):
                cut |= {(min(upper, k), max(upper, k)) for k in level}
                levels.append(level)
    if not cut:
        return owner, n_objects
    borders_of: dict[int, dict[tuple[int, int], int]] = {}  # each object's borders, gathered once
    for pair, length in borders.items():
        borders_of.setdefault(int(owner[pair[0]]), {})[pair] = length
    for obj in sorted({int(owner[a]) for a, _ in cut}):
        groups = _groups(obj, owner, big, sizes, borders_of[obj], cut, levels)
        for group in groups[1:]:  # the largest keeps the object's id
            n_objects += 1
            owner[group] = n_objects
    return owner, n_objects


@dataclass
class _Shape:
    """What the stacking test needs of one part: heights in metres above the ground, places on it in metres."""

    pixels: float
    low: float  # 5th percentile of its patches' heights
    high: float  # 95th percentile
    top: float | None  # median height of its patches facing up (None: fewer than two)
    top_px: float  # pixels of its patches facing up
    width: float  # the narrower side of its footprint's minimum-area rectangle
    hull: np.ndarray  # (K, 2) its footprint's convex hull, counter-clockwise
    top_at: np.ndarray  # (T, 2) where its patches facing up lie on the ground
    top_weights: np.ndarray  # (T,) their pixels

    @classmethod
    def union(cls, shapes: list[_Shape]) -> _Shape:
        """Several parts seen as one: the parts an upper part stands on at one height, each side of it."""
        if len(shapes) == 1:
            return shapes[0]
        tops = [s for s in shapes if s.top is not None]
        return cls(
            pixels=sum(s.pixels for s in shapes),
            low=min(s.low for s in shapes),
            high=max(s.high for s in shapes),
            top=float(np.average([s.top for s in tops], weights=[s.top_px for s in tops])) if tops else None,
            top_px=sum(s.top_px for s in shapes),
            width=max(s.width for s in shapes),
            hull=cv2.convexHull(np.concatenate([s.hull for s in shapes]), clockwise=False).reshape(-1, 2),
            top_at=np.concatenate([s.top_at for s in shapes]),
            top_weights=np.concatenate([s.top_weights for s in shapes]),
        )

    @classmethod
    def of(cls, at: np.ndarray, height: np.ndarray, facing_up: np.ndarray, points: np.ndarray, counts, basis) -> _Shape:
        """The shape of the part whose patches (with pixels) are at the indices ``at`` of the flattened (R, C) grids
        ``height``, ``facing_up``, ``counts`` and (R * C, 3) ``points``; ``basis``: :func:`_ground_axes`."""
        heights, weights = height[at], counts[at]
        up_mask = facing_up[at]
        on_ground = (points[at] @ basis).astype(np.float32)  # where the patches lie on the ground
        hull = cv2.convexHull(on_ground, clockwise=False).reshape(-1, 2)
        low, high = np.percentile(heights, (5, 95))
        return cls(
            pixels=float(weights.sum()),
            low=float(low),
            high=float(high),
            top=float(np.median(heights[up_mask])) if np.count_nonzero(up_mask) >= 2 else None,
            top_px=float(weights[up_mask].sum()),
            width=float(min(cv2.minAreaRect(on_ground)[1])),
            hull=hull,
            top_at=on_ground[up_mask],
            top_weights=weights[up_mask].astype(np.float64),
        )


def _ground_axes(up: np.ndarray) -> np.ndarray:
    """(3, 2) float32: two unit axes of the ground plane (camera frame) fixed by its normal ``up``; a point's
    coordinates on the ground (metres, the point dropped along ``up``) are ``point @ axes``."""
    first = np.cross(up, np.float32([1, 0, 0]) if abs(up[0]) < 0.9 else np.float32([0, 1, 0]))
    first /= np.linalg.norm(first)
    return np.stack([first, np.cross(up, first)], axis=1).astype(np.float32)


def _share_over(upper: _Shape, lower: _Shape, margin: float) -> float:
    """The share of ``upper``'s pixels facing up that lie over ``lower``'s footprint grown by ``margin`` metres."""
    if len(lower.hull) < 3 or not upper.top_weights.sum():
        return 0.0
    start, edge = lower.hull, np.roll(lower.hull, -1, axis=0) - lower.hull
    length = np.maximum(np.linalg.norm(edge, axis=1), 1e-9)
    offset = upper.top_at[:, None, :] - start[None]
    left = (edge[None, :, 0] * offset[..., 1] - edge[None, :, 1] * offset[..., 0]) / length  # > 0 inside (CCW)
    inside = (left >= -margin).all(axis=1)
    return float(upper.top_weights[inside].sum() / upper.top_weights.sum())


def _stands_on(upper: _Shape, lower: _Shape, params: SegmenterParams) -> bool:
    """Whether ``upper`` stands on ``lower``'s flat top as an object of its own (the module docstring)."""
    if lower.top is None or upper.top is None or min(lower.top_px, upper.top_px) < params.stack_min_top_px:
        return False
    return (
        lower.high <= lower.top + params.stack_gap_m
        and upper.low >= lower.top - params.stack_gap_m
        and upper.top >= lower.top + params.stack_min_rise_m
        and upper.top_px >= params.stack_min_top_share * upper.pixels
        and upper.width >= params.stack_min_width_m
        and _share_over(upper, lower, params.stack_gap_m) >= params.stack_min_over_share
    )


def _levels(candidates: set[int], shape: dict[int, _Shape], gap: float) -> list[list[int]]:
    """The parts of ``candidates`` with a top, in groups whose tops lie within ``gap`` of the group's lowest top
    (lowest first): what one part may stand on at one height, e.g. a lower box seen on both sides of it."""
    tops = sorted((shape[k].top, k) for k in candidates if shape[k].top is not None)
    levels: list[list[int]] = []
    for top, k in tops:
        if levels and top - shape[levels[-1][0]].top <= gap:
            levels[-1].append(k)
        else:
            levels.append([k])
    return levels


def _box(indices: list[np.ndarray], width: int) -> tuple[slice, slice]:
    """The rows and columns of the grid (``width`` columns) that hold the flat patch ``indices``."""
    rows, cols = np.divmod(np.concatenate(indices), width)
    return slice(int(rows.min()), int(rows.max()) + 1), slice(int(cols.min()), int(cols.max()) + 1)


def _within(box: tuple[slice, slice], pieces, links, points, height) -> tuple:
    """``pieces``, ``links`` (horizontal, vertical), ``points`` and ``height`` cut to the grid ``box``."""
    rows, cols = box
    link_h, link_v = links
    inner = (link_h[rows, cols.start : cols.stop - 1], link_v[rows.start : rows.stop - 1, cols])
    return pieces[box], inner, points[box], height[box]


def _meets_at(
    pieces: np.ndarray,
    links: tuple[np.ndarray, np.ndarray],
    points: np.ndarray,
    height: np.ndarray,
    upper: int,
    lower: list[int],
    top: float,
    params: SegmenterParams,
) -> bool:
    """Whether the median height of ``upper``'s patches linked to those of the parts ``lower`` lies within
    ``stack_gap_m`` of ``top`` (metres above the ground), or up to ``convexity_stride_patches`` median link lengths
    more above it."""
    link_h, link_v = links
    is_upper, is_lower = pieces == upper, np.isin(pieces, lower)
    heights, lengths = [], []
    for link, a, b in (
        (link_h, np.s_[:, :-1], np.s_[:, 1:]),
        (link_v, np.s_[:-1], np.s_[1:]),
    ):
        for at, other in ((a, b), (b, a)):  # the upper patch at ``at``, its lower neighbour at ``other``
            pair = is_upper[at] & is_lower[other] & link
            heights.append(height[at][pair])
            lengths.append(np.linalg.norm(points[at][pair] - points[other][pair], axis=-1))
    heights, lengths = np.concatenate(heights), np.concatenate(lengths)
    if not heights.size:
        return False
    rise = float(np.median(heights)) - top
    slack = params.convexity_stride_patches * float(np.median(lengths))
    return -params.stack_gap_m <= rise <= params.stack_gap_m + slack


def _groups(
    obj: int,
    owner: np.ndarray,
    big: np.ndarray,
    sizes: np.ndarray,
    borders: dict[tuple[int, int], int],
    cut: set[tuple[int, int]],
    levels: list[list[int]],
) -> list[np.ndarray]:
    """The parts of object ``obj`` in groups, largest group (in pixels) first: large parts joined by their borders
    (``borders``: the object's own) that are not ``cut`` and with the parts of their ``levels`` (what one part stands
    on), each small part with the large neighbour it shares the longest border with (else with the largest group)."""
    parts = set(np.flatnonzero(owner == obj).tolist())
    parent = {k: k for k in parts if big[k]}

    def find(k: int) -> int:
        while parent[k] != k:
            parent[k] = parent[parent[k]]
            k = parent[k]
        return k

    joined = [(a, b) for a, b in borders if (a, b) not in cut] + [(level[0], k) for level in levels for k in level[1:]]
    for a, b in joined:
        if a in parent and b in parent:
            parent[find(a)] = find(b)
    group_of = {k: find(k) for k in parent}
    best: dict[int, tuple[int, int]] = {}  # small part -> (border length, large neighbour)
    for (a, b), length in borders.items():
        for small, large in ((a, b), (b, a)):
            if not big[small] and large in group_of and length > best.get(small, (0, 0))[0]:
                best[small] = (length, large)
    largest = max(set(group_of.values()), key=lambda r: (sum(sizes[k] for k in group_of if group_of[k] == r), -r))
    for k in parts - set(group_of):  # the small parts
        group_of[k] = group_of[best[k][1]] if k in best else largest
    members = [
        np.array(sorted(k for k in group_of if group_of[k] == r), dtype=np.int64) for r in set(group_of.values())
    ]
    return sorted(members, key=lambda g: (-sizes[g].sum(), int(g[0])))
