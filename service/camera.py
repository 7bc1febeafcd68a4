"""Pinhole camera model and depth back-projection.

Camera frame (OpenCV convention): x to the image right, y down, z forward along the
optical axis; units are metres. Pixel (u, v) has its centre at integer coordinates.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: Default depth scale: depth image units per metre (1000 = millimetres).
DEFAULT_DEPTH_SCALE = 1000.0
_FLOAT32_MAX = float(np.finfo(np.float32).max)


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics in pixels. Defaults: Kinect v1 / TUM RGB-D for 640x480."""

    fx: float = 525.0
    fy: float = 525.0
    cx: float = 319.5
    cy: float = 239.5

    def matrix(self) -> np.ndarray:
        """The 3x3 camera matrix K."""
        return np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1]], dtype=np.float64)


def depth_to_metres(depth: np.ndarray, depth_scale: float = DEFAULT_DEPTH_SCALE) -> np.ndarray:
    """uint16 depth image (``depth_scale`` units per metre, 0 = no reading) -> float32 metres, NaN = no reading.

    A ``depth_scale`` so small that the metres exceed float32 (under about 2e-34 units per metre) gives +inf at
    every reading instead of dividing by a scale that float32 rounds to 0; the pipeline rejects such a frame's
    non-finite network inputs with an error naming the options."""
    scale = np.float32(depth_scale)
    if not (scale > 0 and float(depth.max(initial=0)) / float(scale) <= _FLOAT32_MAX):
        return np.where(depth == 0, np.float32(np.nan), np.float32(np.inf))
    z = depth.astype(np.float32) / scale
    z[depth == 0] = np.nan
    return z


def back_project(z: np.ndarray, intrinsics: Intrinsics) -> np.ndarray:
    """Organized point cloud from depth in metres.

    ``z``: (H, W) float metres, NaN where there is no reading.
    Returns (H, W, 3) float32 points in the camera frame, metres, NaN where ``z`` is NaN. Where a coordinate
    would exceed float32 (a focal length under float32's range or far too small for the depths), every point
    with a reading is +inf: never a division by a focal length that float32 rounds to 0.
    """
    h, w = z.shape
    fx, fy, cx, cy = (np.float32(c) for c in (intrinsics.fx, intrinsics.fy, intrinsics.cx, intrinsics.cy))
    span_px = max(abs(float(cx)), abs(w - 1 - float(cx)), abs(float(cy)), abs(h - 1 - float(cy)))
    if not _representable(z, fx, fy, span_px):
        return np.where(np.isnan(z)[..., None], np.float32(np.nan), np.float32(np.inf)).repeat(3, axis=2)
    u = (np.arange(w, dtype=np.float32) - cx) / fx
    v = (np.arange(h, dtype=np.float32) - cy) / fy
    points = np.empty((h, w, 3), dtype=np.float32)
    points[..., 0] = z * u[None, :]
    points[..., 1] = z * v[:, None]
    points[..., 2] = z
    return points


def _representable(z: np.ndarray, fx: np.float32, fy: np.float32, span_px: float) -> bool:
    """Whether depths ``z`` (metres) back-project to finite float32 points: positive focal lengths (pixels) and
    ``max z * span_px / min(fx, fy) * 2`` (the farthest pixel offset from the principal point, a factor 2
    for float32 rounding) within float32's range."""
    if not (fx > 0 and fy > 0):
        return False
    z_max = float(np.nanmax(z, initial=0.0)) if z.size else 0.0
    return z_max * max(span_px, 1.0) / min(float(fx), float(fy)) * 2 <= _FLOAT32_MAX
