"""Appearance randomisation: deterministic, textured, grey converted as the service converts colour."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from training.appearance import TEXTURES, AppearanceConfig, randomise_appearance, texture


def _scene() -> tuple[np.ndarray, np.ndarray]:
    intensity = np.full((120, 160), 140, np.uint8)
    parts = np.zeros((120, 160), np.int16)
    parts[20:100, 40:80] = 3
    parts[20:100, 80:120] = 7
    return intensity, parts


def test_same_draws_same_image_and_grey_is_the_service_conversion():
    intensity, parts = _scene()
    config = AppearanceConfig(enabled=True)
    grey, bgr = randomise_appearance(intensity, parts, np.random.default_rng(1), config)
    again, _ = randomise_appearance(intensity, parts, np.random.default_rng(1), config)
    other, _ = randomise_appearance(intensity, parts, np.random.default_rng(2), config)
    assert grey.dtype == np.uint8 and grey.shape == intensity.shape and bgr.shape == (*intensity.shape, 3)
    assert np.array_equal(grey, again) and not np.array_equal(grey, other)
    assert np.array_equal(grey, cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY))


def test_textures_add_gradient_inside_parts():
    intensity, parts = _scene()
    flat = AppearanceConfig(enabled=True, texture_strength=(0.0, 0.0), label_probability=0.0)
    busy = AppearanceConfig(enabled=True, texture_strength=(0.4, 0.4), label_probability=1.0)

    def inner_gradient(config: AppearanceConfig) -> float:
        values = []
        for seed in range(6):
            grey, _ = randomise_appearance(intensity, parts, np.random.default_rng(seed), config)
            g = grey.astype(np.float32)
            mag = cv2.magnitude(cv2.Sobel(g, cv2.CV_32F, 1, 0), cv2.Sobel(g, cv2.CV_32F, 0, 1))
            values.append(mag[25:95, 45:75].mean())
        return float(np.mean(values))

    assert inner_gradient(busy) > 2 * inner_gradient(flat)


@pytest.mark.parametrize("kind", TEXTURES)
def test_each_texture_has_mean_about_one(kind):
    t = texture(np.random.default_rng(0), (64, 64), kind, 0.3, 8.0)
    assert t.shape == (64, 64) and abs(float(t.mean()) - 1.0) < 0.15
    assert (t.std() == 0) == (kind == "none")


def test_each_region_takes_its_own_colour_and_pixels_without_surface_stay_grey():
    intensity, parts = _scene()
    parts = parts.astype(np.int32) * 1000  # instance-labelled regions: large, sparse ids
    depth = np.full(intensity.shape, 1500, np.uint16)
    depth[:, :10] = 0  # no surface: the sky of a render
    plain = AppearanceConfig(
        enabled=True, texture_strength=(0.0, 0.0), label_probability=0.0, saturation=(0.6, 0.6), light_tint=0.0,
        gain=(1.0, 1.0), gamma=(1.0, 1.0), sensor_noise=(0.0, 0.0), blur_px=(0.01, 0.01),
    )  # fmt: skip
    _, bgr = randomise_appearance(intensity, parts, np.random.default_rng(3), plain, depth)
    assert (bgr[:, :10] == 140).all()
    colours = [np.unique(bgr[25:95, u0:u1].reshape(-1, 3), axis=0) for u0, u1 in ((45, 75), (85, 115))]
    assert all(len(c) == 1 for c in colours) and not np.array_equal(colours[0], colours[1])
    assert not np.array_equal(colours[0][0], [140, 140, 140])


def test_bad_input_is_refused():
    with pytest.raises(ValueError, match="shape"):
        randomise_appearance(np.zeros((4, 4), np.uint8), np.zeros((4, 5), np.int16), np.random.default_rng(0))
    with pytest.raises(ValueError, match="part_index"):
        randomise_appearance(np.zeros((4, 4), np.uint8), np.full((4, 4), -1, np.int16), np.random.default_rng(0))
    with pytest.raises(ValueError, match="unknown texture"):
        texture(np.random.default_rng(0), (4, 4), "marble", 0.1, 2.0)
