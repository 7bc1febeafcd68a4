"""``part-serve``'s flags and ``PART_*`` variables come from one source (``Settings``) and reach the workers."""

from __future__ import annotations

import os

import cv2
import pytest
from typer.testing import CliRunner

from service.api import cli
from service.api.settings import Settings, env_name
from service.api.state import ServiceState

#: A valid non-default value of every settings field, as text.
OTHER_VALUES = {
    "host": "0.0.0.0",
    "port": "8123",
    "workers": "2",
    "max_batch": "17",
    "max_delay_ms": "2.5",
    "max_body_mb": "7.5",
    "max_pixels": "1000000",
    "max_segments": "100",
    "max_segments_per_object": "20",
    "max_in_flight": "3",
    "max_queue": "5",
    "request_timeout_ms": "250.0",
    "max_hold_s": "0.5",
    "threads": "1",
    "preprocess_threads": "4",
    "perceive_processes": "2",
    "opencv_threads": "2",
    "log_level": "warning",
    "shutdown_timeout_s": "5.0",
}


@pytest.fixture
def started(monkeypatch, tiny_model_path):
    """Run ``part-serve`` with uvicorn replaced: returns the environment the workers would start with."""
    seen = {}

    def fake_run(*args, **kwargs):
        seen.update(os.environ)

    monkeypatch.setattr("uvicorn.run", fake_run)
    for name in Settings.model_fields:
        monkeypatch.delenv(env_name(name), raising=False)

    def run(args: list[str], env: dict[str, str]) -> dict[str, str]:
        seen.clear()
        result = CliRunner().invoke(cli.app, ["--model", str(tiny_model_path), *args], env=env)
        assert result.exit_code == 0, result.output
        for key in seen:  # the CLI writes the settings into os.environ for the workers; undo it
            if key.startswith("PART_"):
                monkeypatch.delenv(key, raising=False)
        return dict(seen)

    return run


def test_every_setting_has_a_flag_with_its_default():
    params = {p.name: p for p in cli.app.registered_callback.callback.__signature__.parameters.values()}
    for name, field in Settings.model_fields.items():
        assert name in params, f"no flag for {name}"
        assert params[name].default == field.default
    assert set(OTHER_VALUES) == set(Settings.model_fields) - {"model"}


@pytest.mark.parametrize("name", sorted(OTHER_VALUES))
def test_every_environment_variable_reaches_the_workers(started, name):
    env = started([], {env_name(name): OTHER_VALUES[name]})
    worker = Settings.from_env(env)
    assert str(getattr(worker, name)) == str(Settings.model_validate({name: OTHER_VALUES[name]}).__dict__[name])
    assert getattr(worker, name) != Settings.model_fields[name].default


@pytest.mark.parametrize("name", sorted(OTHER_VALUES))
def test_every_flag_reaches_the_workers_and_beats_the_environment(started, name):
    flag = "--" + name.replace("_", "-")
    env = started([flag, OTHER_VALUES[name]], {env_name(name): str(Settings.model_fields[name].default)})
    assert getattr(Settings.from_env(env), name) == getattr(Settings.model_validate({name: OTHER_VALUES[name]}), name)


def test_a_bad_value_is_refused_naming_the_variable(tiny_model_path):
    result = CliRunner().invoke(cli.app, ["--model", str(tiny_model_path), "--max-queue", "-1"])
    assert result.exit_code != 0
    assert "PART_MAX_QUEUE" in result.output


def test_the_service_sets_opencv_threads_when_it_starts_its_pool():
    """``opencv_threads`` reaches OpenCV (a process-wide setting); 0 gives OpenCV's default back."""
    before = cv2.getNumThreads()
    cv2.setNumThreads(-1)
    default = cv2.getNumThreads()
    try:
        for threads, expected in ((1, 1), (3, 3), (0, default)):
            state = ServiceState(Settings(opencv_threads=threads))
            assert state.executor is state.executor
            assert cv2.getNumThreads() == expected
            state.close()
    finally:
        cv2.setNumThreads(before)
