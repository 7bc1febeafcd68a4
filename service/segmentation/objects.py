"""Objects: connected regions of patches off the support planes, split where depth jumps.

Rules for what is not an object (sizes in full-resolution pixels):
- fewer than ``min_object_px`` pixels (after the joins below, which smaller fragments may take part in);
- touching the frame's outline while most of its patches lie near a support plane and none rises far off it (a rim
  of floor or table the plane fit missed), or touching it while thinner than ``sliver_width_px`` (a sliver of wall).

Fragments split off an object by occlusion (back legs behind a seat, a stem under an overhang) join the
object in front of them when they are near it in the image, behind it, not much larger, and their footprint
on the support plane lies within the object's footprint grown by ``join_margin_m``: a desk behind a chair
does not stand within the chair's footprint, the chair's own back legs do. Fragments that reach no higher than
their neighbour join it, whatever their size, when their footprint lies within its footprint grown by
``join_below_margin_m``, and, if behind it, when they reach at least ``join_below_behind_m`` less high. A region
standing on the first plane joins the region next to it that hangs over it with their connection out of view (more
than ``overhang_gap_m`` between its top and the upper one's lowest patch; an office chair's base under its seat).
A post (a slim region standing on the first plane) joins the object just above its top in the image that meets its
upper end (``post_gap_m``: a table's far legs under the front rim of a top seen edge-on), a flat strip joins
the neighbour whose top it continues (``strip_spread_m``: the top's upper face at a grazing angle), and two
objects that something nearer cuts apart along the image rows, their facing ends close and level, are one
(``hidden_gap_m``: a table top behind a guitar leaning on it).

Table tops (raised planes, ``planes.is_raised``) are support for what stands on them, and objects themselves
(tables are objects): each connected piece of at least ``table_min_area_m2`` becomes a region, and the regions
next to it that lie below it and within its footprint (legs, apron) join it; what stands on a top joins no table
by the occlusion rules either. A piece linked to the floor along
its border is a fold of the floor, not a top: support.
"""

from __future__ import annotations

import cv2
import numpy as np

from service.segmentation.graph import components, relabel
from service.segmentation.params import SegmenterParams
from service.segmentation.patches import PatchGrid
from service.segmentation.planes import Plane, fit_plane, is_raised, near_planes


def find_objects(
    grid: PatchGrid, plane_label: np.ndarray, planes: list[Plane], outline: np.ndarray, params: SegmenterParams
) -> tuple[int, np.ndarray]:
    """(count, (R, C) int32 object id per patch, 0 = none), ids 1..count in raster order."""
    raised = (
        [k for k, plane in enumerate(planes) if is_raised(plane.normal, plane.offset, planes[0], params)]
        if planes
        else []
    )
    n_tops, tops, top_planes, folds = _table_tops(grid, plane_label, planes, raised, params)
    support = (plane_label >= 0) & ~np.isin(plane_label, raised) | folds
    nodes = grid.valid & ~support & (tops == 0)
    count, labels = components(nodes, grid.link_h, grid.link_v)
    labels[tops > 0] = count + tops[tops > 0]  # each table top is a region of its own
    is_top = np.zeros(count + n_tops + 1, dtype=bool)
    is_top[count + 1 :] = True
    count += n_tops
    if count == 0:
        return 0, labels
    ids = labels.ravel()
    groups = _groups(labels, count)  # each region's patches, for the rules below
    pixels = np.bincount(ids, weights=grid.pixel_count.ravel(), minlength=count + 1)
    # Fragments from min_part_px up may join an object (then count with it); the rest must be objects.
    keep = pixels >= min(params.min_part_px, params.min_object_px)
    keep[0] = False
    touches = (np.bincount(ids, weights=outline.ravel(), minlength=count + 1) > 0) & ~is_top
    support_planes = [plane for k, plane in enumerate(planes) if k not in raised]
    if support_planes and touches[keep].any():
        near = near_planes(grid, support_planes, params.sliver_distance_m)
        near_share = np.bincount(ids, weights=near.ravel(), minlength=count + 1) / np.maximum(
            np.bincount(ids, minlength=count + 1), 1
        )
        sliver = touches & (near_share > params.sliver_plane_fraction)
        if params.sliver_max_rise_m > 0 and sliver.any():
            off = np.min([np.abs(plane.distance(grid.points)) for plane in support_planes], axis=0)
            rise = _region_extreme(np.nan_to_num(off).ravel(), *groups, np.maximum)
            sliver &= ~(rise > params.sliver_max_rise_m)
        keep &= ~sliver
    if touches[keep].any() and params.sliver_width_px > 0:
        keep &= ~(touches & (_thickness_px(labels, groups, params.patch_px) < params.sliver_width_px))
    mapping = np.where(keep, np.arange(count + 1), 0)
    if n_tops:
        tops_of = [planes[k] for k in top_planes]
        mapping = _join_below_tops(grid, labels, groups, mapping, count - n_tops, tops_of, params)
    if planes:
        ground = planes[0]
        height = ground.distance(grid.points)  # (R, C) metres above the ground, for every join rule below
        mapping = _join_occluded(grid, labels, groups, mapping, pixels, ground, height, count - n_tops, outline, params)
        mapping = _join_floating(grid, labels, groups, mapping, support, outline, height, params)
        mapping = _join_posts(grid, labels, groups, mapping, ground, height, params)
        mapping = _join_top_strips(grid, labels, groups, mapping, height, params)
        mapping = _join_cut_legs(grid, groups, mapping, outline, ground, height, params)
        mapping = _join_hidden_halves(grid, labels, groups, mapping, height, params)
    joined = np.bincount(mapping, weights=pixels, minlength=count + 1)
    mapping[joined[mapping] < params.min_object_px] = 0
    return relabel(labels, mapping)


