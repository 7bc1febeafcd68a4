"""``part-batch --engine ray``: a Ray Data pipeline over frame folders, local or on any filesystem pyarrow reads.

The driver lists the frames of every input (a local folder or a URI such as ``s3://bucket/frames``, read with
:mod:`pyarrow.fs`) and skips those already answered in the output (resume). Ray Data then reads each frame's files
in parallel tasks and perceives them in a pool of ``actors`` actors, each holding one loaded model and calling the
in-process pipeline exactly as ``part-batch --offline`` does (:meth:`service.batch.OfflineBackend.perceive_sync`:
decoding, preprocessing, the model, the vote). Actors are restarted and their batches retried when a worker or a
node dies, and the driver writes each frame's record once, as results stream back.

Output rows are those of ``part-batch`` (:mod:`service.batch`): one JSON record per frame in a JSON-lines file, or
with ``--format parquet`` a folder of Parquet files with the columns ``frame`` (string), ``ok`` (bool) and
``record`` (the same JSON record as text), one new file every :data:`PARQUET_ROWS` frames.

Ray is imported only here, only when this engine is used (the optional extra ``.[scale]``).
"""

from __future__ import annotations

import functools
import json
import logging
import os
import tempfile
import time
from collections.abc import Iterator, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from service.frame_folders import IMAGE_SUFFIXES, FrameFiles, FrameRequest, load_request

#: Frames per Parquet file the driver writes.
PARQUET_ROWS = 256
#: Frames per batch handed to one actor call.
BATCH_FRAMES = 4
_TRUTH_SUFFIX = ".truth.json"
_OPTIONS_SUFFIX = ".json"


def init_ray(address: str | None = None, num_cpus: int | None = None, object_store_mb: int | None = None) -> None:
    """Join the Ray cluster at ``address`` (e.g. ``ray://head:10001`` or ``auto``), or start Ray on this machine
    with ``num_cpus`` CPUs (default: all) and an object store of ``object_store_mb`` MiB (default: Ray's). Does
    nothing when Ray is already initialised in this process."""
    import ray

    if ray.is_initialized():
        return
    os.environ.setdefault("RAY_DEDUP_LOGS", "0")
    if address is not None:
        ray.init(address=address, log_to_driver=False)
        return
    store = object_store_mb * 2**20 if object_store_mb else None
    ray.init(num_cpus=num_cpus, object_store_memory=store, include_dashboard=False, log_to_driver=False)


# -- listing frames on any pyarrow filesystem --------------------------------------------------------------------


@functools.lru_cache(maxsize=64)
def _filesystem(folder: str) -> tuple[Any, str]:
    """(pyarrow filesystem, path inside it) of a local folder or a URI."""
    from pyarrow import fs

    if "://" in folder:
        return fs.FileSystem.from_uri(folder)
    return fs.LocalFileSystem(), str(Path(folder).resolve())


@dataclass(frozen=True)
class FrameSource:
    """One frame ``name`` of ``folder`` (a local path or a URI) and the paths of its files inside the folder's
    filesystem (``files``: the chosen image of each field, ``options`` and ``truth`` when present)."""

    folder: str
    name: str
    files: tuple[str, ...]
    truth: str | None

    @property
    def local(self) -> bool:
        return "://" not in self.folder

    def frame_files(self, directory: Path, images: bool = True) -> FrameFiles:
        """The frame as :class:`FrameFiles`: its own folder when local, else copies of its files in ``directory``
        (only the truth file unless ``images``)."""
        if self.local:
            return FrameFiles(Path(self.folder), self.name)
        filesystem, _ = _filesystem(self.folder)
        for path in (*(self.files if images else ()), *([self.truth] if self.truth else [])):
            with filesystem.open_input_stream(path) as stream:
                (directory / path.rsplit("/", 1)[-1]).write_bytes(stream.read())
        return FrameFiles(directory, self.name)


def list_sources(inputs: Sequence[str]) -> list[FrameSource]:
    """Every frame of every input folder, sorted by folder then name (names must be unique over the inputs):
    each ``NAME`` with an image or truth file in the plain layout (:mod:`service.frame_folders`)."""
    from pyarrow import fs

    sources: dict[str, FrameSource] = {}
    for folder in inputs:
        filesystem, root = _filesystem(folder)
        if filesystem.get_file_info(root).type != fs.FileType.Directory:
            raise NotADirectoryError(f"not a folder of frames: {folder}")
        entries = filesystem.get_file_info(fs.FileSelector(root))
        present = {e.base_name: e.path for e in entries if e.type == fs.FileType.File}
        suffixes = [s for field in IMAGE_SUFFIXES.values() for s in field] + [_TRUTH_SUFFIX]
        names = {b[: -len(s)] for b in present for s in suffixes if b.endswith(s) and len(b) > len(s)}
        for name in sorted(names):
            if name in sources:
                raise ValueError(f"frame {name!r} is in both {sources[name].folder} and {folder}")
            files = [present.get(name + _OPTIONS_SUFFIX)]
            for choices in IMAGE_SUFFIXES.values():
                files.append(next((present[name + s] for s in choices if name + s in present), None))
            chosen = tuple(f for f in files if f is not None)
            sources[name] = FrameSource(folder, name, chosen, present.get(name + _TRUTH_SUFFIX))
    return list(sources.values())


