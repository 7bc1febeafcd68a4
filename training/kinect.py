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

Structured-light extensions (all off in the default :class:`KinectNoise`, so data generated with it keeps
its bytes; :func:`structured_light` returns them switched on, fitted to real frames):

- Registration: the depth is delivered in the colour camera's view, ``registered_offset_m`` from the IR
  camera towards the projector; points the IR camera cannot see from there get no reading either (a
  narrower band on the right of near objects), and the projector shadow shrinks to ``baseline_m -
  registered_offset_m``.
- Dark dropout: no reading with probability ``dark_dropout * (1 - grey / dark_grey)`` on pixels darker
  than ``dark_grey`` (the rendered grey stands in for the IR reflectance; needs ``intensity``).
- Correlated axial noise: ``correlated_fraction`` of the axial variance comes as a smooth field (Gaussian
  draws every ``correlated_cell_px`` pixels, interpolated bilinearly), as the sensor's block matching
  correlates neighbouring errors; with ``correlated_fade_m`` the share falls linearly to 0 between the two
  depths; ``axial_quadratic`` replaces Nguyen's 0.0019 m^-1.
- Shadow fill: the outer ``shadow_fill_px`` pixels of each shadow run (away from the occluder) keep a reading.
- Edge grazing dropout: no reading on the near side of a depth edge (a clean depth more than 4% farther within
  ``edge_band_px`` pixels) where the view ray meets the surface more steeply than
  ``edge_grazing_angle_deg`` (needs ``cos_incidence``): the projected pattern is lost where a surface turns away
  from the camera at a silhouette, while planes away from edges keep readings up to ``grazing_angle_deg``.
- Edge mixing: each pixel next to a depth jump (``> 0.04 z`` to a horizontal neighbour) reads a depth
  between its own and the neighbour's with probability ``edge_mixing`` (flying pixels).

These steps draw from their own random stream (``[seed, 3]``), so switching one on leaves the draws of
the others unchanged.

