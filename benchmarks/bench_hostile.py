"""Hostile requests against a real ``part-serve``: time to answer, status and the server's RSS for each.

Cases (each sent ``--repeat`` times, one at a time):
- ``many-segments``: a 640x480 mask of 19,200 segments of 16 pixels (4x4 blocks), valid rgb and depth;
- ``depth-as-segments``: the frame's 16-bit depth image sent again as its segment mask (thousands of ids);
- ``worst-within-limits``: 256 segments of 16x16 pixels in four objects of 64 (the limits' worst case);
- ``largest-images``: rgb, depth and segments of the largest size the pixel limit allows (``--max-pixels``);
- ``npy-lying-header``: a ``.npy`` depth whose header claims 100 GB (a few hundred bytes of body);
- ``long-thin-image``: 4 x 1,000,000 pixels (within the pixel limit, a side over ``sqrt(2 x max_pixels)``), one
  segment across it: refused before it is decoded;
- ``widest-images``: the widest frame the limits allow (that longest side, as many rows as the pixel limit
  leaves), one object across all of it: the largest crop window a request can make.
- ``mask-free-noise``, ``mask-free-many-objects``, ``mask-free-largest``, ``mask-free-widest-studded``: no mask,
  so the service segments the frame: depth of uniform random noise; a plane studded with 140 blocks 20 cm proud
  of it; the largest frame (a plane) the pixel limit allows; the widest frame the limits allow, studded with
  blocks (about 80 objects).

The server's RSS is sampled every 5 ms from /proc while each request runs; the table gives its peak
during the case, and the RSS before the first and after the last case (does memory come back?).
Goals (issue 18): each refused or answered within 1 s, RSS < 500 MB throughout.

    python benchmarks/bench_hostile.py [--model M] [--repeat 3] [--server-args "..."]
"""

from __future__ import annotations

import argparse
import io
import json
import sys
import threading
import time
from pathlib import Path

import cv2
import httpx
import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from service.api.local_server import start_server  # noqa: E402
from service.imaging import MAX_PIXELS, max_side  # noqa: E402

SHIPPED = REPO / "models" / "part-perception.onnx"


def png(image: np.ndarray) -> bytes:
    ok, data = cv2.imencode(".png", image)
    assert ok
    return data.tobytes()