# -- the Ray stages ----------------------------------------------------------------------------------------------


def _read_frame(row: dict[str, Any]) -> dict[str, Any]:
    """Ray ``map``: one frame's image bytes and options, or its error record (``error``: JSON text, else "")."""
    from service.batch import error_record

    source = FrameSource(row["folder"], row["name"], tuple(row["files"]), row["truth"])
    empty = {"name": source.name, "rgb": b"", "depth": b"", "segments": b"", "options": "{}"}
    try:
        with tempfile.TemporaryDirectory(prefix="part-batch-") as tmp:
            request = load_request(source.frame_files(Path(tmp)))
    except (OSError, ValueError) as exc:  # one frame's failure (FieldError is a ValueError)
        return {**empty, "error": json.dumps(error_record(source.name, exc))}
    return {
        "name": source.name,
        "rgb": request.rgb,
        "depth": request.depth,
        "segments": request.segments,
        "options": json.dumps(request.options),
        "error": "",
    }


class PerceiveActor:
    """Ray Data actor: one loaded model (:class:`service.batch.OfflineBackend`), a batch of frames at a time."""

    def __init__(self, model_path: str):
        from service.batch import OfflineBackend

        self.backend = OfflineBackend(model_path)

    def __call__(self, batch: dict[str, Any]) -> dict[str, list]:
        from service.batch import error_record

        frames, oks, records = [], [], []
        for i, name in enumerate(batch["name"]):
            name = str(name)
            if batch["error"][i]:
                record = json.loads(batch["error"][i])
            else:
                request = FrameRequest(
                    name,
                    bytes(batch["rgb"][i]),
                    bytes(batch["depth"][i]),
                    bytes(batch["segments"][i]),
                    json.loads(batch["options"][i]),
                )
                try:
                    response = self.backend.perceive_sync(request)
                    record = {"frame": name, **response.model_dump(mode="json")}
                except (OSError, ValueError) as exc:
                    record = error_record(name, exc)
            frames.append(name)
            oks.append("error" not in record)
            records.append(json.dumps(record))
        return {"frame": frames, "ok": oks, "record": records}


def perceive_dataset(sources: Sequence[FrameSource], model: str | Path, actors: int) -> Iterator[dict[str, Any]]:
    """Rows ``{"frame", "ok", "record"}`` of ``sources`` as Ray Data produces them (any order)."""
    import ray.data

    logging.getLogger("ray.data").setLevel(logging.WARNING)  # our own progress bar; Ray's status lines are noise
    items = [asdict(s) for s in sources]
    blocks = max(1, min(len(items), 8 * actors))
    dataset = ray.data.from_items(items, override_num_blocks=blocks)
    # Reading is I/O: it takes no CPU slot, so the actors may hold them all; a bounded pool of tasks, so Ray does
    # not start a worker process per block. Ray Data restarts a dead actor and reruns its batches by default
    # (max_restarts and max_task_retries -1).
    dataset = dataset.map(_read_frame, num_cpus=0, compute=ray.data.TaskPoolStrategy(size=min(2 * actors, blocks)))
    dataset = dataset.map_batches(
        PerceiveActor,
        fn_constructor_args=(str(model),),
        batch_size=BATCH_FRAMES,
        compute=ray.data.ActorPoolStrategy(size=actors),
        num_cpus=1,
    )
    return dataset.iter_rows()


# -- output files ------------------------------------------------------------------------------------------------


class ParquetOutput:
    """A folder of Parquet files (columns ``frame``, ``ok``, ``record``), appended a file at a time."""

    def __init__(self, folder: Path):
        self.folder = folder
        self.rows: list[dict[str, Any]] = []
        self.stamp = f"{time.strftime('%Y%m%dT%H%M%S')}-{os.getpid()}"
        self.count = 0

    def records(self) -> list[dict[str, Any]]:
        """Every record written so far (all files, in name order)."""
        import pyarrow.parquet as pq

        records = []
        for path in sorted(self.folder.glob("part-*.parquet")):
            records += [json.loads(text) for text in pq.read_table(path, columns=["record"])["record"].to_pylist()]
        return records

    def open(self) -> None:
        """Nothing to open: every flush writes a new file."""

    def write(self, frame: str, ok: bool, record: str) -> None:
        self.rows.append({"frame": frame, "ok": ok, "record": record})
        if len(self.rows) >= PARQUET_ROWS:
            self.close()

    def close(self) -> None:
        """Write the rows not yet written as one more file (atomically: a temporary name, then renamed)."""
        import pyarrow as pa
        import pyarrow.parquet as pq

        if not self.rows:
            return
        self.folder.mkdir(parents=True, exist_ok=True)
        path = self.folder / f"part-{self.stamp}-{self.count:05d}.parquet"
        tmp = path.with_name(f".{path.name}.tmp")
        pq.write_table(pa.Table.from_pylist(self.rows), tmp)
        os.replace(tmp, path)
        self.rows, self.count = [], self.count + 1


