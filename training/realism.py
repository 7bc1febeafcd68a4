"""Sim-to-real gap: the same sensor and appearance statistics on real frames and on generated frames.

Frames are read from folders in the plain layout (docs/conventions.md). Per frame three masks decide
what is measured:

- ``roi``: where a missing reading is the sensor's. mOSD frames (``NAME.objects.png``) were cropped to
  the table by the dataset's authors, so there it is the convex hull of the table (truth id 1: an object
  that stands out above the table's far edge is beside pixels the authors cut away); elsewhere the convex
  hull of the support plane's readings nearer than ``ROI_MAX_Z_M`` (so that the no-reading distance of a
  render, beside an object that stands out above the floor's 3 m line, is left out).
- ``support``: the readings of the support plane: the inliers of the dominant plane (:func:`fit_plane`) of
  the table (truth id 1) in mOSD frames, of the pixels outside every object in generated frames (the
  ground), else of every reading.
- ``objects``: object ids, 0 = none: mOSD truth ids >= 2; in generated frames the render's
  ``NAME.instances.png`` (which, like mOSD's truth, keeps an object's pixels that have no depth reading),
  or ``NAME.segments.png`` in frames written without it (segments leave out pixels without depth); frames
  without any of these have none.

Statistics (distances are camera-frame z in metres, angles in degrees, grey levels 0-255):

- ``plane_noise_mm``: robust standard deviation (1.4826 MAD) of the axial residual ``z - z_plane`` of the
  support plane's readings, in bins of z.
- ``normal_noise_deg``: median angle between the estimated normals (:func:`service.normals.estimate_normals`,
  the service's estimator) and the fitted plane's normal, same bins.
- ``missing_*``: share of pixels without a reading: in the ROI; in a ``BAND_PX`` band left and right of the
  objects (outside them, in the ROI; the projector shadow of a structured-light sensor is one-sided); on
  dark pixels (grey < ``DARK_GREY``) of the ROI.
- ``flying_share``: at depth edges (readings ``EDGE_STEP_PX`` apart either way along a row or column that
  differ by more than ``max(0.04 m, 0.04 z)`` and by 3 times more than the readings another ``2 EDGE_STEP_PX``
  further out on each side: a jump, not a slanted surface) whose near side is nearer than ``FLYING_MAX_Z_M``, the
  share of the readings between them whose depth lies more than 15% of the jump away from both sides.
- intensity (grey as the service converts colour, :func:`service.imaging.decode_intensity`): mean,
  standard deviation and 5th/95th percentiles in the ROI, a 16-bin histogram; the mean Sobel gradient
  magnitude inside objects and on the support, away from their outlines (texture); the median over
  objects of |object mean - mean of the support ring around it| (contrast).
"""

from __future__ import annotations

import itertools
import json
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from service.camera import Intrinsics, back_project, depth_to_metres
from service.imaging import decode_intensity
from service.normals import estimate_normals

#: Distance bins (camera-frame z, metres) of the plane statistics; the goal covers 0.6-3 m.
Z_BINS: tuple[float, ...] = (0.6, 1.0, 1.5, 2.0, 3.0)
#: Readings nearer than this span the ROI of frames without a table annotation, metres.
ROI_MAX_Z_M = 3.0
#: Width of the bands beside objects in which missing readings are counted, pixels.
BAND_PX = 8
#: Pixels darker than this (grey, 0-255) count as dark.
DARK_GREY = 50
#: Distance in pixels of the readings on either side of a depth edge.
EDGE_STEP_PX = 3
#: Depth edges whose near side is farther than this are left out of the flying-pixel share, metres: the real
#: frames' edges (mOSD tabletop objects) are nearer, and beyond it the axial noise alone (5 mm at 1.5 m, 17 at
#: 2.5 m) puts readings more than 15% of a small jump away from both sides.
FLYING_MAX_Z_M = 1.5
#: Pixels of an object or support outline left out of the texture statistics (erosion radius).
INNER_MARGIN_PX = 3
#: Fewest readings of a plane bin that count.
MIN_BIN_PIXELS = 200
#: Relative difference within which a synthetic figure meets the goal.
GOAL = 0.2
_HIST_BINS = 16