Depth images are uint16 millimetres (camera-frame z), 0 = no reading.
"""

from __future__ import annotations

import functools
import math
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
    #: Quadratic coefficient of the axial sigma, metres per square metre (Nguyen et al.: 0.0019).
    axial_quadratic: float = 0.0019
    correlated_fraction: float = 0.0
    correlated_cell_px: int = 4
    #: (near, far) metres: the correlated share is ``correlated_fraction`` up to near, falls linearly to 0 at far
    #: (the real normal error stays about constant with distance; a fixed share makes it grow); None: fixed.
    correlated_fade_m: tuple[float, float] | None = None
    registered_offset_m: float = 0.0
    #: Outer pixels of each shadow run (the end away from the occluder) that still get a reading.
    shadow_fill_px: int = 0
    dark_grey: float = 50.0
    dark_dropout: float = 0.0
    #: Incidence angle (degrees) above which readings within ``edge_band_px`` of a depth edge are lost; None: off.
    edge_grazing_angle_deg: float | None = None
    edge_band_px: int = 0
    edge_mixing: float = 0.0


#: The structured-light extensions' settings; at their defaults (off) they are left out of a dataset's settings.
STRUCTURED_LIGHT_FIELDS: tuple[str, ...] = (
    "axial_quadratic",
    "correlated_fraction",
    "correlated_cell_px",
    "correlated_fade_m",
    "registered_offset_m",
    "shadow_fill_px",
    "dark_grey",
    "dark_dropout",
    "edge_grazing_angle_deg",
    "edge_band_px",
    "edge_mixing",
)


def structured_light() -> KinectNoise:
    """The Kinect v1 model fitted to the real frames of ``../shared/data/real`` (``part-train realism``), with
    :class:`training.appearance.AppearanceConfig` ``(enabled=True)`` on; 40-scene dataset, seed 3, 0.6-3 m.

    Fitted to (real: 45 mOSD table frames + the PCL office floor; synthetic with this model in brackets; table
    in models/experiments.md): plane residual robust std 2.07 / 3.74 / 8.06 / 15.5 mm at z 0.6-1 / 1-1.5 /
    1.5-2 / 2-3 m (2.09 / 4.33 / 8.37 / 15.8; ``axial_quadratic`` 0.0031, with quantisation); median normal
    error on planes 3.34 / 2.59 / 2.88 / 3.91 degrees (3.43 / 2.62 / 2.47 / 4.39; ``correlated_fraction`` 0.6
    in 6-pixel cells up to 1.2 m, fading to none at 1.6 m: beyond, the independent noise alone gives the real
    error); missing depth in an 8-pixel band left of objects 45.6%, right 35.3% (52.4 / 41.2%;
    ``registered_offset_m`` 0.025: the colour camera sits 2.5 cm from the IR camera towards the projector;
    ``shadow_fill_px`` 1: the block matcher reads the outer pixel of a shadow); missing on dark pixels (grey
    < 50) 9.4% (7.9%, ``dark_dropout``). Flying pixels at depth edges 0.83% (7.5% with ``edge_mixing`` 0):
    the synthetic share comes from the rendered geometry (thin and slanted parts beside edges), not the
    sensor, so edge mixing stays off; it cannot reach the real figure with mOSD's boxes and cylinders.

    Edge grazing dropout (``edge_grazing_angle_deg`` 70, ``edge_band_px`` 3), fitted on like geometry
    (models/realism/flying-like-geometry.md: mOSD object/table edges against room distractor/floor edges at
    0.7-1.0 m): flying share over 10-30 cm jumps 0.14% real (1.85% without, 0.07% with), 4-10 cm 2.3% (23%,
    15%); on the single-object frames 7.5% -> 5.7% (55 degrees: 5.2%, steeper cut-offs shrink the edge set
    faster than the flying readings). It takes the silhouette pixels out of ``segments.png``, so the missing
    band left / right of objects of ``part-train realism`` reads 59.2 / 51.2%; with object masks that keep
    pixels without depth (as the real truth masks do) 46.0 / 32.1%. With it on, missing depth in the ROI and on
    dark pixels read 2.07% (real 2.27%) and 9.0%; the other figures above move by at most 0.03.
    """
    return KinectNoise(
        axial_quadratic=0.0031,
        correlated_fraction=0.6,
        correlated_cell_px=6,
        correlated_fade_m=(1.2, 1.6),
        registered_offset_m=0.025,
        shadow_fill_px=1,
        dark_grey=50.0,
        dark_dropout=0.3,
        edge_grazing_angle_deg=70.0,
        edge_band_px=3,
    )


def axial_sigma(z: np.ndarray, quadratic: float = 0.0019) -> np.ndarray:
    """Standard deviation of the axial noise in metres at camera-frame depth ``z`` (metres)."""
    return 0.0012 + quadratic * (np.asarray(z) - 0.4) ** 2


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


def smooth_normal(rng: np.random.Generator, shape: tuple[int, int], cell_px: int) -> np.ndarray:
    """(H, W) float32 noise of unit standard deviation correlated over about ``cell_px`` pixels: standard
    normal draws on a grid every ``cell_px`` pixels, interpolated bilinearly and rescaled."""
    h, w = shape
    gh, gw = h // cell_px + 2, w // cell_px + 2
    grid = rng.standard_normal((gh, gw)).astype(np.float32)
    field = cv2.resize(grid, ((gw - 1) * cell_px, (gh - 1) * cell_px), interpolation=cv2.INTER_LINEAR)[:h, :w]
    return field / np.float32(max(float(field.std()), 1e-6))


def _fill_shadow_ends(shadow: np.ndarray, fill_px: int) -> np.ndarray:
    """``shadow`` (H, W) bool without the ``fill_px`` leftmost pixels of each run along a row."""
    kept = shadow.copy()
    for k in range(1, fill_px + 1):
        kept[:, k:] &= shadow[:, :-k]
        kept[:, :k] = False
    return kept


def near_side_of_edges(z: np.ndarray, band_px: int) -> np.ndarray:
    """(H, W) bool: readings of ``z`` (metres, 0 = none) on the near side of a depth edge, i.e. with a reading
    more than 4% farther within ``band_px`` pixels (square neighbourhood)."""
    kernel = np.ones((2 * band_px + 1, 2 * band_px + 1), np.uint8)
    farthest = cv2.dilate(z.astype(np.float32, copy=False), kernel)
    return (z > 0) & (farthest > np.float32(1.04) * z)


def _mix_edges(z: np.ndarray, rng: np.random.Generator, probability: float) -> np.ndarray:
    """``z`` (metres, 0 = none) with each pixel beside a horizontal depth jump read, with ``probability``,
    at a uniform mix of its depth and the neighbour's across the jump."""
    left, right = z[:, :-1], z[:, 1:]
    jump = (left > 0) & (right > 0) & (np.abs(left - right) > 0.04 * np.minimum(left, right))
    edge = np.zeros(z.shape, bool)
    edge[:, :-1] |= jump
    other = np.zeros_like(z)
    other[:, :-1] = np.where(jump, right, 0)
    edge_r = np.zeros(z.shape, bool)
    edge_r[:, 1:] = jump
    other[:, 1:] = np.where(jump & ~edge[:, 1:], left, other[:, 1:])
    edge |= edge_r
    vv, uu = np.nonzero(edge & (rng.random(z.shape) < probability))
    t = rng.random(len(vv)).astype(np.float32)
    out = z.copy()
    out[vv, uu] = z[vv, uu] + t * (other[vv, uu] - z[vv, uu])
    return out


