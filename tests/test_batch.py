"""``part-batch``: bounded concurrency, dispatch over several services, failures recorded, resume, accuracy report,
offline mode; fake services are httpx.MockTransport handlers, the real one is the service app."""

from __future__ import annotations

import asyncio
import hashlib
import json
import shutil
from pathlib import Path

import httpx
import pytest
from rich.console import Console
from typer.testing import CliRunner

from service.batch import HttpBackend, OfflineBackend, app, batch_accuracy, done_frames, read_results, run_batch
from service.frame_folders import list_frames
from service.labels import full_to_reduced
from tests.conftest import SAMPLE_FRAMES, SAMPLE_NAMES
from tests.test_client import parse_multipart

QUIET = Console(quiet=True)


def copy_frames(folder: Path, copies: int = 1) -> Path:
    """The sample frames in ``folder``; with ``copies`` > 1, frame ``NAME`` is also there as ``NAME-k``."""
    folder.mkdir(parents=True, exist_ok=True)
    for path in SAMPLE_FRAMES.glob("coseg*"):
        name, rest = path.name.split(".", 1)
        for k in range(copies):
            shutil.copy(path, folder / (f"{name}-{k}.{rest}" if copies > 1 else path.name))
    return folder


class TruthServer:
    """A fake service answering each frame from its truth file, with chosen mistakes.

    ``wrong_parts``: frame -> {segment id: label to answer}; ``wrong_class``: frame -> class to answer;
    ``rotation_offset``: frame -> degrees added to the truth rotation. ``delay_s`` makes it slow; it records the
    frames it served and the most requests it had in flight at once."""

    def __init__(self, folder: Path, wrong_parts=None, wrong_class=None, rotation_offset=None, delay_s=0.0):
        self.names = {hashlib.sha1(f.rgb.read_bytes()).hexdigest(): f for f in list_frames(folder)}
        self.wrong_parts = wrong_parts or {}
        self.wrong_class = wrong_class or {}
        self.rotation_offset = rotation_offset or {}
        self.delay_s = delay_s
        self.served: list[str] = []
        self.in_flight = self.max_in_flight = 0

    async def __call__(self, request: httpx.Request) -> httpx.Response:
        self.in_flight += 1
        self.max_in_flight = max(self.max_in_flight, self.in_flight)
        try:
            await asyncio.sleep(self.delay_s)
            if request.url.path == "/v1/health/ready":
                return httpx.Response(200, json={"status": "ready"})
            files, _ = parse_multipart(request)
            files_of_frame = self.names[hashlib.sha1(files["rgb"]).hexdigest()]
            self.served.append(files_of_frame.name)
            return httpx.Response(200, json=self.answer(files_of_frame))
        finally:
            self.in_flight -= 1

    def answer(self, files) -> dict:
        truth = json.loads(files.truth.read_text())
        name = files.name
        parts = []
        for sid, label in truth["parts"].items():
            label = self.wrong_parts.get(name, {}).get(int(sid), label)
            parts.append(
                {"segment_id": int(sid), "pixels": 500, "status": "classified", "label": label, "probability": 0.9,
                 "reduced_label": full_to_reduced(label), "reduced_probability": 0.9,
                 "top_k": [{"label": label, "probability": 0.9}], "weight": 20.0}
            )  # fmt: skip
        rotation = None
        if truth.get("rotation") is not None:
            degrees = (truth["rotation"] + self.rotation_offset.get(name, 0.0)) % 360
            rotation = {"degrees": degrees, "bin": None, "bin_width_degrees": None, "probability": None}
        cls = self.wrong_class.get(name, truth["class"])
        return {
            "model": {"name": "truth", "version": "1"},
            "objects": [
                {"segment_ids": [p["segment_id"] for p in parts], "rotation": rotation, "parts": parts,
                 "bbox": [0, 0, 10, 10], "centroid_m": None,
                 "object_class": {"label": cls, "probability": 1.0, "votes": {cls: 1.0}}}
            ],
            "timings_ms": {"model": 0.1},
        }  # fmt: skip


def _backend(*servers, urls=None, retries=0) -> HttpBackend:
    urls = urls or [f"http://fake-{k}" for k in range(len(servers))]
    transports = {u: httpx.MockTransport(s) for u, s in zip(urls, servers, strict=True)}
    return HttpBackend(urls, retries=retries, backoff=0.0, transports=transports)


def _run(folder: Path, out: Path, backend, concurrency: int = 4, visualize=None):
    async def go():
        try:
            return await run_batch(list_frames(folder), out, backend, concurrency, visualize, QUIET, False)
        finally:
            await backend.aclose()

    return asyncio.run(go())