@dataclass
class RealismFrame:
    """One frame prepared for measuring: grey (H, W) uint8, z (H, W) float32 metres (NaN = no reading),
    masks ``roi`` and ``support`` (H, W) bool, ``objects`` (H, W) int32 ids (0 = none)."""

    name: str
    grey: np.ndarray
    z: np.ndarray
    intrinsics: Intrinsics
    roi: np.ndarray
    support: np.ndarray
    objects: np.ndarray


def _hull(mask: np.ndarray) -> np.ndarray:
    points = cv2.findNonZero(mask.astype(np.uint8))
    out = np.zeros(mask.shape, np.uint8)
    if points is not None:
        cv2.fillConvexPoly(out, cv2.convexHull(points), 1)
    return out.astype(bool)


def load_frame(folder: Path, name: str) -> RealismFrame:
    """The frame ``folder/NAME.*`` with its masks (see the module docstring)."""
    options = json.loads((folder / f"{name}.json").read_text()) if (folder / f"{name}.json").is_file() else {}
    defaults = {"fx": 525.0, "fy": 525.0, "cx": 319.5, "cy": 239.5}
    intr = Intrinsics(*(float(options.get(k, d)) for k, d in defaults.items()))
    grey = decode_intensity((folder / f"{name}.rgb.png").read_bytes(), 1 << 26)
    z = depth_to_metres(
        cv2.imread(str(folder / f"{name}.depth.png"), cv2.IMREAD_UNCHANGED), options.get("depth_scale", 1000)
    )
    valid = np.isfinite(z)
    truth_path = folder / f"{name}.objects.png"
    rendered = [p for p in (folder / f"{name}.instances.png", folder / f"{name}.segments.png") if p.is_file()]
    if truth_path.is_file():
        truth = cv2.imread(str(truth_path), cv2.IMREAD_UNCHANGED).astype(np.int32)
        candidates, objects = truth == 1, np.where(truth >= 2, truth, 0)
    elif rendered:
        objects = cv2.imread(str(rendered[0]), cv2.IMREAD_UNCHANGED).astype(np.int32)
        candidates = valid & (objects == 0)
    else:
        objects, candidates = np.zeros(z.shape, np.int32), valid
    support = plane_inliers(z, intr, candidates & valid)
    with np.errstate(invalid="ignore"):
        roi = _hull(candidates) if truth_path.is_file() else _hull(support & (z < ROI_MAX_Z_M))
    return RealismFrame(name, grey, z, intr, roi, support, objects)


def load_folder(folder: str | Path, exclude: tuple[str, ...] = ()) -> list[RealismFrame]:
    """Every frame of ``folder`` (``NAME.rgb.png`` + ``NAME.depth.png``) whose name starts with none of ``exclude``."""
    folder = Path(folder)
    names = sorted(p.name[: -len(".depth.png")] for p in folder.glob("*.depth.png"))
    names = [n for n in names if (folder / f"{n}.rgb.png").is_file() and not n.startswith(tuple(exclude))]
    if not names:
        raise FileNotFoundError(f"no frames (NAME.rgb.png + NAME.depth.png) in {folder}")
    return [load_frame(folder, n) for n in names]


# --------------------------------------------------------------------------- planes


def fit_plane(points: np.ndarray, seed: int = 0, iterations: int = 300) -> tuple[np.ndarray, float] | None:
    """The dominant plane ``n . p = d`` (unit ``n`` towards the camera, ``d`` metres) of camera-frame
    ``points`` (N, 3): RANSAC on z-dependent inlier distances, then least squares on the inliers."""
    if len(points) < 50:
        return None
    rng = np.random.default_rng(seed)
    sample = points[rng.choice(len(points), min(len(points), 4000), replace=False)]
    tolerance = 0.01 + 0.01 * sample[:, 2] ** 2
    best, best_count = None, 0
    for _ in range(iterations):
        a, b, c = sample[rng.choice(len(sample), 3, replace=False)]
        n = np.cross(b - a, c - a)
        norm = np.linalg.norm(n)
        if norm < 1e-9:
            continue
        n /= norm
        count = int(np.count_nonzero(np.abs(sample @ n - n @ a) < tolerance))
        if count > best_count:
            best, best_count = (n, float(n @ a)), count
    if best is None:
        return None
    n, d = best
    for _ in range(2):  # least squares (orthogonal) on the inliers of all points
        inliers = points[np.abs(points @ n - d) < 0.01 + 0.01 * points[:, 2] ** 2]
        centre = inliers.mean(axis=0)
        n = np.linalg.svd(inliers - centre, full_matrices=False)[2][-1]
        d = float(n @ centre)
    if d > 0:  # orient towards the camera (origin on the positive side of n . p = d)
        n, d = -n, -d
    return n, d


