"""``part-serve`` as a child process on a free local port: for tests, benchmarks and scripts that need a real
server (:func:`start_server`)."""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path

import httpx

from service.api.metrics import MULTIPROC_DIR_ENV


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port nobody listens on right now."""
    with socket.socket() as s:
        s.bind((host, 0))
        return s.getsockname()[1]


@dataclass
class LocalServer:
    """A started server: its process and root URL."""

    process: subprocess.Popen
    url: str

    def stop(self, timeout_s: float = 10.0) -> None:
        """Stop the server and every process it started (``--workers N`` forks workers): SIGTERM to its
        process group, then SIGKILL to whatever of the group is left after ``timeout_s``; wait until the group
        is gone (at most ``timeout_s`` more)."""
        with contextlib.suppress(ProcessLookupError):
            os.killpg(self.process.pid, signal.SIGTERM)
        with contextlib.suppress(subprocess.TimeoutExpired):
            self.process.wait(timeout_s)
        with contextlib.suppress(ProcessLookupError):
            os.killpg(self.process.pid, signal.SIGKILL)
        self.process.wait(timeout_s)
        deadline = time.monotonic() + timeout_s  # the group's other processes die a moment after the signal
        while time.monotonic() < deadline:
            try:
                os.killpg(self.process.pid, 0)
            except ProcessLookupError:
                break
            time.sleep(0.02)


def wait_until_ready(url: str, process: subprocess.Popen, timeout_s: float = 60.0) -> None:
    """Poll ``/v1/health/ready`` until it answers 200; RuntimeError if the process dies or time runs out."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            if httpx.get(f"{url}/v1/health/ready", timeout=1).status_code == 200:
                return
        except httpx.TransportError:
            pass
        if process.poll() is not None:
            raise RuntimeError(f"part-serve exited with code {process.returncode} before it was ready")
        time.sleep(0.1)
    raise RuntimeError(f"part-serve at {url} not ready after {timeout_s:g} s")


@contextlib.contextmanager
def start_server(
    model: str | Path,
    *flags: str,
    env: Mapping[str, str] | None = None,
    stderr: int | None = subprocess.DEVNULL,
    timeout_s: float = 60.0,
) -> Iterator[LocalServer]:
    """``part-serve --model MODEL FLAGS...`` on a free port, yielded once it answers ready, killed at the end.

    ``env``: extra environment variables (the rest is this process's environment, without an inherited
    ``PROMETHEUS_MULTIPROC_DIR``). ``stderr``: where its JSON logs go (``subprocess.PIPE`` to read them).
    """
    port = free_port()
    environ = {k: v for k, v in os.environ.items() if k != MULTIPROC_DIR_ENV} | dict(env or {})
    cmd = [sys.executable, "-m", "service.api.cli", "--port", str(port), "--model", str(model), *flags]
    process = subprocess.Popen(cmd, env=environ, stderr=stderr, text=True, start_new_session=True)
    server = LocalServer(process, f"http://127.0.0.1:{port}")
    try:
        wait_until_ready(server.url, process, timeout_s)
        yield server
    finally:
        server.stop()
