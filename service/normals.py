"""Surface normals from organized depth (temporary simple version; being replaced by the integral-image method)."""

from __future__ import annotations

import numpy as np


def estimate_normals(
    points: np.ndarray,
    max_depth_change_factor: float = 0.02,
    normal_smoothing_size: float = 10.0,
    roi: tuple[int, int, int, int] | None = None,
) -> np.ndarray:
    """(H, W, 3) camera-frame points, metres, NaN = no reading -> unit normals facing the camera, NaN undefined."""
    h, w, _ = points.shape
    u0, v0, u1, v1 = roi or (0, 0, w, h)
    out = np.full((h, w, 3), np.nan, np.float32)
    p = points[v0:v1, u0:u1]
    dx = np.zeros_like(p)
    dy = np.zeros_like(p)
    dx[:, 1:-1] = p[:, 2:] - p[:, :-2]
    dy[1:-1] = p[2:] - p[:-2]
    n = np.cross(dx, dy)
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    flip = (n * p).sum(-1) > 0
    n[flip] *= -1
    out[v0:v1, u0:u1] = n
    return out
