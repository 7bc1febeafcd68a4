"""Training and serving see the same network inputs.

A frame the data engine wrote (``part-train generate --frames``), read back by the frame-folder reader
(``service.frame_folders``) and run through the pipeline (``service.pipeline.Perceiver.perceive``: decoding,
preprocess, crops and inputs), must give the model the inputs the engine stored for that scene in its shard
(``training.part_dataset.PartsDataset``), up to the float16 the shards store their dense channels in.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from service.crops import CHANNELS
from service.frame_folders import encoded_frame, list_frames, load_request
from service.model import PartModel
from service.pipeline import Perceiver
from tests.fixture_model import build_tiny_model
from training.cli import app
from training.part_dataset import PartsDataset

#: Float16 storage of the shards' dense channels (intensity, depth in metres, normals), in the channels' own
#: units: half a float16 step is 4.9e-4 below 2 and 9.8e-4 from 2 to 4 (metres of depth).
TOLERANCE = 1e-3


@pytest.fixture(scope="module")
def generated(tmp_path_factory):
    out = tmp_path_factory.mktemp("parity") / "data"
    args = ["generate", "--out", str(out), "--scenes", "3", "--val-scenes", "1", "--test-scenes", "1", "--seed", "5"]
    result = CliRunner().invoke(app, [*args, "--workers", "1", "--frames", "--no-progress"])
    assert result.exit_code == 0, result.output
    return out


def test_served_inputs_equal_the_stored_shard(generated, tmp_path):
    ds = PartsDataset.from_dir(generated, "train", CHANNELS)
    mean, scale = ds.statistics(samples=200)
    ds.mean, ds.scale = mean, scale
    overrides = {"mean": json.dumps(mean.tolist()), "scale": json.dumps(scale.tolist())}
    perceiver = Perceiver(PartModel(build_tiny_model(tmp_path / "m.onnx", metadata_overrides=overrides)))
    assert perceiver.meta.mean == pytest.approx(mean.tolist())

    prepared, served = [], []
    serve_preprocess, serve_predict = perceiver.preprocess, perceiver.model.predict
    perceiver.preprocess = lambda *args: prepared.append(serve_preprocess(*args)) or prepared[-1]
    perceiver.model.predict = lambda inputs: served.append(inputs) or serve_predict(inputs)

    frames = [f for f in list_frames(generated / "frames") if f.name.startswith("train-")]
    assert len(frames) == 3
    compared, worst = 0, 0.0
    for files in frames:
        prepared.clear(), served.clear()
        perceiver.perceive(encoded_frame(load_request(files)))
        inputs = np.concatenate(served)
        row_of = {p.segment_id: p.row for obj in prepared[0].objects for p in obj.parts if p.row is not None}
        scene = int(files.name.split("-")[1])
        stored = {int(ds.segment_id[r]): r for r in np.flatnonzero(ds.scene == scene)}
        assert row_of and set(row_of) <= set(stored), files.name
        for segment_id, row in row_of.items():
            expected, got = ds.inputs(np.array([stored[segment_id]]))[0], inputs[row]
            assert got.shape == expected.shape
            mask = CHANNELS.index("mask")
            assert np.array_equal(got[mask], expected[mask]), (files.name, segment_id)
            # undo the normalisation: compare in the channels' own units (float16 storage tolerance)
            worst = max(worst, float((np.abs(got - expected) * scale[:, None, None]).max()))
            compared += 1
    assert compared >= 3
    assert worst < TOLERANCE, f"served and stored inputs differ by up to {worst:.2e}"
