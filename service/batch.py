"""``part-batch``: run a folder of frames through the perception service (or the pipeline in-process).

Frames are in the plain layout (:mod:`service.frame_folders`). Up to ``--concurrency`` frames are in flight at once,
each sent to the least busy of the ``--url`` services (ties go round-robin); a frame whose service stays
unavailable after the client's retries is tried on the other services before it is recorded as failed.

Output: one JSON line per frame, appended and flushed as each frame finishes, either
``{"frame": NAME, "model", "objects", "unassigned_segment_ids", "timings_ms"}`` (the service's answer beside the
frame's name) or ``{"frame": NAME, "error": {"status", "field", "message"}}`` (``status`` is the HTTP status,
null when no HTTP answer exists: unreadable files, connection failures, ``--offline``).

Resume: frames with a successful line in the output file are skipped; frames whose lines are all errors are tried
again (their old error lines stay; the last line of a frame is its current result). The accuracy report covers
every frame of the folder with a truth file and a successful line, from this run or earlier ones.

Exit status: 0 when every frame of this run succeeded, 1 when any failed or no service was ready.
"""

from __future__ import annotations

import asyncio
import itertools
import json
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Annotated, Any, Protocol

import typer
from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    ProgressColumn,
    Task,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)
from rich.text import Text

from service.accuracy import accuracy_report, confusion_table, summary_table
from service.client import DEFAULT_TIMEOUT_S, AsyncPerceptionClient, PerceptionError, ServiceUnavailable
from service.errors import FieldError
from service.frame_folders import (
    FrameFiles,
    FrameRequest,
    encoded_frame,
    list_frames,
    load_request,
    load_truth,
)
from service.imaging import MAX_PIXELS, decode_intensity, decode_segments
from service.model import SHIPPED_MODEL
from service.results import PerceptionResponse
from service.visualize import write_overlay


class Backend(Protocol):
    """Where frames are perceived: the HTTP services or the in-process pipeline."""

    async def perceive(self, request: FrameRequest) -> PerceptionResponse: ...

    async def aclose(self) -> None: ...


class HttpBackend:
    """Least-busy dispatch over one or several services, one :class:`AsyncPerceptionClient` each.

    ``transports`` (optional, url -> httpx transport) replaces the network for those URLs (tests)."""

    def __init__(
        self,
        urls: Sequence[str],
        timeout: float = DEFAULT_TIMEOUT_S,
        retries: int = 3,
        backoff: float = 0.2,
        max_connections: int = 100,
        transports: dict[str, Any] | None = None,
    ):
        if not urls:
            raise ValueError("at least one service URL is needed")
        transports = transports or {}
        self.clients = [
            AsyncPerceptionClient(
                url, timeout, retries, backoff, transport=transports.get(url), max_connections=max_connections
            )
            for url in urls
        ]
        self._busy = [0] * len(self.clients)
        self._turn = itertools.count()

    def _pick(self, exclude: set[int]) -> int:
        start = next(self._turn)
        order = [(start + k) % len(self.clients) for k in range(len(self.clients))]
        return min((i for i in order if i not in exclude), key=lambda i: self._busy[i])

    async def drop_unready(self, wait_s: float) -> list[str]:
        """Wait up to ``wait_s`` seconds for every service to be ready; forget those that are not and return
        their URLs."""

        async def ready(client: AsyncPerceptionClient) -> bool:
            try:
                await client.wait_until_ready(wait_s)
            except ServiceUnavailable:
                return False
            return True

        states = await asyncio.gather(*(ready(c) for c in self.clients))
        dropped = [c for c, ok in zip(self.clients, states, strict=True) if not ok]
        for client in dropped:
            await client.aclose()
        self.clients = [c for c, ok in zip(self.clients, states, strict=True) if ok]
        self._busy = [0] * len(self.clients)
        return [c.url for c in dropped]

    async def perceive(self, request: FrameRequest) -> PerceptionResponse:
        tried: set[int] = set()
        while True:
            i = self._pick(tried)
            tried.add(i)
            self._busy[i] += 1
            try:
                return await self.clients[i].perceive(request.rgb, request.depth, request.segments, **request.options)
            except ServiceUnavailable:
                if len(tried) == len(self.clients):
                    raise
            finally:
                self._busy[i] -= 1

    async def aclose(self) -> None:
        await asyncio.gather(*(c.aclose() for c in self.clients))


