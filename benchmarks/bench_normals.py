"""Benchmark service.normals.estimate_normals against PCL's IntegralImageNormalEstimation.

Renders a 640x480 organized cloud of a synthetic scene (ground plane, three boxes and a sphere 1-2 m
from a camera 1 m above the ground, tilted 30 degrees down) with Kinect-like noise, times our estimator on
the full frame, on one object's ROI and at the 96x96 pixels a crop of that ROI samples (``normals_at``,
what the service and the data engine compute), runs the same frame through PCL's
``pcl::IntegralImageNormalEstimation`` (AVERAGE_3D_GRADIENT, border policy ignore, same parameters,
depth-dependent smoothing on) in the C++ harness ``benchmarks/pcl/normals_harness.cpp``, and prints the
timings and the angular difference between the two.

The harness is built into ``benchmarks/pcl/build/`` with g++ and pkg-config when missing or older than its
source; without PCL (Debian: ``apt-get install libpcl-dev``) the PCL part is skipped with a message.

Run: ``python benchmarks/bench_normals.py [--runs 10] [--rounds 5] [--seed 0]``
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pcl_harness import build_harness  # noqa: E402  (benchmarks/, the script's own folder)

from service.camera import Intrinsics, back_project  # noqa: E402
from service.crops import nearest_index  # noqa: E402
from service.normals import estimate_normals, normals_at  # noqa: E402

HARNESS_DIR = Path(__file__).resolve().parent / "pcl"
HARNESS_SRC = HARNESS_DIR / "normals_harness.cpp"
HARNESS_BIN = HARNESS_DIR / "build" / "normals_harness"
PCL_PKG_CONFIG = ("pcl_features", "pcl_common")

FACTOR = 0.02  # max depth change factor
SMOOTHING = 10.0  # normal smoothing size, pixels
WIDTH, HEIGHT = 640, 480
CAMERA_HEIGHT = 1.0  # metres above the ground
CAMERA_TILT = np.radians(30.0)  # downwards
KINECT_BASELINE_FOCAL = 0.075 * 525.0  # baseline (m) x focal length (px) for disparity quantisation
DISPARITY_STEP = 1.0 / 8.0  # pixels


#: Axis-aligned boxes on the ground, (min corner, max corner) in the world frame, metres.
BOXES = [
    ((-0.5, 1.6, 0.0), (-0.1, 2.0, 0.4)),
    ((0.15, 1.3, 0.0), (0.45, 1.6, 0.25)),
    ((-0.9, 2.3, 0.0), (-0.6, 2.6, 0.6)),
]


def camera_pose() -> tuple[np.ndarray, np.ndarray]:
    """Camera centre (3,) and camera-to-world rotation (3, 3) in the world frame (z up, metres)."""
    c, s = np.cos(CAMERA_TILT), np.sin(CAMERA_TILT)
    forward, right = np.array([0.0, c, -s]), np.array([1.0, 0.0, 0.0])
    return np.array([0.0, 0.0, CAMERA_HEIGHT]), np.stack([right, np.cross(forward, right), forward], axis=1)


def box_roi(intr: Intrinsics, box: tuple[tuple[float, ...], tuple[float, ...]]) -> tuple[int, int, int, int]:
    """(u0, v0, u1, v1) pixel box around the image of a world box, with a 5-pixel margin."""
    origin, rotation = camera_pose()
    corners = np.array(
        [[x, y, z] for x in (box[0][0], box[1][0]) for y in (box[0][1], box[1][1]) for z in (box[0][2], box[1][2])]
    )
    cam = (corners - origin) @ rotation  # world -> camera: R^T (p - o)
    u = intr.fx * cam[:, 0] / cam[:, 2] + intr.cx
    v = intr.fy * cam[:, 1] / cam[:, 2] + intr.cy
    return int(u.min()) - 5, int(v.min()) - 5, int(np.ceil(u.max())) + 6, int(np.ceil(v.max())) + 6


def camera_rays(intr: Intrinsics) -> tuple[np.ndarray, np.ndarray]:
    """Camera centre (3,) and per-pixel ray directions (H, W, 3) in the world frame (z up, metres).

    Ray directions have camera-frame z = 1, so the ray parameter t of a hit is its camera-frame depth.
    """
    u, v = np.meshgrid(np.arange(WIDTH, dtype=np.float64), np.arange(HEIGHT, dtype=np.float64))
    rays_cam = np.stack([(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy, np.ones_like(u)], axis=-1)
    origin, rotation = camera_pose()
    return origin, rays_cam @ rotation.T


def render_scene(intr: Intrinsics) -> np.ndarray:
    """(H, W) float64 camera-frame depth (metres) of the scene, inf where nothing is hit."""
    origin, rays = camera_rays(intr)
    depth = np.full(rays.shape[:2], np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = -origin[2] / rays[..., 2]  # ground plane z = 0
        depth = np.where(t > 0, t, depth)
        for lo, hi in BOXES:
            t0 = (np.array(lo) - origin) / rays
            t1 = (np.array(hi) - origin) / rays
            near = np.nanmax(np.minimum(t0, t1), axis=-1)
            far = np.nanmin(np.maximum(t0, t1), axis=-1)
            hit = (near <= far) & (near > 0)
            depth = np.where(hit & (near < depth), near, depth)
        centre, radius = np.array([0.6, 2.1, 0.3]), 0.3
        oc = origin - centre
        b = rays @ oc
        a = np.einsum("...i,...i->...", rays, rays)
        disc = b * b - a * (oc @ oc - radius * radius)
        t = (-b - np.sqrt(disc)) / a
        hit = (disc > 0) & (t > 0)
        depth = np.where(hit & (t < depth), t, depth)
    return depth


def kinect_noise(depth: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Kinect-like depth (float32 metres, NaN = no reading): axial noise, disparity quantisation, mm steps.

    Axial sigma 0.0012 + 0.0019 (z - 0.4)^2 m (Nguyen et al. 2012); disparity rounded to 1/8 pixel;
    readings beyond 4 m or missing are NaN.
    """
    sigma = 0.0012 + 0.0019 * (depth - 0.4) ** 2
    noisy = depth + rng.normal(size=depth.shape) * sigma
    with np.errstate(divide="ignore", invalid="ignore"):
        disparity = np.round(KINECT_BASELINE_FOCAL / noisy / DISPARITY_STEP) * DISPARITY_STEP
        z = np.round(KINECT_BASELINE_FOCAL / disparity * 1000.0) / 1000.0
    z[~np.isfinite(z) | (z > 4.0) | (z <= 0)] = np.nan
    return z.astype(np.float32)