def test_accuracy_report_numbers_on_known_mistakes(tmp_path):
    folder = copy_frames(tmp_path / "frames")
    rotations = dict(zip(SAMPLE_NAMES, (10.0, 100.0, 200.0, 300.0, 350.0), strict=True))
    offsets = dict(zip(SAMPLE_NAMES, (0.0, 5.0, -20.0, 40.0, 180.0), strict=True))  # errors 0, 5, 20, 40, 180
    for name, degrees in rotations.items():
        truth = json.loads((folder / f"{name}.truth.json").read_text())
        (folder / f"{name}.truth.json").write_text(json.dumps({**truth, "rotation": degrees}))
    a, b = SAMPLE_NAMES[:2]
    server = TruthServer(
        folder,
        wrong_parts={a: {3: "four_legged.leg"}, b: {1: "chair.seat"}},  # same reduced part "leg"; "seat" is wrong
        wrong_class={b: "four_legged"},
        rotation_offset=offsets,
    )
    out = tmp_path / "out.jsonl"
    summary = _run(folder, out, _backend(server))
    assert (summary.ok, summary.failed, summary.skipped) == (5, 0, 0)
    report = batch_accuracy(list_frames(folder), out)

    assert report["frames"] == 5
    assert report["full_part"]["count"] == 15
    assert report["full_part"]["accuracy"] == pytest.approx(13 / 15)
    assert report["reduced_part"]["accuracy"] == pytest.approx(14 / 15)
    assert report["object_class"]["accuracy"] == pytest.approx(4 / 5)
    rotation = report["rotation"]
    assert rotation["count"] == 5
    assert rotation["mean_error_degrees"] == pytest.approx(49.0)
    assert rotation["auc"] == pytest.approx(1 - 49 / 180)
    assert rotation["share_under_10"] == pytest.approx(2 / 5)
    assert rotation["share_under_25"] == pytest.approx(3 / 5)

    classes = report["confusion"]["object_class"]
    chair, four = classes["labels"].index("chair"), classes["labels"].index("four_legged")
    assert classes["matrix"][chair][chair] == 4 and classes["matrix"][chair][four] == 1
    assert sum(map(sum, classes["matrix"])) == 5
    parts = report["confusion"]["full_part"]
    leg, back = parts["labels"].index("chair.leg"), parts["labels"].index("chair.back")
    assert parts["matrix"][leg][parts["labels"].index("four_legged.leg")] == 1
    assert parts["matrix"][back][parts["labels"].index("chair.seat")] == 1
    reduced = report["confusion"]["reduced_part"]
    assert reduced["matrix"][reduced["labels"].index("leg")][reduced["labels"].index("leg")] == 5


def test_concurrency_is_bounded_and_every_frame_is_written_once(tmp_path):
    folder = copy_frames(tmp_path / "frames", copies=4)  # 20 frames
    server = TruthServer(folder, delay_s=0.02)
    out = tmp_path / "out.jsonl"
    summary = _run(folder, out, _backend(server), concurrency=3)
    assert summary.ok == 20 and server.max_in_flight == 3
    lines = [json.loads(line) for line in out.read_text().splitlines()]
    assert sorted(r["frame"] for r in lines) == sorted(f.name for f in list_frames(folder))
    first = lines[0]
    assert set(first) >= {"frame", "objects", "model", "timings_ms"} and first["model"]["name"] == "truth"


def test_least_busy_dispatch_favours_the_faster_service(tmp_path):
    folder = copy_frames(tmp_path / "frames", copies=4)
    fast, slow = TruthServer(folder, delay_s=0.005), TruthServer(folder, delay_s=0.4)  # apart even on a busy host
    summary = _run(folder, tmp_path / "out.jsonl", _backend(fast, slow), concurrency=2)
    assert summary.ok == 20
    assert len(slow.served) >= 1 and len(fast.served) >= 2 * len(slow.served)  # round-robin: 10 each


def test_a_frame_is_moved_to_another_service_when_one_is_down(tmp_path):
    folder = copy_frames(tmp_path / "frames")

    def down(request: httpx.Request) -> httpx.Response:
        raise httpx.ConnectError("connection refused")

    alive = TruthServer(folder)
    summary = _run(folder, tmp_path / "out.jsonl", _backend(down, alive, retries=1), concurrency=2)
    assert (summary.ok, summary.failed) == (5, 0) and sorted(alive.served) == SAMPLE_NAMES


