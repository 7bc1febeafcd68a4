"""Benchmark service.segmentation.segment_frame beside PCL 1.13: speed and quality on real and rendered frames.

Frames:
- the 47 real frames of ``../shared/data/real`` (45 mOSD tabletop frames with per-pixel object truth, an
  office chair frame, the Redwood living room);
- single-object scenes rendered with the project's renderer (``training.render``: test-split instances of
  each class on a floor, Kinect noise from ``training.kinect``), with per-pixel truth parts.

Speed: each frame segmented ``--runs`` times on one core (``cv2.setNumThreads(1)``); per frame the median,
then the median and p90 over frames, of the wall time and of this process's CPU time (less disturbed when the
machine is shared: the load average is printed with the figures).

Quality (definitions in ``service.segmentation.scoring``):
- mOSD: truth objects (ids >= 2; 1 = the table, not an object) found by an object at IoU >= 0.5 (recall),
  precision, over- and under-segmentation (pixel rates as in the OSD literature, and counts); also with the
  segments (parts) taken as the regions, which is how LCCP is scored on OSD.
- renders: objects found at IoU >= 0.5 and per-pixel part accuracy over the truth object's pixels.

PCL: ``benchmarks/pcl/segmentation_harness.cpp`` (OrganizedMultiPlaneSegmentation +
OrganizedConnectedComponentSegmentation for objects, SupervoxelClustering + LCCPSegmentation for parts) on
the same frames, built into ``benchmarks/pcl/build/`` with g++ and pkg-config when missing or older than its
source; without PCL (Debian: ``apt-get install -y libpcl-dev``) that part is skipped with a message. Its
times are measured inside the harness (no file I/O), single-threaded.

Ours runs with the segmenter parameters of ``--model`` (default: the shipped model, whose metadata holds the
ones the service segments with; ``--model none``: the defaults of ``SegmenterParams``).

Run: ``python benchmarks/bench_segmentation.py [--runs 5] [--renders 3] [--no-pcl] [--pcl-runs 1] [--model M]``
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pcl_harness import build_harness  # noqa: E402  (benchmarks/, the script's own folder)

from service.camera import Intrinsics, back_project  # noqa: E402
from service.model import PartModel  # noqa: E402
from service.segmentation import SegmenterParams, segment_frame  # noqa: E402
from service.segmentation.scoring import ObjectScores, object_ids, part_accuracy, score_objects  # noqa: E402

SHIPPED = Path(__file__).resolve().parents[1] / "models" / "part-perception.onnx"
REAL_DIR = Path(__file__).resolve().parents[2] / "shared" / "data" / "real"
HARNESS_DIR = Path(__file__).resolve().parent / "pcl"
HARNESS_SRC = HARNESS_DIR / "segmentation_harness.cpp"
HARNESS_BIN = HARNESS_DIR / "build" / "segmentation_harness"
PCL_PKG_CONFIG = ("pcl_segmentation", "pcl_features", "pcl_common", "pcl_octree", "pcl_search", "pcl_kdtree")


@dataclass
class Frame:
    name: str
    depth_m: np.ndarray  # (H, W) float32 metres, 0 = no reading
    intrinsics: Intrinsics
    objects: np.ndarray | None = None  # truth object ids (0 = none), mOSD
    parts: np.ndarray | None = None  # truth part ids (0 = not the object), renders


def real_frames(directory: Path = REAL_DIR) -> list[Frame]:
    """The real frames; mOSD truth with the table (id 1) set to 0."""
    frames = []
    for meta in sorted(directory.glob("*.json")):
        name = meta.name[: -len(".json")]
        options = json.loads(meta.read_text())
        depth = cv2.imread(str(directory / f"{name}.depth.png"), cv2.IMREAD_UNCHANGED)
        intr = Intrinsics(options["fx"], options["fy"], options["cx"], options["cy"])
        truth_path = directory / f"{name}.objects.png"
        truth = None
        if truth_path.exists():
            truth = cv2.imread(str(truth_path), cv2.IMREAD_UNCHANGED).astype(np.int32)
            truth[truth == 1] = 0
        frames.append(Frame(name, depth.astype(np.float32) / np.float32(options["depth_scale"]), intr, truth))
    return frames


def rendered_frames(per_class: int, seed: int = 0) -> list[Frame]:
    """Single-object scenes: ``per_class`` test-split instances of each class, one scene each, Kinect noise."""
    from training.data_engine import Settings, TargetCache, split_instances
    from training.kinect import KinectNoise, apply_noise
    from training.render import render, sample_scene

    settings = Settings()
    cache = TargetCache()
    frames = []
    for class_name in settings.classes:
        specs = [s for s in split_instances(settings)["test"] if s.class_name == class_name][:per_class]
        for k, spec in enumerate(specs):
            scene_seed = seed * 1000 + k
            frame = render(cache.get(spec), sample_scene(cache.get(spec), scene_seed))
            noisy = apply_noise(frame.depth, scene_seed, KinectNoise(), frame.cos_incidence)
            parts = frame.part_index.astype(np.int32)
            parts[noisy == 0] = 0
            z = noisy.astype(np.float32) / np.float32(1000.0)
            frames.append(
                Frame(
                    f"render-{spec.instance_id}", z, frame.intrinsics, objects=(parts > 0).astype(np.int32), parts=parts
                )
            )
    return frames


def time_ours(frame: Frame, params: SegmenterParams, runs: int) -> tuple[float, float, dict[str, float]]:
    """Median wall ms and CPU ms (this process) of ``runs`` calls after a warm-up, and each stage's median."""
    segment_frame(frame.depth_m, frame.intrinsics, params)
    stages: dict[str, list[float]] = {}
    totals, cpu = [], []
    for _ in range(runs):
        start, start_cpu = time.perf_counter(), time.process_time()
        result = segment_frame(frame.depth_m, frame.intrinsics, params)
        totals.append((time.perf_counter() - start) * 1000.0)
        cpu.append((time.process_time() - start_cpu) * 1000.0)
        for k, v in result.timings_ms.items():
            stages.setdefault(k, []).append(v)
    return float(np.median(totals)), float(np.median(cpu)), {k: float(np.median(v)) for k, v in stages.items()}


