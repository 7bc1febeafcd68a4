"""``part-batch --engine ray`` on a real local Ray (2 CPUs, started once for the module): the same records as
``--offline``, .npy frames, failures recorded, resume, Parquet output, the accuracy report, the CLI."""

from __future__ import annotations

import asyncio
import io
import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
from rich.console import Console
from typer.testing import CliRunner

ray = pytest.importorskip("ray")
pytestmark = pytest.mark.usefixtures("local_ray")

from service.batch import OfflineBackend, app, batch_accuracy, read_results, run_batch  # noqa: E402
from service.frame_folders import list_frames  # noqa: E402
from service.ray_batch import (  # noqa: E402
    JsonlOutput,
    ParquetOutput,
    list_sources,
    ray_accuracy,
    run_ray_batch,
)
from tests.test_batch import copy_frames  # noqa: E402

QUIET = Console(quiet=True)


def without_timings(records: dict[str, dict]) -> dict[str, dict]:
    return {name: {k: v for k, v in r.items() if k != "timings_ms"} for name, r in records.items()}


def npy_bytes(array: np.ndarray) -> bytes:
    buffer = io.BytesIO()
    np.save(buffer, array, allow_pickle=False)
    return buffer.getvalue()


@pytest.fixture(scope="module")
def frames(tmp_path_factory) -> Path:
    """The sample frames twice over, one of them as .npy files, and one frame with a broken depth file."""
    folder = copy_frames(tmp_path_factory.mktemp("frames"), copies=2)
    name = "coseg001-1"
    for field in ("rgb", "depth", "segments"):
        path = folder / f"{name}.{field}.png"
        image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        image = image[..., ::-1] if image.ndim == 3 else image  # .npy colour is RGB
        (folder / f"{name}.{field}.npy").write_bytes(npy_bytes(np.ascontiguousarray(image)))
        path.unlink()
    (folder / "coseg002-1.depth.png").write_bytes(b"not a png")
    return folder


@pytest.fixture(scope="module")
def offline_records(frames, tiny_model_path, tmp_path_factory) -> dict[str, dict]:
    out = tmp_path_factory.mktemp("offline") / "offline.jsonl"
    backend = OfflineBackend(tiny_model_path)
    asyncio.run(run_batch(list_frames(frames), out, backend, concurrency=2, console=QUIET, show_progress=False))
    return read_results(out)


def test_two_actors_answer_as_offline_and_resume(frames, tiny_model_path, offline_records, tmp_path):
    out = tmp_path / "ray.jsonl"
    sources = list_sources([str(frames)])
    assert [s.name for s in sources] == [f.name for f in list_frames(frames)]
    summary = run_ray_batch(sources, JsonlOutput(out), tiny_model_path, actors=2, console=QUIET, show_progress=False)
    assert (summary.frames, summary.ok, summary.failed, summary.skipped) == (10, 9, 1, 0)
    lines = out.read_text().splitlines()
    assert sorted(json.loads(line)["frame"] for line in lines) == sorted(s.name for s in sources)  # each once
    results = read_results(out)
    assert without_timings(results) == without_timings(offline_records)
    assert results["coseg002-1"]["error"]["field"] == "depth"
    assert "objects" in results["coseg001-1"]  # the .npy frame
    assert ray_accuracy(sources, JsonlOutput(out)) == batch_accuracy(list_frames(frames), out)
    # Resume: only the failed frame is tried again, and its new error line appended.
    again = run_ray_batch(sources, JsonlOutput(out), tiny_model_path, actors=1, console=QUIET, show_progress=False)
    assert (again.ok, again.failed, again.skipped) == (0, 1, 9)
    assert len(out.read_text().splitlines()) == len(lines) + 1


def test_parquet_output_holds_the_same_records_and_resumes(frames, tiny_model_path, offline_records, tmp_path):
    sources = list_sources([str(frames)])[:6]
    output = ParquetOutput(tmp_path / "parquet")
    summary = run_ray_batch(sources, output, tiny_model_path, actors=1, console=QUIET, show_progress=False)
    assert summary.ok + summary.failed == 6
    records = {r["frame"]: r for r in output.records()}
    assert without_timings(records) == without_timings({s.name: offline_records[s.name] for s in sources})
    more = run_ray_batch(list_sources([str(frames)]), ParquetOutput(tmp_path / "parquet"), tiny_model_path)
    assert more.skipped == sum("error" not in r for r in records.values())
    assert sorted(r["frame"] for r in ParquetOutput(tmp_path / "parquet").records() if "error" not in r) == sorted(
        name for name, r in offline_records.items() if "error" not in r
    )


def test_sources_on_a_pyarrow_uri_and_several_inputs(frames, tmp_path):
    other = tmp_path / "other"
    other.mkdir()
    shutil.copy(frames / "coseg001-0.truth.json", other / "extra.truth.json")
    sources = list_sources([f"file://{frames}", str(other)])
    assert len(sources) == 11 and sources[-1].name == "extra" and sources[-1].files == ()
    (tmp_path / "copy").mkdir()
    copied = sources[0].frame_files(tmp_path / "copy")  # a URI's files are copied, then read as a local frame
    assert not sources[0].local and copied.folder == tmp_path / "copy"
    assert copied.rgb.read_bytes() == (frames / f"{sources[0].name}.rgb.png").read_bytes()
    with pytest.raises(ValueError, match="in both"):
        list_sources([str(frames), str(frames)])
    with pytest.raises(NotADirectoryError):
        list_sources([str(tmp_path / "missing")])


def test_cli_engine_ray(frames, tiny_model_path, tmp_path):
    out = tmp_path / "cli.jsonl"
    report = tmp_path / "report.json"
    args = [str(frames), "--engine", "ray", "--actors", "1", "--model", str(tiny_model_path), "--out", str(out)]
    result = CliRunner().invoke(app, [*args, "--report", str(report), "--no-progress"])
    assert result.exit_code == 1, result.output  # the broken frame
    summary = json.loads(report.read_text())["summary"]
    assert (summary["ok"], summary["failed"]) == (9, 1)
    refused = CliRunner().invoke(app, [str(frames), str(frames), "--offline", "--model", "m", "--out", str(out)])
    assert refused.exit_code == 2 and "--engine ray" in refused.output
