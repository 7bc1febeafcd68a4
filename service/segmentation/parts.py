"""Parts: each object split bottom-up at concave boundaries and kept whole across convex ones.

LCCP's criterion (Stein et al., CVPR 2014) on the patch grid: two patches with centroids x_i, x_j and
normals n_i, n_j (towards the camera, i.e. out of the surface) meet convexly when
``(n_i - n_j) . (x_i - x_j) > 0`` or when their normals differ by less than ``concavity_tolerance_deg``.
The link between neighbouring patches is tested on the patches ``convexity_stride_patches`` apart across
it (a wider stride sees a rounded joint as the bend it is); concave links are cut and the parts are the
connected pieces of each object. Pieces smaller than ``min_part_px`` merge into the neighbour they share
the longest border with, and so do strips thinner than ``min_part_thickness_px`` on average (area over the
longer side of their bounding box) and the smallest pieces of an object beyond ``max_parts_per_object``.
"""

from __future__ import annotations

import heapq

import numpy as np

from service.segmentation.graph import border_lengths, components
from service.segmentation.params import SegmenterParams
from service.segmentation.patches import PatchGrid, patch_normals
from service.segmentation.planes import Plane
from service.segmentation.stacks import split_stacks


def concave_links(
    points: np.ndarray, normals: np.ndarray, has_normal: np.ndarray, params: SegmenterParams
) -> tuple[np.ndarray, np.ndarray]:
    """(R, C - 1) and (R - 1, C) bool: links whose two sides meet concavely (False where unknown), from
    patch centroids and normals (R, C, 3) and where the normals are defined (R, C)."""
    stride = params.convexity_stride_patches
    lo, hi = (stride - 1) // 2, stride - 1 - (stride - 1) // 2
    cos_tol = np.float32(np.cos(np.radians(params.concavity_tolerance_deg)))
    out = []
    for axis in (1, 0):
        n = points.shape[axis]
        # Link k joins patch k and k + 1 along the axis; it is judged on patches k - lo and k + 1 + hi.
        concave = np.zeros(_shape_minus_one(has_normal.shape, axis), dtype=bool)
        first, last = lo, n - 1 - hi  # links k in [first, last) have both judged patches in the grid
        if last > first:
            a = _take(slice(first - lo, last - lo), axis)
            b = _take(slice(first + 1 + hi, last + 1 + hi), axis)
            na, nb = normals[a], normals[b]
            xa, xb = points[a], points[b]
            known = has_normal[a] & has_normal[b]
            bent = np.einsum("...i,...i->...", na, nb) < cos_tol
            inward = np.einsum("...i,...i->...", na - nb, xa - xb) < 0
            concave[_take(slice(first, last), axis)] = known & bent & inward
        out.append(concave)
    return out[0], out[1]


def _shape_minus_one(shape: tuple[int, int], axis: int) -> tuple[int, int]:
    return (shape[0], shape[1] - 1) if axis == 1 else (shape[0] - 1, shape[1])


def _take(s: slice, axis: int) -> tuple[slice, slice]:
    return (slice(None), s) if axis == 1 else (s, slice(None))


def split_parts(
    grid: PatchGrid, objects: np.ndarray, n_objects: int, params: SegmenterParams, ground: Plane | None = None
) -> tuple[np.ndarray, list[list[int]]]:
    """Part (segment) id per patch, (R, C) int32 (0 = none), and each object's segment ids; parts stacked on
    each other's flat tops above the ``ground`` plane become objects of their own (``stacks``).

    Segment ids run 1..N object by object; at most ``max_parts_per_object`` in an object (``_merge_small``) and
    ``max_segments`` in all: beyond that the parts of the smallest objects are merged into one segment each, and
    the smallest objects dropped if still too many.
    """
    out = np.zeros(objects.shape, dtype=np.int32)
    rows, cols = np.flatnonzero(objects.any(axis=1)), np.flatnonzero(objects.any(axis=0))
    if n_objects == 0 or len(rows) == 0:
        return out, []
    # Everything below looks at object patches and the links between them only: work in their bounding box.
    r0, r1, c0, c1 = rows[0], rows[-1] + 1, cols[0], cols[-1] + 1
    objects = objects[r0:r1, c0:c1]
    points, counts = grid.points[r0:r1, c0:c1], grid.pixel_count[r0:r1, c0:c1]
    same_h = (objects[:, :-1] == objects[:, 1:]) & (objects[:, :-1] > 0)
    same_v = (objects[:-1] == objects[1:]) & (objects[:-1] > 0)
    # Normals of an object's patches from its own patches only (not bent by the floor it stands on).
    link_h = grid.link_h[r0:r1, c0 : c1 - 1] & same_h
    link_v = grid.link_v[r0 : r1 - 1, c0:c1] & same_v
    normals, has_normal = patch_normals(points, link_h, link_v, params.normal_window_patches)
    concave_h, concave_v = concave_links(points, normals, has_normal, params)
    nodes = objects > 0
    n_pieces, pieces, extent = components(nodes, link_h & ~concave_h, link_v & ~concave_v, with_extent=True)
    sizes = np.bincount(pieces.ravel(), weights=counts.ravel(), minlength=n_pieces + 1)
    # A thin strip along a cut (a patch row whose normal is halfway round a bend) merges as a small piece.
    thin = sizes < params.min_part_thickness_px * extent * params.patch_px
    owner = np.zeros(n_pieces + 1, dtype=np.int64)
    owner[pieces.ravel()] = objects.ravel()
    borders = border_lengths(pieces, same_h, same_v)
    root = _merge_small(sizes, owner, borders, thin, params)
    pieces = root[pieces]
    owner, n_objects = split_stacks(
        pieces,
        owner,
        n_objects,
        _root_borders(borders, root),
        (link_h, link_v),
        points,
        normals,
        has_normal,
        counts,
        ground,
        params,
    )

    object_pixels = np.bincount(owner[pieces].ravel(), weights=counts.ravel(), minlength=n_objects + 1)
    parts_of = {k: [] for k in range(1, n_objects + 1)}
    for piece in np.flatnonzero(root == np.arange(len(root)))[1:]:
        parts_of[int(owner[piece])].append(int(piece))
    order = sorted(parts_of, key=lambda k: (-object_pixels[k], k))
    budget = params.max_segments
    mapping = np.zeros(len(root), dtype=np.int32)
    objects_out: list[list[int]] = []
    next_id = 1
    for rank, obj in enumerate(order):
        pieces_here = sorted(parts_of[obj])
        if not pieces_here or budget == 0:
            continue
        later = len(order) - rank - 1
        if len(pieces_here) > budget - min(later, budget - 1):  # leave one segment for each later object
            mapping[pieces_here] = next_id
            ids = [next_id]
        else:
            ids = list(range(next_id, next_id + len(pieces_here)))
            mapping[pieces_here] = ids
        next_id += len(ids)
        budget -= len(ids)
        objects_out.append(ids)
    out[r0:r1, c0:c1] = mapping[pieces]
    return out, objects_out


