"""Surface normals from an organized point cloud with integral images (Holzer et al., IROS 2012).

Reproduces PCL's ``pcl::IntegralImageNormalEstimation`` with the ``AVERAGE_3D_GRADIENT`` method,
depth-dependent smoothing on and border policy ``BORDER_POLICY_IGNORE`` (PCL 1.13,
``features/include/pcl/features/impl/integral_image_normal.hpp``):

1. Depth-change map: pixel (v, u) and its right (down) neighbour are edges when their depths differ by
   more than ``max_depth_change_factor * (|z| + 1) * 2`` metres (``z`` of the left/upper pixel) or either
   depth is missing.
2. Distance map: pixel distance to the nearest edge pixel (PCL runs a 3x3 chamfer with costs 1 and 1.4;
   here OpenCV's 5x5 chamfer, which has the same costs for those steps, see ``_edge_distance``).
3. Window size per pixel: ``int(min(distance, normal_smoothing_size + z / 10))`` pixels (``z`` in metres);
   pixels whose window would be 2 pixels or less get no normal.
4. Central differences ``p(v, u+1) - p(v, u-1)`` and ``p(v+1, u) - p(v-1, u)`` (zero on the image's outer
   rows and columns, as in PCL), summed over the window rows ``[v - w//2, v - w//2 + w)`` by columns
   ``[u - w//2, u - w//2 + w)`` with missing differences left out (computed here as differences of box
   sums of the points, see ``_gradient_sums``).
5. Normal = normalised ``sum_dy x sum_dx``, flipped towards the camera centre (the viewpoint, origin).
   The outer ``int(normal_smoothing_size)`` rows and columns of the image get no normal.

Steps 3-5 run in bands of rows so that the temporaries stay small and in the CPU cache.

Camera frame (OpenCV): x right, y down, z forward; metres. Pixels (u, v) = (column, row).
"""

from __future__ import annotations

import cv2
import numpy as np

from service.camera import Intrinsics, back_project

__all__ = ["estimate_normals", "normals_at"]

#: Smoothing windows at or below this size (pixels) give no normal (PCL: ``smoothing > 2.0f``).
_MIN_WINDOW = 2.0
#: Output rows per band.
_BAND_ROWS = 48
#: Most pixels of the window :func:`normals_at` back-projects at once (about 50 bytes each while it works); a
#: larger one is done in bands of its grid rows, each with the context it needs.
_MAX_WINDOW_PIXELS = 1 << 20


