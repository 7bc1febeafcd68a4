"""Frames per second of ``part-batch`` against a local ``part-serve`` process, by request concurrency.

Builds a folder of ``--frames`` frames by copying the shared sample frames with small perturbations (depth noise
of a few millimetres, intensity noise), starts ``python -m service.api.cli`` on a free port with ``--model`` (default:
the tests' tiny fixture model), and runs the batch over it once per ``--concurrency`` value, each time into a fresh
results file. Prints frames/s and the mean server-side time per frame. ``--offline`` adds the in-process pipeline,
``--ray 1,2`` the Ray Data engine (``--engine ray``, local Ray on all cores) with 1 and 2 actors; Ray's start-up
(``ray.init``) is timed apart, each run includes its actors' start and model load.

    python benchmarks/bench_batch.py                      # fixture model, 200 frames, concurrency 1, 4, 16
    python benchmarks/bench_batch.py --model models/part-perception.onnx --workers 2
"""

from __future__ import annotations

import argparse
import asyncio
import json
import shutil
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from service.api.local_server import start_server  # noqa: E402
from service.batch import HttpBackend, OfflineBackend, read_records, run_batch  # noqa: E402
from service.frame_folders import list_frames  # noqa: E402

SAMPLE_FRAMES = REPO.parent / "shared" / "data" / "sample-frames"


def make_frames(folder: Path, count: int, seed: int = 0) -> Path:
    """``count`` frames in ``folder``: the sample frames in turn, each with fresh depth and intensity noise."""
    rng = np.random.default_rng(seed)
    sources = list_frames(SAMPLE_FRAMES)
    for k in range(count):
        src = sources[k % len(sources)]
        name = f"{src.name}-{k:04d}"
        rgb = cv2.imread(str(src.rgb), cv2.IMREAD_UNCHANGED).astype(np.int16)
        rgb = np.clip(rgb + rng.integers(-3, 4, rgb.shape), 0, 255).astype(np.uint8)
        depth = cv2.imread(str(src.depth), cv2.IMREAD_UNCHANGED).astype(np.int32)
        depth = np.where(depth > 0, np.clip(depth + rng.integers(-3, 4, depth.shape), 1, 65535), 0).astype(np.uint16)
        cv2.imwrite(str(folder / f"{name}.rgb.png"), rgb)
        cv2.imwrite(str(folder / f"{name}.depth.png"), depth)
        shutil.copy(src.segments, folder / f"{name}.segments.png")
        for suffix in (".json", ".truth.json"):
            if (SAMPLE_FRAMES / f"{src.name}{suffix}").is_file():
                shutil.copy(SAMPLE_FRAMES / f"{src.name}{suffix}", folder / f"{name}{suffix}")
    return folder


def run(frames, out: Path, backend, concurrency: int) -> tuple[float, int, int]:
    async def go():
        try:
            return await run_batch(frames, out, backend, concurrency, show_progress=False)
        finally:
            await backend.aclose()

    summary = asyncio.run(go())
    return summary.fps, summary.ok, summary.failed


def ray_rows(frames, model: Path, tmp: Path, actor_counts: list[int]) -> list[tuple]:
    """``--engine ray`` runs, one per actor count; prints Ray's start-up time."""
    import ray

    from service.ray_batch import JsonlOutput, init_ray, list_sources, run_ray_batch

    t0 = time.perf_counter()
    init_ray()
    print(f"ray.init: {time.perf_counter() - t0:.1f} s")
    sources = list_sources([str(frames[0].folder)])
    rows = []
    for actors in actor_counts:
        output = JsonlOutput(tmp / f"ray-{actors}.jsonl")
        summary = run_ray_batch(sources, output, model, actors=actors, show_progress=False)
        rows.append((f"ray actors={actors}", summary.fps, summary.ok, summary.failed, float("nan")))
    ray.shutdown()
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--model", type=Path, help="ONNX model (default: the tests' tiny fixture model)")
    parser.add_argument("--frames", type=int, default=200)
    parser.add_argument("--concurrency", default="1,4,16", help="comma-separated request concurrencies")
    parser.add_argument("--workers", type=int, default=1, help="part-serve worker processes")
    parser.add_argument("--threads", type=int, default=0, help="part-serve onnxruntime threads (0 = per core)")
    parser.add_argument("--offline", action="store_true", help="also time the in-process pipeline (concurrency 1)")
    parser.add_argument("--ray", default="", help="comma-separated actor counts for --engine ray (needs .[scale])")
    args = parser.parse_args()

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        model = args.model
        if model is None:
            from tests.fixture_model import build_tiny_model

            model = build_tiny_model(tmp / "tiny.onnx")
        (tmp / "frames").mkdir()
        frames = list_frames(make_frames(tmp / "frames", args.frames))
        flags = ("--workers", str(args.workers), "--threads", str(args.threads), "--log-level", "warning")
        rows = []
        with start_server(model, *flags, timeout_s=120) as server:
            url = server.url
            run(frames[:8], tmp / "warmup.jsonl", HttpBackend([url]), 4)
            for concurrency in (int(c) for c in args.concurrency.split(",")):
                out = tmp / f"http-{concurrency}.jsonl"
                fps, ok, failed = run(frames, out, HttpBackend([url], max_connections=concurrency), concurrency)
                totals = [r["timings_ms"].get("total", np.nan) for r in read_records(out) if "error" not in r]
                server_ms = float(np.mean(totals)) if totals else float("nan")
                rows.append((f"http c={concurrency}", fps, ok, failed, server_ms))
        if args.offline:
            fps, ok, failed = run(frames, tmp / "offline.jsonl", OfflineBackend(model), 1)
            rows.append(("offline c=1", fps, ok, failed, float("nan")))
        if args.ray:
            rows += ray_rows(frames, model, tmp, [int(a) for a in args.ray.split(",")])

    print(f"part-batch over {args.frames} frames, model {args.model or 'tiny fixture'}, workers {args.workers}")
    print(f"{'mode':<14}{'frames/s':>10}{'ok':>6}{'failed':>8}{'server ms/frame':>17}")
    for mode, fps, ok, failed, server_ms in rows:
        print(f"{mode:<14}{fps:>10.1f}{ok:>6}{failed:>8}{server_ms:>17.1f}")
    print(json.dumps({mode: round(fps, 2) for mode, fps, *_ in rows}))


if __name__ == "__main__":
    main()