def _root_borders(borders: dict[tuple[int, int], int], root: np.ndarray) -> dict[tuple[int, int], int]:
    """The border lengths between the pieces after merging (``root``: each piece's), from those before."""
    merged: dict[tuple[int, int], int] = {}
    for (a, b), length in borders.items():
        ra, rb = int(root[a]), int(root[b])
        if ra != rb:
            key = (min(ra, rb), max(ra, rb))
            merged[key] = merged.get(key, 0) + length
    return merged


def _merge_small(
    sizes: np.ndarray, owner: np.ndarray, borders: dict, thin: np.ndarray, params: SegmenterParams
) -> np.ndarray:
    """Root piece of every piece after merging the small and ``thin`` ones and those over the per-object cap.
    Smallest first; a piece that grew by a merge is no longer thin. Pieces that share no border with the rest of
    their object (an object the merge made of separate regions) and are beyond the cap after that join the
    smallest piece kept."""
    n = len(sizes)
    # Python lists: the loop below reads them element by element, where numpy scalars cost several times more.
    parent, size, owners, thin = list(range(n)), sizes.astype(np.float64).tolist(), owner.tolist(), thin.tolist()
    adjacency: list[dict[int, int]] = [{} for _ in range(n)]
    for (a, b), length in borders.items():
        if owners[a] == owners[b]:
            adjacency[a][b] = length
            adjacency[b][a] = length
    count = np.bincount(owner[1:], minlength=int(owner.max(initial=0)) + 1).tolist()
    cap, min_px = params.max_parts_per_object, params.min_part_px
    # Only small or thin pieces and those of objects over the cap can ever merge away (sizes only grow, a piece
    # stops being thin and an object's count only falls): the others enter the heap only once they grow.
    heap = [(size[k], k) for k in range(1, n) if size[k] < min_px or thin[k] or count[owners[k]] > cap]
    heapq.heapify(heap)
    while heap:
        s, k = heapq.heappop(heap)
        if parent[k] != k or s != size[k]:
            continue  # merged away, or a stale entry
        obj = owners[k]
        small = s < min_px or thin[k]
        if (not small and count[obj] <= cap) or not adjacency[k]:
            continue
        neighbours = adjacency[k]
        target = max(neighbours, key=lambda j: (neighbours[j], size[j], -j))
        parent[k] = target
        size[target] += size[k]
        thin[target] = False
        count[obj] -= 1
        for j, length in neighbours.items():
            if j == target:
                continue
            adjacency[j].pop(k, None)
            adjacency[j][target] = adjacency[j].get(target, 0) + length
            adjacency[target][j] = adjacency[target].get(j, 0) + length
        adjacency[target].pop(k, None)
        adjacency[k] = {}
        heapq.heappush(heap, (size[target], target))
    parent, count = np.array(parent), np.array(count)
    for obj in np.flatnonzero(count > cap):  # still over the cap: pieces without a border to merge across
        kept = sorted((k for k in range(1, n) if parent[k] == k and owner[k] == obj), key=lambda k: (-size[k], k))
        parent[kept[cap:]] = kept[cap - 1]
    # Resolve chains to roots.
    while True:
        grand = parent[parent]
        if np.array_equal(grand, parent):
            return parent
        parent = grand
