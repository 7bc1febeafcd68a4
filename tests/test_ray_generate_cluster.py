"""``part-train generate --engine ray`` on a Ray cluster of nodes on this machine (``ray.cluster_utils.Cluster``): the
worker node killed while it generates a shard loses nothing (the shard task is retried on the node that replaces
it), every shard is there once, the manifest is written only when all are in, and the bytes are the local run's."""

from __future__ import annotations

import dataclasses
import threading
import time

import pytest

ray = pytest.importorskip("ray")

from tests.conftest import RAY_NODE_STORE, two_node_ray  # noqa: E402
from tests.test_data_engine import SMALL  # noqa: E402
from training import data_engine  # noqa: E402
from training.ray_generate import generate_ray  # noqa: E402

#: 6 shards of 3 tiny scenes.
SETTINGS = dataclasses.replace(SMALL, counts={"train": 12, "val": 3, "test": 3})


@pytest.fixture(scope="module")
def cluster():
    """A head without CPUs (it runs no task) and one worker node with 1 CPU: every shard task runs there, one
    after the other."""
    with two_node_ray(head_cpus=0) as started:
        yield started


def test_killing_the_worker_node_mid_shard_gives_every_shard_once_with_the_local_bytes(cluster, tmp_path):
    head, worker = cluster
    local = data_engine.generate(tmp_path / "local", SETTINGS, workers=1, progress=False)
    expected = sorted(p.name for p in (tmp_path / "local" / "shards").glob("*.npz"))
    assert len(expected) == 6
    out = tmp_path / "ray"
    result, early_manifest = {}, []

    def run() -> None:
        result["manifest"] = generate_ray(out, SETTINGS)

    def shards_done() -> int:
        return len(list((out / "shards").glob("*.npz")))

    thread = threading.Thread(target=run)
    thread.start()
    # The node's one CPU runs the tasks in turn: once the first shard is written, it is in the middle of the next.
    deadline = time.monotonic() + 60
    while (not (out / "shards").is_dir() or shards_done() == 0) and thread.is_alive() and time.monotonic() < deadline:
        time.sleep(0.01)
    done_before = shards_done()
    head.remove_node(worker)  # the node dies with the shard task it was running
    head.add_node(num_cpus=2, object_store_memory=RAY_NODE_STORE)  # where the retried and the remaining tasks run
    while thread.is_alive():
        if (out / "manifest.json").is_file() and shards_done() < len(expected):
            early_manifest.append(shards_done())
        thread.join(timeout=0.02)
    assert 0 < done_before < len(expected), "the node was not killed mid-run"
    assert not early_manifest, "the manifest was written before every shard was in"
    assert sorted(p.name for p in (out / "shards").glob("*.npz")) == expected  # each shard once, none lost
    for name in expected:
        assert (out / "shards" / name).read_bytes() == (tmp_path / "local" / "shards" / name).read_bytes()
    assert result["manifest"]["data_hash"] == local["data_hash"]
    assert (out / "manifest.json").read_bytes() == (tmp_path / "local" / "manifest.json").read_bytes()
