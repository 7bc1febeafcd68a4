"""Kinect v1 depth noise, BlenSor-like, applied to a clean rendered depth image.

Steps, in order (each one can be switched off in :class:`KinectNoise`):

1. Projector shadows: the IR projector sits ``baseline_m`` along the camera's +x axis; points it
   cannot see (hidden behind nearer surfaces from the projector) get no reading. Computed per image
   row from the depth image: a point is lit iff its projector column ``u - f b / z`` is smaller than
   that of every point to its right.
2. Grazing angles: no reading where the angle between view ray and surface normal exceeds
   ``grazing_angle_deg`` (needs the renderer's ``cos_incidence``).
3. Lateral jitter: each pixel reads the depth at a position shifted by Gaussian noise
   (``lateral_sigma_px``), nearest neighbour (whole-pixel offsets ``round(N(0, sigma))``).
4. Axial noise: Gaussian, sigma_z = 0.0012 + 0.0019 (z - 0.4)^2 metres (Nguyen, Izadi, Lovell 2012).
5. Disparity quantisation: disparity ``f b / z`` rounded to ``1 / subpixel_steps`` pixel.
6. Range limits: no reading outside ``[min_range_m, max_range_m]``.

Depth images are uint16 millimetres (camera-frame z), 0 = no reading.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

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


#: Size of the pool of standard normal draws that scenes take their noise from.
_POOL_SIZE = 1 << 22


@functools.lru_cache(maxsize=1)
def _normal_pool() -> np.ndarray:
    pool = np.random.default_rng(20120101).standard_normal(_POOL_SIZE, dtype=np.float32)
    pool.flags.writeable = False
    return pool


def standard_normal(rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
    """float32 standard normal noise of ``shape``: a window at a random offset (drawn from ``rng``)
    into a fixed pool of draws, much faster than fresh draws and as good for sensor noise."""
    n = int(np.prod(shape))
    if n > _POOL_SIZE // 2:
        return rng.standard_normal(shape, dtype=np.float32)
    start = int(rng.integers(0, _POOL_SIZE - n))
    return _normal_pool()[start : start + n].reshape(shape)


@functools.lru_cache(maxsize=4)
def _offset_table(sigma: float) -> np.ndarray:
    """(65536,) int16: ``round(N(0, sigma))`` by inverse CDF of a 16-bit uniform draw."""
    ks = np.arange(-8, 9)
    cdf = np.array([0.5 * (1 + math.erf((k + 0.5) / (sigma * math.sqrt(2)))) for k in ks[:-1]])
    table = (np.searchsorted(np.rint(cdf * 65536), np.arange(65536), side="right") + ks[0]).astype(np.int16)
    table.flags.writeable = False
    return table


def _lateral_offsets(rng: np.random.Generator, shape: tuple[int, int], sigma: float) -> np.ndarray:
    """int16 offsets ``round(N(0, sigma))`` per pixel (|offset| <= 8), from 16-bit uniform draws."""
    return _offset_table(float(sigma))[rng.integers(0, 65536, size=shape, dtype=np.uint16)]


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
        # Nearest-neighbour read at a Gaussian-shifted position: whole-pixel offsets round(N(0, sigma)).
        rows = np.clip(np.arange(h)[:, None] + _lateral_offsets(rng, (h, w), noise.lateral_sigma_px), 0, h - 1)
        cols = np.clip(np.arange(w)[None, :] + _lateral_offsets(rng, (h, w), noise.lateral_sigma_px), 0, w - 1)
        z = z[rows, cols]
    valid = z > 0
    zv = z[valid]
    if noise.axial_noise:
        zv = zv + standard_normal(rng, zv.shape) * axial_sigma(zv).astype(np.float32)
    if noise.quantise:
        zv = quantise_depth(np.maximum(zv, 1e-3), noise.baseline_m, noise.focal_px, noise.subpixel_steps)
        zv = zv.astype(np.float32)
    in_range = (zv >= noise.min_range_m) & (zv <= noise.max_range_m)
    out = np.zeros((h, w), dtype=np.uint16)
    out[valid] = np.where(in_range, np.clip(np.rint(zv * 1000.0), 1, 65535), 0).astype(np.uint16)
    return out
