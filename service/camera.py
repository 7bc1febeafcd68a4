"""Pinhole camera model and depth back-projection.

Camera frame (OpenCV convention): x to the image right, y down, z forward along the
optical axis; units are metres. Pixel (u, v) has its centre at integer coordinates.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: Default depth scale: depth image units per metre (1000 = millimetres).
DEFAULT_DEPTH_SCALE = 1000.0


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
    """uint16 depth image (``depth_scale`` units per metre, 0 = no reading) -> float32 metres, NaN = no reading."""
    z = depth.astype(np.float32) / np.float32(depth_scale)
    z[depth == 0] = np.nan
    return z


def back_project(z: np.ndarray, intrinsics: Intrinsics) -> np.ndarray:
    """Organized point cloud from depth in metres.

    ``z``: (H, W) float metres, NaN where there is no reading.
    Returns (H, W, 3) float32 points in the camera frame, metres, NaN where ``z`` is NaN.
    """
    h, w = z.shape
    u = (np.arange(w, dtype=np.float32) - np.float32(intrinsics.cx)) / np.float32(intrinsics.fx)
    v = (np.arange(h, dtype=np.float32) - np.float32(intrinsics.cy)) / np.float32(intrinsics.fy)
    points = np.empty((h, w, 3), dtype=np.float32)
    points[..., 0] = z * u[None, :]
    points[..., 1] = z * v[:, None]
    points[..., 2] = z
    return points


def project(points: np.ndarray, intrinsics: Intrinsics) -> np.ndarray:
    """Camera-frame points (..., 3) in metres -> pixel coordinates (..., 2) as (u, v)."""
    z = points[..., 2]
    u = intrinsics.fx * points[..., 0] / z + intrinsics.cx
    v = intrinsics.fy * points[..., 1] / z + intrinsics.cy
    return np.stack([u, v], axis=-1)