def _plane_depth(n: np.ndarray, d: float, intr: Intrinsics, shape: tuple[int, int]) -> np.ndarray:
    """Camera-frame z of the plane along each pixel's ray, (H, W) float32 (NaN where the ray misses it)."""
    h, w = shape
    x = (np.arange(w) - intr.cx) / intr.fx
    y = (np.arange(h) - intr.cy) / intr.fy
    denom = n[0] * x[None, :] + n[1] * y[:, None] + n[2]
    with np.errstate(divide="ignore", invalid="ignore"):
        z = d / denom
    return np.where(z > 0, z, np.nan).astype(np.float32)


def _inlier_tolerance(z: np.ndarray) -> np.ndarray:
    """Largest axial residual (metres) of a plane's reading at depth ``z`` (metres): about 5 sigma of a Kinect."""
    return 0.02 + 0.02 * z**2


def plane_inliers(z: np.ndarray, intr: Intrinsics, candidates: np.ndarray, seed: int = 0) -> np.ndarray:
    """(H, W) bool: the ``candidates`` readings of their dominant plane (all False when none is found)."""
    plane = fit_plane(back_project(z, intr)[candidates].astype(np.float64), seed)
    if plane is None:
        return np.zeros(z.shape, bool)
    with np.errstate(invalid="ignore"):
        return candidates & (np.abs(z - _plane_depth(*plane, intr, z.shape)) < _inlier_tolerance(z))


def plane_samples(frame: RealismFrame, seed: int = 0) -> dict[str, np.ndarray] | None:
    """Axial residuals (metres) and normal errors (degrees) with their z, for the support plane's readings."""
    pts = back_project(frame.z, frame.intrinsics)
    plane = fit_plane(pts[frame.support].astype(np.float64), seed)
    if plane is None:
        return None
    n, d = plane
    residual = frame.z - _plane_depth(n, d, frame.intrinsics, frame.z.shape)
    with np.errstate(invalid="ignore"):
        inlier = frame.support & (np.abs(residual) < _inlier_tolerance(frame.z))
    normals = estimate_normals(pts)
    cos = np.abs(normals @ n.astype(np.float32))
    angle = np.degrees(np.arccos(np.clip(cos, 0.0, 1.0)))
    has_normal = inlier & np.isfinite(angle)
    return {
        "z": frame.z[inlier],
        "residual": residual[inlier],
        "normal_z": frame.z[has_normal],
        "normal_angle": angle[has_normal],
    }


# --------------------------------------------------------------------------- missing depth, edges


def _beside(mask: np.ndarray, width: int, side: str) -> np.ndarray:
    """Pixels outside ``mask`` within ``width`` pixels to its ``side`` ("left" or "right") along the row."""
    out = np.zeros_like(mask)
    for k in range(1, width + 1):
        if side == "left":
            out[:, :-k] |= mask[:, k:]
        else:
            out[:, k:] |= mask[:, :-k]
    return out & ~mask


def missing_counts(frame: RealismFrame) -> dict[str, tuple[int, int]]:
    """(missing, pixels) overall in the ROI, in the bands left/right of objects and on dark pixels."""
    missing = ~np.isfinite(frame.z)
    objects = frame.objects > 0
    regions = {
        "missing_roi": frame.roi,
        "missing_left_of_objects": _beside(objects, BAND_PX, "left") & frame.roi,
        "missing_right_of_objects": _beside(objects, BAND_PX, "right") & frame.roi,
        "missing_dark": frame.roi & (frame.grey < DARK_GREY),
    }
    return {k: (int(np.count_nonzero(missing & r)), int(np.count_nonzero(r))) for k, r in regions.items()}


