"""training/quick_recipe.sh end to end at a tiny size: data, training, curves, export into the run folder, report."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from service.model import PartModel

ROOT = Path(__file__).resolve().parents[1]


def test_quick_recipe_runs_end_to_end(tmp_path):
    shipped = (ROOT / "models" / "part-perception.onnx").read_bytes()
    env = os.environ | {
        "PY": sys.executable,
        "SCENES": "6",
        "EPOCHS": "1",
        "WORKERS": "1",
        "TRAIN_MIN": "5",
        "DATA": str(tmp_path / "data"),
        "RUN": str(tmp_path / "run"),
        "TRAIN_ARGS": "--conv-channels 4,8 --hidden 32 --batch-size 32 --stat-samples 100 --threads 1",
    }
    done = subprocess.run(["bash", "training/quick_recipe.sh"], cwd=ROOT, env=env, capture_output=True, text=True)
    assert done.returncode == 0, done.stdout + done.stderr
    run = tmp_path / "run"
    model = PartModel(run / "part-perception.onnx")
    assert model.metadata.version == "0.0.0-quick"
    assert (run / "curves.png").read_bytes()[:4] == b"\x89PNG"
    assert "full part" in (run / "eval" / "report.md").read_text().lower()
    assert f"serve it: part-serve --model {run / 'part-perception.onnx'}" in done.stdout
    assert (ROOT / "models" / "part-perception.onnx").read_bytes() == shipped  # the shipped model is left alone
