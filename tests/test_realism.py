"""Sim-to-real statistics: plane noise, missing-depth bands, flying pixels, on frames with known answers."""

from __future__ import annotations

import numpy as np
import pytest

from service.camera import Intrinsics
from training import realism
from training.kinect import KinectNoise, apply_noise


def _frame(z: np.ndarray, objects: np.ndarray | None = None, grey: np.ndarray | None = None) -> realism.RealismFrame:
    objects = np.zeros(z.shape, np.int32) if objects is None else objects
    grey = np.full(z.shape, 128, np.uint8) if grey is None else grey
    support = np.isfinite(z) & (objects == 0)
    return realism.RealismFrame("t", grey, z.astype(np.float32), Intrinsics(), np.ones(z.shape, bool), support, objects)


def test_plane_noise_is_recovered_in_its_bin():
    rng = np.random.default_rng(0)
    z = 1.2 + rng.normal(0, 0.004, (480, 640))
    samples = realism.plane_samples(_frame(z))
    assert realism.robust_std(samples["residual"]) == pytest.approx(0.004, rel=0.1)
    stats = realism.measure([_frame(z)])
    assert stats["plane_noise_mm"]["1.0-1.5 m"]["value"] == pytest.approx(4.0, rel=0.1)
    assert stats["plane_noise_mm"]["2.0-3.0 m"]["value"] is None  # no readings there
    smooth = realism.measure([_frame(np.full((480, 640), 1.2))])["normal_noise_deg"]["1.0-1.5 m"]["value"]
    assert smooth < 0.1 < stats["normal_noise_deg"]["1.0-1.5 m"]["value"]


def test_projector_shadow_is_counted_left_of_objects():
    depth = np.full((120, 200), 2000, np.uint16)
    depth[30:90, 80:120] = 1000
    noise = KinectNoise(axial_noise=False, quantise=False, lateral_sigma_px=0.0)
    z = apply_noise(depth, 0, noise).astype(np.float32) / 1000
    z[z == 0] = np.nan
    objects = np.where(depth == 1000, 1, 0).astype(np.int32)
    counts = realism.missing_counts(_frame(z, objects))
    left, right = (m / n for m, n in (counts["missing_left_of_objects"], counts["missing_right_of_objects"]))
    assert left == 1.0 and right == 0.0  # the 19.7 px shadow fills the 8 px band on the left only


def test_flying_pixels_are_found_between_the_sides_of_an_edge_not_on_slopes():
    z = np.full((50, 100), 2.0)
    z[:, 50:] = 1.0
    assert realism.flying_counts(_frame(z))[0] == 0
    z[:, 50] = 1.5  # one in-between column
    flying, total = realism.flying_counts(_frame(z))
    assert flying == 50 and total > flying
    slope = np.tile(np.linspace(1.0, 3.0, 100), (50, 1))  # a steep but smooth surface has no edge
    assert realism.flying_counts(_frame(slope)) == (0, 0)


def test_compare_marks_the_20_percent_goal(tmp_path):
    a = {"value": 10.0, "pixels": 1}
    real = {k: a for k, _, _ in realism.SCALARS} | {"plane_noise_mm": {"x": a}, "normal_noise_deg": {"x": a}}
    synthetic = dict(real, grey_mean={"value": 12.5, "pixels": 1}, contrast={"value": 11.9, "pixels": 1})
    rows = {r["statistic"]: r for r in realism.compare(real, synthetic)}
    assert rows["grey level, mean"]["within"] is False and rows["contrast object vs support ring (median)"]["within"]
    assert "| no |" in realism.markdown_table(list(rows.values()), "r", "s")


def test_generated_frames_measure_objects_by_the_render_not_by_where_depth_was_read(tmp_path):
    """An object's pixels without a reading are object (as in mOSD's truth), not missing depth beside it."""
    import cv2

    depth = np.full((120, 200), 2000, np.uint16)
    depth[30:90, 80:120] = 1000
    depth[30:90, 80:84] = 0  # the object's left rim lost (grazing incidence)
    segments = np.where(depth == 1000, 1, 0).astype(np.uint16)  # segments keep only read pixels
    instances = np.zeros(depth.shape, np.uint16)
    instances[30:90, 80:120] = 1
    for name, files in (("seg", {"segments": segments}), ("inst", {"segments": segments, "instances": instances})):
        cv2.imwrite(str(tmp_path / f"{name}.rgb.png"), np.full((120, 200, 3), 128, np.uint8))
        cv2.imwrite(str(tmp_path / f"{name}.depth.png"), depth)
        for kind, image in files.items():
            cv2.imwrite(str(tmp_path / f"{name}.{kind}.png"), image)
    by_segments, by_render = realism.load_frame(tmp_path, "seg"), realism.load_frame(tmp_path, "inst")
    assert by_segments.objects[30:90, 80:84].max() == 0 and by_render.objects[30:90, 80:84].min() == 1
    left = realism.missing_counts(by_render)["missing_left_of_objects"]
    assert left[0] == 0  # the lost rim is inside the object: nothing missing beside it