def estimate_normals(
    points: np.ndarray,
    max_depth_change_factor: float = 0.02,
    normal_smoothing_size: float = 10.0,
    roi: tuple[int, int, int, int] | None = None,
) -> np.ndarray:
    """Unit surface normals of an organized cloud, as PCL's integral-image AVERAGE_3D_GRADIENT estimator.

    ``points``: (H, W, 3) float32 organized cloud in the camera frame, metres, NaN where there is no
    reading (from ``service.camera.back_project``). ``max_depth_change_factor``: depth-discontinuity
    threshold factor (dimensionless; a jump above ``factor * (|z| + 1) * 2`` metres is an edge).
    ``normal_smoothing_size``: base smoothing window size in pixels (grows by ``z / 10`` pixels per metre).
    ``roi``: (u0, v0, u1, v1) half-open pixel box to compute in (clipped to the image); outside it the
    result is NaN. Inside it the result equals the full-frame result.

    Returns (H, W, 3) float32 unit normals in the camera frame, oriented towards the camera
    (``dot(n, p) <= 0``), NaN where undefined: no reading, within ``int(normal_smoothing_size)`` pixels
    (at least 1) of the image border, or closer than 3 pixels to a depth edge or a missing reading.
    """
    points = _check_points(points)
    if not (np.isfinite(max_depth_change_factor) and max_depth_change_factor >= 0):
        raise ValueError(f"max_depth_change_factor must be finite and >= 0, got {max_depth_change_factor}")
    if not (np.isfinite(normal_smoothing_size) and normal_smoothing_size > 0):
        raise ValueError(f"normal_smoothing_size must be finite and > 0, got {normal_smoothing_size}")
    h, w = points.shape[:2]
    normals = np.full((h, w, 3), np.nan, dtype=np.float32)

    # Pixels that can get a normal: the ROI less PCL's ignored border of int(normal_smoothing_size) pixels
    # (at least 1: PCL would read outside the image there).
    border = max(int(normal_smoothing_size), 1)
    u0, v0, u1, v1 = _check_roi(roi, w, h)
    u0, v0, u1, v1 = max(u0, border), max(v0, border), min(u1, w - border), min(v1, h - border)
    if u0 >= u1 or v0 >= v1:
        return normals

    # Work on a crop holding every pixel the ROI's windows, edge distances and depth comparisons depend on.
    z_roi = points[v0:v1, u0:u1, 2]
    max_z = float(np.nanmax(z_roi)) if np.isfinite(z_roi).any() else 0.0
    max_window = max(int(normal_smoothing_size + max_z / 10.0), 1)
    margin = max_window + 2
    cu0, cv0, cu1, cv1 = max(u0 - margin, 0), max(v0 - margin, 0), min(u1 + margin, w), min(v1 + margin, h)
    crop = _sanitise(points[cv0:cv1, cu0:cu1])
    z = np.ascontiguousarray(crop[..., 2])
    distance = _edge_distance(z, np.float32(max_depth_change_factor))

    # Output pixels in crop coordinates, and the window size most of them have.
    rows, cols = slice(v0 - cv0, v1 - cv0), slice(u0 - cu0, u1 - cu0)
    smoothing = np.float32(normal_smoothing_size)
    sample = _window_sizes(distance[rows, cols][::8, ::8], z[rows, cols][::8, ::8], smoothing)[0].ravel()
    common = int(np.argmax(np.bincount(sample))) if sample.any() else max_window
    pad = max_window // 2 + 2  # rows beyond a band that its windows (shifted by one pixel) can reach
    for top in range(rows.start, rows.stop, _BAND_ROWS):
        band = slice(top, min(top + _BAND_ROWS, rows.stop))
        sizes, has_normal = _window_sizes(distance[band, cols], z[band, cols], smoothing)
        slab = slice(max(band.start - pad, 0), min(band.stop + pad, crop.shape[0]))
        sum_x, sum_y = _gradient_sums(
            crop[slab],
            sizes,
            offset=(band.start - slab.start, cols.start),
            rows_in_crop=(slab.start, len(z)),
            common=common,
        )
        out = normals[band.start + cv0 : band.stop + cv0, u0:u1]
        _oriented_normals(sum_x, sum_y, crop[band, cols], has_normal, out)
    return normals