def blocks(h: int, w: int, side: int) -> np.ndarray:
    yy, xx = np.mgrid[0:h, 0:w]
    return ((yy // side) * (w // side) + xx // side + 1).astype(np.uint16)


def base_frame(h: int, w: int) -> tuple[np.ndarray, np.ndarray]:
    """A smooth grey image and a plane 1.5-2.3 m away (compresses well, so large frames fit the body limit)."""
    yy, xx = np.mgrid[0:h, 0:w]
    grey = ((xx + yy) // 16 % 256).astype(np.uint8)
    depth = (1500 + (800 * yy) // h).astype(np.uint16)
    return grey, depth


def cases(max_pixels: int) -> dict[str, tuple[dict, dict]]:
    """name -> (files, form data) of each hostile request."""
    grey, depth = base_frame(480, 640)
    out = {
        "many-segments": ({"rgb": png(grey), "depth": png(depth), "segments": png(blocks(480, 640, 4))}, {}),
        "depth-as-segments": ({"rgb": png(grey), "depth": png(depth), "segments": png(depth)}, {}),
    }
    worst = np.zeros((480, 640), np.uint16)
    worst[112:368, 192:448] = blocks(256, 256, 16)
    objects = [list(range(1 + 64 * k, 65 + 64 * k)) for k in range(4)]
    out["worst-within-limits"] = (
        {"rgb": png(grey), "depth": png(depth), "segments": png(worst)},
        {"options": json.dumps({"objects": objects})},
    )
    side = int(np.sqrt(max_pixels))
    big_grey, big_depth = base_frame(side, side)
    big_segments = np.zeros((side, side), np.uint16)
    big_segments[side // 4 : 3 * side // 4, side // 4 : 3 * side // 4] = 1
    out["largest-images"] = ({"rgb": png(big_grey), "depth": png(big_depth), "segments": png(big_segments)}, {})
    header = io.BytesIO()
    np.lib.format.write_array_header_1_0(header, {"descr": "<u2", "fortran_order": False, "shape": (250000, 200000)})
    lying = header.getvalue() + b"\x00" * 64  # magic, header, and 64 of the 100 GB it claims
    out["npy-lying-header"] = ({"rgb": png(grey), "depth": lying, "segments": png(worst)}, {})
    thin_grey, thin_depth = base_frame(4, min(max_pixels // 4, 1_000_000))  # libpng's widest: 1,000,000
    out["long-thin-image"] = ({"rgb": png(thin_grey), "depth": png(thin_depth), "segments": png(thin_depth)}, {})
    wide = max_side(max_pixels)
    wide_grey, wide_depth = base_frame(max_pixels // wide, wide)
    out["widest-images"] = (
        {"rgb": png(wide_grey), "depth": png(wide_depth), "segments": png(np.ones_like(wide_depth))},
        {},
    )
    # Without a mask the service segments the frame itself: the same bounds must hold for its own segments.
    noise = np.random.default_rng(0).integers(500, 4000, size=(480, 640)).astype(np.uint16)
    out["mask-free-noise"] = ({"rgb": png(grey), "depth": png(noise)}, {})
    studs = depth.copy()
    yy, xx = np.mgrid[0:480, 0:640]
    studs[(yy % 48 < 32) & (xx % 48 < 32)] -= 200  # 140 blocks 20 cm proud of the plane
    out["mask-free-many-objects"] = ({"rgb": png(grey), "depth": png(studs)}, {})
    out["mask-free-largest"] = ({"rgb": png(big_grey), "depth": png(big_depth)}, {})
    wide_studs = wide_depth.copy()
    wy, wx = np.mgrid[0 : wide_studs.shape[0], 0 : wide_studs.shape[1]]
    wide_studs[(wy % 200 < 120) & (wx % 300 < 150)] -= 200
    out["mask-free-widest-studded"] = ({"rgb": png(wide_grey), "depth": png(wide_studs)}, {})
    return out


def rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


class RssSampler:
    """Peak RSS of ``pid`` while the ``with`` body runs (sampled every 5 ms)."""

    def __init__(self, pid: int):
        self.pid, self.peak, self._stop = pid, 0.0, threading.Event()

    def __enter__(self) -> RssSampler:
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()
        return self

    def _run(self) -> None:
        while not self._stop.is_set():
            self.peak = max(self.peak, rss_mb(self.pid))
            time.sleep(0.005)

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join()
        self.peak = max(self.peak, rss_mb(self.pid))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--model", type=Path, default=SHIPPED)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--max-pixels", type=int, default=MAX_PIXELS, help="the server's pixel limit")
    parser.add_argument("--server-args", default="", help="extra part-serve flags")
    args = parser.parse_args()

    requests = cases(args.max_pixels)
    flags = ["--max-pixels", str(args.max_pixels), "--log-level", "warning", *args.server_args.split()]
    with start_server(args.model, *flags) as server, httpx.Client(base_url=server.url, timeout=120) as client:
        pid = server.process.pid
        idle = rss_mb(pid)
        print(f"server {server.url} (pid {pid}), model {args.model.name}, idle RSS {idle:.0f} MB")
        print(f"{'case':<22} {'body MB':>8} {'status':>6} {'p50 ms':>8} {'max ms':>8} {'peak RSS MB':>12}  answer")
        for name, (files, data) in requests.items():
            body_mb = sum(len(v) for v in files.values()) / 1e6
            times, statuses, peak, answer = [], set(), 0.0, ""
            for _ in range(args.repeat):
                multipart = {k: (f"{k}.bin", v, "application/octet-stream") for k, v in files.items()}
                with RssSampler(pid) as sampler:
                    t0 = time.perf_counter()
                    response = client.post("/v1/perceive", files=multipart, data=data)
                    times.append((time.perf_counter() - t0) * 1000)
                peak = max(peak, sampler.peak)
                statuses.add(response.status_code)
                body = response.json()
                if "error" in body:
                    answer = f"{body['error']['field']}: {body['error']['message'][:60]}"
                else:
                    answer = f"{sum(len(o['parts']) for o in body['objects'])} parts"
            status = "/".join(str(s) for s in sorted(statuses))
            print(
                f"{name:<22} {body_mb:>8.2f} {status:>6} {np.median(times):>8.0f} {max(times):>8.0f} "
                f"{peak:>12.0f}  {answer}"
            )
        time.sleep(1.0)
        print(f"RSS after the cases: {rss_mb(pid):.0f} MB (idle before: {idle:.0f} MB)")


if __name__ == "__main__":
    main()