def flying_counts(frame: RealismFrame) -> tuple[int, int]:
    """(readings between the two sides, readings at depth edges), each pixel counted once, in the ROI."""
    s = EDGE_STEP_PX
    flying = np.zeros(frame.z.shape, bool)
    at_edge = np.zeros(frame.z.shape, bool)
    for z, roi, fly, zone in ((frame.z, frame.roi, flying, at_edge), (frame.z.T, frame.roi.T, flying.T, at_edge.T)):
        w = z.shape[1]
        a, b = z[:, 2 * s : w - 4 * s], z[:, 4 * s : w - 2 * s]  # the two sides of the edge at column u
        outer_a, outer_b = z[:, : w - 6 * s], z[:, 6 * s :]
        near, far = np.fmin(a, b), np.fmax(a, b)
        gap = far - near
        with np.errstate(invalid="ignore"):
            slope = np.fmax(np.abs(a - outer_a), np.abs(b - outer_b))
            edge = (gap > np.maximum(0.04, 0.04 * near)) & ~(slope * 3 > gap) & (near < FLYING_MAX_Z_M)
            edge &= roi[:, 3 * s : w - 3 * s]
            for k in range(-s + 1, s):
                m = z[:, 3 * s + k : w - 3 * s + k]
                ok = edge & np.isfinite(m)
                zone[:, 3 * s + k : w - 3 * s + k] |= ok
                fly[:, 3 * s + k : w - 3 * s + k] |= ok & (m > near + 0.15 * gap) & (m < far - 0.15 * gap)
    return int(np.count_nonzero(flying)), int(np.count_nonzero(at_edge))


# --------------------------------------------------------------------------- intensity


def intensity_samples(frame: RealismFrame) -> dict[str, np.ndarray]:
    """Grey levels of the ROI, gradient magnitudes inside objects and on the support, object contrasts."""
    grey = frame.grey.astype(np.float32)
    gradient = cv2.magnitude(cv2.Sobel(grey, cv2.CV_32F, 1, 0), cv2.Sobel(grey, cv2.CV_32F, 0, 1))
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * INNER_MARGIN_PX + 1,) * 2)
    objects = frame.objects > 0
    inner_objects = np.zeros_like(objects)
    contrasts = []
    support = frame.support & ~cv2.dilate(objects.astype(np.uint8), kernel).astype(bool)
    for oid in np.unique(frame.objects[objects]):
        mask = (frame.objects == oid).astype(np.uint8)
        if mask.sum() < 200:
            continue
        inner_objects |= cv2.erode(mask, kernel).astype(bool)
        ring = cv2.dilate(mask, np.ones((21, 21), np.uint8)).astype(bool) & support
        if ring.sum() >= 50:
            contrasts.append(abs(float(grey[mask > 0].mean()) - float(grey[ring].mean())))
    inner_support = cv2.erode(support.astype(np.uint8), kernel).astype(bool)
    return {
        "grey": frame.grey[frame.roi],
        "object_gradient": gradient[inner_objects],
        "support_gradient": gradient[inner_support & frame.roi],
        "contrast": np.asarray(contrasts, dtype=np.float32),
    }


# --------------------------------------------------------------------------- one set of frames


def robust_std(x: np.ndarray) -> float:
    """1.4826 x the median absolute deviation from the median (the standard deviation for Gaussian ``x``)."""
    return float(1.4826 * np.median(np.abs(x - np.median(x))))


def _bin_label(lo: float, hi: float) -> str:
    return f"{lo:.1f}-{hi:.1f} m"


