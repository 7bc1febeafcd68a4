"""The frame as a grid of square surface patches: centroids, normals and which neighbours connect.

A patch is a ``patch_px`` x ``patch_px`` pixel block; patch (r, c) covers pixel rows
``[r s, r s + s)`` and columns ``[c s, c s + s)``. Its centroid is the back-projection of the block's
centre pixel at the block's mean depth (camera frame, metres). A patch is valid when enough of its
pixels have a reading. A block whose depths jump inside it (across an object's outline) is not averaged
into a point that lies on neither surface: it stands for its nearest surface, at its smallest depth, with
about half its readings; so thin structures (stems, legs, arms a patch or two wide) stay connected.
Neighbouring valid patches connect unless their depths differ by more than the depth-jump threshold ``a + b z^2``.

Normals follow PCL's AVERAGE_3D_GRADIENT idea on the patch grid: the cross product of the summed
connected horizontal and vertical centroid differences over a window of patches, oriented towards the
camera (``n . x <= 0``).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from service.camera import Intrinsics
from service.segmentation.params import SegmenterParams


@dataclass
class PatchGrid:
    """Per-patch geometry, (R, C) grids; camera frame, metres."""

    #: (R, C, 3) float32 centroids (0 where invalid).
    points: np.ndarray
    #: (R, C, 3) float32 unit normals towards the camera (0 where undefined).
    normals: np.ndarray
    #: (R, C) bool: the patch has a centroid.
    valid: np.ndarray
    #: (R, C) bool: the patch has a normal.
    has_normal: np.ndarray
    #: (R, C - 1) and (R - 1, C) bool: patch (r, c) connects to (r, c + 1) / (r + 1, c).
    link_h: np.ndarray
    link_v: np.ndarray
    #: (R, C) float32 depth-jump threshold at each patch, metres.
    jump: np.ndarray
    #: Number of valid pixels per patch, (R, C) int32.
    pixel_count: np.ndarray


def build_patches(depth: np.ndarray, intrinsics: Intrinsics, params: SegmenterParams) -> PatchGrid:
    """Patch grid of ``depth`` (H, W) float32 metres, 0 = no reading.

    Rows and columns beyond the last whole patch are left out (they get no segment).
    """
    s = params.patch_px
    rows, cols = depth.shape[0] // s, depth.shape[1] // s
    size = (cols, rows)
    filled = np.ascontiguousarray(depth[: rows * s, : cols * s])
    # Block means by OpenCV's area resampling: of the depths (0 where missing), their squares, the readings.
    readings = cv2.compare(filled, 0, cv2.CMP_GT)  # 255 where there is a reading
    share = cv2.resize(readings, size, interpolation=cv2.INTER_AREA).astype(np.float32) / np.float32(255)
    mean_all = cv2.resize(filled, size, interpolation=cv2.INTER_AREA)
    square_all = cv2.resize(cv2.multiply(filled, filled), size, interpolation=cv2.INTER_AREA)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = mean_all / share
        spread = np.sqrt(np.maximum(square_all / share - mean * mean, 0))
    count = np.rint(share * (s * s)).astype(np.int32)
    jump = np.float32(params.depth_jump_a_m) + np.float32(params.depth_jump_b_per_m) * mean * mean
    enough = share >= params.min_patch_valid_fraction
    # A block across a depth jump has a spread of depths (a quarter of the threshold flags it): it stands for
    # its nearest surface, at the block's smallest depth.
    mixed = enough & ~(spread <= 0.25 * jump)
    if mixed.any():
        r, c = np.nonzero(mixed)
        blocks = filled.reshape(rows, s, cols, s)[r, :, c, :]  # (n, s, s) depths of the mixed blocks
        near = np.where(blocks > 0, blocks, np.float32(np.inf)).min(axis=(1, 2))
        mean[r, c] = near
        count[r, c] //= 2  # about half its pixels are on the near side
        jump = np.float32(params.depth_jump_a_m) + np.float32(params.depth_jump_b_per_m) * mean * mean
    ok = enough & (mean > 0)
    mean = np.where(ok, mean, np.float32(0)).astype(np.float32)
    jump = np.where(ok, jump, np.float32(0)).astype(np.float32)

    centre = (s - 1) / 2.0
    ray_x = ((np.arange(cols) * s + centre - intrinsics.cx) / intrinsics.fx).astype(np.float32)
    ray_y = ((np.arange(rows) * s + centre - intrinsics.cy) / intrinsics.fy).astype(np.float32)
    points = np.empty((rows, cols, 3), dtype=np.float32)
    points[..., 0] = mean * ray_x[None, :]
    points[..., 1] = mean * ray_y[:, None]
    points[..., 2] = mean

    step = np.float32(params.depth_step_a_m) + np.float32(params.depth_step_b_per_m) * mean * mean
    link_h = _links(mean, ok, jump, step)
    link_v = _links(mean.T, ok.T, jump.T, step.T).T
    normals, has_normal = patch_normals(points, link_h, link_v, params.normal_window_patches)
    return PatchGrid(points, normals, ok, has_normal, link_h, link_v, jump, np.where(ok, count, 0))


def _links(depth: np.ndarray, ok: np.ndarray, jump: np.ndarray, step: np.ndarray) -> np.ndarray:
    """(R, C - 1) bool: patch (r, c) connects to (r, c + 1).

    Not when their depths differ by more than the jump threshold, nor when the depth step between them
    departs by more than the step threshold from the steps on both sides (a step out of line with the
    surface's slope: where two touching objects meet); an oblique surface has even steps and stays whole.
    """
    d = depth[:, 1:] - depth[:, :-1]
    both = ok[:, :-1] & ok[:, 1:]
    link = both & (np.abs(d) <= np.minimum(jump[:, :-1], jump[:, 1:]))
    limit = np.minimum(step[:, :-1], step[:, 1:])
    # The steps before and after each link (where there are none, a flat surface: step 0).
    before = np.zeros_like(d)
    before[:, 1:] = np.where(link[:, :-1], d[:, :-1], 0)
    after = np.zeros_like(d)
    after[:, :-1] = np.where(link[:, 1:], d[:, 1:], 0)
    even = np.minimum(np.abs(d - before), np.abs(d - after)) <= limit
    return link & even


def patch_normals(
    points: np.ndarray, link_h: np.ndarray, link_v: np.ndarray, window: int
) -> tuple[np.ndarray, np.ndarray]:
    """Unit normals (R, C, 3) towards the camera and their mask from connected centroid differences.

    The horizontal differences of the links touching a patch's window are summed (and the vertical ones);
    the normal is ``sum_v x sum_h``. A patch needs links in both directions within its window.
    """
    size = (window, window)

    def box(a: np.ndarray) -> np.ndarray:
        return cv2.boxFilter(a, -1, size, normalize=False, borderType=cv2.BORDER_CONSTANT)

    # Channel by channel on contiguous planes (OpenCV's split): cheaper than interleaved (R, C, 3) views.
    channels = cv2.split(points)
    on_h, on_v = link_h.astype(np.float32), link_v.astype(np.float32)
    sum_h, sum_v = [], []
    for p in channels:
        d = np.zeros_like(p)
        np.multiply(p[:, 1:] - p[:, :-1], on_h, out=d[:, :-1])
        sum_h.append(box(d))
        d = np.zeros_like(p)
        np.multiply(p[1:] - p[:-1], on_v, out=d[:-1])
        sum_v.append(box(d))
    count_h, count_v = np.zeros_like(channels[0]), np.zeros_like(channels[0])
    count_h[:, :-1], count_v[:-1] = on_h, on_v
    count_h, count_v = box(count_h), box(count_v)
    (ax, ay, az), (bx, by, bz), (px, py, pz) = sum_v, sum_h, channels
    nx, ny, nz = ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx
    length = np.sqrt(nx * nx + ny * ny + nz * nz)
    facing = nx * px + ny * py + nz * pz
    has = (count_h > 0.5) & (count_v > 0.5) & (length > 0) & (pz > 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        scale = np.where(facing > 0, np.float32(-1), np.float32(1)) / length
    scale[~has] = 0
    normals = cv2.merge([nx * scale, ny * scale, nz * scale])
    return normals, has
