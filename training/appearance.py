"""Domain randomisation of the rendered intensity image: textures, prints, colour, light and camera.

The renderer shades every part with one flat grey albedo. :func:`randomise_appearance` turns its output
into what a real colour camera delivers, then converts it to grey exactly as the service converts a colour
upload (:func:`service.imaging.decode_intensity`: OpenCV's BGR to grey), in this order:

1. Albedo per part and for the support (part index 0): a random colour (hue, saturation) multiplying the
   rendered shading (``intensity`` already holds albedo x light; the colour scales it per channel).
2. A procedural texture per part and on the support, drawn in image space inside the region's box:
   smooth noise, stripes, wood grain (warped rings) or none; and on some parts a printed label (a light
   rectangle with rows of dark marks, as text on packaging).
3. Coloured light: a gain per channel around 1.
4. Camera: gain (exposure), gamma, Gaussian sensor noise (a window of :func:`training.kinect.standard_normal`'s
   fixed pool of draws, as the depth noise), then a slight blur (optics and demosaicing, so the noise is not
   independent per pixel as in a raw render), 8-bit rounding.

Pixels: (u, v) = (column, row). Grey levels 0-255. Everything is drawn from ``rng``; the same draws give
the same image. Fitted to the real frames' statistics (``part-train realism``; figures in
models/experiments.md; with ``training.kinect.structured_light()``, 40 scenes, synthetic in brackets): real
grey mean 161 (159) / std 36 (49) in the ROI, 5th / 95th percentile 100 / 221 (82 / 237), gradient magnitude
inside objects 68 (69) and on the support 6.5 (7.0) grey levels per pixel (supports get at most 2% texture),
object-to-support contrast 27 (35). The grey std and the contrast stay above real: the real ROI is one
uniform table top under even light, the synthetic one a floor with the renderer's shading fall-off.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy import ndimage

from training.kinect import smooth_normal, standard_normal

TEXTURES: tuple[str, ...] = ("none", "noise", "stripes", "wood")


@dataclass(frozen=True)
class AppearanceConfig:
    """Ranges the appearance is drawn from (fractions of the grey level unless noted)."""

    enabled: bool = False
    #: Saturation of the per-part albedo colour (0 = grey).
    saturation: tuple[float, float] = (0.0, 0.6)
    #: Relative amplitude of a part's texture.
    texture_strength: tuple[float, float] = (0.1, 0.45)
    #: Relative amplitude of the support's (part index 0: floor, table, walls) texture.
    support_texture_strength: tuple[float, float] = (0.0, 0.02)
    #: Period / correlation length of the textures, pixels.
    texture_scale_px: tuple[float, float] = (3.0, 30.0)
    #: Chance that a part (not the support) carries a printed label.
    label_probability: float = 0.5
    #: Per-channel gain of the light colour, around 1.
    light_tint: float = 0.15
    #: Camera exposure gain and gamma (output = 255 (gain x / 255) ^ (1 / gamma)).
    gain: tuple[float, float] = (1.15, 1.45)
    gamma: tuple[float, float] = (1.0, 1.6)
    #: Standard deviation of the sensor noise, grey levels.
    sensor_noise: tuple[float, float] = (1.0, 2.5)
    #: Gaussian blur sigma of the optics, pixels.
    blur_px: tuple[float, float] = (0.5, 1.0)


def _uniform(rng: np.random.Generator, bounds: tuple[float, float]) -> float:
    return float(rng.uniform(*bounds))


def _colour(rng: np.random.Generator, saturation: float) -> np.ndarray:
    """(3,) BGR gains of mean about 1 for a random hue at ``saturation``."""
    hsv = np.uint8([[[rng.integers(0, 180), int(255 * saturation), 255]]])
    bgr = cv2.cvtColor(hsv, cv2.COLOR_HSV2BGR)[0, 0].astype(np.float32) / 255.0
    return bgr / max(float(bgr.mean()), 1e-3)


def texture(rng: np.random.Generator, shape: tuple[int, int], kind: str, strength: float, scale: float) -> np.ndarray:
    """(h, w) float32 multiplicative texture of mean about 1: ``kind`` one of :data:`TEXTURES`."""
    h, w = shape
    if kind == "none":
        return np.ones(shape, np.float32)
    if kind == "noise":
        return 1.0 + strength * smooth_normal(rng, shape, max(int(scale / 2), 1))
    theta = rng.uniform(0, np.pi)
    v, u = np.arange(h, dtype=np.float32)[:, None], np.arange(w, dtype=np.float32)[None, :]
    along = u * np.float32(np.cos(theta)) + v * np.float32(np.sin(theta))
    if kind == "stripes":
        return 1.0 + strength * np.sin(along * np.float32(2 * np.pi / scale)).astype(np.float32)
    if kind == "wood":  # rings across the grain, warped by smooth noise, with fine grain noise
        warp = smooth_normal(rng, shape, max(int(4 * scale), 2)) * np.float32(scale)
        rings = np.sin((along + warp) * np.float32(2 * np.pi / scale)) ** 2
        grain = smooth_normal(rng, shape, 1) * np.float32(0.15)
        return 1.0 + strength * (rings - 0.5 + grain).astype(np.float32)
    raise ValueError(f"unknown texture {kind!r}; choose from {TEXTURES}")


def _label(rng: np.random.Generator, shape: tuple[int, int]) -> np.ndarray:
    """(h, w) float32 factor: a light rectangle with rows of dark marks somewhere in a box of ``shape``."""
    h, w = shape
    out = np.ones(shape, np.float32)
    lh, lw = int(h * rng.uniform(0.25, 0.7)), int(w * rng.uniform(0.25, 0.8))
    if lh < 6 or lw < 6:
        return out
    top, left = int(rng.integers(0, h - lh + 1)), int(rng.integers(0, w - lw + 1))
    out[top : top + lh, left : left + lw] = rng.uniform(1.1, 1.5)
    row_height = max(int(rng.uniform(3, 8)), 2)
    for y in range(top + row_height, top + lh - row_height, 2 * row_height):
        x = left + 2
        while x < left + lw - 4:
            mark = int(rng.integers(2, max(row_height * 2, 3)))
            if rng.random() < 0.75:
                out[y : y + row_height, x : min(x + mark, left + lw - 2)] = rng.uniform(0.15, 0.5)
            x += mark + int(rng.integers(1, 4))
    return out


def randomise_appearance(
    intensity: np.ndarray,
    part_index: np.ndarray,
    rng: np.random.Generator,
    config: AppearanceConfig = AppearanceConfig(),
    depth_mm: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """The rendered grey ``intensity`` (H, W) uint8 as a real camera would see it: (grey (H, W) uint8,
    colour (H, W, 3) uint8 BGR). ``part_index``: (H, W) full-part index + 1, 0 = support/background (the
    renderer's labels; instance-labelled frames work the same). ``depth_mm``: (H, W) uint16, 0 = nothing;
    where given, pixels without a surface (the sky of a render) keep a flat colour."""
    if intensity.shape != part_index.shape:
        raise ValueError(f"intensity {intensity.shape} and part_index {part_index.shape} differ in shape")
    if part_index.size and part_index.min() < 0:
        raise ValueError("part_index must be >= 0")
    surface = np.ones(intensity.shape, bool) if depth_mm is None else depth_mm > 0
    # Each region's pixels with a surface, labelled region + 1; their boxes in one pass over the image. The
    # regions are disjoint: each pixel takes one texture factor and the colour gains of its region. Colour
    # planes (B, G, R) are kept apart, one contiguous (H, W) image each, until the 8-bit image is made.
    labels = np.where(surface, part_index.astype(np.int32) + 1, 0)
    factor_image = np.ones(intensity.shape, np.float32)
    gain_image = np.ones((3, *intensity.shape), np.float32)  # pixels without a surface keep their grey
    for region, box in enumerate(ndimage.find_objects(labels)):
        if box is None:
            continue
        window = labels[box]
        kind = TEXTURES[int(rng.integers(len(TEXTURES)))]
        strength = _uniform(rng, config.texture_strength if region > 0 else config.support_texture_strength)
        factor = texture(rng, window.shape, kind, strength, _uniform(rng, config.texture_scale_px))
        if region > 0 and rng.random() < config.label_probability:
            factor = factor * _label(rng, window.shape)
        gains = _colour(rng, _uniform(rng, config.saturation))
        local = window == region + 1
        np.copyto(factor_image[box], np.clip(factor, 0.05, None), where=local)
        np.copyto(gain_image[(slice(None), *box)], gains[:, None, None], where=local)
    light = 1.0 + rng.uniform(-config.light_tint, config.light_tint, 3).astype(np.float32)
    gain, gamma = _uniform(rng, config.gain), _uniform(rng, config.gamma)
    exposure = light * np.float32(gain)
    noise = standard_normal(rng, gain_image.shape) * np.float32(_uniform(rng, config.sensor_noise))
    sigma = _uniform(rng, config.blur_px)
    shading = intensity.astype(np.float32)
    planes = []
    for c in range(3):
        plane = shading * (factor_image * gain_image[c])
        plane *= exposure[c]
        plane = 255.0 * np.clip(plane / 255.0, 0.0, 1.0) ** np.float32(1.0 / gamma)
        plane += noise[c]
        plane = cv2.GaussianBlur(plane, (0, 0), sigma)
        planes.append(np.clip(np.rint(plane), 0, 255).astype(np.uint8))
    bgr = cv2.merge(planes)
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY), bgr
