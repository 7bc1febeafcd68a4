"""Kinect v1 noise model: axial noise statistics, disparity quantisation, dropouts, determinism."""

from __future__ import annotations

import numpy as np
import pytest

from training.kinect import KinectNoise, apply_noise, axial_sigma, projector_shadow, quantise_depth

_ONLY_AXIAL = KinectNoise(quantise=False, lateral_sigma_px=0.0, projector_shadows=False, grazing_angle_deg=None)


def _plane(z_m: float, shape=(240, 320)) -> np.ndarray:
    return np.full(shape, round(z_m * 1000), dtype=np.uint16)


@pytest.mark.parametrize("z", [1.0, 2.0, 3.0])
def test_axial_noise_has_the_nguyen_sigma(z):
    noisy = apply_noise(_plane(z), seed=1, noise=_ONLY_AXIAL).astype(np.float64) / 1000.0
    expected = float(np.hypot(axial_sigma(z), 0.001 / np.sqrt(12)))  # plus millimetre rounding
    assert noisy.mean() == pytest.approx(z, abs=3 * expected / np.sqrt(noisy.size) + 5e-4)
    assert noisy.std() == pytest.approx(expected, rel=0.05)
    assert axial_sigma(2.0) == pytest.approx(0.0012 + 0.0019 * 1.6**2)


def test_disparity_quantisation_steps():
    noise = KinectNoise(axial_noise=False, lateral_sigma_px=0.0, projector_shadows=False, grazing_angle_deg=None)
    ramp = np.tile(np.linspace(1500, 2500, 320).astype(np.uint16), (4, 1))
    out = apply_noise(ramp, seed=0, noise=noise)
    levels = np.unique(out) / 1000.0
    fb = 0.075 * 525.0
    sub_pixel = fb / levels * 8  # disparity in 1/8 pixels: whole numbers up to mm rounding
    rounding = fb * 8 * 0.000501 / levels**2  # what half a millimetre (rounding) moves the disparity
    assert np.all(np.abs(sub_pixel - np.rint(sub_pixel)) <= rounding + 1e-9)
    assert np.array_equal(np.diff(np.rint(sub_pixel)), -np.ones(len(levels) - 1))  # every step, in order
    steps = np.diff(levels)
    expected_step_at_2m = 2.0**2 / (fb * 8)  # z^2 / (f b 8) = 12.7 mm
    assert np.median(steps[(levels[1:] > 1.95) & (levels[1:] < 2.05)]) == pytest.approx(expected_step_at_2m, rel=0.1)
    assert np.array_equal(quantise_depth(levels, 0.075, 525.0, 8), quantise_depth(levels, 0.075, 525.0, 8))


def test_range_limits_give_no_reading():
    depth = np.array([[300, 700, 4000, 4800, 0]], dtype=np.uint16)
    out = apply_noise(depth, seed=0, noise=KinectNoise(axial_noise=False, lateral_sigma_px=0.0))
    assert out[0, 0] == 0 and out[0, 3] == 0 and out[0, 4] == 0
    assert out[0, 1] > 0 and out[0, 2] > 0


def test_projector_shadow_falls_left_of_a_near_object():
    z = np.full((50, 400), 2.0)
    z[:, 200:300] = 1.0  # a board at 1 m in front of a wall at 2 m
    shadow = projector_shadow(z, baseline_m=0.075, focal_px=525.0)
    width = 0.075 * 525.0 * (1 / 1.0 - 1 / 2.0)  # 19.7 pixels
    cols = np.flatnonzero(shadow[0])
    assert cols.size == pytest.approx(width, abs=1.5)
    assert cols.max() == 199 and cols.min() >= 200 - width - 1.5
    assert not shadow[:, 200:].any() and np.array_equal(shadow[0], shadow[-1])


def test_grazing_angles_drop_out():
    depth = _plane(1.5, (10, 10))
    cos = np.full((10, 10), 0.9, dtype=np.float32)
    cos[:, :3] = np.cos(np.radians(85.0))
    out = apply_noise(depth, seed=0, noise=KinectNoise(lateral_sigma_px=0.0), cos_incidence=cos)
    assert (out[:, :3] == 0).all() and (out[:, 3:] > 0).all()


def test_lateral_jitter_moves_edges_only():
    depth = _plane(2.0, (100, 100))
    depth[:, 50:] = 2500
    noise = KinectNoise(axial_noise=False, quantise=False, projector_shadows=False, lateral_sigma_px=0.5)
    out = apply_noise(depth, seed=3, noise=noise)
    assert set(np.unique(out)) <= {2000, 2500}
    changed = out != depth
    assert changed.any() and not changed[:, :45].any() and not changed[:, 55:].any()


def test_noise_is_seeded_and_can_be_off():
    depth = _plane(2.0)
    a, b = apply_noise(depth, seed=5), apply_noise(depth, seed=5)
    assert np.array_equal(a, b) and not np.array_equal(a, apply_noise(depth, seed=6))
    assert np.array_equal(apply_noise(depth, seed=5, noise=KinectNoise(enabled=False)), depth)
    with pytest.raises(ValueError):
        apply_noise(depth[None], seed=0)


