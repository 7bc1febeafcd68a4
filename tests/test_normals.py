"""Tests for service.normals.estimate_normals on analytic surfaces rendered as organized clouds.

Scenes use the default intrinsics (fx = fy = 525, cx = 319.5, cy = 239.5, 640x480), camera frame
(x right, y down, z forward, metres). Angular errors are in degrees.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from service.camera import Intrinsics, back_project
from service.normals import estimate_normals

INTR = Intrinsics()
H, W = 480, 640
BORDER = 10  # int(normal_smoothing_size) for the default 10
KINECT_BASELINE_FOCAL = 0.075 * 525.0  # metres * pixels, for disparity quantisation


def rays(h: int = H, w: int = W) -> np.ndarray:
    """(h, w, 3) float64 camera-frame ray directions with z = 1."""
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    return np.stack([(u - INTR.cx) / INTR.fx, (v - INTR.cy) / INTR.fy, np.ones_like(u)], axis=-1)


def tilted_normal(tilt_deg: float, axis: str = "x") -> np.ndarray:
    """Unit normal facing the camera (-z) rotated by ``tilt_deg`` about the camera x or y axis."""
    t = np.radians(tilt_deg)
    if axis == "x":
        return np.array([0.0, np.sin(t), -np.cos(t)])
    return np.array([np.sin(t), 0.0, -np.cos(t)])


def plane_depth(normal: np.ndarray, point: np.ndarray, h: int = H, w: int = W) -> np.ndarray:
    """(h, w) depth in metres of the plane through ``point`` with ``normal``; NaN where not in front."""
    with np.errstate(divide="ignore", invalid="ignore"):
        z = (normal @ point) / (rays(h, w) @ normal)
    z[~(z > 0)] = np.nan
    return z


def sphere_depth(centre: np.ndarray, radius: float) -> np.ndarray:
    """(H, W) depth in metres of the near side of a sphere; NaN where the ray misses it."""
    d = rays()
    a = np.einsum("...i,...i->...", d, d)
    b = d @ centre
    disc = b * b - a * (centre @ centre - radius * radius)
    with np.errstate(invalid="ignore"):
        return (b - np.sqrt(disc)) / a  # NaN where disc < 0


def kinect_noise(z: np.ndarray, seed: int = 0) -> np.ndarray:
    """Kinect-like depth: axial sigma 0.0012 + 0.0019 (z - 0.4)^2 m, disparity in 1/8 pixel, mm steps."""
    rng = np.random.default_rng(seed)
    noisy = z + rng.normal(size=z.shape) * (0.0012 + 0.0019 * (z - 0.4) ** 2)
    with np.errstate(divide="ignore", invalid="ignore"):
        disparity = np.round(KINECT_BASELINE_FOCAL / noisy * 8.0) / 8.0
        return np.round(KINECT_BASELINE_FOCAL / disparity * 1000.0) / 1000.0


def cloud(z: np.ndarray) -> np.ndarray:
    return back_project(z.astype(np.float32), INTR)


def angle_deg(n: np.ndarray, expected: np.ndarray) -> np.ndarray:
    """Angle between unit normals ``n`` (..., 3) and ``expected`` (broadcastable), in degrees."""
    dot = np.clip(np.sum(n * expected, axis=-1), -1.0, 1.0)
    return np.degrees(np.arccos(dot))


def defined(n: np.ndarray) -> np.ndarray:
    return np.isfinite(n).all(axis=-1)


def interior(margin: int = BORDER) -> np.ndarray:
    mask = np.zeros((H, W), dtype=bool)
    mask[margin:-margin, margin:-margin] = True
    return mask


@pytest.fixture(scope="module")
def tilted_planes() -> dict[float, tuple[np.ndarray, np.ndarray]]:
    """Tilt (degrees) -> (expected normal, noise-free depth) of planes 1.5 m ahead."""
    planes = {}
    for tilt in (0.0, 30.0, 60.0):
        normal = tilted_normal(tilt)
        planes[tilt] = normal, plane_depth(normal, np.array([0.0, 0.0, 1.5]))
    return planes


@pytest.mark.parametrize("tilt", [0.0, 30.0, 60.0])
def test_planes_without_noise_are_exact(tilted_planes, tilt):
    normal, z = tilted_planes[tilt]
    n = estimate_normals(cloud(z))
    assert n.shape == (H, W, 3) and n.dtype == np.float32
    ok = defined(n)
    assert ok[interior()].mean() > 0.99
    assert not ok[~interior()].any()  # PCL's border policy "ignore": outer int(smoothing) pixels
    assert np.allclose(np.linalg.norm(n[ok], axis=-1), 1.0, atol=1e-5)
    assert angle_deg(n[ok], normal).max() < 0.1


# Measured means: 3.1, 2.7, 1.6 degrees (the fronto-parallel plane suffers most from disparity steps).
@pytest.mark.parametrize(("tilt", "max_mean"), [(0.0, 4.0), (30.0, 3.5), (60.0, 2.2)])
def test_planes_with_kinect_noise(tilted_planes, tilt, max_mean):
    normal, z = tilted_planes[tilt]
    n = estimate_normals(cloud(kinect_noise(z, seed=int(tilt))))
    ok = defined(n)
    assert ok[interior()].mean() > 0.95
    error = angle_deg(n[ok], normal)
    assert error.mean() < max_mean
    assert np.percentile(error, 95) < 2.5 * max_mean


def test_smoothing_size_trades_detail_for_noise(tilted_planes):
    normal, z = tilted_planes[30.0]
    points = cloud(kinect_noise(z, seed=3))
    errors = []
    for smoothing in (4.0, 10.0, 20.0):
        n = estimate_normals(points, normal_smoothing_size=smoothing)
        errors.append(angle_deg(n[defined(n)], normal).mean())
    assert errors[0] > 2 * errors[1] and errors[1] > 2 * errors[2]  # measured 10.4, 2.7, 1.0 degrees


def test_sphere_normals_point_out_of_the_sphere():
    centre, radius = np.array([0.1, -0.05, 1.4]), 0.35
    z = sphere_depth(centre, radius)
    points = cloud(z)
    n = estimate_normals(points)
    ok = defined(n)
    on_sphere = np.isfinite(z)
    assert ok[on_sphere & interior()].mean() > 0.8
    assert not ok[~on_sphere].any()
    expected = (points.astype(np.float64) - centre) / radius
    error = angle_deg(n[ok], expected[ok])
    assert error.mean() < 1.0 and np.percentile(error, 99) < 3.0
    noisy = estimate_normals(cloud(kinect_noise(z, seed=5)))
    ok = defined(noisy)
    assert angle_deg(noisy[ok], expected[ok]).mean() < 3.0  # measured 1.8 degrees


def test_orientation_towards_the_camera():
    # The plane's normal is given facing away from the camera; estimates must face the camera.
    away = -tilted_normal(40.0, axis="y")
    points = cloud(plane_depth(away, np.array([0.2, 0.0, 1.2])))
    n = estimate_normals(points)
    ok = defined(n)
    assert ok.mean() > 0.9
    assert (np.sum(n[ok] * points[ok], axis=-1) < 0).all()
    assert angle_deg(n[ok], -away).max() < 0.1


@pytest.fixture(scope="module")
def step_scene() -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """A near plane (left of column 320, tilted 30 deg about y, ~1.2 m) in front of a far one (~1.8 m)."""
    edge = 320
    left_normal, right_normal = tilted_normal(30.0, axis="y"), tilted_normal(-20.0, axis="x")
    z = plane_depth(right_normal, np.array([0.0, 0.0, 1.8]))
    near = plane_depth(left_normal, np.array([0.0, 0.0, 1.2]))
    z[:, :edge] = near[:, :edge]
    return z, left_normal, right_normal, edge


# Mean error limits (degrees) for the 6-pixel bands left / right of the edge. Measured: 0.01 / 0.01 without
# noise, 7.2 / 11.3 with noise (small windows at 1.2 / 1.8 m); a window straddling the jump gives 28 / 57.
@pytest.mark.parametrize(("noise", "limits"), [(False, (0.5, 0.5)), (True, (10.0, 15.0))])
def test_step_edge_is_not_smeared(step_scene, noise, limits):
    z, left_normal, right_normal, edge = step_scene
    n = estimate_normals(cloud(kinect_noise(z, seed=7) if noise else z))
    rows = slice(BORDER, H - BORDER)
    # Pixels next to the jump get no normal (window would be <= 2 pixels).
    assert not defined(n[rows, edge - 2 : edge + 2]).any()
    bands = ((slice(edge - 8, edge - 2), left_normal), (slice(edge + 2, edge + 8), right_normal))
    for (side, normal), limit in zip(bands, limits, strict=True):
        band = n[rows, side]
        ok = defined(band)
        assert ok.mean() > 0.75
        error = angle_deg(band[ok], normal)
        assert error.mean() < limit, f"normals within 8 px of the edge smeared: {error.mean():.2f} deg"
        assert np.percentile(error, 90) < 2 * limit


def test_step_edge_smears_without_depth_change_detection(step_scene):
    z, left_normal, _, edge = step_scene
    n = estimate_normals(cloud(z), max_depth_change_factor=1000.0)  # no jump counts as an edge
    band = n[BORDER:-BORDER, edge - 8 : edge - 2]
    assert defined(band).all()
    assert angle_deg(band, left_normal).mean() > 20.0


def test_nan_holes():
    normal = tilted_normal(20.0)
    z = plane_depth(normal, np.array([0.0, 0.0, 1.3]))
    z[200:260, 300:380] = np.nan  # a hole with no readings
    z[::37, ::41] = np.nan  # isolated missing pixels
    n = estimate_normals(cloud(z))
    ok = defined(n)
    assert not ok[~np.isfinite(z)].any()
    # Missing readings count as edges: no normal within 2 pixels of one.
    near_hole = cv2.dilate((~np.isfinite(z)).astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    assert not ok[near_hole].any()
    assert ok[interior()].mean() > 0.8
    assert angle_deg(n[ok], normal).max() < 0.1
    # Pixels a few pixels from the hole still get (correct) normals.
    assert ok[230, 384] and ok[230, 392]


def test_all_missing_and_tiny_inputs():
    assert not defined(estimate_normals(np.full((H, W, 3), np.nan, dtype=np.float32))).any()
    assert not defined(estimate_normals(np.ones((20, 20, 3), dtype=np.float32))).any()  # all border


def test_roi_restricts_computation_and_matches_full_frame(step_scene):
    z = kinect_noise(step_scene[0], seed=11)
    points = cloud(z)
    full = estimate_normals(points)
    roi = (250, 100, 400, 300)
    n = estimate_normals(points, roi=roi)
    inside = np.zeros((H, W), dtype=bool)
    inside[100:300, 250:400] = True
    assert not defined(n[~inside]).any()
    assert defined(n[inside]).mean() > 0.8
    np.testing.assert_array_equal(n[inside], full[inside])
    # A ROI over the image border is clipped; the border itself stays NaN.
    corner = estimate_normals(points, roi=(-50, -50, 60, 40))
    expected = np.full_like(full, np.nan)
    expected[:40, :60] = full[:40, :60]
    np.testing.assert_array_equal(corner, expected)
    assert not defined(estimate_normals(points, roi=(100, 100, 100, 200))).any()


def test_invalid_arguments():
    points = cloud(np.full((H, W), 1.0))
    with pytest.raises(ValueError):
        estimate_normals(points[..., :2])
    with pytest.raises(ValueError):
        estimate_normals(points, roi=(10, 10, 5, 20))
    with pytest.raises(ValueError):
        estimate_normals(points, normal_smoothing_size=0.0)
    with pytest.raises(ValueError):
        estimate_normals(points, max_depth_change_factor=-1.0)


def reference_normals(points: np.ndarray, factor: float, smoothing: float) -> np.ndarray:
    """PCL's algorithm written pixel by pixel (slow; small clouds only), with OpenCV's distance map."""
    h, w = points.shape[:2]
    z = points[..., 2]
    edge = np.zeros((h, w), dtype=bool)
    for r in range(h - 1):
        for c in range(w - 1):
            limit = np.float32(factor) * (abs(z[r, c]) + np.float32(1)) * np.float32(2)
            for rr, cc in ((r, c + 1), (r + 1, c)):
                if not (np.isfinite(z[r, c]) and np.isfinite(z[rr, cc]) and abs(z[r, c] - z[rr, cc]) <= limit):
                    edge[r, c] = edge[rr, cc] = True
    distance = cv2.distanceTransform((~edge).astype(np.uint8), cv2.DIST_L2, 5)
    dx = np.zeros((h, w, 3))
    dy = np.zeros((h, w, 3))
    dx[1:-1, 1:-1] = points[1:-1, 2:] - points[1:-1, :-2]
    dy[1:-1, 1:-1] = points[2:, 1:-1] - points[:-2, 1:-1]
    out = np.full((h, w, 3), np.nan)
    border = int(smoothing)
    for r in range(border, h - border):
        for c in range(border, w - border):
            if not np.isfinite(z[r, c]):
                continue
            size = min(distance[r, c], np.float32(smoothing) + z[r, c] / np.float32(10))
            if not size > 2:
                continue
            s = int(size)
            r0, c0 = r - s // 2, c - s // 2
            gx, gy = dx[r0 : r0 + s, c0 : c0 + s], dy[r0 : r0 + s, c0 : c0 + s]
            gx = gx[np.isfinite(gx).all(-1)].sum(0)
            gy = gy[np.isfinite(gy).all(-1)].sum(0)
            normal = np.cross(gy, gx)
            normal /= np.linalg.norm(normal)
            out[r, c] = -normal if normal @ points[r, c] > 0 else normal
    return out


def test_matches_pixel_by_pixel_reference():
    # A small cloud (at the image's top-left) with a step, a hole, noise and a curved patch.
    h, w = 40, 56
    z = plane_depth(tilted_normal(25.0), np.array([0.0, 0.0, 1.1]), h, w)
    z[:, 30:] += 0.4
    z[8:14, 10:16] = np.nan
    yy, xx = np.mgrid[:h, :w]
    z += 0.02 * np.exp(-((yy - 28) ** 2 + (xx - 20) ** 2) / 40.0)
    z = kinect_noise(z, seed=2).astype(np.float32)
    points = back_project(z, INTR)
    # At 13-18 m with smoothing 1.5 the 3-pixel windows reach the outer rows, where PCL's differences are 0.
    for cloud_points, smoothing in ((points, 10.0), (points, 6.5), (points * np.float32(12), 1.5)):
        ours = estimate_normals(cloud_points, 0.02, smoothing)
        expected = reference_normals(cloud_points, 0.02, smoothing)
        np.testing.assert_array_equal(defined(ours), defined(expected))
        ok = defined(ours)
        assert ok.sum() > 200
        assert angle_deg(ours[ok], expected[ok]).max() < 0.05


def test_normals_at_equals_the_full_frame_computation_at_the_grid():
    from service.camera import Intrinsics, back_project, depth_to_metres
    from service.crops import nearest_index
    from service.normals import normals_at
    from tests.conftest import SAMPLE_NAMES, load_sample_frame

    for name in SAMPLE_NAMES[:3]:
        frame, _ = load_sample_frame(name)
        z = depth_to_metres(frame.depth, frame.depth_scale)
        full = estimate_normals(back_project(z, frame.intrinsics))
        rows, cols = np.nonzero(frame.segments)
        # The object's grid as a crop samples it, one past the image's corner, and an upsampled small box.
        grids = [
            (
                rows.min() - 20 + nearest_index(int(np.ptp(rows)) + 40),
                cols.min() - 20 + nearest_index(int(np.ptp(rows)) + 40),
            ),
            (np.arange(-30, 66) * 5 + 300, np.arange(-30, 66) * 7 + 300),
            (rows.min() + nearest_index(40), cols.min() + nearest_index(40)),
        ]
        for grid_rows, grid_cols in grids:
            ours = normals_at(z, frame.intrinsics, grid_rows, grid_cols)
            inside_r = (grid_rows >= 0) & (grid_rows < z.shape[0])
            inside_c = (grid_cols >= 0) & (grid_cols < z.shape[1])
            expected = np.full_like(ours, np.nan)
            expected[np.ix_(inside_r, inside_c)] = full[np.ix_(grid_rows[inside_r], grid_cols[inside_c])]
            assert np.array_equal(np.isnan(ours), np.isnan(expected))
            assert (~np.isnan(ours[..., 0])).sum() > 100
            assert np.nanmax(np.abs(ours - expected)) < 1e-5
    empty = normals_at(np.full((10, 10), np.nan, np.float32), Intrinsics(), np.arange(10), np.arange(10))
    assert empty.shape == (10, 10, 3) and np.isnan(empty).all()


def test_normals_at_in_bands_gives_the_same_normals(monkeypatch):
    """A window over the band limit (a frame-wide object) is done in bands of grid rows: the same normals up to
    float rounding, the same undefined pixels."""
    from service import normals
    from service.camera import depth_to_metres
    from service.crops import nearest_index
    from tests.conftest import SAMPLE_NAMES, load_sample_frame

    frame, _ = load_sample_frame(SAMPLE_NAMES[0])
    z = depth_to_metres(frame.depth, frame.depth_scale)
    grid_rows, grid_cols = nearest_index(z.shape[0]), nearest_index(z.shape[1])
    whole = normals.normals_at(z, frame.intrinsics, grid_rows, grid_cols)
    monkeypatch.setattr(normals, "_MAX_WINDOW_PIXELS", 20_000)  # about 8 bands of this 640x480 frame
    banded = normals.normals_at(z, frame.intrinsics, grid_rows, grid_cols)
    assert np.array_equal(np.isnan(whole), np.isnan(banded))
    assert (~np.isnan(whole[..., 0])).sum() > 1000
    assert np.nanmax(np.abs(whole - banded)) < 1e-5