def normals_at(
    z: np.ndarray,
    intrinsics: Intrinsics,
    rows: np.ndarray,
    cols: np.ndarray,
    max_depth_change_factor: float = 0.02,
    normal_smoothing_size: float = 10.0,
) -> np.ndarray:
    """Normals of a depth image at the pixel grid ``rows`` x ``cols`` only (what a crop's nearest-neighbour
    resize samples), back-projecting just the window they depend on.

    ``z``: (H, W) float32 camera-frame depth in metres, NaN = no reading. ``rows``, ``cols``: non-decreasing
    integer pixel rows and columns (repeats are computed once), which may lie outside the image. Returns
    (len(rows), len(cols), 3) float32 unit normals in the camera frame, equal to
    ``estimate_normals(back_project(z, intrinsics), ...)`` at those pixels up to float rounding (every window is
    summed from a float64 integral image here), NaN where that is NaN and outside the image. The service and the
    data engine both call this.
    """
    rows, cols = np.asarray(rows, dtype=np.int64), np.asarray(cols, dtype=np.int64)
    if (rows.size > 1 and not np.diff(rows).all()) or (cols.size > 1 and not np.diff(cols).all()):
        # A crop of a window smaller than the crop repeats pixels: each distinct one once, then repeated.
        unique_rows, row_of = np.unique(rows, return_inverse=True)
        unique_cols, col_of = np.unique(cols, return_inverse=True)
        once = normals_at(z, intrinsics, unique_rows, unique_cols, max_depth_change_factor, normal_smoothing_size)
        return once[np.ix_(row_of, col_of)]
    h, w = z.shape
    out = np.full((len(rows), len(cols), 3), np.nan, dtype=np.float32)
    border = max(int(normal_smoothing_size), 1)  # estimate_normals' ignored image border
    row_ok = np.flatnonzero((rows >= border) & (rows < h - border))
    col_ok = np.flatnonzero((cols >= border) & (cols < w - border))
    if row_ok.size == 0 or col_ok.size == 0:
        return out
    rv, cu = rows[row_ok], cols[col_ok]
    if (rv[-1] - rv[0] + 1) * (cu[-1] - cu[0] + 1) > _MAX_WINDOW_PIXELS and len(rv) > 1:
        # A frame-wide object: two bands of grid rows, each summed from its own integral image (the same
        # windows, so the same normals up to float rounding), halved again until each is small enough.
        half = len(rows) // 2
        bands = (rows[:half], rows[half:])
        return np.concatenate(
            [normals_at(z, intrinsics, b, cols, max_depth_change_factor, normal_smoothing_size) for b in bands]
        )
    z_roi = z[rv[0] : rv[-1] + 1, cu[0] : cu[-1] + 1]
    if not np.isfinite(z_roi).any():
        return out
    # Context for the widest smoothing window (shifted by one pixel) and the depth comparisons around it.
    pad = max(int(normal_smoothing_size + float(np.nanmax(z_roi)) / 10.0), 1) + 3
    wv0, wu0 = max(int(rv[0]) - pad, 0), max(int(cu[0]) - pad, 0)
    wv1, wu1 = min(int(rv[-1]) + 1 + pad, h), min(int(cu[-1]) + 1 + pad, w)
    shifted = Intrinsics(intrinsics.fx, intrinsics.fy, intrinsics.cx - wu0, intrinsics.cy - wv0)
    crop = _sanitise(back_project(np.ascontiguousarray(z[wv0:wv1, wu0:wu1]), shifted))
    zc = crop[..., 2]
    distance = _edge_distance(np.ascontiguousarray(zc), np.float32(max_depth_change_factor))
    grid_rows, grid_cols = rv - wv0, cu - wu0
    grid = np.ix_(grid_rows, grid_cols)
    sizes, has_normal = _window_sizes(distance[grid], zc[grid], np.float32(normal_smoothing_size))
    if not has_normal.any():
        return out

    # Windows of the most common size as sums over grid rows and columns; the others one by one.
    filled = crop.copy()
    cv2.patchNaNs(filled, 0.0)
    table = cv2.integral(filled, sdepth=cv2.CV_64F)
    limits = (1, wv1 - wv0 - 1), (1, wu1 - wu0 - 1)
    common = int(np.argmax(np.bincount(sizes[has_normal])))
    sum_x, sum_y = _grid_window_sums(table, grid_rows, grid_cols, common, *limits)
    vv, uu = np.nonzero(has_normal & (sizes != common))
    if len(vv):
        sum_x[vv, uu], sum_y[vv, uu] = _integral_window_sums(
            table.reshape(-1, 3), table.shape[1], grid_rows[vv], grid_cols[uu], sizes[vv, uu], *limits
        )
    inside = out[row_ok[0] : row_ok[-1] + 1, col_ok[0] : col_ok[-1] + 1]  # rows, cols non-decreasing: one block
    _oriented_normals(sum_x, sum_y, crop[grid], has_normal, inside)
    return out