class OfflineBackend:
    """The pipeline in-process (``Perceiver(PartModel(model_path))``), run in worker threads, with one thread for
    the work that runs beside a frame's own (its colour decode, its model calls: ``Perceiver.perceive(beside=...)``)."""

    def __init__(self, model_path: str | Path):
        from concurrent.futures import ThreadPoolExecutor

        from service.model import PartModel
        from service.pipeline import Perceiver

        self.perceiver = Perceiver(PartModel(model_path))
        self.beside = ThreadPoolExecutor(1, thread_name_prefix="beside")

    def perceive_sync(self, request: FrameRequest) -> PerceptionResponse:
        """One frame in the calling thread (also what each ``--engine ray`` actor runs)."""
        return self.perceiver.perceive(encoded_frame(request), beside=self.beside)

    async def perceive(self, request: FrameRequest) -> PerceptionResponse:
        return await asyncio.to_thread(self.perceive_sync, request)

    async def aclose(self) -> None:
        self.beside.shutdown(wait=False)


@dataclass
class BatchSummary:
    """Counts of one run; ``fps`` = frames processed (ok + failed) per second of ``elapsed_s``."""

    frames: int
    ok: int
    failed: int
    skipped: int
    elapsed_s: float

    @property
    def fps(self) -> float:
        return (self.ok + self.failed) / self.elapsed_s if self.elapsed_s > 0 else 0.0

    def to_dict(self) -> dict[str, Any]:
        return {**asdict(self), "fps": self.fps}


def read_records(out: Path) -> list[dict[str, Any]]:
    """Every frame record of an output file, in file order (unparsable lines, e.g. one cut by a crash, are
    ignored)."""
    if not out.is_file():
        return []
    records = []
    with out.open() as fh:
        for line in fh:
            try:
                record = json.loads(line)
            except json.JSONDecodeError:
                continue
            if isinstance(record, dict) and isinstance(record.get("frame"), str):
                records.append(record)
    return records


def read_results(out: Path) -> dict[str, dict[str, Any]]:
    """The current result of every frame in an output file: its last successful record, else its last error."""
    return current_results(read_records(out))


