"""Kinect v1 depth noise, BlenSor-like, applied to a clean rendered depth image.

Steps, in order (each one can be switched off in :class:`KinectNoise`):

1. Projector shadows: the IR projector sits ``baseline_m`` along the camera's +x axis; points it
   cannot see (hidden behind nearer surfaces from the projector) get no reading. Computed per image
   row from the depth image: a point is lit iff its projector column ``u - f b / z`` is smaller than
   that of every point to its right.
2. Grazing angles: no reading where the angle between view ray and surface normal exceeds
   ``grazing_angle_deg`` (needs the renderer's ``cos_incidence``).
3. Lateral jitter: each pixel reads the depth at a position shifted by Gaussian noise
   (``lateral_sigma_px``), nearest neighbour.
4. Axial noise: Gaussian, sigma_z = 0.0012 + 0.0019 (z - 0.4)^2 metres (Nguyen, Izadi, Lovell 2012).
5. Disparity quantisation: disparity ``f b / z`` rounded to ``1 / subpixel_steps`` pixel.
6. Range limits: no reading outside ``[min_range_m, max_range_m]``.

Depth images are uint16 millimetres (camera-frame z), 0 = no reading.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class KinectNoise:
    """Kinect v1 noise model settings. Lengths in metres, angles in degrees, focal length in pixels."""

    enabled: bool = True
    baseline_m: float = 0.075
    focal_px: float = 525.0
    subpixel_steps: int = 8
    quantise: bool = True
    axial_noise: bool = True
    lateral_sigma_px: float = 0.5
    projector_shadows: bool = True
    grazing_angle_deg: float | None = 80.0
    min_range_m: float = 0.5
    max_range_m: float = 4.5


def axial_sigma(z: np.ndarray) -> np.ndarray:
    """Standard deviation of the axial noise in metres at camera-frame depth ``z`` (metres)."""
    return 0.0012 + 0.0019 * (np.asarray(z) - 0.4) ** 2


def quantise_depth(z: np.ndarray, baseline_m: float, focal_px: float, subpixel_steps: int) -> np.ndarray:
    """Depth ``z`` (metres, > 0) snapped to the disparity grid ``k / subpixel_steps`` pixels."""
    fb = baseline_m * focal_px
    disparity = np.maximum(np.rint(fb / z * subpixel_steps), 1) / subpixel_steps
    return fb / disparity


def projector_shadow(z: np.ndarray, baseline_m: float, focal_px: float) -> np.ndarray:
    """(H, W) bool: points with depth ``z`` (metres, NaN/0 = none) hidden from a projector at +x ``baseline_m``."""
    valid = np.isfinite(z) & (z > 0)
    w = z.shape[1]
    with np.errstate(divide="ignore", invalid="ignore"):
        column = np.where(valid, np.arange(w)[None, :] - baseline_m * focal_px / z, np.inf)
    # Smallest projector column among the pixels strictly to the right.
    right_min = np.minimum.accumulate(column[:, ::-1], axis=1)[:, ::-1]
    right_min = np.concatenate([right_min[:, 1:], np.full((z.shape[0], 1), np.inf)], axis=1)
    return valid & (column > right_min)


def apply_noise(
    depth_mm: np.ndarray,
    seed: int,
    noise: KinectNoise = KinectNoise(),
    cos_incidence: np.ndarray | None = None,
) -> np.ndarray:
    """Noisy uint16 millimetre depth from clean ``depth_mm`` (uint16 mm, 0 = none), seeded by ``seed``.

    ``cos_incidence``: (H, W) |cos| of the view-ray/normal angle, for grazing-angle dropouts.
    """
    if depth_mm.ndim != 2:
        raise ValueError(f"depth must be (H, W), got {depth_mm.shape}")
    if not noise.enabled:
        return depth_mm.copy()
    rng = np.random.default_rng([int(seed), 2])
    h, w = depth_mm.shape
    z = depth_mm.astype(np.float32) / 1000.0
    missing = depth_mm == 0
    if noise.projector_shadows:
        missing |= projector_shadow(np.where(missing, np.nan, z), noise.baseline_m, noise.focal_px)
    if noise.grazing_angle_deg is not None and cos_incidence is not None:
        missing |= cos_incidence < np.cos(np.radians(noise.grazing_angle_deg))
    z[missing] = 0.0
    if noise.lateral_sigma_px > 0:
        grid_u, grid_v = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
        map_u = grid_u + rng.normal(0.0, noise.lateral_sigma_px, size=(h, w)).astype(np.float32)
        map_v = grid_v + rng.normal(0.0, noise.lateral_sigma_px, size=(h, w)).astype(np.float32)
        z = cv2.remap(z, map_u, map_v, cv2.INTER_NEAREST, borderMode=cv2.BORDER_REPLICATE)
    valid = z > 0
    zv = z[valid].astype(np.float64)
    if noise.axial_noise:
        zv = zv + rng.normal(0.0, 1.0, size=zv.shape) * axial_sigma(zv)
    if noise.quantise:
        zv = quantise_depth(np.maximum(zv, 1e-3), noise.baseline_m, noise.focal_px, noise.subpixel_steps)
    in_range = (zv >= noise.min_range_m) & (zv <= noise.max_range_m)
    out = np.zeros((h, w), dtype=np.uint16)
    out[valid] = np.where(in_range, np.clip(np.rint(zv * 1000.0), 1, 65535), 0).astype(np.uint16)
    return out