def test_failing_frames_are_recorded_and_resume_retries_only_them(tmp_path):
    folder = copy_frames(tmp_path / "frames")
    bad, good = SAMPLE_NAMES[1], SAMPLE_NAMES[0]
    depth_png = (folder / f"{bad}.depth.png").read_bytes()
    (folder / f"{bad}.depth.png").write_bytes(b"not a png at all")
    (folder / f"{good}.json").write_text('{"fx": 525, "colour": "red"}')  # unknown option: refused locally

    def refuse_corrupt(request: httpx.Request) -> httpx.Response:
        files, _ = parse_multipart(request)
        if not files["depth"].startswith(b"\x89PNG"):
            return httpx.Response(422, json={"error": {"field": "depth", "message": "is not a PNG file"}})
        return httpx.Response(200, json=server.answer(server.names[hashlib.sha1(files["rgb"]).hexdigest()]))

    server = TruthServer(folder)
    out = tmp_path / "out.jsonl"
    summary = _run(folder, out, _backend(refuse_corrupt))
    assert (summary.ok, summary.failed, summary.skipped) == (3, 2, 0)
    results = read_results(out)
    assert results[bad]["error"] == {"status": 422, "field": "depth", "message": "is not a PNG file"}
    assert results[good]["error"]["status"] is None and results[good]["error"]["field"] == "options"
    assert "colour" in results[good]["error"]["message"]
    assert done_frames(out) == set(SAMPLE_NAMES) - {bad, good}

    (folder / f"{bad}.depth.png").write_bytes(depth_png)
    (folder / f"{good}.json").write_text('{"fx": 525}')
    with out.open("a") as fh:
        fh.write('{"frame": "cut-by-a-cr')  # a line cut by a crash: ignored, and the next run starts a new line
    server = TruthServer(folder)
    summary = _run(folder, out, _backend(server))
    assert (summary.ok, summary.failed, summary.skipped) == (2, 0, 3)
    assert sorted(server.served) == sorted([bad, good])
    assert done_frames(out) == set(SAMPLE_NAMES)
    assert batch_accuracy(list_frames(folder), out)["frames"] == 5  # the report covers both runs
    assert len(out.read_text().splitlines()) == 5 + 2 + 1


def test_offline_cli_writes_results_overlays_and_report(tmp_path, tiny_model_path):
    folder = copy_frames(tmp_path / "frames")
    (folder / f"{SAMPLE_NAMES[2]}.segments.png").write_bytes(b"\x89PNG\r\n\x1a\n corrupt")
    out, report, vis = tmp_path / "out.jsonl", tmp_path / "report.json", tmp_path / "vis"
    args = [str(folder), "--offline", "--model", str(tiny_model_path), "--out", str(out), "--no-progress"]
    result = CliRunner().invoke(app, [*args, "--visualize", str(vis), "--report", str(report), "--concurrency", "2"])
    assert result.exit_code == 1, result.output  # one frame failed
    assert "4 ok, 1 failed, 0 skipped" in result.output
    assert "Object class confusion" in result.output
    results = read_results(out)
    assert results[SAMPLE_NAMES[2]]["error"]["field"] == "segments"
    assert sorted(p.stem for p in vis.glob("*.png")) == sorted(set(SAMPLE_NAMES) - {SAMPLE_NAMES[2]})
    written = json.loads(report.read_text())
    assert written["summary"]["ok"] == 4 and written["accuracy"]["frames"] == 4
    assert written["accuracy"]["full_part"]["count"] == 12

    again = CliRunner().invoke(app, args)  # resume: only the broken frame is tried again, and fails again
    assert again.exit_code == 1 and "0 ok, 1 failed, 4 skipped" in again.output


def test_offline_cli_runs_the_shipped_model_unless_told_otherwise(tmp_path, tiny_model_path, monkeypatch):
    folder = copy_frames(tmp_path / "frames")
    out = str(tmp_path / "out.jsonl")
    monkeypatch.chdir(tmp_path)  # no models/part-perception.onnx here
    refused = CliRunner().invoke(app, [str(folder), "--out", out, "--offline", "--no-progress"])
    assert refused.exit_code == 2 and "--model" in refused.output and "is not here" in refused.output
    assert not Path(out).exists()
    (tmp_path / "models").mkdir()
    shutil.copy(tiny_model_path, tmp_path / "models" / "part-perception.onnx")
    result = CliRunner().invoke(app, [str(folder), "--out", out, "--offline", "--no-progress"])
    assert result.exit_code == 0, result.output
    assert done_frames(Path(out)) == set(SAMPLE_NAMES)