def run_pcl(frame: Frame, runs: int, min_object: int) -> tuple[np.ndarray, np.ndarray, float, float]:
    """PCL object ids and LCCP segment ids (H, W) int32, and the median wall and CPU ms of objects + parts."""
    z = np.where(frame.depth_m > 0, frame.depth_m, np.float32(np.nan))
    points = back_project(z, frame.intrinsics)
    h, w = z.shape
    with tempfile.TemporaryDirectory() as tmp:
        cloud_path, out_path = Path(tmp) / "cloud.bin", Path(tmp) / "labels.bin"
        with cloud_path.open("wb") as f:
            np.array([h, w], dtype=np.int32).tofile(f)
            np.ascontiguousarray(points, dtype=np.float32).tofile(f)
        env = dict(os.environ, OMP_NUM_THREADS="1")
        cmd = [str(HARNESS_BIN), str(cloud_path), str(out_path), str(runs), str(min_object)]
        out = subprocess.run(cmd, capture_output=True, text=True, check=True, env=env).stdout
        labels = np.fromfile(out_path, dtype=np.int32).reshape(2, h, w)
    times = np.array([[float(x) for x in line.split()] for line in out.strip().splitlines()])
    wall, cpu = times[:, 0] + times[:, 1], times[:, 2] + times[:, 3]
    return labels[0], labels[1], float(np.median(wall)), float(np.median(cpu))


def parts_within_objects(objects: np.ndarray, parts: np.ndarray) -> np.ndarray:
    """Segment ids (H, W) int32 for the (object, part) pairs (0 where either is 0)."""
    on = (objects > 0) & (parts > 0)
    key = np.where(on, objects.astype(np.int64) * (int(parts.max(initial=0)) + 1) + parts, 0)
    _, inverse = np.unique(key.ravel(), return_inverse=True)
    return np.where(on, inverse.reshape(key.shape), 0).astype(np.int32)


