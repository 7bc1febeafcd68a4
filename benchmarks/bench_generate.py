"""Data-engine throughput: scenes per second of ``training.data_engine.generate`` with 1 and 2 workers.

Generates ``--scenes`` training scenes (all 8 classes, paper settings: noise and realistic segments on)
into temporary directories and extrapolates to the paper-sized dataset (25,000 train + 1316 val +
1000 test scenes). Mesh building and worker start-up are included, as in a real run.

    python benchmarks/bench_generate.py --scenes 160
    python benchmarks/bench_generate.py --scenes-kind room --scenes 100 --workers 1   # room scenes (training.rooms)
    python benchmarks/bench_generate.py --scenes-kind room --realism   # with --structured-light --appearance
"""

from __future__ import annotations

import argparse
import os
import resource
import tempfile
import time
from dataclasses import replace

from training import kinect
from training.appearance import AppearanceConfig
from training.data_engine import Settings, default_counts, generate

PAPER_TOTAL = sum(default_counts().values())


def _cpu_seconds() -> float:
    """CPU time (user + system) of this process and its finished children."""
    own, children = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime


def measure(
    scenes: int, workers: int, shard_size: int, scenes_kind: str = "single", realism: bool = False
) -> tuple[float, float]:
    """(scenes per wall-clock second, CPU seconds per scene). ``realism``: the structured-light sensor and the
    appearance randomisation on (``part-train generate --structured-light --appearance``)."""
    counts = {"train": scenes, "val": 0, "test": 0}
    settings = Settings(seed=0, counts=counts, shard_size=shard_size, scenes_kind=scenes_kind)
    if realism:
        settings = replace(settings, noise=kinect.structured_light(), appearance=AppearanceConfig(enabled=True))
    with tempfile.TemporaryDirectory() as out:
        start, cpu = time.perf_counter(), _cpu_seconds()
        generate(out, settings, workers=workers, progress=False)
        return scenes / (time.perf_counter() - start), (_cpu_seconds() - cpu) / scenes


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", type=int, default=160, help="training scenes per measurement")
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--shard-size", type=int, default=20)
    parser.add_argument("--scenes-kind", choices=("single", "room"), default="single")
    parser.add_argument("--realism", action="store_true", help="structured-light sensor and appearance on")
    args = parser.parse_args()
    print(f"load average before: {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    for workers in args.workers:
        rate, cpu = measure(args.scenes, workers, args.shard_size, args.scenes_kind, args.realism)
        kind = args.scenes_kind + (" + realism" if args.realism else "")
        print(
            f"{kind} workers={workers}: {rate:5.1f} scenes/s wall ({cpu * 1000:.0f} ms CPU per scene); "
            f"25,000 train scenes in {25_000 / rate / 60:5.1f} min; "
            f"whole paper dataset ({PAPER_TOTAL} scenes) in {PAPER_TOTAL / rate / 60:5.1f} min"
        )
    print(
        "an idle machine gives about workers / CPU-per-scene scenes/s "
        f"(2 workers at the last CPU figure: {2 / cpu:.1f} scenes/s, {PAPER_TOTAL / (2 / cpu) / 60:.1f} min)"
    )


if __name__ == "__main__":
    main()