def _check_points(points: np.ndarray) -> np.ndarray:
    points = np.asarray(points)
    if points.ndim != 3 or points.shape[2] != 3:
        raise ValueError(f"points must be an (H, W, 3) organized cloud, got shape {points.shape}")
    if not np.issubdtype(points.dtype, np.floating):
        raise ValueError(f"points must be floating point (metres), got dtype {points.dtype}")
    if points.shape[0] < 3 or points.shape[1] < 3:
        raise ValueError(f"points must be at least 3x3 pixels, got shape {points.shape}")
    return np.ascontiguousarray(points, dtype=np.float32)


def _check_roi(roi: tuple[int, int, int, int] | None, w: int, h: int) -> tuple[int, int, int, int]:
    """ROI (u0, v0, u1, v1) clipped to the image; the full image when None."""
    if roi is None:
        return 0, 0, w, h
    if len(roi) != 4:
        raise ValueError(f"roi must be (u0, v0, u1, v1), got {roi!r}")
    u0, v0, u1, v1 = (int(c) for c in roi)
    if u1 < u0 or v1 < v0:
        raise ValueError(f"roi must have u0 <= u1 and v0 <= v1, got {roi!r}")
    return max(u0, 0), max(v0, 0), min(u1, w), min(v1, h)


def _sanitise(crop: np.ndarray) -> np.ndarray:
    """The crop with each point that has a non-finite coordinate set to all NaN (copied if needed).

    A point with NaN depth is missing whatever its x and y (the edge map excludes it from every window);
    so only points with a non-finite coordinate but a depth that is not NaN need fixing, and there are
    none when the non-finite points are exactly the NaN depths (always so for ``back_project`` output).
    """
    finite = np.isfinite(crop[..., 0] + crop[..., 1] + crop[..., 2])
    if finite.size - np.count_nonzero(finite) != np.count_nonzero(np.isnan(crop[..., 2])):
        crop = crop.copy()
        crop[~finite] = np.nan
    return crop


def _edge_distance(z: np.ndarray, factor: np.float32) -> np.ndarray:
    """Distance in pixels from each pixel to the nearest depth edge or missing reading, (H, W) float32.

    ``z``: (H, W) float32 depth in metres, NaN = no reading. A pair of right/down neighbours whose depth
    difference exceeds ``factor * (|z| + 1) * 2`` (``z`` of the left/upper pixel), or with a missing depth,
    makes both pixels edges (distance 0). As in PCL, only pairs whose first pixel is not in the last row or
    column are compared. PCL's 3x3 chamfer (costs 1 and 1.4) is replaced by OpenCV's 5x5 chamfer (costs 1,
    1.4 and 2.1969 for the knight step), which is never larger and rarely changes the integer window size.
    """
    zc = z[:-1, :-1]
    threshold = np.abs(zc)
    threshold += np.float32(1)
    threshold *= factor * np.float32(2)  # the same float32 value as PCL's factor * (|z| + 1) * 2
    edge = np.zeros(z.shape, dtype=bool)
    for neighbour, mark in ((z[:-1, 1:], edge[:-1, 1:]), (z[1:, :-1], edge[1:, :-1])):
        jump = zc - neighbour
        np.abs(jump, out=jump)
        # "not <=" so that a pair with a missing (NaN) depth counts as a jump.
        jump = ~(jump <= threshold)
        edge[:-1, :-1] |= jump
        mark |= jump
    return cv2.distanceTransform((~edge).view(np.uint8), cv2.DIST_L2, 5)


def _window_sizes(distance: np.ndarray, z: np.ndarray, smoothing: np.float32) -> tuple[np.ndarray, np.ndarray]:
    """PCL's window size ``int(min(distance, smoothing + z / 10))`` (int32, 0 = no normal) and its mask."""
    window = z / np.float32(10)
    window += smoothing
    np.minimum(window, distance, out=window)
    has_normal = window > _MIN_WINDOW  # False where z is NaN
    window[~has_normal] = 0
    return window.astype(np.int32), has_normal