def _plane_axes(normal) -> np.ndarray:
    """(3, 2) float32: two unit axes spanning the plane of ``normal``."""
    n = np.asarray(normal, dtype=np.float64)
    helper = np.array([1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
    u = _cross(n, helper)
    u /= np.sqrt(u @ u)
    return np.stack([u, _cross(n, u)], axis=1).astype(np.float32)


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross product of two 3-vectors (np.cross costs tens of microseconds)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def _table_tops(
    grid: PatchGrid, plane_label: np.ndarray, planes: list[Plane], raised: list[int], params: SegmenterParams
) -> tuple[int, np.ndarray, list[int], np.ndarray]:
    """The connected pieces of the raised planes' patches whose convex hull on the plane holds at least
    ``table_min_area_m2``: (count, (R, C) int32 top id, 0 = none, the plane index of each top, and the (R, C)
    bool patches of pieces that are a fold of the ground (linked to it along a fifth of their border or more):
    support)."""
    tops = np.zeros(plane_label.shape, dtype=np.int32)
    folds = np.zeros(plane_label.shape, dtype=bool)
    top_planes: list[int] = []
    ground = plane_label == 0
    for k in raised:
        n, pieces = components(plane_label == k, grid.link_h, grid.link_v)
        if n == 0:
            continue
        order, starts = _groups(pieces, n)
        uv = grid.points.reshape(-1, 3) @ _plane_axes(planes[k].normal)
        to_ground = _links_to(pieces, ground, grid, n)
        border = _links_to(pieces, pieces == 0, grid, n, linked_only=False)
        for piece in range(1, n + 1):
            cells = order[starts[piece] : starts[piece + 1]]
            if to_ground[piece] > 0.2 * border[piece]:
                folds.ravel()[cells] = True
                continue
            if len(cells) < 3:
                continue
            area = cv2.contourArea(cv2.convexHull(uv[cells]))
            if area >= params.table_min_area_m2:
                top_planes.append(k)
                tops.ravel()[cells] = len(top_planes)
    return len(top_planes), tops, top_planes, folds


def _links_to(pieces: np.ndarray, other: np.ndarray, grid: PatchGrid, n: int, linked_only: bool = True) -> np.ndarray:
    """Per piece id 0..n: the grid neighbours (links where ``linked_only``) from the piece to ``other`` patches."""
    total = np.zeros(n + 1)
    for a, b, link in (
        (pieces[:, :-1], other[:, 1:], grid.link_h),
        (pieces[:, 1:], other[:, :-1], grid.link_h),
        (pieces[:-1], other[1:], grid.link_v),
        (pieces[1:], other[:-1], grid.link_v),
    ):
        hit = (a > 0) & b & (link if linked_only else True)
        total += np.bincount(a[hit], minlength=n + 1)
    return total


def _join_below_tops(
    grid: PatchGrid,
    labels: np.ndarray,
    groups: tuple[np.ndarray, np.ndarray],
    mapping: np.ndarray,
    first_top: int,
    top_planes: list[Plane],
    params,
) -> np.ndarray:
    """``mapping`` with the regions next to a table top (ids ``first_top + 1 ...``) that lie below it, within its
    footprint, mapped to it (legs, apron, the top's rim)."""
    order, starts = groups
    points = grid.points.reshape(-1, 3)
    for a, b in sorted(_neighbour_pairs(labels, 2)):
        fragment, top = (a, b) if b > first_top else (b, a)
        if fragment > first_top or top <= first_top or not mapping[fragment] or mapping[fragment] != fragment:
            continue
        cells, top_cells = order[starts[fragment] : starts[fragment + 1]], order[starts[top] : starts[top + 1]]
        normal, offset = fit_plane(points, top_cells)  # the top's own plane (the support plane may span several)
        if _stands_on(points[cells], (normal, offset), params):
            continue
        axes = _plane_axes(normal)
        inside = _inside_footprint(points[top_cells] @ axes, points[cells] @ axes, params.table_margin_m)
        if inside >= params.table_inside_fraction:
            mapping[mapping == fragment] = mapping[top]
    return mapping


def _stands_on(points: np.ndarray, top: tuple[np.ndarray, float], params) -> bool:
    """Whether the patch ``points`` (metres, camera frame) stand on the table top whose plane is ``top``
    (normal, offset): their 80th height percentile above it is more than ``table_above_m`` (a cup, not a leg)."""
    normal, offset = top
    return bool(np.quantile(points @ normal + offset, 0.8) > params.table_above_m)


def _groups(labels: np.ndarray, count: int) -> tuple[np.ndarray, np.ndarray]:
    """Flat patch indices sorted by object id, and where each id 0..count starts in them (count + 2)."""
    ids = labels.ravel()
    # A stable sort of 16-bit keys is a radix sort: several times faster than sorting int32 ids.
    order = np.argsort(ids.astype(np.uint16) if count < 65536 else ids, kind="stable")
    starts = np.searchsorted(ids[order], np.arange(count + 2))
    return order, starts


def _thickness_px(labels: np.ndarray, groups: tuple[np.ndarray, np.ndarray], patch_px: int) -> np.ndarray:
    """Per object id: twice its largest inscribed radius, pixels (from the distance transform); ``groups`` from
    :func:`_groups`."""
    padded = np.pad(labels, 1)
    distance = cv2.distanceTransform((padded > 0).astype(np.uint8), cv2.DIST_L2, 3)[1:-1, 1:-1].ravel()
    order, starts = groups
    radius = np.zeros(len(starts) - 1)
    nonempty = starts[1:-1] < starts[2:]
    radius[1:][nonempty] = np.maximum.reduceat(distance[order], starts[1:-1][nonempty])
    return 2.0 * radius * patch_px


def _neighbour_pairs(labels: np.ndarray, reach: int) -> set[tuple[int, int]]:
    """Unordered pairs (a < b) of different object ids within ``reach`` patches of each other (the largest
    and the smallest id in each patch's window, paired with the patch's own id)."""
    kernel = np.ones((2 * reach + 1, 2 * reach + 1), np.uint8)
    ids = labels.astype(np.float32)  # exact below 2^24
    largest = cv2.dilate(ids, kernel)
    smallest = cv2.erode(np.where(labels > 0, ids, np.float32(np.inf)), kernel)
    pairs = set()
    for other in (largest, smallest):
        keep = (labels > 0) & (other != ids) & np.isfinite(other)
        a, b = labels[keep], other[keep].astype(np.int64)
        keys = np.unique(np.minimum(a, b) * (1 << 32) + np.maximum(a, b))
        pairs.update(zip((keys >> 32).tolist(), (keys & 0xFFFFFFFF).tolist(), strict=True))
    return pairs


def _join_occluded(
    grid: PatchGrid,
    labels: np.ndarray,
    groups: tuple[np.ndarray, np.ndarray],
    mapping: np.ndarray,
    pixels: np.ndarray,
    ground: Plane,
    height: np.ndarray,
    first_top: int,
    outline: np.ndarray,
    params: SegmenterParams,
) -> np.ndarray:
    """``mapping`` with occlusion fragments mapped to the larger object in front of them, and regions on the
    first plane mapped to the region hanging over them (see :func:`_overhangs`)."""
    count = len(mapping) - 1
    ids = labels.ravel()
    patches = np.bincount(ids, minlength=count + 1)
    depth = np.bincount(ids, weights=grid.points[..., 2].ravel(), minlength=count + 1) / np.maximum(patches, 1)
    order, starts = groups
    top = _region_extreme(height.ravel(), order, starts, np.maximum)  # how high each region reaches above the ground
    bottom = _region_extreme(height.ravel(), order, starts, np.minimum)

    def under(a: int, b: int) -> bool:
        """Whether region ``a`` reaches no higher than region ``b`` above the first plane (within ``join_below_m``):
        a leg under a table top seen edge-on, a stem under a shade."""
        return bool(top[a] <= top[b] + params.join_below_m)

    candidates = []
    for a, b in _neighbour_pairs(labels, 2):
        if mapping[a] and mapping[b]:
            for fragment, host in ((a, b), (b, a)):
                # The one behind may be occluded, if not larger; one that reaches no higher may hang from an
                # overhang (a top seen edge-on, of any size), behind it only when clearly lower (far legs).
                behind = depth[fragment] > depth[host]
                small = pixels[fragment] <= params.join_max_size_ratio * pixels[host]
                if behind and small and pixels[host] >= params.min_object_px:
                    candidates.append((fragment, host, params.join_margin_m, params.join_inside_fraction, False))
                if under(fragment, host) and (not behind or top[fragment] <= top[host] - params.join_below_behind_m):
                    candidates.append((fragment, host, params.join_below_margin_m, params.join_inside_fraction, True))
    if not candidates:
        return mapping
    plane_uv = grid.points.reshape(-1, 3) @ _plane_axes(ground.normal)

    # A host's footprint is that of the object it belongs to (a table top's front face stands for the whole table).
    def footprint(k: int) -> np.ndarray:
        return plane_uv[order[starts[k] : starts[k + 1]]]

    def group_footprint(k: int) -> np.ndarray:
        return plane_uv[_object_cells(groups, mapping, mapping[k])]

    # Smallest fragments first, each to its largest qualifying host.
    top_planes: dict[int, tuple] = {}
    points = grid.points.reshape(-1, 3)

    def stands_on_top(fragment: int, tops) -> bool:
        """Whether region ``fragment`` stands on one of the table-top regions ``tops``."""
        for top in tops:
            if top not in top_planes:
                top_planes[top] = fit_plane(points, order[starts[top] : starts[top + 1]])
            if _stands_on(points[order[starts[fragment] : starts[fragment + 1]]], top_planes[top], params):
                return True
        return False

    def tops_of(host: int) -> np.ndarray:
        """The table-top regions of the object ``host`` belongs to."""
        return np.flatnonzero(mapping[first_top + 1 :] == mapping[host]) + first_top + 1

    on_sides = np.bincount(ids[_outline_sides(outline, params).ravel()], minlength=count + 1) > 0

    def overhangs(host: int, fragment: int, host_uv: np.ndarray, fragment_uv: np.ndarray, margin: float) -> bool:
        """Whether ``host`` hangs over ``fragment`` with its connection out of view: ``fragment`` stands on the first
        plane, ``host`` is more than ``overhang_gap_m`` above its highest patch, not cut by the outline below or
        beside, standing on no table top, and within ``fragment``'s footprint grown by ``margin`` (an office chair's
        seat and back over its base, the gas spring hidden behind the back)."""
        return bool(
            params.overhang_gap_m > 0
            and bottom[fragment] <= params.float_min_height_m
            and bottom[host] > top[fragment] + params.overhang_gap_m
            and not on_sides[host]
            and not stands_on_top(host, range(first_top + 1, count + 1))
            and _inside_footprint(fragment_uv, host_uv, margin) >= params.join_inside_fraction
        )

    for fragment, host, margin, share, below in sorted(candidates, key=lambda p: (pixels[p[0]], -pixels[p[1]], p)):
        if mapping[fragment] != fragment:
            continue  # already joined
        if stands_on_top(fragment, tops_of(host)):
            continue
        host_uv, fragment_uv = group_footprint(host), footprint(fragment)
        # The share within the host's bounding box grown by the margin bounds the share within its hull.
        lo, hi = host_uv.min(axis=0) - margin, host_uv.max(axis=0) + margin
        in_box = np.mean(((fragment_uv >= lo) & (fragment_uv <= hi)).all(axis=1))
        if (in_box >= share and _inside_footprint(host_uv, fragment_uv, margin) >= share) or (
            below and overhangs(host, fragment, footprint(host), fragment_uv, margin)
        ):
            mapping[mapping == fragment] = mapping[host]
    return mapping


def _join_floating(
    grid: PatchGrid,
    labels: np.ndarray,
    groups: tuple[np.ndarray, np.ndarray],
    mapping: np.ndarray,
    support: np.ndarray,
    outline: np.ndarray,
    height: np.ndarray,
    params: SegmenterParams,
) -> np.ndarray:
    """``mapping`` with floating regions joined to the nearest region in 3-D within ``float_join_m``.

    A region floats when its lowest patch is more than ``float_min_height_m`` above the first plane and, below its
    bottom edge in the image, nothing holds it up: within ``float_look_patches`` under each of its bottom patches
    there is no patch of another region or dropped fragment that is in front of it (it may hide what the region
    stands on), continues it, or lies at most ``float_hold_m`` (or the depth-jump threshold) behind it (a box it
    overhangs); only no reading, support planes and the far background. Regions on the outline below or beside them
    are left alone (what holds them up may be out of view).
    A candle whose thin arm the sensor lost floats; the upper of two stacked boxes does not.
    """
    if params.float_join_m <= 0:
        return mapping
    mapped = np.take(mapping, labels)
    count = len(mapping) - 1
    # Cheap tests first: off the outline and its lowest patch above the first plane.
    order, starts = groups
    lowest = np.full(count + 1, np.inf, dtype=np.float32)  # per object, from its regions' lowest patches
    np.minimum.at(
        lowest, mapping, np.nan_to_num(_region_extreme(height.ravel(), order, starts, np.minimum), nan=np.inf)
    )
    lowest[~np.isfinite(lowest)] = np.nan
    # Cut by the image border below or beside it, what holds it up may be out of view; cut above, it still shows.
    on_outline = np.bincount(mapped[_outline_sides(outline, params)], minlength=count + 1) > 0
    floating = (np.nan_to_num(lowest, nan=-np.inf) > params.float_min_height_m) & ~on_outline
    floating[0] = False
    if not floating.any():
        return mapping
    z = grid.points[..., 2]
    here, below = mapped[:-1], mapped[1:]
    bottom = (here > 0) & (below != here)
    holds = np.zeros(here.shape, dtype=bool)
    for step in range(1, params.float_look_patches + 1):  # a surface within a few patches below may hold it
        under = (slice(step, None), slice(None))
        holds[: here.shape[0] - step + 1] |= (
            grid.valid[under]
            & ~support[under]
            & (mapped[under] != mapped[:-step])
            & (z[under] < z[:-step] + np.maximum(grid.jump[:-step], params.float_hold_m))
        )
    n_bottom = np.bincount(here[bottom], minlength=count + 1)
    n_held = np.bincount(here[bottom & holds], minlength=count + 1)
    floating &= (n_bottom > 0) & (n_held <= 0.1 * n_bottom)
    if not floating.any():
        return mapping
    points = grid.points.reshape(-1, 3)
    sizes = np.bincount(mapping, weights=starts[1:] - starts[:-1], minlength=count + 1)
    reach, cols = params.float_reach_patches, mapped.shape[1]
    for k in sorted(np.flatnonzero(floating), key=lambda k: sizes[k]):
        cells = _object_cells(groups, mapping, k)
        r, c = cells // cols, cells % cols
        window = mapped[max(r.min() - reach, 0) : r.max() + reach + 1, max(c.min() - reach, 0) : c.max() + reach + 1]
        best, best_d = 0, params.float_join_m
        mine = points[cells[::2]].astype(np.float64)
        lo, hi = mine.min(axis=0), mine.max(axis=0)
        for other in np.unique(window):
            if other == 0 or other == k:
                continue
            theirs = points[_object_cells(groups, mapping, other)][::2].astype(np.float64)
            if len(theirs) == 0:
                continue  # joined into another object meanwhile
            # Their bounding boxes' gap bounds the closest distance from below: skip the pairs it rules out.
            gap = np.maximum(np.maximum(lo - theirs.max(axis=0), theirs.min(axis=0) - hi), 0)
            if float(np.sqrt((gap**2).sum())) >= best_d:
                continue
            d = _closest_distance(mine, theirs)
            if d < best_d:
                best, best_d = int(other), d
        if best:
            mapping[mapping == k] = mapping[best] if mapping[best] else best
    return mapping


def _closest_distance(a: np.ndarray, b: np.ndarray) -> float:
    """Smallest distance between points ``a`` (N, 3) and ``b`` (M, 3) (metres), from the expansion
    ``|p - q|^2 = |p|^2 + |q|^2 - 2 p.q`` (one matrix product, not an (N, M, 3) array)."""
    squared = (a * a).sum(axis=1)[:, None] + (b * b).sum(axis=1)[None, :] - 2.0 * (a @ b.T)
    return float(np.sqrt(max(float(squared.min()), 0.0)))


def _join_posts(
    grid: PatchGrid,
    labels: np.ndarray,
    groups: tuple[np.ndarray, np.ndarray],
    mapping: np.ndarray,
    ground: Plane,
    height: np.ndarray,
    params: SegmenterParams,
) -> np.ndarray:
    """``mapping`` with posts joined to the object whose underside their top meets (see ``post_gap_m``).

    A post: an object whose footprint on the first plane is at most ``post_max_width_m`` wide (the shorter side of
    its smallest enclosing rectangle: depth noise stretches a far leg's footprint along the view, not across) and
    whose lowest patch lies within ``post_foot_m`` of the plane (its foot's patches may have gone to the plane).
    Its top: the highest patch of each of its columns in the image. It joins the object holding, within
    ``post_look_patches`` rows above those tops, patches that lie from the post's top height (less
    ``float_min_height_m``) up to ``post_gap_m`` above it and no farther from the camera than the post's top (plus
    the depth-jump threshold), in at least half of its columns; of several, the one holding most. The upper object
    occludes the post's upper end or rests on it: a table's far legs under the front rim of its top seen edge-on.
    The host's own footprint is not tested: seen edge-on, a top shows only its front face.
    """
    if params.post_gap_m <= 0 or params.post_look_patches < 1:
        return mapping
    low, high = _object_extremes(height, groups, mapping)
    # A cheap bound before the rectangle test: the span across the view (camera x), at most 5 widths (a slanted or
    # obliquely seen leg spans more than its width; tighter bounds lost joins that count on room frames).
    left, right = _object_extremes(grid.points[..., 0], groups, mapping)
    posts = np.flatnonzero((low <= params.post_foot_m) & (right - left <= 5 * params.post_max_width_m))
    if not posts.size:
        return mapping
    mapped = np.take(mapping, labels)
    z = grid.points[..., 2]
    uv = grid.points.reshape(-1, 3) @ _plane_axes(ground.normal)
    rows, cols = labels.shape
    look = params.post_look_patches
    size = np.bincount(mapped.ravel(), minlength=len(mapping))
    for k in posts[np.argsort(size[posts], kind="stable")]:
        if mapping[k] != k:
            continue
        cells = _object_cells(groups, mapping, k)
        if len(cells) < 3 or min(cv2.minAreaRect(uv[cells].astype(np.float32))[1]) > params.post_max_width_m:
            continue
        top_row = np.full(cols, rows, dtype=np.int64)
        np.minimum.at(top_row, cells % cols, cells // cols)
        columns = np.flatnonzero(top_row < rows)
        top = top_row[columns]
        reach = z[top, columns] + grid.jump[top, columns]
        # (look, n): the patches 1..look rows above each column's top
        r = top[None, :] - np.arange(1, look + 1)[:, None]
        inside = r >= 0
        r = np.maximum(r, 0)
        c = np.broadcast_to(columns, r.shape)
        owner, h = mapped[r, c], height[r, c]
        ok = (
            inside
            & (owner > 0)
            & (owner != k)
            & (h >= high[k] - params.float_min_height_m)
            & (h <= high[k] + params.post_gap_m)
            & (z[r, c] <= reach[None, :])
        )
        if not ok.any():
            continue
        votes = np.bincount(np.unique(owner[ok] * cols + c[ok]) // cols)  # a host counts once a column
        tied = np.flatnonzero(votes == votes.max())
        host = int(tied[np.argmax(size[tied])])  # of hosts with as many votes, the largest
        if votes[host] >= 0.5 * len(columns):
            mapping[mapping == k] = mapping[host]
            mapped[mapped == k] = mapping[host]
            size[mapping[host]] += size[k]
    return mapping


def _join_top_strips(
    grid: PatchGrid,
    labels: np.ndarray,
    groups: tuple[np.ndarray, np.ndarray],
    mapping: np.ndarray,
    height: np.ndarray,
    params: SegmenterParams,
) -> np.ndarray:
    """``mapping`` with flat strips joined to the neighbouring object whose top they continue: objects whose patches
    all lie within ``strip_spread_m`` of one height, more than ``post_foot_m`` above the first plane, join the
    largest object within two patches of them in the image whose highest patch lies within ``strip_spread_m`` of
    that height (0 = off). A table top seen at a grazing angle, too small for a plane, breaks at depth jumps into
    strips behind its front edge; a book lying on the top stands higher by its thickness."""
    if params.strip_spread_m <= 0:
        return mapping
    low, high = _object_extremes(height, groups, mapping)
    strips = np.flatnonzero((high - low <= params.strip_spread_m) & (low > params.post_foot_m))
    if not strips.size:
        return mapping
    mapped = np.take(mapping, labels)
    neighbours: dict[int, set[int]] = {}
    for a, b in _neighbour_pairs(mapped, 2):
        neighbours.setdefault(a, set()).add(b)
        neighbours.setdefault(b, set()).add(a)
    size = np.bincount(mapped.ravel(), minlength=len(mapping))
    for k in strips[np.argsort(size[strips], kind="stable")]:
        level = 0.5 * (low[k] + high[k])
        near = neighbours.get(int(k), ())
        hosts = [j for j in near if abs(high[j] - level) <= params.strip_spread_m and size[j] > size[k]]
        if hosts:
            host = int(mapping[max(hosts, key=lambda j: size[j])])
            mapping[mapping == k] = host
            size[host] += size[k]
    return mapping


def _object_extremes(
    values: np.ndarray, groups: tuple[np.ndarray, np.ndarray], mapping: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Per object id of ``mapping`` (count + 1,): the smallest and largest of the (R, C) ``values`` over its patches
    (nan for ids that are no object)."""
    order, starts = groups
    flat = values.ravel()
    low = np.full(len(mapping), np.inf, dtype=np.float32)
    high = np.full(len(mapping), -np.inf, dtype=np.float32)
    np.minimum.at(low, mapping, np.nan_to_num(_region_extreme(flat, order, starts, np.minimum), nan=np.inf))
    np.maximum.at(high, mapping, np.nan_to_num(_region_extreme(flat, order, starts, np.maximum), nan=-np.inf))
    none = ~np.isfinite(low) | ~np.isfinite(high)
    none[0] = True
    low[none], high[none] = np.nan, np.nan
    return low, high


def _join_hidden_halves(
    grid: PatchGrid,
    labels: np.ndarray,
    groups: tuple[np.ndarray, np.ndarray],
    mapping: np.ndarray,
    height: np.ndarray,
    params: SegmenterParams,
) -> np.ndarray:
    """``mapping`` with two objects joined that something nearer cuts apart along the patch rows (see
    ``SegmenterParams.hidden_gap_m``; 0 = off): each run of an object's patches along a row is paired with the next
    runs of the row across at most ``_HIDDEN_RUNS - 1`` nearer objects between them."""
    if params.hidden_gap_m <= 0:
        return mapping
    objects = mapping[labels]
    on = objects > 0
    begins, ends = on.copy(), on.copy()  # a run begins where the patch to its left differs, ends likewise
    begins[:, 1:] &= objects[:, 1:] != objects[:, :-1]
    ends[:, :-1] &= objects[:, :-1] != objects[:, 1:]
    row, first = np.nonzero(begins)
    last = np.nonzero(ends)[1]
    ids = objects[row, first]
    z = np.where(grid.valid, grid.points[..., 2], -np.inf)  # no reading: never behind anything
    farthest = _range_max(z)
    end_z, jump, end_xyz, end_up = z[row, last], grid.jump[row, last], grid.points[row, last], height[row, last]
    pairs, hidden_rows = [], []
    going = np.ones(len(row), dtype=bool)  # the scan from run i still goes on
    for k in range(1, _HIDDEN_RUNS + 1):
        i = np.flatnonzero(going[: len(row) - k])
        j = i + k
        i, j = i[row[j] == row[i]], j[row[j] == row[i]]
        i, j = i[ids[j] != ids[i]], j[ids[j] != ids[i]]  # a's own run again: its facing end lies further on
        r, start = row[i], first[j]
        behind = farthest(r, last[i] + 1, start)  # the farthest reading between them
        hidden = behind < np.minimum(end_z[i], z[r, start]) - jump[i]
        # A stretch without readings (behind: -inf) hides something only between ends at one depth: beside a nearer
        # object it is the projector's shadow on the surface behind.
        seen = (behind > -np.inf) | (np.abs(end_z[i] - z[r, start]) <= jump[i])
        gap = np.sum((grid.points[r, start] - end_xyz[i]) ** 2, axis=1)
        close = (
            (start > last[i] + 1)
            & (gap <= params.hidden_gap_m**2)
            & (np.abs(height[r, start] - end_up[i]) <= params.hidden_rise_m)
        )
        pairs.append(np.stack([ids[i][close], ids[j][close]], axis=1))
        hidden_rows.append((hidden & seen)[close])
        going[:] = False
        going[i] = np.maximum(behind, z[r, start]) < end_z[i] - jump[i]  # what follows lies behind nearer things
    pairs, hidden_rows = np.concatenate(pairs), np.concatenate(hidden_rows)
    if not len(pairs):
        return mapping
    keys = np.sort(pairs, axis=1) @ np.array([len(mapping), 1])
    unique, index = np.unique(keys, return_inverse=True)
    hidden_count = np.bincount(index, weights=hidden_rows, minlength=len(unique))
    open_count = np.bincount(index, weights=~hidden_rows, minlength=len(unique))
    top = _object_extremes(height, groups, mapping)[1]  # how high each object reaches
    for key, hidden_n, open_n in zip(unique.tolist(), hidden_count, open_count, strict=True):
        a, b = divmod(key, len(mapping))
        same_top = abs(top[a] - top[b]) <= params.hidden_rise_m  # halves of one thing, not a vase on a table
        if hidden_n >= params.hidden_min_rows and open_n == 0 and same_top and mapping[a] and mapping[b]:
            mapping[mapping == mapping[b]] = mapping[a]
    return mapping


#: Runs of object patches along a row that :func:`_join_hidden_halves` pairs a run with (the next one, and the one
#: behind a nearer object between).
_HIDDEN_RUNS = 2


def _range_max(values: np.ndarray):
    """``f(rows, lo, hi)``: the largest of ``values[row, lo:hi]`` for each row and column range (-inf when empty),
    from a sparse table of the (R, C) ``values`` (powers of two wide)."""
    table = [values]
    while 2 ** len(table) <= values.shape[1]:
        half = 2 ** (len(table) - 1)
        previous = table[-1]
        table.append(np.maximum(previous[:, :-half], previous[:, half:]))

    def most(rows: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        width = np.maximum(hi - lo, 1)
        level = np.floor(np.log2(width)).astype(np.int64)
        out = np.full(len(rows), -np.inf, dtype=values.dtype)
        for p in np.unique(level[hi > lo]).tolist():
            at = np.flatnonzero((level == p) & (hi > lo))
            out[at] = np.maximum(table[p][rows[at], lo[at]], table[p][rows[at], hi[at] - 2**p])
        return out

    return most


def _join_cut_legs(
    grid: PatchGrid,
    groups: tuple[np.ndarray, np.ndarray],
    mapping: np.ndarray,
    outline: np.ndarray,
    ground: Plane,
    height: np.ndarray,
    params: SegmenterParams,
) -> np.ndarray:
    """``mapping`` with legs whose top the image's upper edge cuts off joined into one object: objects touching the
    outline's top band, standing on the first plane (lowest patch within ``float_min_height_m`` of it), with a
    footprint (convex hull on the plane) under ``legs_max_area_m2``, their footprints' centres within
    ``legs_join_m`` of each other (a table's or a chair's legs under a top or seat out of view; 0 = off)."""
    if params.legs_join_m <= 0:
        return mapping
    top_band = (outline & ~_outline_sides(outline, params)).ravel()
    height = height.ravel()
    uv = grid.points.reshape(-1, 3) @ _plane_axes(ground.normal)
    legs = []
    for k in np.unique(mapping):
        if k == 0:
            continue
        cells = _object_cells(groups, mapping, k)
        if len(cells) < 3 or not top_band[cells].any() or height[cells].min() > params.float_min_height_m:
            continue
        if cv2.contourArea(cv2.convexHull(uv[cells])) <= params.legs_max_area_m2:
            legs.append((k, uv[cells].mean(axis=0)))
    for i, (leg, centre) in enumerate(legs):
        for other, other_centre in legs[:i]:
            if np.linalg.norm(centre - other_centre) < params.legs_join_m and mapping[leg] != mapping[other]:
                mapping[mapping == mapping[leg]] = mapping[other]
    return mapping


def _outline_sides(outline: np.ndarray, params: SegmenterParams) -> np.ndarray:
    """(R, C) bool: the frame's outline but its top band (the patches within ``outline_band_px`` of the image's
    sides and bottom): an object cut there may have its foot, or what holds it up, out of view."""
    sides = outline.copy()
    sides[: params.outline_band_px // params.patch_px] = False
    return sides


def _object_cells(groups: tuple[np.ndarray, np.ndarray], mapping: np.ndarray, k: int) -> np.ndarray:
    """Flat patch indices of the regions that ``mapping`` maps to object ``k`` (``groups`` from :func:`_groups`)."""
    order, starts = groups
    return np.concatenate([order[starts[r] : starts[r + 1]] for r in np.flatnonzero(mapping == k)] + [order[:0]])


def _region_extreme(values: np.ndarray, order: np.ndarray, starts: np.ndarray, ufunc) -> np.ndarray:
    """(count + 1,) ``ufunc`` (np.minimum or np.maximum) reduction of the flat ``values`` over each region, from
    :func:`_groups`' ``order`` and ``starts``; nan for regions without patches."""
    out = np.full(len(starts) - 1, np.nan, dtype=np.float32)
    some = starts[:-1] < starts[1:]
    out[some] = ufunc.reduceat(values[order], starts[:-1][some])
    return out


def _inside_footprint(host_uv: np.ndarray, fragment_uv: np.ndarray, margin_m: float) -> float:
    """Share of ``fragment_uv`` (N, 2) plane coordinates (metres) within ``margin_m`` of the convex hull of
    ``host_uv``: on the inner side of every hull edge's line moved out by the margin (the hull grown with
    mitred corners)."""
    hull = cv2.convexHull(host_uv.astype(np.float32)).reshape(-1, 2).astype(np.float64)
    if len(hull) < 3:
        return 0.0
    edges = np.roll(hull, -1, axis=0) - hull
    outward = np.stack([edges[:, 1], -edges[:, 0]], axis=1)  # convexHull is clockwise in (u, v): right normals
    length = np.linalg.norm(outward, axis=1)
    keep = length > 1e-12
    outward = outward[keep] / length[keep, None]
    if np.mean(((host_uv.mean(axis=0) - hull[keep]) * outward).sum(axis=1) < 0) < 0.5:
        outward = -outward  # the other orientation: the centre must lie on the inner side
    distance = ((fragment_uv[:, None, :] - hull[keep][None]) * outward[None]).sum(axis=2)  # (N, E)
    return float(np.mean(distance.max(axis=1) <= margin_m))