def current_results(records: Sequence[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """The current result of every frame of ``records`` (in write order): its last successful one, else its last
    error."""
    results: dict[str, dict[str, Any]] = {}
    for record in records:
        previous = results.get(record["frame"])
        if previous is None or "error" in previous or "error" not in record:
            results[record["frame"]] = record
    return results


def done_frames(out: Path) -> set[str]:
    """Frames with a successful record in ``out``: those a resumed run skips."""
    return {name for name, record in read_results(out).items() if "error" not in record}


def error_record(name: str, exc: Exception) -> dict[str, Any]:
    if isinstance(exc, PerceptionError):
        error = exc.to_dict()
    elif isinstance(exc, FieldError):
        error = {"status": None, "field": exc.field, "message": exc.message}
    else:
        error = {"status": None, "field": None, "message": f"{type(exc).__name__}: {exc}"}
    return {"frame": name, "error": error}


def _visualize(files: FrameFiles, request: FrameRequest, response: PerceptionResponse, folder: Path) -> None:
    intensity = decode_intensity(request.rgb, MAX_PIXELS)
    if response.segmentation is not None:  # the service's own (mask-free frames) or the one asked for
        segments = response.segmentation.to_array()
    else:
        segments = decode_segments(request.segments, MAX_PIXELS)
    write_overlay(folder / f"{request.name}.png", intensity, segments, response, load_truth(files))


async def _process(
    files: FrameFiles, backend: Backend, visualize: Path | None, console: Console
) -> tuple[dict[str, Any], bool]:
    """One frame's output record and whether it succeeded; never raises for a bad frame."""
    try:
        request = await asyncio.to_thread(load_request, files)
        response = await backend.perceive(request)
    except (PerceptionError, OSError, ValueError) as exc:  # one frame's failure (FieldError is a ValueError)
        return error_record(files.name, exc), False
    if visualize is not None:
        try:
            await asyncio.to_thread(_visualize, files, request, response, visualize)
        except (FieldError, OSError, ValueError) as exc:
            console.print(f"[yellow]overlay of {files.name} not written: {exc}")
    return {"frame": files.name, **response.model_dump(mode="json")}, True


class _RateColumn(ProgressColumn):
    def render(self, task: Task) -> Text:
        return Text(f"{task.speed:.1f} frames/s" if task.speed else "- frames/s", style="progress.data.speed")


async def run_batch(
    frames: Sequence[FrameFiles],
    out: Path,
    backend: Backend,
    concurrency: int = 4,
    visualize: Path | None = None,
    console: Console | None = None,
    show_progress: bool = True,
) -> BatchSummary:
    """Perceive ``frames`` not yet done in ``out`` with at most ``concurrency`` in flight, appending one line
    per frame to ``out``."""
    if concurrency < 1:
        raise ValueError("concurrency must be >= 1")
    console = console or Console(stderr=True)
    done = done_frames(out)
    todo = [f for f in frames if f.name not in done]
    out.parent.mkdir(parents=True, exist_ok=True)
    if out.is_file() and out.stat().st_size and not out.read_bytes().endswith(b"\n"):
        with out.open("a") as fh:
            fh.write("\n")  # a previous run was cut mid-line: start on a fresh one
    counts = {"ok": 0, "failed": 0}
    pending = iter(todo)
    t0 = time.perf_counter()
    columns = (
        TextColumn("[progress.description]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        _RateColumn(),
        TimeElapsedColumn(),
        TextColumn("ETA"),
        TimeRemainingColumn(),
    )
    with out.open("a") as fh, Progress(*columns, console=console, disable=not show_progress) as progress:
        task = progress.add_task("frames", total=len(todo))

        async def worker() -> None:
            for files in pending:  # the shared iterator hands each frame to exactly one worker
                record, ok = await _process(files, backend, visualize, console)
                fh.write(json.dumps(record) + "\n")
                fh.flush()
                counts["ok" if ok else "failed"] += 1
                progress.update(task, advance=1, description=f"ok {counts['ok']} failed {counts['failed']}")

        await asyncio.gather(*(worker() for _ in range(min(concurrency, len(todo)))))
    return BatchSummary(len(frames), counts["ok"], counts["failed"], len(frames) - len(todo), time.perf_counter() - t0)


def batch_accuracy(frames: Sequence[FrameFiles], out: Path) -> dict[str, Any] | None:
    """The accuracy report over the frames with a truth file and a successful record in ``out`` (None when no
    frame has truth)."""
    return results_accuracy(frames, read_results(out))


def results_accuracy(frames: Sequence[FrameFiles], results: dict[str, dict[str, Any]]) -> dict[str, Any] | None:
    """The accuracy report over the frames with a truth file and a successful record in ``results`` (frame name
    -> current record; None when no frame has truth)."""
    pairs = []
    for files in frames:
        truth = load_truth(files)
        record = results.get(files.name)
        if truth is not None and record is not None and "error" not in record:
            pairs.append((truth, PerceptionResponse.model_validate(record)))
    return accuracy_report(pairs) if pairs else None


app = typer.Typer(add_completion=False, help=__doc__.split("\n\n")[0])


@app.command()
def main(
    inputs: Annotated[
        list[str], typer.Argument(help="Folder of frames in the plain layout; several, or URIs, with --engine ray.")
    ],
    out: Annotated[Path, typer.Option("--out", "-o", help="JSON-lines results file (appended; resumes).")],
    url: Annotated[list[str] | None, typer.Option("--url", help="Service root URL; repeat for several.")] = None,
    concurrency: Annotated[int, typer.Option(min=1, help="Frames in flight at once.")] = 4,
    offline: Annotated[bool, typer.Option(help="Run the pipeline in-process instead of over HTTP.")] = False,
    model: Annotated[
        Path | None,
        typer.Option(help=f"ONNX model file for --offline and --engine ray (default: the shipped {SHIPPED_MODEL})."),
    ] = None,
    visualize: Annotated[Path | None, typer.Option(help="Folder for per-frame overlay PNGs.")] = None,
    report: Annotated[Path | None, typer.Option(help="Write the summary and accuracy report as JSON here.")] = None,
    timeout: Annotated[float, typer.Option(help="Seconds per connect/read of one request.")] = DEFAULT_TIMEOUT_S,
    retries: Annotated[int, typer.Option(min=0, help="Retries of a request on connection errors/503.")] = 3,
    wait_ready: Annotated[float, typer.Option(help="Seconds to wait for each service to be ready.")] = 10.0,
    progress: Annotated[bool, typer.Option(help="Show the progress bar.")] = True,
    engine: Annotated[str, typer.Option(help="local (--url or --offline) | ray (Ray Data, extra .[scale]).")] = "local",
    address: Annotated[str | None, typer.Option(help="--engine ray: cluster to join (default: start Ray).")] = None,
    actors: Annotated[int, typer.Option(min=1, help="--engine ray: actors, one loaded --model each.")] = 1,
    output_format: Annotated[
        str, typer.Option("--format", help="jsonl | parquet (--engine ray; --out is then a folder).")
    ] = "jsonl",
) -> None:
    """Perceive every frame of INPUTS and write one JSON line per frame to --out."""
    console = Console(stderr=True)
    if model is None and (offline or engine == "ray"):
        if not SHIPPED_MODEL.is_file():
            raise typer.BadParameter(f"--model: no PATH given and the shipped {SHIPPED_MODEL} is not here")
        model = SHIPPED_MODEL
    if engine == "ray":
        from service.ray_batch import main_ray

        if url or offline:
            raise typer.BadParameter("--engine ray runs the pipeline in Ray actors: no --url, no --offline")
        summary, accuracy = main_ray(inputs, out, model, address, actors, output_format, console, progress)
        return _finish(summary, accuracy, out, report, console)
    if engine != "local" or output_format != "jsonl" or len(inputs) != 1:
        raise typer.BadParameter("--engine local reads one folder and writes JSON lines; see --engine ray")
    input_dir = Path(inputs[0])
    if offline == bool(url):
        raise typer.BadParameter("give --url (one or more) or --offline, not both")
    try:
        frames = list_frames(input_dir)
    except NotADirectoryError as exc:
        raise typer.BadParameter(str(exc)) from None
    if offline:
        backend: Backend = OfflineBackend(model)
    else:
        backend = HttpBackend(url, timeout=timeout, retries=retries, max_connections=concurrency)
    summary = asyncio.run(_run(backend, frames, out, concurrency, visualize, wait_ready, console, progress))
    if summary is None:
        raise typer.Exit(1)
    _finish(summary, batch_accuracy(frames, out), out, report, console)


def _finish(
    summary: BatchSummary, accuracy: dict[str, Any] | None, out: Path, report: Path | None, console: Console
) -> None:
    """Print the summary and the accuracy report, write ``report``, exit 1 when any frame failed."""
    console.print(
        f"[bold]{summary.ok} ok, {summary.failed} failed, {summary.skipped} skipped[/] of {summary.frames} frames "
        f"in {summary.elapsed_s:.1f} s ({summary.fps:.1f} frames/s) -> {out}"
    )
    if accuracy is not None:
        console.print(summary_table(accuracy))
        console.print(confusion_table(accuracy["confusion"]["object_class"], "Object class confusion"))
    if report is not None:
        report.parent.mkdir(parents=True, exist_ok=True)
        report.write_text(json.dumps({"summary": summary.to_dict(), "accuracy": accuracy}, indent=1))
    if summary.failed:
        raise typer.Exit(1)


async def _run(
    backend: Backend,
    frames: list[FrameFiles],
    out: Path,
    concurrency: int,
    visualize: Path | None,
    wait_ready: float,
    console: Console,
    progress: bool,
) -> BatchSummary | None:
    try:
        if isinstance(backend, HttpBackend):
            for dropped in await backend.drop_unready(wait_ready):
                console.print(f"[yellow]{dropped} is not ready after {wait_ready:g} s; not using it")
            if not backend.clients:
                console.print("[red]none of the services is ready; nothing done")
                return None
        return await run_batch(frames, out, backend, concurrency, visualize, console, progress)
    finally:
        await backend.aclose()


if __name__ == "__main__":
    app()
