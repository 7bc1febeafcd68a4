"""Shared fixtures: the tiny ONNX model, the shared sample data, frame loading."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from service.camera import Intrinsics
from service.pipeline import Frame
from tests.fixture_model import build_tiny_model

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"
SAMPLE_FRAMES = SHARED / "data" / "sample-frames"
COSEG_SAMPLE = SHARED / "data" / "coseg-sample"


@pytest.fixture(scope="session")
def tiny_model_path(tmp_path_factory) -> Path:
    return build_tiny_model(tmp_path_factory.mktemp("model") / "tiny.onnx")


def load_sample_frame(name: str) -> tuple[Frame, dict]:
    """A frame of ``shared/data/sample-frames`` (rendered by an independent ray caster) and its truth."""
    rgb = cv2.imread(str(SAMPLE_FRAMES / f"{name}.rgb.png"), cv2.IMREAD_UNCHANGED)
    depth = cv2.imread(str(SAMPLE_FRAMES / f"{name}.depth.png"), cv2.IMREAD_UNCHANGED)
    segments = cv2.imread(str(SAMPLE_FRAMES / f"{name}.segments.png"), cv2.IMREAD_UNCHANGED)
    options = json.loads((SAMPLE_FRAMES / f"{name}.json").read_text())
    truth = json.loads((SAMPLE_FRAMES / f"{name}.truth.json").read_text())
    intensity = cv2.cvtColor(rgb, cv2.COLOR_BGR2GRAY) if rgb.ndim == 3 else rgb
    intr = Intrinsics(**{k: options[k] for k in ("fx", "fy", "cx", "cy")})
    frame = Frame(intensity, depth, segments.astype(np.int32), intr, float(options["depth_scale"]))
    return frame, truth


SAMPLE_NAMES = sorted(p.name.split(".")[0] for p in SAMPLE_FRAMES.glob("*.truth.json"))
