"""Benchmark of the HTTP service over loopback: latency and throughput at several concurrencies.

Starts ``part-serve`` (``--model``, default the shipped ``models/part-perception.onnx`` if it exists, else
the tiny test fixture model), sends a 640x480 frame with 4 parts as multipart requests from an httpx
load generator, and prints p50/p95/p99 latency (ms) and frames/s at concurrency 1, 8 and 32, beside the
pure onnxruntime time of the same 4 parts (ratio end-to-end / model), the CPU time the server and the
load generator spent per frame, the share of CPU time the hypervisor gave to other guests meanwhile
("steal": on a shared host the figures swing with it), the server's peak RSS, the share of requests
refused with 503 (admission control: ``--max-queue``, ``--request-timeout-ms``) and the goodput
(200s a second; ``--levels 1 8 32 128 256`` for the overload check of issue 18, which measures c=8 again
after the last level and gives each level's goodput against the mean of both c=8 runs), and the same
concurrencies with cross-request batching off (``--max-batch 4``). ``--duration S`` adds a soak at
concurrency 8 reporting errors and RSS growth. ``--frame PREFIX`` sends that frame's rgb and depth without a
mask instead (the mask-free mode: the service segments it; e.g. a room frame of ``part-train generate
--scenes-kind room --frames`` or ``../shared/data/real/pcl-office-chair``).

The load generator shares the machine's cores with the server. ``--client raw`` (default) sends one
prebuilt request (httpx's multipart encoding, built once) over keep-alive connections and reads each
response's status and body, as wrk-style tools do, so it takes little CPU from the server;
``--client httpx`` builds every request with an httpx async client, as a Python robot client would.

    python benchmarks/bench_service.py                      # short run
    python benchmarks/bench_service.py --duration 120       # the full check with a 2-minute soak
    python benchmarks/bench_service.py --encoding png npy   # p50 at c=1, frames/s at c=8: PNG beside .npy bodies
    python benchmarks/bench_service.py --encoding npy npy-grey --server-args "--workers 2"
    python benchmarks/bench_service.py --encoding npy --server-args "--perceive-processes 2"   # frames in 2 processes
    python benchmarks/bench_service.py --write-frame /tmp/bench    # the 4-part frame as .npy, for bench_ab.py
"""

from __future__ import annotations

import argparse
import asyncio
import collections
import contextlib
import functools
import io
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import httpx
import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from service.api.local_server import start_server  # noqa: E402
from service.camera import Intrinsics  # noqa: E402
from service.imaging import MAX_PIXELS, decode_depth, decode_intensity  # noqa: E402
from service.model import PartModel  # noqa: E402
from service.options import parse_options  # noqa: E402
from service.pipeline import EncodedFrame, Frame, Perceiver  # noqa: E402

SHIPPED = REPO / "models" / "part-perception.onnx"