def test_structured_light_extensions_are_off_by_default():
    from training.kinect import STRUCTURED_LIGHT_FIELDS, structured_light

    depth = np.full((60, 80), 1500, np.uint16)
    depth[20:40, 30:50] = 900
    grey = np.full(depth.shape, 10, np.uint8)
    plain = apply_noise(depth, 4, KinectNoise(), intensity=grey)  # no dark dropout without it switched on
    assert np.array_equal(plain, apply_noise(depth, 4, KinectNoise()))
    sl = structured_light()
    # edge mixing stays off in the fitted model (the rendered geometry already gives more flying pixels than real)
    switched = [f for f in STRUCTURED_LIGHT_FIELDS if f not in ("dark_grey", "edge_mixing")]
    assert all(getattr(sl, f) != getattr(KinectNoise(), f) for f in switched)


def test_registration_leaves_a_narrower_band_right_of_near_objects():
    from dataclasses import replace

    from training.kinect import structured_light

    z = np.full((40, 400), 2.0)
    z[:, 200:300] = 1.0
    depth = np.rint(z * 1000).astype(np.uint16)
    only_shadows = replace(
        structured_light(), axial_noise=False, quantise=False, lateral_sigma_px=0.0, dark_dropout=0.0, shadow_fill_px=0
    )
    out = apply_noise(depth, 0, only_shadows)
    left = np.count_nonzero(out[0, :200] == 0)
    right = np.count_nonzero(out[0, 300:] == 0)
    assert left == pytest.approx(525 * 0.05 * 0.5, abs=1.5)  # projector 5 cm from the delivered view
    assert right == pytest.approx(525 * 0.025 * 0.5, abs=1.5)  # IR camera 2.5 cm the other way
    filled = apply_noise(depth, 0, replace(only_shadows, shadow_fill_px=2))
    # each shadow run loses its 2 pixels away from the object; the pixels beside the object stay missing
    assert np.count_nonzero(filled[0, :200] == 0) == left - 2 and filled[0, 199] == 0
    assert np.count_nonzero(filled[0, 300:] == 0) == right - 2 and filled[0, 300] == 0


def test_dark_surfaces_drop_out_and_correlated_noise_is_smooth():
    from dataclasses import replace

    from training.kinect import structured_light

    depth = np.full((200, 200), 1500, np.uint16)
    grey = np.zeros(depth.shape, np.uint8)
    grey[:, 100:] = 200
    out = apply_noise(depth, 1, replace(structured_light(), dark_dropout=0.5, quantise=False), intensity=grey)
    assert np.mean(out[:, :100] == 0) == pytest.approx(0.5, abs=0.05) and np.mean(out[:, 105:] == 0) == 0
    correlated = replace(
        structured_light(),
        quantise=False,
        lateral_sigma_px=0.0,
        dark_dropout=0.0,
        correlated_fraction=1.0,
        correlated_fade_m=None,
    )
    a = apply_noise(depth, 2, correlated).astype(np.float64)
    independent = apply_noise(depth, 2, replace(correlated, correlated_fraction=0.0)).astype(np.float64)
    neighbour_corr = lambda x: np.corrcoef(x[:, :-1].ravel(), x[:, 1:].ravel())[0, 1]  # noqa: E731
    assert neighbour_corr(a) > 0.8 > 0.2 > neighbour_corr(independent)
    faded = apply_noise(depth, 2, replace(correlated, correlated_fade_m=(0.8, 1.2))).astype(np.float64)
    assert neighbour_corr(faded) < 0.2  # 1.5 m is beyond the fade: independent noise only


def test_grazing_readings_are_dropped_only_beside_depth_edges():
    from dataclasses import replace

    from training.kinect import structured_light

    sl = structured_light()
    b = sl.edge_band_px
    only_dropouts = replace(sl, axial_noise=False, quantise=False, lateral_sigma_px=0.0, projector_shadows=False)
    z = np.full((80, 120), 2.0)
    z[30:50, 40:80] = 1.0  # a near box in front of a plane
    depth = np.rint(z * 1000).astype(np.uint16)
    # every pixel seen between the edge cut-off and the global one: steep, yet kept on a plane away from edges
    angle = (sl.edge_grazing_angle_deg + sl.grazing_angle_deg) / 2
    steep = np.full(z.shape, np.cos(np.radians(angle)), np.float32)
    out = apply_noise(depth, 0, only_dropouts, cos_incidence=steep)
    rim = np.zeros(z.shape, bool)
    rim[30:50, 40:80] = True
    rim[30 + b : 50 - b, 40 + b : 80 - b] = False  # the box's outer b pixels: the near side of its edges
    assert np.all(out[rim] == 0) and np.array_equal(out[~rim], depth[~rim])
    assert out[40, 60] == 1000 and out[40, 39] == 2000  # the box's inside and the plane right beside it
    # the same incidence without the edge rule, or shallower than the edge cut-off, keeps every reading
    assert np.array_equal(apply_noise(depth, 0, replace(only_dropouts, edge_grazing_angle_deg=None), steep), depth)
    shallow = np.full(z.shape, np.cos(np.radians(sl.edge_grazing_angle_deg - 5)), np.float32)
    assert np.array_equal(apply_noise(depth, 0, only_dropouts, cos_incidence=shallow), depth)