def percentile_line(label: str, values: list[float]) -> str:
    return (
        f"{label}: median {np.median(values):7.2f} ms, p90 {np.percentile(values, 90):7.2f} ms ({len(values)} frames)"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=5, help="timed runs of ours per frame")
    parser.add_argument("--renders", type=int, default=3, help="rendered scenes per class (0 = none)")
    parser.add_argument("--no-pcl", action="store_true", help="skip PCL")
    parser.add_argument("--pcl-runs", type=int, default=1, help="timed runs of PCL per frame")
    parser.add_argument("--model", default=str(SHIPPED), help="take the segmenter's parameters from it ('none')")
    args = parser.parse_args()
    cv2.setNumThreads(1)
    if args.model == "none":
        params = SegmenterParams()
    else:
        params = SegmenterParams.from_dict(PartModel(args.model).metadata.segmenter)
    print(f"segmenter parameters: {'the defaults' if args.model == 'none' else args.model}")

    frames = real_frames()
    renders = rendered_frames(args.renders) if args.renders else []
    skip = "--no-pcl" if args.no_pcl else build_harness(HARNESS_SRC, HARNESS_BIN, PCL_PKG_CONFIG)
    if skip is not None:
        print(f"PCL comparison skipped: {skip}")
    print(f"{len(frames)} real frames from {REAL_DIR}, {len(renders)} rendered scenes; load average {os.getloadavg()}")

    ours_real, ours_render, pcl_real, pcl_render, ours_cpu, pcl_cpu = [], [], [], [], [], []
    stage_times: dict[str, list[float]] = {}
    scores = {"ours objects": ObjectScores(), "ours segments": ObjectScores()}
    if skip is None:
        scores |= {"PCL objects": ObjectScores(), "PCL LCCP segments": ObjectScores()}
    part_counts = {"ours": [0, 0], "PCL": [0, 0]}
    render_scores = {"ours": ObjectScores(), "PCL": ObjectScores()}
    for frame in frames + renders:
        total, cpu, stages = time_ours(frame, params, args.runs)
        (ours_render if frame.parts is not None else ours_real).append(total)
        ours_cpu.append(cpu)
        for k, v in stages.items():
            stage_times.setdefault(k, []).append(v)
        result = segment_frame(frame.depth_m, frame.intrinsics, params)
        ours_obj = object_ids(result.segments, result.objects)
        if skip is None:
            pcl_obj, pcl_lccp, t_wall, t_cpu = run_pcl(frame, args.pcl_runs, params.min_object_px)
            (pcl_render if frame.parts is not None else pcl_real).append(t_wall)
            pcl_cpu.append(t_cpu)
            pcl_parts = parts_within_objects(pcl_obj, pcl_lccp)
        if frame.parts is None and frame.objects is not None:
            scores["ours objects"] += score_objects(ours_obj, frame.objects)
            scores["ours segments"] += score_objects(result.segments.astype(np.int32), frame.objects)
            if skip is None:
                scores["PCL objects"] += score_objects(pcl_obj, frame.objects)
                scores["PCL LCCP segments"] += score_objects(pcl_parts, frame.objects)
        if frame.parts is not None:
            render_scores["ours"] += score_objects(ours_obj, frame.objects)
            c, n = part_accuracy(result.segments, frame.parts)
            part_counts["ours"][0] += c
            part_counts["ours"][1] += n
            if skip is None:
                render_scores["PCL"] += score_objects(pcl_obj, frame.objects)
                c, n = part_accuracy(pcl_parts, frame.parts)
                part_counts["PCL"][0] += c
                part_counts["PCL"][1] += n

    load = " ".join(f"{x:.2f}" for x in os.getloadavg())
    print(f"\nSpeed, one core, per frame median of runs (machine shared: load average {load})")
    print(percentile_line("ours real   ", ours_real))
    if ours_render:
        print(percentile_line("ours renders", ours_render))
    print(percentile_line("ours CPU time, all frames", ours_cpu))
    print(
        "  ours stages (median over all frames): "
        + ", ".join(f"{k} {np.median(v):.2f}" for k, v in stage_times.items())
    )
    if skip is None:
        print(percentile_line("PCL real    ", pcl_real) + " (objects + parts)")
        if pcl_render:
            print(percentile_line("PCL renders ", pcl_render))
        print(percentile_line("PCL CPU time, all frames", pcl_cpu))
        print(
            f"  speed-up, medians: real frames wall {np.median(pcl_real) / np.median(ours_real):.1f}x, "
            f"all frames CPU {np.median(pcl_cpu) / np.median(ours_cpu):.1f}x"
        )

    print(f"\nmOSD ({sum(f.objects is not None and f.parts is None for f in frames)} frames):")
    for key, s in scores.items():
        print(f"  {key:18s} {s.summary()}")
    if renders:
        print(f"\nRenders ({len(renders)} single-object scenes):")
        for key in ("ours", "PCL") if skip is None else ("ours",):
            c, n = part_counts[key]
            print(
                f"  {key:5s} objects found {100 * render_scores[key].recall:.1f}% "
                f"({render_scores[key].found}/{render_scores[key].truth}), precision "
                f"{100 * render_scores[key].precision:.1f}%, part accuracy {100 * c / max(n, 1):.1f}% of object pixels"
            )


if __name__ == "__main__":
    main()