def time_ms(fn, runs: int) -> list[float]:
    """Wall times of ``fn()`` in milliseconds over ``runs`` calls (after one warm-up call)."""
    fn()
    times = []
    for _ in range(runs):
        start = time.perf_counter()
        fn()
        times.append((time.perf_counter() - start) * 1000.0)
    return times


def run_pcl(points: np.ndarray, runs: int, roi: tuple[int, int, int, int] | None) -> tuple[np.ndarray, list[float]]:
    """PCL normals (H, W, 3) float32 for ``points`` and the harness's compute times in ms."""
    with tempfile.TemporaryDirectory() as tmp:
        cloud_path, normals_path = Path(tmp) / "cloud.bin", Path(tmp) / "normals.bin"
        with cloud_path.open("wb") as f:
            np.array(points.shape[:2], dtype=np.int32).tofile(f)
            np.ascontiguousarray(points, dtype=np.float32).tofile(f)
        cmd = [str(HARNESS_BIN), str(cloud_path), str(normals_path), str(FACTOR), str(SMOOTHING), "1", str(runs)]
        if roi is not None:
            cmd += [str(c) for c in roi]
        out = subprocess.run(cmd, capture_output=True, text=True, check=True).stdout
        normals = np.fromfile(normals_path, dtype=np.float32).reshape(points.shape)
    return normals, [float(t) for t in out.split()]


