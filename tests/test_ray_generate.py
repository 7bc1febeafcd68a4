"""``part-train generate --engine ray`` on a real local Ray (2 CPUs): the same shard bytes and data hash as the
local run for the same seed, the manifest once all shards are in, resume, other settings refused."""

from __future__ import annotations

import json

import pytest

ray = pytest.importorskip("ray")
pytestmark = pytest.mark.usefixtures("local_ray")

from tests.test_data_engine import SMALL  # noqa: E402
from training import data_engine  # noqa: E402
from training.ray_generate import generate_ray  # noqa: E402


def test_ray_shards_are_the_local_bytes(tmp_path):
    local = data_engine.generate(tmp_path / "local", SMALL, workers=1, progress=False)
    out = tmp_path / "ray"
    manifest = generate_ray(out, SMALL)
    assert manifest["data_hash"] == local["data_hash"]
    assert json.loads((out / "manifest.json").read_text()) == json.loads(json.dumps(manifest))
    for path in sorted((tmp_path / "local" / "shards").glob("*.npz")):
        assert path.read_bytes() == (out / "shards" / path.name).read_bytes()
    # Resume: a lost shard is made again, the same bytes.
    (out / "shards" / "train-00001.npz").unlink()
    assert generate_ray(out, SMALL)["data_hash"] == local["data_hash"]
    with pytest.raises(ValueError, match="other settings"):
        generate_ray(out, data_engine.Settings(seed=4, counts=SMALL.counts))