class JsonlOutput:
    """The JSON-lines file of ``part-batch``, a line appended and flushed per frame."""

    def __init__(self, path: Path):
        self.path = path
        self.fh = None

    def records(self) -> list[dict[str, Any]]:
        from service.batch import read_records

        return read_records(self.path)

    def open(self) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        cut = self.path.is_file() and self.path.stat().st_size and not self.path.read_bytes().endswith(b"\n")
        self.fh = self.path.open("a")
        if cut:
            self.fh.write("\n")  # a previous run was cut mid-line: start on a fresh one

    def write(self, frame: str, ok: bool, record: str) -> None:
        self.fh.write(record + "\n")
        self.fh.flush()

    def close(self) -> None:
        self.fh.close()


def output_for(out: Path, fmt: str) -> JsonlOutput | ParquetOutput:
    if fmt == "jsonl":
        return JsonlOutput(out)
    if fmt == "parquet":
        return ParquetOutput(out)
    raise ValueError(f"--format must be jsonl or parquet, got {fmt!r}")


def run_ray_batch(
    sources: Sequence[FrameSource],
    output: JsonlOutput | ParquetOutput,
    model: str | Path,
    actors: int = 1,
    console: Any = None,
    show_progress: bool = True,
):
    """Perceive the ``sources`` not yet answered in ``output`` with Ray (already initialised: :func:`init_ray`);
    each frame's record is written once. Returns the :class:`service.batch.BatchSummary`."""
    from rich.console import Console
    from rich.progress import Progress

    from service.batch import BatchSummary, current_results

    if actors < 1:
        raise ValueError("actors must be >= 1")
    console = console or Console(stderr=True)
    done = {name for name, record in current_results(output.records()).items() if "error" not in record}
    todo = [s for s in sources if s.name not in done]
    counts = {"ok": 0, "failed": 0}
    written: set[str] = set()
    t0 = time.perf_counter()
    output.open()
    try:
        with Progress(console=console, disable=not show_progress) as progress:
            task = progress.add_task("frames", total=len(todo))
            for row in perceive_dataset(todo, model, actors) if todo else ():
                if row["frame"] in written:  # a retried batch answered again: its frame is already written
                    continue
                written.add(row["frame"])
                output.write(row["frame"], bool(row["ok"]), row["record"])
                counts["ok" if row["ok"] else "failed"] += 1
                progress.update(task, advance=1, description=f"ok {counts['ok']} failed {counts['failed']}")
    finally:
        output.close()
    skipped = len(sources) - len(todo)
    return BatchSummary(len(sources), counts["ok"], counts["failed"], skipped, time.perf_counter() - t0)


def ray_accuracy(sources: Sequence[FrameSource], output: JsonlOutput | ParquetOutput) -> dict[str, Any] | None:
    """The accuracy report over the sources with a truth file and a successful record (None without truth)."""
    from service.batch import current_results, results_accuracy

    with tempfile.TemporaryDirectory(prefix="part-batch-truth-") as tmp:
        frames = [s.frame_files(Path(tmp), images=False) for s in sources if s.truth is not None]
        return results_accuracy(frames, current_results(output.records()))


def main_ray(
    inputs: Sequence[str],
    out: Path,
    model: Path,
    address: str | None,
    actors: int,
    fmt: str,
    console: Any,
    progress: bool,
) -> tuple[Any, dict[str, Any] | None]:
    """``part-batch --engine ray``: (summary, accuracy report or None). Ray's start-up time is printed apart."""
    import typer

    try:
        import ray  # noqa: F401
    except ImportError:
        raise typer.BadParameter("--engine ray needs Ray: pip install 'part-perception[scale]'") from None
    try:
        output = output_for(out, fmt)
        sources = list_sources(inputs)
    except (OSError, ValueError) as exc:  # NotADirectoryError is an OSError
        raise typer.BadParameter(str(exc)) from None
    t0 = time.perf_counter()
    init_ray(address)
    console.print(f"Ray {'joined at ' + address if address else 'started here'} in {time.perf_counter() - t0:.1f} s")
    summary = run_ray_batch(sources, output, model, actors, console, progress)
    return summary, ray_accuracy(sources, output)