def _gradient_sums(
    slab: np.ndarray, sizes: np.ndarray, offset: tuple[int, int], rows_in_crop: tuple[int, int], common: int
) -> tuple[np.ndarray, np.ndarray]:
    """Sums (h, w, 3) float32 of PCL's central differences over each pixel's window, in metres.

    ``slab``: (R, W, 3) float32 rows of the crop's points (NaN = missing) starting at crop row
    ``rows_in_crop[0]``; the crop has ``rows_in_crop[1]`` rows and ``W`` columns. ``sizes``: (h, w) int32
    window sizes of the output pixels (0 = none), whose top-left pixel sits at ``offset`` (row, column) in
    the slab. The window of size s at (v, u) spans rows [v - s//2, v - s//2 + s) and the same columns,
    clipped to the crop less its outer rows and columns (where PCL's differences are 0); the slab must hold
    every window shifted by one pixel.

    PCL sums the differences ``p(v, u+1) - p(v, u-1)`` (and vertically) leaving out those with a missing
    end point. A window of size s <= edge distance holds no missing end point: a missing point makes itself
    and its 4-neighbours edges, and every end point is a 4-neighbour of a window pixel, which lies within
    chamfer distance 1.4 * (s // 2) < s of the centre. So the sums telescope into differences of box sums
    of the points over windows shifted by one pixel: a box filter for the ``common`` size, a float64
    integral image for the other sizes and for windows that reach the crop's outer rows or columns.
    """
    h, w = sizes.shape
    r0, c0 = offset
    first_row, crop_rows = rows_in_crop
    gw = slab.shape[1]
    filled = slab.copy()
    cv2.patchNaNs(filled, 0.0)
    common = max(common, 1)
    box = cv2.boxFilter(filled, -1, (common, common), normalize=False, borderType=cv2.BORDER_CONSTANT)
    rows, cols = slice(r0, r0 + h), slice(c0, c0 + w)
    sum_x = box[rows, c0 + 1 : c0 + w + 1] - box[rows, c0 - 1 : c0 + w - 1]
    sum_y = box[r0 + 1 : r0 + h + 1, cols] - box[r0 - 1 : r0 + h - 1, cols]

    # Redo windows of other sizes, and those of the common size that reach outside crop rows 1 .. H-2 or
    # columns 1 .. W-2 (a window of size s at output row v starts at slab row v + r0 - s//2).
    row_lo, row_hi = 1 - first_row, crop_rows - 1 - first_row  # allowed slab rows [row_lo, row_hi)
    half = common // 2
    redo = (sizes != common) & (sizes > 0)
    v_lo, v_hi = max(row_lo + half - r0, 0), min(row_hi - common + half - r0 + 1, h)
    u_lo, u_hi = max(1 + half - c0, 0), min(gw - 1 - common + half - c0 + 1, w)
    inside = np.zeros((h, w), dtype=bool)
    inside[v_lo:v_hi, u_lo:u_hi] = True
    redo |= ~inside & (sizes > 0)
    vv, uu = np.nonzero(redo)
    if len(vv):
        table = cv2.integral(filled, sdepth=cv2.CV_64F).reshape(-1, 3)
        sum_x[vv, uu], sum_y[vv, uu] = _integral_window_sums(
            table, gw + 1, vv + r0, uu + c0, sizes[vv, uu], (row_lo, row_hi), (1, gw - 1)
        )
    return sum_x, sum_y


