"""``part-batch --engine ray`` on a two-node Ray cluster on this machine (``ray.cluster_utils.Cluster``): a worker
node killed mid-run loses nothing and duplicates nothing (every frame answered exactly once)."""

from __future__ import annotations

import json
import threading
import time

import pytest
from rich.console import Console

ray = pytest.importorskip("ray")

from service.ray_batch import JsonlOutput, list_sources, run_ray_batch  # noqa: E402
from tests.conftest import two_node_ray  # noqa: E402
from tests.test_batch import copy_frames  # noqa: E402


@pytest.fixture(scope="module")
def cluster():
    with two_node_ray(head_cpus=2) as started:
        yield started


def test_killing_a_worker_node_mid_run_loses_and_duplicates_nothing(cluster, tiny_model_path, tmp_path):
    head, worker = cluster
    frames = copy_frames(tmp_path / "frames", copies=16)  # 80 frames
    sources = list_sources([str(frames)])
    out = tmp_path / "out.jsonl"
    result = {}

    def run() -> None:
        output = JsonlOutput(out)
        result["summary"] = run_ray_batch(sources, output, tiny_model_path, actors=2, console=Console(quiet=True))

    thread = threading.Thread(target=run)
    thread.start()
    deadline = time.monotonic() + 120
    while (not out.is_file() or len(out.read_text().splitlines()) < 8) and time.monotonic() < deadline:
        time.sleep(0.05)
    written_before = len(out.read_text().splitlines())
    head.remove_node(worker)  # the worker node dies with whatever its actor was doing
    thread.join(timeout=240)
    assert not thread.is_alive()
    assert written_before < len(sources), "the run finished before the node was killed"
    names = [json.loads(line)["frame"] for line in out.read_text().splitlines()]
    assert sorted(names) == sorted(s.name for s in sources)  # every frame once: nothing lost, nothing twice
    summary = result["summary"]
    assert (summary.ok, summary.failed) == (len(sources), 0)
