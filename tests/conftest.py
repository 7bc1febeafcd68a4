"""Shared fixtures: the tiny ONNX model, the shared sample data, frame loading."""

from __future__ import annotations

import contextlib
import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from service.camera import Intrinsics
from service.pipeline import Frame
from tests.fixture_model import build_tiny_model

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"
SAMPLE_FRAMES = SHARED / "data" / "sample-frames"
COSEG_SAMPLE = SHARED / "data" / "coseg-sample"


@pytest.fixture(scope="session")
def tiny_model_path(tmp_path_factory) -> Path:
    return build_tiny_model(tmp_path_factory.mktemp("model") / "tiny.onnx")


@pytest.fixture(scope="session")
def served_url(tiny_model_path):
    """The URL of one ``part-serve`` process serving the tiny model on a free port, for every test that needs
    a real server (the page, the docs, the batch client)."""
    from service.api.local_server import start_server

    with start_server(tiny_model_path, "--threads", "1", "--log-level", "warning") as server:
        yield server.url


@pytest.fixture(scope="module")
def browser():
    """Debian's chromium through Playwright (the test skips when it is not installed). One per test module:
    Playwright's sync API keeps an event loop running while it is open, which ``asyncio.run`` elsewhere refuses."""
    from tests.browser import chromium

    with chromium() as launched:
        yield launched


@pytest.fixture(scope="module")
def local_ray():
    """A local Ray with 2 CPUs and a 100 MB object store for the tests of one module, shut down after it."""
    import os

    import ray

    from service.ray_batch import init_ray

    os.environ["RAY_DEDUP_LOGS"] = "0"
    init_ray(num_cpus=2, object_store_mb=100)
    yield
    ray.shutdown()


#: Object store of each node of a test Ray cluster, bytes.
RAY_NODE_STORE = 100 * 2**20


@contextlib.contextmanager
def two_node_ray(head_cpus: int):
    """A Ray cluster of nodes on this machine (``ray.cluster_utils.Cluster``): a head with ``head_cpus`` CPUs and
    one worker node with 1 CPU, connected to; yields ``(cluster, worker node)`` and shuts both down after."""
    import os

    import ray
    from ray.cluster_utils import Cluster

    os.environ["RAY_DEDUP_LOGS"] = "0"
    cluster = Cluster(
        initialize_head=True,
        head_node_args={"num_cpus": head_cpus, "object_store_memory": RAY_NODE_STORE, "include_dashboard": False},
    )
    worker = cluster.add_node(num_cpus=1, object_store_memory=RAY_NODE_STORE)
    ray.init(address=cluster.address, log_to_driver=False)
    try:
        yield cluster, worker
    finally:
        ray.shutdown()
        cluster.shutdown()


def load_sample_frame(name: str) -> tuple[Frame, dict]:
    """A frame of ``shared/data/sample-frames`` (rendered by an independent ray caster) and its truth."""
    rgb = cv2.imread(str(SAMPLE_FRAMES / f"{name}.rgb.png"), cv2.IMREAD_UNCHANGED)
    depth = cv2.imread(str(SAMPLE_FRAMES / f"{name}.depth.png"), cv2.IMREAD_UNCHANGED)
    segments = cv2.imread(str(SAMPLE_FRAMES / f"{name}.segments.png"), cv2.IMREAD_UNCHANGED)
    options = json.loads((SAMPLE_FRAMES / f"{name}.json").read_text())
    truth = json.loads((SAMPLE_FRAMES / f"{name}.truth.json").read_text())
    intensity = cv2.cvtColor(rgb, cv2.COLOR_BGR2GRAY) if rgb.ndim == 3 else rgb
    intr = Intrinsics(**{k: options[k] for k in ("fx", "fy", "cx", "cy")})
    frame = Frame(intensity, depth, segments.astype(np.int32), intr, float(options["depth_scale"]))
    return frame, truth


SAMPLE_NAMES = sorted(p.name.split(".")[0] for p in SAMPLE_FRAMES.glob("*.truth.json"))
