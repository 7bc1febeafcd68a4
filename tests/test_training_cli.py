"""``part-train``: options derived from TrainConfig, generate's modes refusing options they ignore, one-line errors."""

from __future__ import annotations

import dataclasses
import json
import typing

import pytest
from typer.testing import CliRunner

import training.train
from tests.test_train import write_synthetic_shards
from training.cli import app
from training.config import TrainConfig

runner = CliRunner()
#: Non-default values of the string fields that must be one of a few choices.
_CHOICES = {"rotation_mode": "regression", "optimizer": "sgd", "out": "runs/elsewhere", "taxonomy": "closed"}
#: Non-default tuple values (a tuple field without one here gets ``("x",)``, a one-item list).
_TUPLES = {"inputs": ("mask", "depth"), "heads": ("full_part", "rotation"), "conv_channels": (8, 12)}


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    return write_synthetic_shards(tmp_path_factory.mktemp("data"), {"train": 4, "val": 2, "test": 2})


@pytest.fixture
def captured(monkeypatch) -> list[TrainConfig]:
    """The TrainConfig ``part-train train`` builds, captured instead of training."""
    configs: list[TrainConfig] = []
    monkeypatch.setattr(training.train, "train", lambda cfg, resume=False: configs.append(cfg))
    return configs


def _fields(cfg: TrainConfig) -> dict:
    return {k: v for k, v in dataclasses.asdict(cfg).items() if k != "command"}


def _other_value(name: str, kind, default):
    """A valid value of the field other than its default, and how it is written on the command line."""
    if name in _CHOICES:
        return _CHOICES[name], _CHOICES[name]
    if typing.get_origin(kind) is tuple:
        value = _TUPLES.get(name, ("x",))
        return value, ",".join(map(str, value))
    if kind is bool:  # a flag: given, it is the other value
        return not default, ""
    base = typing.get_args(kind)[0] if default is None else kind
    if default is None:
        return base(3), str(base(3))
    value = (2 * default or 1) if base is int else default + 0.25
    return value, str(value)


def test_every_config_field_is_an_option_with_its_default(data, captured):
    result = runner.invoke(app, ["train", "--data", str(data)])
    assert result.exit_code == 0, result.output
    assert _fields(captured[0]) == _fields(TrainConfig(data=str(data)))
    assert captured[0].command.startswith("part-train ")


def test_every_config_field_reaches_the_config(data, captured):
    kinds = typing.get_type_hints(TrainConfig)
    args, expected = ["train", "--data", str(data)], {"data": str(data)}
    for f in dataclasses.fields(TrainConfig):
        if f.name in ("data", "command"):
            continue
        value, text = _other_value(f.name, kinds[f.name], f.default)
        if f.name.endswith("_data"):  # more dataset folders: they must hold data
            value, text = (str(data),), str(data)
        if f.name == "init_from":  # a file the command checks exists (it is read only when training)
            value = text = str(data / "manifest.json")
        assert value != f.default, f.name
        args += ["--" + f.name.replace("_", "-")] + ([] if kinds[f.name] is bool else [text])
        expected[f.name] = value
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    assert _fields(captured[0]) == expected
    # the five settings that had no option before
    for name in ("momentum", "weight_decay", "plateau_patience", "plateau_factor", "stat_samples"):
        assert getattr(captured[0], name) == expected[name] != getattr(TrainConfig(data="x"), name)


def test_bad_training_settings_are_one_line(data):
    result = runner.invoke(app, ["train", "--data", str(data), "--optimizer", "rmsprop"])
    assert result.exit_code == 1 and "optimizer must be 'adam' or 'sgd'" in result.output
    assert "Traceback" not in result.output and len(result.output.strip().splitlines()) == 1


@pytest.mark.parametrize(
    ("args", "flag"),
    [
        (["--coseg", "COSEG", "--frames"], "--frames"),
        (["--coseg", "COSEG", "--workers", "1"], "--workers"),
        (["--coseg", "COSEG", "--test-scenes", "3"], "--test-scenes"),
        (["--finalize", "--seed", "1"], "--seed"),
        (["--finalize", "--no-progress"], "--progress/--no-progress"),
        (["--scenes", "10", "--class", "lamp"], "--class"),
    ],
)
def test_generate_refuses_options_its_mode_does_not_read(tmp_path, args, flag):
    result = runner.invoke(app, ["generate", "--out", str(tmp_path / "d"), *args])
    assert result.exit_code == 2, result.output
    line = result.output.strip()
    assert len(line.splitlines()) == 1 and line.startswith(f"Error: {flag} does not apply to")
    assert not (tmp_path / "d").exists()


def test_generate_needs_a_split_to_write(tmp_path):
    result = runner.invoke(app, ["generate", "--out", str(tmp_path / "d"), "--scenes", "0"])
    assert result.exit_code == 2 and "--test-scenes" in result.output


@pytest.mark.parametrize(
    ("command", "says"),
    [
        (["train", "--data", "{missing}"], "run `part-train generate"),
        (["evaluate", "--model", "{missing}/m.onnx", "--data", "{data}"], "model not found"),
        (["evaluate", "--model", "{model}", "--data", "{missing}"], "run `part-train generate"),
        (["export", "--checkpoint", "{missing}/ckpt.pt", "--version", "1"], "checkpoint not found"),
        (["curves", "--run", "{missing}"], "not a training run folder"),
    ],
)
def test_missing_inputs_are_one_clear_line(tmp_path, data, command, says):
    model = tmp_path / "m.onnx"
    model.write_bytes(b"not checked before the data")
    args = [a.format(missing=tmp_path / "nothing", data=data, model=model) for a in command]
    result = runner.invoke(app, args)
    assert result.exit_code == 1, result.output
    lines = result.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("Error: ") and "Traceback" not in result.output
    assert says in lines[0]


def test_curves_are_redrawn_from_a_log(tmp_path):
    records = [
        {"epoch": e, "train_loss": 3 - e, "val_loss": 3.2 - e, "train_full_part": 0.2 * e, "val_full_part": 0.2 * e}
        for e in (1, 2)
    ]
    (tmp_path / "log.jsonl").write_text("".join(json.dumps(r) + "\n" for r in records))
    result = runner.invoke(app, ["curves", "--run", str(tmp_path)])
    assert result.exit_code == 0 and "2 epochs" in result.output
    assert (tmp_path / "curves.png").read_bytes()[:4] == b"\x89PNG"
