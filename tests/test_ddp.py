"""Data-parallel training: ``torchrun --nproc_per_node 2`` on CPU (gloo) ends with identical weights on both ranks."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

from tests.test_train import write_synthetic_shards
from training.export import load_checkpoint
from training.train import read_checkpoint, weights_sha256

REPO = Path(__file__).resolve().parents[1]


def test_two_processes_end_with_identical_weights(tmp_path):
    data = write_synthetic_shards(tmp_path / "data", {"train": 40, "val": 10})
    out = tmp_path / "run"
    cmd = [
        sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
        "-m", "training.cli", "train", "--data", str(data), "--out", str(out), "--epochs", "1",
        "--batch-size", "16", "--threads", "1", "--conv-channels", "4,8", "--hidden", "32",
    ]  # fmt: skip
    env = os.environ | {"OMP_NUM_THREADS": "1", "PYTHONPATH": str(REPO)}
    proc = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-4000:]
    done = {}
    for line in proc.stdout.splitlines():
        if " done: " in line:
            summary = json.loads(line.split(" done: ", 1)[1])
            done[summary["rank"]] = summary
    assert set(done) == {0, 1} and all(s["world_size"] == 2 for s in done.values())
    assert done[0]["weights_sha256"] == done[1]["weights_sha256"]
    # only rank 0 wrote, and what it wrote is the weights both ranks ended with
    state = read_checkpoint(out / "ckpt.pt")
    net, _ = load_checkpoint(out / "ckpt.pt", weights="model")
    assert weights_sha256(net) == done[0]["weights_sha256"]
    assert state["epoch"] == 1 and len((out / "log.jsonl").read_text().splitlines()) == 1