def _grid_window_sums(
    table: np.ndarray,
    rows: np.ndarray,
    cols: np.ndarray,
    size: int,
    row_limits: tuple[int, int],
    col_limits: tuple[int, int],
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_integral_window_sums` of windows of one ``size`` centred on the grid ``rows`` x ``cols``,
    (len(rows), len(cols), 3) float32 each; ``table``: the (R + 1, C + 1, 3) float64 integral image.

    A window's rows depend on its grid row only and its columns on its grid column only, so the box sums
    are differences of integral-image rows gathered once per grid row, then sampled per grid column.
    """
    top = np.clip(rows - size // 2, *row_limits)
    bottom = np.clip(rows - size // 2 + size, *row_limits)
    left = np.clip(cols - size // 2, *col_limits)
    right = np.clip(cols - size // 2 + size, *col_limits)
    rows_x = table[bottom] - table[top]  # (len(rows), C + 1, 3): column sums over each window's rows
    sum_x = (rows_x[:, right + 1] - rows_x[:, left + 1]) - (rows_x[:, right - 1] - rows_x[:, left - 1])
    rows_y = (table[bottom + 1] - table[top + 1]) - (table[bottom - 1] - table[top - 1])
    sum_y = rows_y[:, right] - rows_y[:, left]
    return sum_x.astype(np.float32), sum_y.astype(np.float32)


def _integral_window_sums(
    table: np.ndarray,
    stride: int,
    rows: np.ndarray,
    cols: np.ndarray,
    sizes: np.ndarray,
    row_limits: tuple[int, int],
    col_limits: tuple[int, int],
) -> tuple[np.ndarray, np.ndarray]:
    """PCL's horizontal and vertical difference sums (N, 3) float64 of windows from an integral image.

    ``table``: (R + 1) * ``stride`` rows of 3 values, the flattened float64 ``cv2.integral`` of the
    NaN-patched points (R rows, ``stride - 1`` columns). ``rows``, ``cols``: (N,) window centres; ``sizes``:
    (N,) window sizes; the window of size s at (v, u) spans rows [v - s//2, v - s//2 + s) and the same
    columns, clipped to ``row_limits`` and ``col_limits`` (half-open), outside which the differences are 0.
    Each sum telescopes into the difference of two box sums shifted by one pixel (see ``_gradient_sums``).
    """
    top, left = rows - sizes // 2, cols - sizes // 2
    bottom, right = np.clip(top + sizes, *row_limits), np.clip(left + sizes, *col_limits)
    top, left = np.clip(top, *row_limits), np.clip(left, *col_limits)

    def box_sum(t: np.ndarray, lf: np.ndarray, b: np.ndarray, rt: np.ndarray) -> np.ndarray:
        corners = np.stack([b * stride + rt, t * stride + lf, t * stride + rt, b * stride + lf])
        br, tl, tr, bl = np.take(table, corners, axis=0)
        return (br + tl) - (tr + bl)

    sum_x = box_sum(top, left + 1, bottom, right + 1) - box_sum(top, left - 1, bottom, right - 1)
    sum_y = box_sum(top + 1, left, bottom + 1, right) - box_sum(top - 1, left, bottom - 1, right)
    return sum_x, sum_y


def _oriented_normals(
    sum_x: np.ndarray, sum_y: np.ndarray, points: np.ndarray, has_normal: np.ndarray, out: np.ndarray
) -> None:
    """Writes unit normals ``normalise(sum_y x sum_x)`` (h, w, 3) float32 into ``out``, with dot(n, p) <= 0.

    PCL flips a normal when ``dot(viewpoint - p, n) < 0`` with the viewpoint at the camera centre. NaN where
    ``has_normal`` is False or the cross product vanishes.
    """
    ax, ay, az = sum_y[..., 0], sum_y[..., 1], sum_y[..., 2]
    bx, by, bz = sum_x[..., 0], sum_x[..., 1], sum_x[..., 2]
    nx = ay * bz
    nx -= az * by
    ny = az * bx
    ny -= ax * bz
    nz = ax * by
    nz -= ay * bx
    length = nx * nx
    length += ny * ny
    length += nz * nz
    np.sqrt(length, out=length)
    dot = nx * points[..., 0]
    dot += ny * points[..., 1]
    dot += nz * points[..., 2]
    with np.errstate(divide="ignore"):
        scale = np.divide(np.float32(1), length)
    np.negative(scale, out=scale, where=dot > 0)
    scale[~(has_normal & (length > 0))] = np.nan
    np.multiply(nx, scale, out=out[..., 0])
    np.multiply(ny, scale, out=out[..., 1])
    np.multiply(nz, scale, out=out[..., 2])