def measure(frames: list[RealismFrame], seed: int = 0) -> dict:
    """All statistics of ``frames`` (see the module docstring), as a JSON-able dict."""
    planes = [p for f in frames if (p := plane_samples(f, seed)) is not None]
    out: dict = {"frames": len(frames), "plane_frames": len(planes)}

    def binned(key_z: str, key_value: str, reduce) -> dict:
        z = np.concatenate([p[key_z] for p in planes]) if planes else np.zeros(0)
        v = np.concatenate([p[key_value] for p in planes]) if planes else np.zeros(0)
        result = {}
        for lo, hi in itertools.pairwise(Z_BINS):
            sel = (z >= lo) & (z < hi)
            n = int(np.count_nonzero(sel))
            result[_bin_label(lo, hi)] = {"value": reduce(v[sel]) if n >= MIN_BIN_PIXELS else None, "pixels": n}
        return result

    out["plane_noise_mm"] = binned("z", "residual", lambda r: 1000.0 * robust_std(r))
    out["normal_noise_deg"] = binned("normal_z", "normal_angle", lambda a: float(np.median(a)))

    sums: dict[str, list[int]] = {}
    for f in frames:
        for key, (m, n) in missing_counts(f).items():
            sums.setdefault(key, [0, 0])
            sums[key][0] += m
            sums[key][1] += n
        fly, edges = flying_counts(f)
        sums.setdefault("flying_share", [0, 0])
        sums["flying_share"][0] += fly
        sums["flying_share"][1] += edges
    for key, (m, n) in sums.items():
        out[key] = {"value": m / n if n else None, "pixels": n}

    samples = [intensity_samples(f) for f in frames]
    grey = np.concatenate([s["grey"] for s in samples]).astype(np.float64)
    hist = np.bincount((grey // (256 // _HIST_BINS)).astype(int), minlength=_HIST_BINS) / max(len(grey), 1)
    out["grey_histogram"] = hist.tolist()
    out["grey_mean"] = {"value": float(grey.mean()), "pixels": len(grey)}
    out["grey_std"] = {"value": float(grey.std()), "pixels": len(grey)}
    out["grey_p5"] = {"value": float(np.percentile(grey, 5)), "pixels": len(grey)}
    out["grey_p95"] = {"value": float(np.percentile(grey, 95)), "pixels": len(grey)}
    for key in ("object_gradient", "support_gradient", "contrast"):
        values = np.concatenate([s[key] for s in samples])
        reduce = np.median if key == "contrast" else np.mean
        out[key] = {"value": float(reduce(values)) if len(values) else None, "pixels": len(values)}
    return out


# --------------------------------------------------------------------------- comparison


#: (key, what it is, unit) of the scalar rows of the table, in order.
SCALARS: tuple[tuple[str, str, str], ...] = (
    ("missing_roi", "missing depth, in the ROI", "share"),
    ("missing_left_of_objects", f"missing depth, {BAND_PX} px left of objects", "share"),
    ("missing_right_of_objects", f"missing depth, {BAND_PX} px right of objects", "share"),
    ("missing_dark", f"missing depth, dark pixels (grey < {DARK_GREY})", "share"),
    ("flying_share", "flying pixels at depth edges", "share"),
    ("grey_mean", "grey level, mean", "grey"),
    ("grey_std", "grey level, standard deviation", "grey"),
    ("grey_p5", "grey level, 5th percentile", "grey"),
    ("grey_p95", "grey level, 95th percentile", "grey"),
    ("object_gradient", "texture: gradient magnitude inside objects", "grey/px"),
    ("support_gradient", "texture: gradient magnitude on the support", "grey/px"),
    ("contrast", "contrast object vs support ring (median)", "grey"),
)


def compare(real: dict, synthetic: dict) -> list[dict]:
    """Rows {statistic, bin, unit, real, synthetic, ratio, within} for every figure both sides have."""
    rows = []

    def add(name: str, bin_: str, unit: str, r: dict, s: dict) -> None:
        rv, sv = r.get("value"), s.get("value")
        ratio = sv / rv if rv not in (None, 0) and sv is not None else None
        within = None if ratio is None else abs(ratio - 1) <= GOAL
        rows.append(
            {
                "statistic": name,
                "bin": bin_,
                "unit": unit,
                "real": rv,
                "synthetic": sv,
                "ratio": ratio,
                "within": within,
                "real_pixels": r.get("pixels"),
                "synthetic_pixels": s.get("pixels"),
            }
        )

    for key, name, unit in (
        ("plane_noise_mm", "plane residual (robust std)", "mm"),
        ("normal_noise_deg", "normal error on planes (median)", "deg"),
    ):
        for bin_ in real[key]:
            add(name, bin_, unit, real[key][bin_], synthetic[key][bin_])
    for key, name, unit in SCALARS:
        add(name, "", unit, real[key], synthetic[key])
    return rows


def _fmt(value: float | None, unit: str) -> str:
    if value is None:
        return "-"
    return f"{100 * value:.2f}%" if unit == "share" else f"{value:.2f}"


def markdown_table(rows: list[dict], real_name: str, synthetic_name: str) -> str:
    """The comparison as a markdown table."""
    lines = [
        f"| statistic | z bin | unit | real ({real_name}) | synthetic ({synthetic_name}) "
        "| synthetic / real | within 20% |",
        "|---|---|---|---:|---:|---:|---|",
    ]
    for r in rows:
        ratio = "-" if r["ratio"] is None else f"{r['ratio']:.2f}"
        within = "-" if r["within"] is None else ("yes" if r["within"] else "no")
        unit = "%" if r["unit"] == "share" else r["unit"]
        lines.append(
            f"| {r['statistic']} | {r['bin']} | {unit} | {_fmt(r['real'], r['unit'])} | "
            f"{_fmt(r['synthetic'], r['unit'])} | {ratio} | {within} |"
        )
    return "\n".join(lines) + "\n"


def plot(real: dict, synthetic: dict, path: Path, labels: tuple[str, str] = ("real", "synthetic")) -> None:
    """Four panels: plane noise and normal noise by distance, missing-depth shares, grey histograms."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 2, figsize=(11, 8))
    centres = [(lo + hi) / 2 for lo, hi in itertools.pairwise(Z_BINS)]
    for ax, key, title in (
        (axes[0, 0], "plane_noise_mm", "plane residual, robust std (mm)"),
        (axes[0, 1], "normal_noise_deg", "normal error on planes, median (deg)"),
    ):
        for data, label, style in ((real, labels[0], "o-"), (synthetic, labels[1], "s--")):
            values = [b["value"] if b["value"] is not None else np.nan for b in data[key].values()]
            ax.plot(centres, values, style, label=label)
        ax.set_xlabel("z (m)")
        ax.set_title(title)
        ax.legend()
    keys = [k for k, _, unit in SCALARS if unit == "share"]
    x = np.arange(len(keys))
    for offset, data, label in ((-0.2, real, labels[0]), (0.2, synthetic, labels[1])):
        axes[1, 0].bar(x + offset, [100 * (data[k]["value"] or 0) for k in keys], 0.4, label=label)
    axes[1, 0].set_xticks(x, [k.replace("missing_", "miss. ").replace("_", " ") for k in keys], rotation=20, fontsize=8)
    axes[1, 0].set_title("missing depth and flying pixels (%)")
    axes[1, 0].legend()
    edges = np.arange(_HIST_BINS) * (256 // _HIST_BINS)
    for data, label in ((real, labels[0]), (synthetic, labels[1])):
        axes[1, 1].step(edges, data["grey_histogram"], where="post", label=label)
    axes[1, 1].set_xlabel("grey level")
    axes[1, 1].set_title("grey-level histogram in the ROI (share)")
    axes[1, 1].legend()
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def realism_report(
    real_dir: str | Path,
    synthetic_dir: str | Path,
    out: str | Path,
    exclude: tuple[str, ...] = ("redwood",),
    max_frames: int | None = None,
) -> list[dict]:
    """Measure both folders, write ``OUT/realism.md``, ``realism.json`` and ``realism.png``; return the rows."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    real_frames = load_folder(real_dir, exclude)
    synthetic_frames = load_folder(synthetic_dir)[:max_frames]
    real, synthetic = measure(real_frames), measure(synthetic_frames)
    rows = compare(real, synthetic)
    real_name, synthetic_name = f"{len(real_frames)} frames", f"{len(synthetic_frames)} frames"
    text = (
        f"# Sim-to-real statistics\n\nreal: `{real_dir}` ({len(real_frames)} frames, names starting with "
        f"{list(exclude)} left out); synthetic: `{synthetic_dir}` ({len(synthetic_frames)} frames). "
        "Definitions: `training/realism.py`.\n\n" + markdown_table(rows, real_name, synthetic_name)
    )
    (out / "realism.md").write_text(text)
    (out / "realism.json").write_text(json.dumps({"real": real, "synthetic": synthetic, "rows": rows}, indent=1))
    plot(real, synthetic, out / "realism.png")
    return rows