def compare(ours: np.ndarray, theirs: np.ndarray, region: tuple[slice, slice]) -> str:
    """Angular difference (degrees) where both are defined, and the defined fractions, within ``region``."""
    a, b = ours[region], theirs[region]
    da, db = np.isfinite(a).all(-1), np.isfinite(b).all(-1)
    both = da & db
    angle = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", a[both], b[both]), -1.0, 1.0)))
    return (
        f"angle ours vs PCL: mean {angle.mean():.3f} deg, median {np.median(angle):.3f} deg, "
        f"p99 {np.percentile(angle, 99):.3f} deg, > 5 deg {np.mean(angle > 5) * 100:.2f} %\n"
        f"  defined: ours {da.mean() * 100:.2f} %, PCL {db.mean() * 100:.2f} %, "
        f"both {both.mean() * 100:.2f} %, exactly one {np.mean(da ^ db) * 100:.2f} %"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=10, help="timed runs per configuration and round")
    parser.add_argument("--rounds", type=int, default=5, help="rounds alternating ours and PCL")
    parser.add_argument("--seed", type=int, default=0, help="noise seed")
    args = parser.parse_args()

    intr = Intrinsics()
    z = kinect_noise(render_scene(intr), np.random.default_rng(args.seed))
    points = back_project(z, intr)
    roi = box_roi(intr, BOXES[0])
    roi_region = (slice(roi[1], roi[3]), slice(roi[0], roi[2]))
    full_region = (slice(None), slice(None))
    print(
        f"frame {WIDTH}x{HEIGHT}, {np.isfinite(z).mean() * 100:.1f} % readings, depth "
        f"{np.nanmin(z):.2f}-{np.nanmax(z):.2f} m; ROI (u0, v0, u1, v1) = {roi}, "
        f"{(roi[2] - roi[0]) * (roi[3] - roi[1])} px; max_depth_change_factor={FACTOR}, "
        f"normal_smoothing_size={SMOOTHING}, depth-dependent smoothing on"
    )

    ours_full = estimate_normals(points, FACTOR, SMOOTHING)
    ours_roi = estimate_normals(points, FACTOR, SMOOTHING, roi=roi)
    roi_same = np.array_equal(ours_roi[roi_region], ours_full[roi_region], equal_nan=True)
    skip = build_harness(HARNESS_SRC, HARNESS_BIN, PCL_PKG_CONFIG)
    if skip is not None:
        print(f"PCL comparison skipped: {skip}")

    # What the service computes: the ROI's pixels that a 96x96 nearest-neighbour crop of it samples.
    grid_rows = roi[1] + nearest_index(roi[3] - roi[1])
    grid_cols = roi[0] + nearest_index(roi[2] - roi[0])
    ours_grid = normals_at(z, intr, grid_rows, grid_cols, FACTOR, SMOOTHING)
    grid_full = ours_full[np.ix_(grid_rows, grid_cols)]
    grid_nan_same = np.array_equal(np.isnan(ours_grid), np.isnan(grid_full))
    cosine = np.clip(np.einsum("...i,...i", ours_grid, grid_full), -1.0, 1.0)
    grid_angle = float(np.nanmax(np.degrees(np.arccos(cosine)))) if grid_nan_same else float("nan")

    # Rounds alternate ours and PCL so that both see the same load on a shared machine.
    times: dict[str, list[float]] = {"ours full": [], "ours ROI": [], "ours grid": [], "PCL full": [], "PCL ROI": []}
    for _ in range(args.rounds):
        times["ours full"] += time_ms(lambda: estimate_normals(points, FACTOR, SMOOTHING), args.runs)
        times["ours ROI"] += time_ms(lambda: estimate_normals(points, FACTOR, SMOOTHING, roi=roi), args.runs)
        times["ours grid"] += time_ms(lambda: normals_at(z, intr, grid_rows, grid_cols, FACTOR, SMOOTHING), args.runs)
        if skip is None:
            pcl_full, run_times = run_pcl(points, args.runs, None)
            times["PCL full"] += run_times
            pcl_roi, run_times = run_pcl(points, args.runs, roi)
            times["PCL ROI"] += run_times
    best = {k: float(np.min(v)) for k, v in times.items() if v}
    median = {k: float(np.median(v)) for k, v in times.items() if v}
    for key in best:
        print(f"{key:9s}: best {best[key]:7.2f} ms, median {median[key]:7.2f} ms ({len(times[key])} runs)")
    print(f"ours ROI equals ours full frame inside the ROI: {roi_same}")
    print(
        f"ours grid (96x96 pixels of the ROI, from depth) vs ours full frame there: same undefined pixels "
        f"{grid_nan_same}, largest angle {grid_angle:.4f} deg (float rounding)"
    )
    if skip is not None:
        return
    for part in ("full", "ROI"):
        print(
            f"time ratio ours/PCL {part}: best {best['ours ' + part] / best['PCL ' + part]:.2f}, "
            f"median {median['ours ' + part] / median['PCL ' + part]:.2f}"
        )
    print("full frame " + compare(ours_full, pcl_full, full_region))
    print("ROI        " + compare(ours_roi, pcl_roi, roi_region))


if __name__ == "__main__":
    main()
