"""Support planes (floor, table tops, walls) found by RANSAC on the patch grid with a least-squares refit.

No assumption about where the floor is: the camera may be tilted and at any height. Each hypothesis is one
patch's centroid and normal; a patch supports a plane when it lies within ``a + b z^2`` metres of it and its
normal is within ``plane_angle_deg``. The best hypothesis (most supporting patches among those not yet
taken by an earlier plane, each patch counted once) is refitted by least squares to its supporters.
The largest plane must hold ``min_plane_fraction`` of the valid patches; each further plane
``min_extra_plane_fraction`` and ``outline_piece_fraction`` of its patches in connected pieces that reach the
frame's outline (within ``outline_band_px`` of the image border), so that a table-like seat or box top in
mid-frame is not taken for support (a wall broken into pieces by the furniture in front is), and
one that is not parallel to the first must have almost nothing behind it (a wall; a cupboard's front or an
animal's flank has the floor beyond it). A plane parallel to the first and well above it is a raised
surface (``is_raised``: a table top), kept wherever it lies; ``objects`` makes the tops objects.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from service.segmentation.params import SegmenterParams
from service.segmentation.patches import PatchGrid

#: Patches sampled per plane to seed and score the RANSAC hypotheses.
_SAMPLE = 512
#: Supporting patches a least-squares refit uses at most (evenly spaced in raster order).
_FIT_POINTS = 2048


@dataclass(frozen=True)
class Plane:
    """A support plane ``normal . x + offset = 0`` (camera frame, metres; ``normal`` unit, towards the
    camera, so ``offset`` > 0 is the camera's distance to the plane) and its pixel count."""

    normal: tuple[float, float, float]
    offset: float
    pixels: int

    def to_dict(self) -> dict:
        return {"normal": list(self.normal), "offset_m": self.offset, "pixels": self.pixels}

    def distance(self, points: np.ndarray) -> np.ndarray:
        """Signed distance (metres, float32; > 0 on the camera's side) of ``points`` (..., 3) from the plane."""
        return points @ np.asarray(self.normal, dtype=np.float32) + np.float32(self.offset)


def outline_mask(valid: np.ndarray, band: int) -> np.ndarray:
    """(R, C) bool: valid patches on the frame's outline, within ``band`` patches of the grid border (a
    Kinect frame has a rim without readings, so the image border itself often has none)."""
    near = np.zeros(valid.shape, dtype=bool)
    band = max(band, 1)
    near[:band] = near[-band:] = True
    near[:, :band] = near[:, -band:] = True
    return near & valid


def find_planes(grid: PatchGrid, params: SegmenterParams) -> tuple[list[Plane], np.ndarray, np.ndarray]:
    """Support planes (the ground first: ``ground_min_up``), the (R, C) int8 plane index of each patch (-1 = none)
    and the outline mask."""
    rows, cols = grid.valid.shape
    label = np.full((rows, cols), -1, dtype=np.int8)
    outline = outline_mask(grid.valid, params.outline_band_px // params.patch_px)
    planes: list[Plane] = []
    n_valid = int(grid.valid.sum())
    if n_valid == 0:
        return planes, label, outline
    # Patches with a normal seed, score and support planes; those without one (on outlines) join the plane
    # they lie on.
    flat_label = label.reshape(-1)
    index = np.flatnonzero(grid.has_normal.reshape(-1))
    loose = np.flatnonzero((grid.valid & ~grid.has_normal).reshape(-1))
    points, normals = grid.points.reshape(-1, 3)[index], grid.normals.reshape(-1, 3)[index]
    loose_points = grid.points.reshape(-1, 3)[loose]
    # An even sample of about _SAMPLE valid patches (for what lies behind a wall).
    step = max(grid.valid.size // _SAMPLE, 1)
    all_points = grid.points.reshape(-1, 3)[::step][grid.valid.reshape(-1)[::step]]
    a, b = np.float32(params.plane_distance_a_m), np.float32(params.plane_distance_b_per_m)
    tolerance = a + b * points[:, 2] ** 2
    loose_tolerance = a + b * loose_points[:, 2] ** 2
    cos_angle = np.float32(np.cos(np.radians(params.plane_angle_deg)))
    free = np.ones(len(index), dtype=bool)
    loose_free = np.ones(len(loose), dtype=bool)
    counts = grid.pixel_count.reshape(-1)
    rng = np.random.default_rng(params.ransac_seed)
    for _ in range(params.max_planes):
        candidates = np.flatnonzero(free)
        needed = (params.min_extra_plane_fraction if planes else params.min_plane_fraction) * n_valid
        if len(candidates) < max(3, needed):
            break
        # Hypotheses are seeded and scored on a random sample of the free patches.
        sample = rng.choice(candidates, size=min(_SAMPLE, len(candidates)), replace=False)
        seeds = sample[: params.ransac_hypotheses]
        hyp_n = normals[seeds]  # (K, 3)
        hyp_d = -np.einsum("ki,ki->k", hyp_n, points[seeds])
        dist = np.abs(points[sample] @ hyp_n.T + hyp_d[None, :])  # (M, K)
        agree = normals[sample] @ hyp_n.T > cos_angle
        score = ((dist < tolerance[sample, None]) & agree).sum(axis=0)
        best = int(np.argmax(score))
        normal, offset = hyp_n[best], np.float32(hyp_d[best])
        members = _supporters(points, normals, free, normal, offset, tolerance, cos_angle)
        if members.sum() >= 3:
            normal, offset = fit_plane(points, np.flatnonzero(members))
            members = _supporters(points, normals, free, normal, offset, tolerance, cos_angle)
        on = loose_free & (np.abs(loose_points @ normal + offset) < loose_tolerance)
        cells = np.concatenate([index[members], loose[on]])
        if len(cells) < needed and not planes:
            break  # the best plane is too small: no support surface in view
        ground = _ground(planes, params)
        raised = ground is not None and is_raised(normal, offset, planes[ground], params)
        # The first plane facing up is the ground (until a lower one shows: then it is a table top), whatever
        # lies below it; the wall tests are for the others.
        first_up = _faces_up(normal, params) and not (ground is not None and _faces_up(planes[ground].normal, params))
        if raised:
            needed = params.table_min_plane_fraction * n_valid
        elif first_up:  # a floor showing below a wall that fills the view
            needed = params.ground_min_plane_fraction * n_valid
        wall_like = bool(planes) and not raised and not first_up
        if (
            len(cells) < needed
            or (wall_like and not reaches_outline(cells, outline, params.outline_piece_fraction))
            or (wall_like and _share_behind(all_points, normal, offset, params) > params.wall_max_behind_fraction)
        ):
            free &= ~members  # not support: its patches stay for the objects, but seed no further plane
            continue
        flat_label[cells] = len(planes)
        free &= ~members
        loose_free &= ~on
        pixels = int(counts[cells].sum())
        planes.append(Plane(tuple(float(c) for c in normal), float(offset), pixels))
    ground = _ground(planes, params)
    if ground:  # the ground first, the others in the order found
        order = [ground] + [k for k in range(len(planes)) if k != ground]
        planes = [planes[k] for k in order]
        new_index = np.full(len(planes) + 1, -1, dtype=np.int8)  # [-1] stays -1
        new_index[order] = np.arange(len(planes), dtype=np.int8)
        label = new_index[label]
    return planes, label, outline


def _ground(planes: list[Plane], params: SegmenterParams) -> int | None:
    """Index of the ground among ``planes`` (found so far): the lowest (farthest from the camera) of those facing up
    by ``ground_min_up``, else 0."""
    if not planes:
        return None
    up = [k for k, plane in enumerate(planes) if _faces_up(plane.normal, params)]
    return max(up, key=lambda k: planes[k].offset) if up else 0


def _faces_up(normal, params: SegmenterParams) -> bool:
    """Whether a plane's normal (towards the camera) points up in the image by ``ground_min_up`` (0 = never)."""
    return params.ground_min_up > 0 and -float(normal[1]) >= params.ground_min_up


def is_raised(normal, offset: float, ground: Plane, params: SegmenterParams) -> bool:
    """Whether the plane ``normal . x + offset = 0`` is parallel to ``ground`` (both facing the camera) and nearer
    the camera by at least ``table_min_height_m``: a table top (``ground`` itself is not)."""
    cos = float(np.dot(normal, ground.normal))
    return cos > np.cos(np.radians(params.table_angle_deg)) and ground.offset - offset >= params.table_min_height_m


def _share_behind(points: np.ndarray, normal: np.ndarray, offset, params: SegmenterParams) -> float:
    """Share of ``points`` (a sample of the valid patches) more than ``wall_behind_m`` behind the plane."""
    return float(np.mean(points @ normal + offset < -params.wall_behind_m)) if len(points) else 0.0


def _supporters(points, normals, free, normal, offset, tolerance, cos_angle) -> np.ndarray:
    return free & (np.abs(points @ normal + offset) < tolerance) & (normals @ normal > cos_angle)


def fit_plane(points: np.ndarray, cells: np.ndarray) -> tuple[np.ndarray, np.float32]:
    """Least-squares plane through ``points[cells]`` (``cells`` flat indices into the (N, 3) ``points``; an even
    subsample of about ``_FIT_POINTS`` of them, taken before the points are gathered): unit normal (float32)
    towards the camera and offset."""
    points = points[cells[:: max(len(cells) // _FIT_POINTS, 1)]]
    centre = points.mean(axis=0, dtype=np.float64)
    centred = points.astype(np.float64) - centre
    _, vectors = np.linalg.eigh(centred.T @ centred)
    normal = vectors[:, 0]
    if normal @ centre > 0:
        normal = -normal
    return normal.astype(np.float32), np.float32(-normal @ centre)


def near_planes(grid: PatchGrid, planes: list[Plane], distance_m: float) -> np.ndarray:
    """(R, C) bool: valid patches whose centroid lies within ``distance_m`` (metres) of any of ``planes``."""
    near = np.zeros(grid.valid.shape, dtype=bool)
    for plane in planes:
        near |= np.abs(plane.distance(grid.points)) < distance_m
    return near & grid.valid


def reaches_outline(cells: np.ndarray, outline: np.ndarray, share: float) -> bool:
    """Whether the connected pieces of the patches ``cells`` (flat indices) that touch the frame's outline hold at
    least ``share`` of them."""
    members = np.zeros(outline.size, dtype=np.uint8)
    members[cells] = 1
    n, labels, stats, _ = cv2.connectedComponentsWithStats(members.reshape(outline.shape), connectivity=8)
    if n <= 1:
        return False
    touching = np.zeros(n, dtype=bool)
    touching[labels[outline]] = True
    touching[0] = False
    return bool(stats[touching, cv2.CC_STAT_AREA].sum() >= share * len(cells))