def test_cli_refuses_bad_arguments_and_unready_services(tmp_path):
    runner = CliRunner()
    folder = copy_frames(tmp_path / "frames")
    out = str(tmp_path / "out.jsonl")
    assert runner.invoke(app, [str(folder), "--out", out]).exit_code == 2  # neither --url nor --offline
    assert runner.invoke(app, [str(folder), "--out", out, "--offline", "--url", "http://x"]).exit_code == 2
    assert runner.invoke(app, [str(tmp_path / "none"), "--out", out, "--url", "http://x"]).exit_code == 2
    result = runner.invoke(app, [str(folder), "--out", out, "--url", "http://127.0.0.1:9", "--wait-ready", "0.2"])
    assert result.exit_code == 1 and "none of the services is ready" in result.output
    assert not Path(out).exists()


def test_offline_backend_matches_the_pipeline(tiny_model_path):
    from service.frame_folders import load_request
    from service.model import PartModel
    from service.pipeline import Perceiver
    from tests.conftest import load_sample_frame

    backend = OfflineBackend(tiny_model_path)
    files = next(f for f in list_frames(SAMPLE_FRAMES) if f.name == SAMPLE_NAMES[0])
    response = asyncio.run(backend.perceive(load_request(files)))
    frame, _ = load_sample_frame(SAMPLE_NAMES[0])
    expected = Perceiver(PartModel(tiny_model_path)).perceive(frame)
    assert [p.label for p in response.objects[0].parts] == [p.label for p in expected.objects[0].parts]
    assert response.objects[0].object_class == expected.objects[0].object_class


# --- a started part-serve process ---------------------------------------------------------------------------------


def test_frames_without_masks_are_sent_mask_free_and_drawn_with_the_services_segmentation(tmp_path, served_url):
    from tests.conftest import SHARED

    real = SHARED / "data" / "real"
    folder = tmp_path / "frames"
    folder.mkdir()
    for suffix in (".rgb.png", ".depth.png", ".json"):
        shutil.copy(real / f"mosd-learn40{suffix}", folder / f"mosd-learn40{suffix}")
    summary = _run(folder, tmp_path / "out.jsonl", HttpBackend([served_url]), visualize=tmp_path / "overlays")
    assert summary.ok == 1
    record = read_results(tmp_path / "out.jsonl")["mosd-learn40"]
    assert record["segmentation"]["encoding"] == "png16" and record["objects"]
    assert all(len(o["bbox"]) == 4 for o in record["objects"])
    assert (tmp_path / "overlays" / "mosd-learn40.png").is_file()


def test_sync_client_against_part_serve(served_url):
    from service.client import PerceptionClient, PerceptionError
    from tests.conftest import load_sample_frame

    frame, _ = load_sample_frame(SAMPLE_NAMES[0])
    with PerceptionClient(served_url, timeout=30) as client:
        assert client.ready() and client.model_info()["name"] == "tiny-fixture"
        response = client.perceive(frame.intensity, frame.depth, frame.segments.astype("uint16"), top_k=1)
        with pytest.raises(PerceptionError) as info:
            client.perceive(frame.intensity, frame.depth, frame.segments.astype("uint16"), depth_scale=0)
    assert [p.segment_id for p in response.objects[0].parts] == [1, 2, 3]
    assert all(len(p.top_k) == 1 for p in response.objects[0].parts)
    assert (info.value.status, info.value.field) == (422, "options.depth_scale")


def test_http_and_offline_modes_give_the_same_labels(served_url, tiny_model_path, tmp_path):
    runner = CliRunner()
    http_out, offline_out = tmp_path / "http.jsonl", tmp_path / "offline.jsonl"
    common = [str(SAMPLE_FRAMES), "--no-progress", "--out"]
    http = runner.invoke(app, [*common, str(http_out), "--url", served_url, "--url", served_url + "/"])
    assert http.exit_code == 0, http.output
    offline = runner.invoke(app, [*common, str(offline_out), "--offline", "--model", str(tiny_model_path)])
    assert offline.exit_code == 0, offline.output
    via_http, in_process = read_results(http_out), read_results(offline_out)
    assert sorted(via_http) == sorted(in_process) == SAMPLE_NAMES

    def answers(record):
        labels = [[(p["segment_id"], p["label"]) for p in o["parts"]] for o in record["objects"]]
        rest = [(o["object_class"]["label"], round(o["rotation"]["degrees"], 3)) for o in record["objects"]]
        return labels, rest

    for name in SAMPLE_NAMES:
        assert answers(via_http[name]) == answers(in_process[name]), name
