"""``part-serve`` as a real process on a free TCP port: serving, JSON logs, graceful shutdown on SIGTERM,
metrics summed over several workers."""

from __future__ import annotations

import contextlib
import json
import signal
import subprocess
import sys
import threading
import time
from collections import Counter
from pathlib import Path

import httpx
import pytest

from service.api.local_server import start_server
from tests.api_fixtures import encode_frame, multipart, synthetic_frame
from tests.conftest import REPO


def _start(model, *flags: str):
    """``part-serve`` on a free port, logging at info level to a pipe, once it answers ready."""
    return start_server(model, "--threads", "1", *flags, env={"PART_LOG_LEVEL": "info"}, stderr=subprocess.PIPE)


@pytest.fixture
def server(tiny_model_path):
    with _start(tiny_model_path) as started:
        yield started.process, started.url


def test_serves_over_tcp_and_shuts_down_gracefully(server):
    proc, url = server
    files = encode_frame(synthetic_frame())
    response = httpx.post(f"{url}/v1/perceive", **multipart(files), headers={"X-Request-ID": "tcp-1"}, timeout=10)
    assert response.status_code == 200 and response.headers["x-request-id"] == "tcp-1"
    assert len(response.json()["objects"][0]["parts"]) == 4
    assert httpx.get(f"{url}/v2/models/tiny-fixture", timeout=5).json()["platform"] == "onnx"

    # A request whose body arrives over about a second: in flight when the signal comes.
    request = httpx.Request("POST", f"{url}/v1/perceive", **multipart(files))
    body = request.read()
    step = len(body) // 10 + 1
    sent_first = threading.Event()

    def slow_body():
        for start in range(0, len(body), step):
            yield body[start : start + step]
            sent_first.set()
            time.sleep(0.1)

    in_flight: dict = {}

    def send():
        headers = {"content-type": request.headers["content-type"]}
        in_flight["response"] = httpx.post(f"{url}/v1/perceive", content=slow_body(), headers=headers, timeout=20)

    thread = threading.Thread(target=send)
    thread.start()
    assert sent_first.wait(10)
    time.sleep(0.2)  # a few chunks in, most of the body still to come
    proc.send_signal(signal.SIGTERM)
    thread.join(20)
    assert in_flight["response"].status_code == 200, "the in-flight request must finish"
    # uvicorn re-raises the signal it caught once the graceful shutdown is done.
    assert proc.wait(20) in (0, -signal.SIGTERM)
    logs = [json.loads(line) for line in proc.stderr.read().splitlines() if line.startswith("{")]
    requests = [entry for entry in logs if entry["message"] == "request" and entry["path"] == "/v1/perceive"]
    assert requests[0]["request_id"] == "tcp-1" and requests[0]["status"] == 200
    assert any(entry["message"] == "shut down" for entry in logs)


def test_refuses_a_missing_model(tmp_path):
    cmd = [sys.executable, "-m", "service.api.cli", "--model", str(tmp_path / "none.onnx")]
    result = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=60)
    assert result.returncode != 0 and "model file not found" in result.stderr


def _sample(text: str, name: str, **labels: str) -> float:
    """Sum of the samples of metric ``name`` whose labels include ``labels``."""
    total = 0.0
    for line in text.splitlines():
        if line.split("{")[0].split(" ")[0] == name and all(f'{k}="{v}"' in line for k, v in labels.items()):
            total += float(line.rsplit(" ", 1)[1])
    return total


def test_metrics_are_summed_over_workers(tiny_model_path):
    with _start(tiny_model_path, "--workers", "2") as started:
        proc, url = started.process, started.url
        try:
            for _ in range(40):  # a new connection each, which either worker may accept
                assert httpx.get(f"{url}/v1/health/live", timeout=10).status_code == 200
            text = httpx.get(f"{url}/metrics", timeout=10).text
        finally:
            proc.send_signal(signal.SIGTERM)
            proc.wait(30)
    logs = [json.loads(line) for line in proc.stderr.read().splitlines() if line.startswith("{")]
    by_worker = Counter(e["pid"] for e in logs if e["message"] == "request" and e["path"] == "/v1/health/live")
    assert len(by_worker) == 2 and sum(by_worker.values()) == 40, by_worker  # both workers served some
    assert _sample(text, "part_http_requests_total", endpoint="/v1/health/live", status="200") == 40, text
    assert _sample(text, "part_http_requests_in_flight") == 1  # the /metrics request itself


def _group(pgid: int) -> list[int]:
    """Live processes of a process group (zombies left out), from /proc."""
    found = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        with contextlib.suppress(OSError):
            fields = stat.read_text().rsplit(")", 1)[1].split()
            if int(fields[2]) == pgid and fields[0] != "Z":
                found.append(int(stat.parent.name))
    return found


def test_stopping_a_server_with_workers_leaves_no_process_behind(tiny_model_path):
    with _start(tiny_model_path, "--workers", "2") as started:
        assert len(_group(started.process.pid)) >= 3  # the supervisor and its two workers
    assert _group(started.process.pid) == []