def apply_noise(
    depth_mm: np.ndarray,
    seed: int,
    noise: KinectNoise = KinectNoise(),
    cos_incidence: np.ndarray | None = None,
    intensity: np.ndarray | None = None,
) -> np.ndarray:
    """Noisy uint16 millimetre depth from clean ``depth_mm`` (uint16 mm, 0 = none), seeded by ``seed``.

    ``cos_incidence``: (H, W) |cos| of the view-ray/normal angle, for grazing-angle dropouts.
    ``intensity``: (H, W) uint8 grey, for the dark dropout.
    """
    if depth_mm.ndim != 2:
        raise ValueError(f"depth must be (H, W), got {depth_mm.shape}")
    if not noise.enabled:
        return depth_mm.copy()
    rng = np.random.default_rng([int(seed), 2])
    extra = np.random.default_rng([int(seed), 3])  # the structured-light extensions' own stream
    h, w = depth_mm.shape
    z = depth_mm.astype(np.float32) / 1000.0
    missing = depth_mm == 0
    if noise.projector_shadows:
        clean = np.where(missing, np.nan, z)
        offset = noise.registered_offset_m
        fill = noise.shadow_fill_px
        missing |= _fill_shadow_ends(projector_shadow(clean, noise.baseline_m - offset, noise.focal_px), fill)
        if offset > 0:  # hidden from the IR camera, at -offset along x from the delivered view
            missing |= _fill_shadow_ends(projector_shadow(clean[:, ::-1], offset, noise.focal_px), fill)[:, ::-1]
    if noise.grazing_angle_deg is not None and cos_incidence is not None:
        missing |= cos_incidence < np.cos(np.radians(noise.grazing_angle_deg))
    if noise.edge_grazing_angle_deg is not None and cos_incidence is not None:
        steep = cos_incidence < np.cos(np.radians(noise.edge_grazing_angle_deg))
        missing |= steep & near_side_of_edges(z, noise.edge_band_px)
    if noise.dark_dropout > 0 and intensity is not None:
        darkness = np.clip(1.0 - intensity.astype(np.float32) / np.float32(noise.dark_grey), 0.0, 1.0)
        missing |= extra.random((h, w), dtype=np.float32) < noise.dark_dropout * darkness
    z[missing] = 0.0
    if noise.edge_mixing > 0:
        z = _mix_edges(z, extra, noise.edge_mixing)
    if noise.lateral_sigma_px > 0:
        # Nearest-neighbour read at a Gaussian-shifted position: whole-pixel offsets round(N(0, sigma)).
        rows = np.clip(np.arange(h)[:, None] + _lateral_offsets(rng, (h, w), noise.lateral_sigma_px), 0, h - 1)
        cols = np.clip(np.arange(w)[None, :] + _lateral_offsets(rng, (h, w), noise.lateral_sigma_px), 0, w - 1)
        z = z[rows, cols]
    valid = z > 0
    zv = z[valid]
    if noise.axial_noise:
        sigma = axial_sigma(zv, noise.axial_quadratic).astype(np.float32)
        if noise.correlated_fraction > 0:
            f = np.float32(noise.correlated_fraction)
            if noise.correlated_fade_m is not None:
                near, far = noise.correlated_fade_m
                f = f * np.clip((far - zv) / (far - near), 0.0, 1.0).astype(np.float32)
            smooth = smooth_normal(extra, (h, w), noise.correlated_cell_px)[valid]
            draws = standard_normal(rng, zv.shape) * np.sqrt(1 - f) + smooth * np.sqrt(f)
        else:
            draws = standard_normal(rng, zv.shape)
        zv = zv + draws * sigma
    if noise.quantise:
        zv = quantise_depth(np.maximum(zv, 1e-3), noise.baseline_m, noise.focal_px, noise.subpixel_steps)
        zv = zv.astype(np.float32)
    in_range = (zv >= noise.min_range_m) & (zv <= noise.max_range_m)
    out = np.zeros((h, w), dtype=np.uint16)
    out[valid] = np.where(in_range, np.clip(np.rint(zv * 1000.0), 1, 65535), 0).astype(np.uint16)
    return out
