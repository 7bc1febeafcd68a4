"""A/B latency of the in-process pipeline between two checkouts, request by request, on this machine.

This host's speed drifts by 20% and more within minutes, so two runs one after the other cannot show a change
of a few percent. This benchmark starts one worker process per checkout (each imports ``service`` from its
own checkout and loads the same ``--model``), warms both up, then sends them the same frames in turn, the order
alternating, so each pair of requests meets the same state of the host. It prints each side's median and
the median of the paired differences (new - base, milliseconds) with the share of pairs in which new was
faster.

Each request is a frame's rgb and depth (and its segments with ``--masks``; else mask-free), each image the file
the frame folder layout finds (``service.frame_folders``: ``NAME.KEY.png``, else ``.jpg`` or ``.npy``)
decoded, perceived and answered by ``Perceiver.perceive_async`` over a pool of two threads, as the HTTP
service runs it, without HTTP (``--driver sync``: ``Perceiver.perceive`` in the calling thread; ``--driver beside``:
the same with a thread beside it, as each of ``--perceive-processes`` runs it).

    git worktree add -f /tmp/base HEAD~1
    python benchmarks/bench_ab.py --base /tmp/base                     # the working tree against HEAD~1
    python benchmarks/bench_ab.py --base /tmp/base --frames ../shared/data/real/mosd-learn3 --pairs 100
    python benchmarks/bench_service.py --write-frame /tmp/bench   # bench_service's 4-part frame as .npy files
    python benchmarks/bench_ab.py --base /tmp/base --frames /tmp/bench --masks --pairs 200
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_FRAMES = [
    ROOT.parent / "shared" / "data" / "real" / name
    for name in ("mosd-learn3", "mosd-learn20", "mosd-learn37", "pcl-office-chair", "redwood-living")
]


def worker(repo: str, model: str, driver: str, masks: bool) -> None:
    """Answer each frame prefix read from stdin with the milliseconds of one perceive (one line each)."""
    sys.path.insert(0, repo)
    import asyncio
    from concurrent.futures import ThreadPoolExecutor

    from service.frame_folders import FrameFiles, load_options
    from service.model import PartModel
    from service.options import parse_options
    from service.pipeline import EncodedFrame, Perceiver, Prediction

    perceiver = Perceiver(PartModel(model, intra_op_threads=1))
    pool = ThreadPoolExecutor(2)
    beside = ThreadPoolExecutor(1)
    loop = asyncio.new_event_loop()

    def encoded(prefix: str) -> EncodedFrame:
        files = FrameFiles(Path(prefix).parent, Path(prefix).name)
        options = load_options(files)
        segments = files.segments.read_bytes() if masks and files.segments.is_file() else None
        if segments is None:
            options.pop("objects", None)
        return EncodedFrame(files.rgb.read_bytes(), files.depth.read_bytes(), segments, parse_options(options))

    async def offload(fn, *args):
        return await loop.run_in_executor(pool, fn, *args)

    async def predict(inputs):
        t0 = time.perf_counter()
        outputs = await offload(perceiver.model.predict, inputs)
        return Prediction(outputs, model_ms=(time.perf_counter() - t0) * 1000)

    for line in sys.stdin:
        frame = encoded(line.strip())
        t0 = time.perf_counter()
        if driver == "sync":
            perceiver.perceive(frame)
        elif driver == "beside":
            perceiver.perceive(frame, beside=beside)
        else:
            loop.run_until_complete(perceiver.perceive_async(frame, predict, offload))
        print(f"{(time.perf_counter() - t0) * 1000:.3f}", flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--base", type=Path, help="checkout to compare against (e.g. a git worktree); required")
    parser.add_argument("--new", type=Path, default=ROOT, help="checkout under test (default: this one)")
    parser.add_argument("--model", type=Path, default=ROOT / "models" / "part-perception.onnx")
    parser.add_argument("--frames", nargs="+", default=[str(f) for f in DEFAULT_FRAMES], help="frame prefixes")
    parser.add_argument("--pairs", type=int, default=20, help="rounds over the frames")
    parser.add_argument("--driver", choices=["async", "sync", "beside"], default="async")
    parser.add_argument("--masks", action="store_true", help="send NAME.segments.png where a frame has one")
    parser.add_argument("--worker", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker:
        worker(args.worker, str(args.model), args.driver, args.masks)
        return
    if args.base is None:
        parser.error("--base is required")
    flags = [f"--model={args.model}", f"--driver={args.driver}", *(["--masks"] if args.masks else [])]
    sides = [
        subprocess.Popen(
            [sys.executable, __file__, f"--worker={repo.resolve()}", *flags],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
        )
        for repo in (args.base, args.new)
    ]

    def ask(side: subprocess.Popen, frame: str) -> float:
        side.stdin.write(frame + "\n")
        side.stdin.flush()
        answer = side.stdout.readline()
        if not answer:
            raise SystemExit(f"a worker stopped on {frame} (its error is above)")
        return float(answer)

    for frame in args.frames:  # warm-up: imports, first calls, caches
        for side in sides:
            for _ in range(2):
                ask(side, frame)
    times: list[list[float]] = [[], []]
    for k in range(args.pairs):
        for frame in args.frames:
            for s in (0, 1) if k % 2 == 0 else (1, 0):
                times[s].append(ask(sides[s], frame))
    for side in sides:
        side.stdin.close()
        side.wait()
    base, new = np.array(times[0]), np.array(times[1])
    print(f"{len(base)} pairs over {len(args.frames)} frames, driver {args.driver}, masks {args.masks}")
    print(f"base {args.base}: median {np.median(base):.1f} ms; new {args.new}: median {np.median(new):.1f} ms")
    faster = np.mean(new < base)
    print(f"paired difference new - base: median {np.median(new - base):+.2f} ms, new faster in {faster:.0%}")


if __name__ == "__main__":
    main()