def frame_arrays(h: int = 480, w: int = 640, parts: int = 4) -> dict[str, np.ndarray]:
    """A box-like object 1.6 m away: a tilted surface with ``parts`` segments, background without depth."""
    yy, xx = np.mgrid[0:h, 0:w]
    rgb = np.dstack([(xx // 3) % 256, (yy // 2) % 256, np.full((h, w), 120)]).astype(np.uint8)
    depth = np.zeros((h, w), np.uint16)
    segments = np.zeros((h, w), np.uint16)
    top, bottom, left, right = 140, 360, 200, 440
    depth[top:bottom, left:right] = (1600 + (xx[top:bottom, left:right] - left) // 2).astype(np.uint16)
    edges = np.linspace(left, right, parts + 1).astype(int)
    for k in range(parts):
        segments[top + 20 * k : bottom, edges[k] : edges[k + 1]] = k + 1
    return {"rgb": rgb, "depth": depth, "segments": segments}


def encode(arrays: dict[str, np.ndarray]) -> dict[str, bytes]:
    return {k: cv2.imencode(".png", v)[1].tobytes() for k, v in arrays.items()}


def model_time_ms(model_path: Path, arrays: dict[str, np.ndarray], repeats: int = 200) -> float:
    """Median onnxruntime time of one batched call on the frame's parts (single thread, as served)."""
    model = PartModel(model_path, intra_op_threads=1)
    frame = Frame(
        cv2.cvtColor(arrays["rgb"], cv2.COLOR_BGR2GRAY),
        arrays["depth"],
        arrays["segments"].astype(np.int32),
        Intrinsics(),
        1000.0,
    )
    perceiver = Perceiver(model)
    inputs = perceiver.inputs(perceiver.preprocess(frame))
    for _ in range(10):
        model.predict(inputs)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        model.predict(inputs)
        times.append((time.perf_counter() - t0) * 1000)
    return float(np.median(times))


def mask_free_model_ms(model_path: Path, files: dict[str, bytes], options: dict, repeats: int = 50) -> float:
    """Median onnxruntime time of one call on the parts the service's segmentation finds in the frame."""
    perceiver = Perceiver(PartModel(model_path, intra_op_threads=1))
    encoded = EncodedFrame(files["rgb"], files["depth"], None, parse_options(options))
    answer = perceiver.perceive(encoded)
    segmented = Frame(
        decode_intensity(files["rgb"], MAX_PIXELS),
        decode_depth(files["depth"], MAX_PIXELS),
        answer.segmentation.to_array(),
        parse_options(options).intrinsics(),
        parse_options(options).depth_scale,
    )
    inputs = perceiver.inputs(perceiver.preprocess(segmented, [o.segment_ids for o in answer.objects]))
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        perceiver.model.predict(inputs)
        times.append((time.perf_counter() - t0) * 1000)
    return float(np.median(times))


def rss_mb(pid: int, key: str = "VmRSS") -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith(key + ":"):
            return int(line.split()[1]) / 1024
    return float("nan")


def _sample_rss(samples: list[float], pid: int) -> None:
    samples.append(rss_mb(pid))


def cpu_ms(pid: int) -> float:
    """User + system CPU time (ms) of process ``pid`` and its child processes (uvicorn's workers)."""
    children = subprocess.run(["pgrep", "-P", str(pid)], capture_output=True, text=True).stdout.split()
    total = 0
    for p in [pid, *map(int, children)]:
        with contextlib.suppress(OSError):
            fields = Path(f"/proc/{p}/stat").read_text().rsplit(")", 1)[1].split()
            total += int(fields[11]) + int(fields[12])
    return total / os.sysconf("SC_CLK_TCK") * 1000


def cpu_ticks() -> tuple[int, int]:
    """(steal, total) jiffies of all CPUs from /proc/stat: time the hypervisor gave to other guests."""
    fields = [int(v) for v in Path("/proc/stat").read_text().splitlines()[0].split()[1:]]
    return fields[7], sum(fields[:8])


def _payload(files: dict[str, bytes]) -> dict:
    """httpx ``files=`` of the request: the images as PNG (or .npy) file parts, ``options`` (JSON bytes) a plain
    field."""
    return {k: (None, v) if k == "options" else _file_part(k, v) for k, v in files.items()}


def _file_part(field: str, data: bytes) -> tuple[str, bytes, str]:
    if data.startswith(b"\x93NUMPY"):
        return f"{field}.npy", data, "application/x-npy"
    return f"{field}.png", data, "image/png"


def encode_npy(arrays: dict[str, np.ndarray]) -> dict[str, bytes]:
    """The frame as .npy files, colour in RGB order (``frame_arrays`` is OpenCV's BGR)."""
    out = {}
    for k, v in arrays.items():
        buffer = io.BytesIO()
        np.save(buffer, np.ascontiguousarray(v[..., ::-1] if v.ndim == 3 else v), allow_pickle=False)
        out[k] = buffer.getvalue()
    return out


def compare_encodings(model: Path, encodings: list[str], per_level: int, client: str, server_args: list[str]) -> None:
    """p50 at concurrency 1 and frames/s at concurrency 8 for each body encoding, on one server. ``npy-grey``:
    the frame as a grey camera's driver hands it over, (H, W) uint8 intensity and uint8 segments."""
    arrays = frame_arrays()
    grey = {
        "rgb": cv2.cvtColor(arrays["rgb"], cv2.COLOR_BGR2GRAY),
        "depth": arrays["depth"],
        "segments": arrays["segments"].astype(np.uint8),
    }
    bodies = {"png": encode(arrays), "npy": encode_npy(arrays), "npy-grey": encode_npy(grey)}
    with start_server(model, "--log-level", "warning", *server_args) as server:
        proc, url = server.process, server.url
        print(
            f"\n{'encoding':>8} {'body KB':>8} {'c=1 p50 ms':>11} {'c=1 p99 ms':>11} {'c=8 frames/s':>13} "
            f"{'server ms':>10} {'steal c=1':>10} {'steal c=8':>10}"
        )
        for encoding in encodings:
            files = bodies[encoding]
            r = dict(run_levels(url, files, [1, 8], per_level, proc.pid, client))
            kb = sum(len(v) for v in files.values()) / 1024
            print(
                f"{encoding:>8} {kb:>8.0f} {r[1]['p50']:>11.2f} {r[1]['p99']:>11.2f} {r[8]['fps']:>13.1f} "
                f"{r[8]['server_cpu_ms']:>10.1f} {r[1]['steal']:>10.0%} {r[8]['steal']:>10.0%}"
            )


def raw_request(url: str, files: dict[str, bytes]) -> bytes:
    """The perceive request as HTTP/1.1 bytes, multipart-encoded once by httpx."""
    request = httpx.Request("POST", f"{url}/v1/perceive", files=_payload(files))
    body = request.read()
    head = (
        f"POST /v1/perceive HTTP/1.1\r\nHost: {request.url.netloc.decode()}\r\n"
        f"Content-Type: {request.headers['content-type']}\r\nContent-Length: {len(body)}\r\n\r\n"
    )
    return head.encode() + body


class RawConnection:
    """One keep-alive connection sending a prebuilt request; :meth:`post` returns the response status."""

    def __init__(self, url: str, request: bytes):
        parsed = httpx.URL(url)
        self.host, self.port, self.request = parsed.host, parsed.port, request
        self.reader: asyncio.StreamReader | None = None
        self.writer: asyncio.StreamWriter | None = None

    async def post(self) -> tuple[int, dict[str, str]]:
        """Send the request; the response's status and headers (lower-case names). A response that says
        ``Connection: close`` closes this connection, and one the server closed while it was idle (its
        keep-alive timeout, e.g. during a long ``Retry-After``) is not reused, as a client's connection pool
        does: the next post opens a new one."""
        if self.reader is not None and self.reader.at_eof():
            await self.close()
        if self.writer is None:
            self.reader, self.writer = await asyncio.open_connection(self.host, self.port)
        self.writer.write(self.request)
        await self.writer.drain()
        head = (await self.reader.readuntil(b"\r\n\r\n")).decode("latin-1").split("\r\n")
        headers = {k.strip().lower(): v.strip() for k, _, v in (h.partition(":") for h in head[1:] if h)}
        if "content-length" not in headers:
            raise ValueError(f"response without a content-length: {head[0]}")
        await self.reader.readexactly(int(headers["content-length"]))
        if headers.get("connection", "").lower() == "close":
            await self.close()
        return int(head[0].split()[1]), headers

    async def close(self) -> None:
        if self.writer is not None:
            self.writer.close()
            with contextlib.suppress(OSError):
                await self.writer.wait_closed()
        self.reader = self.writer = None


async def load(
    url: str,
    files: dict[str, bytes],
    concurrency: int,
    requests: int | None,
    duration: float | None,
    on_tick=None,
    client: str = "raw",
    pid: int | None = None,
    honour_retry_after: bool = False,
) -> dict:
    """Send requests from ``concurrency`` workers (``requests`` in all, or for ``duration`` seconds) with the
    ``raw`` or the ``httpx`` load generator. Latencies are of answered (200) requests; ``refused`` counts 503s
    (``refused_with_retry_after`` those with the header); ``goodput`` is 200s a second from the first request
    to the last 200 (workers still waiting out a ``Retry-After`` once all requests are sent add no idle tail);
    with the server's ``pid``, ``peak_rss`` is its largest RSS (MB) during the level. ``honour_retry_after``: a
    refused worker waits ``Retry-After-Ms`` (else ``Retry-After``) before its next request, as the project's
    clients do (otherwise it sends again at once, the worst case)."""
    latencies, counts = [], {"sent": 0, "ok": 0, "refused": 0, "retry_after": 0, "max_retry_ms": 0}
    failures: collections.Counter[str] = collections.Counter()  # errors by exception type or unexpected status
    peak = [0.0]
    payload, prebuilt = _payload(files), raw_request(url, files)
    limits = httpx.Limits(max_connections=concurrency, max_keepalive_connections=concurrency)
    end = time.perf_counter() + duration if duration else None
    async with httpx.AsyncClient(base_url=url, limits=limits, timeout=30) as http:

        async def worker():
            connection = RawConnection(url, prebuilt)
            while (end is None and counts["sent"] < requests) or (end is not None and time.perf_counter() < end):
                counts["sent"] += 1
                t0 = time.perf_counter()
                try:
                    if client == "raw":
                        status, headers = await asyncio.wait_for(connection.post(), 30)
                    else:
                        response = await http.post("/v1/perceive", files=payload)
                        status, headers = response.status_code, response.headers
                except (httpx.HTTPError, OSError, ValueError, asyncio.IncompleteReadError, TimeoutError) as exc:
                    status, headers = None, {}
                    failures[type(exc).__name__] += 1
                    await connection.close()
                if status == 200:
                    counts["ok"] += 1
                    last_ok[0] = time.perf_counter()
                    latencies.append((last_ok[0] - t0) * 1000)
                elif status == 503:
                    counts["refused"] += 1
                    counts["retry_after"] += "retry-after" in headers
                    if "retry-after-ms" in headers:
                        counts["max_retry_ms"] = max(counts["max_retry_ms"], int(headers["retry-after-ms"]))
                    if honour_retry_after and "retry-after-ms" in headers:
                        await asyncio.sleep(float(headers["retry-after-ms"]) / 1000)
                    elif honour_retry_after and "retry-after" in headers:
                        await asyncio.sleep(float(headers["retry-after"]))
                elif status is not None:
                    failures[f"status {status}"] += 1
            await connection.close()

        async def ticker():
            while True:
                if on_tick is not None:
                    on_tick()
                if pid is not None:
                    peak[0] = max(peak[0], rss_mb(pid))
                await asyncio.sleep(0.2)

        tick = asyncio.create_task(ticker())
        start, ticks0 = time.perf_counter(), cpu_ticks()
        last_ok = [start]
        await asyncio.gather(*(worker() for _ in range(concurrency)))
        ticks1 = cpu_ticks()
        tick.cancel()
    lat = np.array(latencies) if latencies else np.array([np.nan])
    return {
        "n": counts["sent"],
        "ok": counts["ok"],
        "errors": sum(failures.values()),
        "failures": dict(failures),
        "max_retry_after_ms": counts["max_retry_ms"],
        "refused": counts["refused"],
        "refused_with_retry_after": counts["retry_after"],
        "p50": np.percentile(lat, 50),
        "p95": np.percentile(lat, 95),
        "p99": np.percentile(lat, 99),
        "fps": counts["ok"] / max(last_ok[0] - start, 1e-9),
        "steal": (ticks1[0] - ticks0[0]) / max(ticks1[1] - ticks0[1], 1),
        "peak_rss": peak[0],
    }


def check_answer(url: str, files: dict[str, bytes]) -> None:
    """The benchmark's frame gets a real answer: the built-in frame one object with its 4 parts classified, a
    frame sent without a mask (``--frame``) at least one object found by the service's own segmentation."""
    response = httpx.post(f"{url}/v1/perceive", files=_payload(files), timeout=30)
    response.raise_for_status()
    objects = response.json()["objects"]
    if "segments" not in files:
        if not objects:
            raise RuntimeError("the service found no object in the frame")
        return
    parts = objects[0]["parts"]
    if len(parts) != 4 or any(p["status"] != "classified" for p in parts):
        raise RuntimeError(f"unexpected answer: {response.text[:500]}")


def frame_files(prefix: Path) -> tuple[dict[str, bytes], dict]:
    """``PREFIX.rgb.png`` and ``PREFIX.depth.png`` of a frame folder (sent without a mask) and its options."""
    files = {k: Path(f"{prefix}.{k}.png").read_bytes() for k in ("rgb", "depth")}
    options_path = Path(f"{prefix}.json")
    options = json.loads(options_path.read_text()) if options_path.is_file() else {}
    return files, {k: v for k, v in options.items() if k != "objects"}


def run_levels(
    url: str,
    files: dict[str, bytes],
    levels: list[int],
    per_level: int,
    pid: int | None = None,
    client: str = "raw",
    honour_retry_after: bool = False,
) -> list[tuple[int, dict]]:
    """``load`` at each concurrency (in order; one may repeat) after a warm-up, as (concurrency, result) pairs;
    with the server's ``pid``, also its CPU ms per frame and the load generator's (this process)."""
    check_answer(url, files)
    asyncio.run(load(url, files, 4, 40, None, client=client))  # warm-up
    results = []
    for c in levels:
        server0, client0 = (cpu_ms(pid) if pid else 0.0), time.process_time()
        result = asyncio.run(
            load(
                url,
                files,
                c,
                max(per_level, 10 * c),
                None,
                client=client,
                pid=pid,
                honour_retry_after=honour_retry_after,
            )
        )
        n = max(result["ok"], 1)
        result["client_cpu_ms"] = (time.process_time() - client0) * 1000 / n
        result["server_cpu_ms"] = (cpu_ms(pid) - server0) / n if pid else float("nan")
        results.append((c, result))
    return results


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--model", type=Path, default=None, help="ONNX model (default: shipped, else fixture)")
    parser.add_argument("--requests", type=int, default=200, help="requests per concurrency level (at least 10 x c)")
    parser.add_argument("--levels", type=int, nargs="+", default=[1, 8, 32])
    parser.add_argument("--duration", type=float, default=0, help="soak seconds at concurrency 8 (0 = no soak)")
    parser.add_argument("--server-args", default="", help="extra part-serve flags, e.g. '--max-delay-ms 2'")
    parser.add_argument("--no-compare", action="store_true", help="skip the run with cross-request batching off")
    parser.add_argument("--client", choices=["raw", "httpx"], default="raw", help="load generator (see above)")
    parser.add_argument(
        "--honour-retry-after",
        action="store_true",
        help="refused workers wait Retry-After-Ms (else Retry-After) before sending again (as the Python client and "
        "part-batch do)",
    )
    parser.add_argument(
        "--frame",
        type=Path,
        default=None,
        help="send this frame (PREFIX of PREFIX.rgb.png, PREFIX.depth.png, PREFIX.json) without a mask instead",
    )
    parser.add_argument(
        "--encoding",
        nargs="+",
        choices=["png", "npy", "npy-grey"],
        help="only compare these body encodings (c=1 and c=8)",
    )
    parser.add_argument(
        "--write-frame",
        type=Path,
        default=None,
        help="write the benchmark's 4-part frame as PREFIX.rgb.npy, PREFIX.depth.npy, PREFIX.segments.npy and exit "
        "(for benchmarks/bench_ab.py)",
    )
    args = parser.parse_args()
    if args.write_frame is not None:
        for key, data in encode_npy(frame_arrays()).items():
            Path(f"{args.write_frame}.{key}.npy").write_bytes(data)
        print(f"wrote {args.write_frame}.{{rgb,depth,segments}}.npy")
        return
    # A SIGTERM (timeout, kill) unwinds through the finally blocks, so the servers started here stop too.
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))

    model = args.model or (SHIPPED if SHIPPED.is_file() else None)
    if model is None:
        from tests.fixture_model import build_tiny_model

        model = build_tiny_model(Path(tempfile.mkdtemp()) / "tiny.onnx")
        print(f"model: tiny fixture model ({model}); the shipped model is not there yet")
    else:
        print(f"model: {model}")
    if args.encoding:
        compare_encodings(model, args.encoding, args.requests, args.client, args.server_args.split())
        return
    if args.frame is not None:  # a frame sent without a mask: the service segments it (issue 14)
        files, options = frame_files(args.frame)
        onnx_ms = mask_free_model_ms(model, files, options)
        files["options"] = json.dumps(options).encode()
        label = f"{args.frame.name} sent without a mask; onnxruntime alone on its parts"
    else:
        arrays = frame_arrays()
        files = encode(arrays)
        onnx_ms = model_time_ms(model, arrays)
        label = "640x480, 4 parts; onnxruntime alone (4 parts, 1 thread)"
    cpus = os.cpu_count()
    print(f"frame: {label}: {onnx_ms:.2f} ms; cpus: {cpus}; load generator: {args.client}")

    configs = [("batching on", args.server_args.split())]
    if not args.no_compare:
        configs.append(("batching off (--max-batch 4)", [*args.server_args.split(), "--max-batch", "4"]))
    for label, extra in configs:
        with start_server(model, "--log-level", "warning", *extra) as server:
            proc, url = server.process, server.url
            levels = list(args.levels)
            overload = 8 in levels and max(levels) > 8
            if overload:  # c=8 again at the end: the host's speed drifts over a run, so compare with both
                levels.append(8)
            results = run_levels(url, files, levels, args.requests, proc.pid, args.client, args.honour_retry_after)
            print(f"\n{label}: {' '.join(extra) or 'defaults'}")
            header = ("conc", "n", "err", "503", "p50 ms", "p95 ms", "p99 ms", "goodput", "p50/onnx")
            header += ("server", "client", "steal", "RSS MB")
            widths = (5, 6, 4, 6, 8, 8, 8, 8, 9, 7, 7, 6, 7)
            print(
                " ".join(f"{h:>{w}}" for h, w in zip(header, widths, strict=True))
                + "  (goodput: 200s a second; latency of the 200s; CPU ms per answered frame; peak RSS)"
            )
            for c, r in results:
                print(
                    f"{c:>5} {r['n']:>6} {r['errors']:>4} {r['refused'] / r['n']:>6.0%} {r['p50']:>8.2f} "
                    f"{r['p95']:>8.2f} {r['p99']:>8.2f} {r['fps']:>8.1f} {r['p50'] / onnx_ms:>9.1f} "
                    f"{r['server_cpu_ms']:>7.1f} {r['client_cpu_ms']:>7.1f} {r['steal']:>6.0%} {r['peak_rss']:>7.0f}"
                )
                if r["failures"]:
                    print(f"      errors: {', '.join(f'{n} {name}' for name, n in r['failures'].items())}")
                if r["refused"]:
                    print(f"      longest Retry-After: {r['max_retry_after_ms']} ms")
                if r["refused"] != r["refused_with_retry_after"]:
                    print(f"      {r['refused'] - r['refused_with_retry_after']} refusals without Retry-After")
            print(f"server peak RSS: {rss_mb(proc.pid, 'VmHWM'):.0f} MB, now {rss_mb(proc.pid):.0f} MB")
            if overload:
                base = [r["fps"] for c, r in results if c == 8]
                reference = float(np.mean(base))
                shares = ", ".join(f"c={c} {r['fps'] / reference:.0%}" for c, r in results if c > 8)
                print(
                    f"goodput against c=8 ({reference:.1f} frames/s: the mean of the c=8 runs, "
                    f"{' and '.join(f'{b:.1f}' for b in base)}): {shares}"
                )
            if args.duration and label == "batching on":
                samples: list[float] = []
                tick = functools.partial(_sample_rss, samples, proc.pid)
                soak = asyncio.run(load(url, files, 8, None, args.duration, tick, client=args.client))
                settle = samples[max(1, len(samples) // 10)] if len(samples) > 1 else samples[0]
                print(
                    f"\nsoak {args.duration:.0f} s at c=8: {soak['n']} requests, {soak['errors']} errors, "
                    f"{soak['refused']} refused, "
                    f"p50 {soak['p50']:.2f} ms, p99 {soak['p99']:.2f} ms, {soak['fps']:.1f} frames/s; RSS "
                    f"{settle:.0f} MB after warm-up -> {samples[-1]:.0f} MB at the end "
                    f"(growth {samples[-1] - settle:+.1f} MB), peak {rss_mb(proc.pid, 'VmHWM'):.0f} MB; "
                    f"steal {soak['steal']:.0%}"
                )


if __name__ == "__main__":
    main()
