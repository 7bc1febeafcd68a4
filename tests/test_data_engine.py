"""Dataset generation: instance split, determinism across workers/shards, shard contents, frames."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from service.labels import CLASS_INDEX, CLASS_PARTS, CLASSES, FULL_PART_INDEX, FULL_PARTS, FULL_TO_CLASS
from training import data_engine
from training.render import prepare, render, sample_scene
from training.segmenter import SegmenterConfig
from training.shapes import build, catalogue

SMALL = data_engine.Settings(
    seed=3, counts={"train": 6, "val": 2, "test": 2}, classes=("chair", "goblet"), shard_size=3, scenes_per_instance=2
)


def test_default_counts_are_the_papers():
    assert data_engine.default_counts() == {"train": 25_000, "val": 1316, "test": 1000}
    assert data_engine.default_counts(500) == {"train": 500, "val": 26, "test": 20}
    assert data_engine.default_counts(0) == {"train": 0, "val": 0, "test": 0}  # the caller sets the test count


def test_instance_split_is_disjoint_and_per_class():
    split = data_engine.split_instances(data_engine.Settings(seed=1))
    ids = {s: {spec.instance_id for spec in specs} for s, specs in split.items()}
    assert not (ids["train"] & ids["val"]) and not (ids["train"] & ids["test"]) and not (ids["val"] & ids["test"])
    for c in CLASSES:
        per = {s: sum(spec.class_name == c for spec in specs) for s, specs in split.items()}
        assert per == {"train": 91, "val": 5, "test": 24}
    assert split != data_engine.split_instances(data_engine.Settings(seed=2))


def test_scene_instances_are_balanced_over_classes_and_instances():
    settings = data_engine.Settings(seed=0, counts={"train": 800, "val": 8, "test": 8})
    specs = data_engine.scene_instances(settings, "train", data_engine.split_instances(settings)["train"])
    classes = [s.class_name for s in specs]
    assert all(classes.count(c) == 100 for c in CLASSES)
    chairs = [s.instance_id for s in specs if s.class_name == "chair"]
    assert max(chairs.count(i) for i in set(chairs)) <= 2 * settings.scenes_per_instance
    assert data_engine.scene_seed(0, "train", 5) != data_engine.scene_seed(0, "val", 5)


@pytest.fixture(scope="module")
def small_dataset(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("ds") / "one"
    manifest = data_engine.generate(out, SMALL, workers=1, frames=True, progress=False)
    assert manifest is not None
    return out


def test_same_seed_gives_identical_bytes_whatever_the_sharding(small_dataset, tmp_path):
    other = tmp_path / "sharded"
    assert data_engine.generate(other, SMALL, workers=1, shard=(1, 2), progress=False) is None
    manifest = data_engine.generate(other, SMALL, workers=1, shard=(0, 2), progress=False)
    first = json.loads((small_dataset / "manifest.json").read_text())
    assert manifest["data_hash"] == first["data_hash"]
    for path in sorted((small_dataset / "shards").glob("*.npz")):
        assert path.read_bytes() == (other / "shards" / path.name).read_bytes()
    # Resuming skips complete shards; other settings are refused.
    assert data_engine.generate(other, SMALL, workers=1, progress=False)["data_hash"] == first["data_hash"]
    with pytest.raises(ValueError, match="other settings"):
        data_engine.generate(other, data_engine.Settings(seed=4, counts=SMALL.counts), progress=False)


def test_manifest_and_split_arrays(small_dataset):
    manifest = json.loads((small_dataset / "manifest.json").read_text())
    assert manifest["counts"] == SMALL.counts and manifest["seed"] == 3
    assert not set(manifest["instances"]["train"]) & set(manifest["instances"]["test"])
    train = data_engine.load_split(small_dataset, "train")
    s, p = len(train["scene_class"]), len(train["part_label"])
    assert s == 6 and train["dense"].shape == (6, 5, 96, 96) and train["dense"].dtype == np.float16
    assert train["object_mask"].shape == (6, 96, 96) and train["part_masks"].shape == (p, 96, 96)
    assert train["part_scene"].min() == 0 and train["part_scene"].max() == s - 1
    # Every part label belongs to its scene's class; the instances are train instances.
    part_class = np.asarray(FULL_TO_CLASS)[train["part_label"]]
    assert np.array_equal(part_class, train["scene_class"][train["part_scene"]])
    assert set(train["scene_instance"]) <= set(manifest["instances"]["train"])
    assert (train["part_pixels"] > 0).all() and ((train["scene_rotation"] >= 0) & (train["scene_rotation"] < 360)).all()
    assert np.all(train["part_masks"].any(axis=(1, 2)))
    intensity = train["dense"][:, 0].astype(np.float32)
    assert intensity.min() >= 0 and intensity.max() <= 1 and intensity.std() > 0.05


def test_frames_match_the_shards(small_dataset):
    frames = small_dataset / "frames"
    train = data_engine.load_split(small_dataset, "train")
    for index in (0, 4):
        name = f"train-{index:06d}"
        segments = cv2.imread(str(frames / f"{name}.segments.png"), cv2.IMREAD_UNCHANGED)
        depth = cv2.imread(str(frames / f"{name}.depth.png"), cv2.IMREAD_UNCHANGED)
        rgb = cv2.imread(str(frames / f"{name}.rgb.png"), cv2.IMREAD_UNCHANGED)
        truth = json.loads((frames / f"{name}.truth.json").read_text())
        options = json.loads((frames / f"{name}.json").read_text())
        assert segments.dtype == np.uint16 and depth.dtype == np.uint16 and rgb.shape == (480, 640, 3)
        assert options == {"fx": 525.0, "fy": 525.0, "cx": 319.5, "cy": 239.5, "depth_scale": 1000}
        assert {int(k) for k in truth["parts"]} == set(np.unique(segments[segments > 0]).tolist())
        assert truth["class"] == CLASSES[train["scene_class"][index]]
        assert truth["instance"] == train["scene_instance"][index]
        assert truth["rotation"] == pytest.approx(train["scene_rotation"][index], abs=1e-3)
        mine = train["part_scene"] == index
        assert {int(k): FULL_PART_INDEX[v] for k, v in truth["parts"].items()} == dict(
            zip(train["part_segment_id"][mine].tolist(), train["part_label"][mine].tolist(), strict=True)
        )
        # The render's per-pixel truth, as room frames have it: the object where it shows, depth or not.
        instances = cv2.imread(str(frames / f"{name}.instances.png"), cv2.IMREAD_UNCHANGED)
        parts = cv2.imread(str(frames / f"{name}.parts.png"), cv2.IMREAD_UNCHANGED)
        assert instances.dtype == np.uint16 and set(np.unique(instances).tolist()) == {0, 1}
        assert np.array_equal(instances > 0, parts > 0) and np.all(instances[segments > 0] == 1)
        own = {FULL_PART_INDEX[f"{truth['class']}.{p}"] + 1 for p in CLASS_PARTS[truth["class"]]}
        assert set(np.unique(parts[parts > 0]).tolist()) <= own


@pytest.mark.parametrize("class_name", CLASSES)
def test_every_class_renders_and_shows_all_its_parts(class_name):
    seen: set[int] = set()
    for spec in catalogue(class_name, 4)[:2]:
        target = prepare(build(spec), spec.instance_id)
        for seed in range(4):
            frame = render(target, sample_scene(target, seed))
            visible = frame.part_index[frame.part_index > 0] - 1
            assert visible.size > 500
            v, u = np.nonzero(frame.part_index)
            assert max(np.ptp(u), np.ptp(v)) >= 80
            seen |= set(np.unique(visible).tolist())
    assert seen == {FULL_PART_INDEX[f"{class_name}.{p}"] for p in CLASS_PARTS[class_name]}
    assert all(FULL_PARTS[i].startswith(class_name) for i in seen) and CLASS_INDEX[class_name] >= 0


def test_make_scene_with_clean_segments_keeps_parts():
    spec = catalogue("chair", 2)[0]
    target = prepare(build(spec), spec.instance_id)
    sample = data_engine.make_scene(target, 11, segmenter=SegmenterConfig.clean(mask_invalid_depth=True))
    assert sorted(sample.labels.values()) == sorted(set(sample.labels.values()))
    assert sample.crop.part_masks.shape[0] == len(sample.labels)
    assert sample.noisy_depth[sample.segments > 0].min() > 0  # segments only where depth was read


def test_coseg_frames(tmp_path):
    coseg = Path(__file__).resolve().parents[2] / "shared" / "data" / "coseg-sample"
    names = data_engine.render_coseg_frames(coseg, tmp_path, "chair", scenes=2, seed=0)
    assert len(names) == 2
    truth = json.loads(Path(f"{names[0]}.truth.json").read_text())
    assert truth["class"] == "chair" and truth["instance"].startswith("coseg/")
    assert set(truth["parts"].values()) <= {"chair.leg", "chair.seat", "chair.back"}


def test_a_generating_process_runs_blas_on_one_thread():
    """Idle BLAS threads spin on the cores the other workers need: each generating process keeps one."""
    code = (
        "from threadpoolctl import threadpool_info\n"
        "from training import data_engine\n"
        "blas = lambda: sorted({p['num_threads'] for p in threadpool_info() if p['user_api'] == 'blas'})\n"
        "before = blas()\n"
        "data_engine._worker_init()\n"
        "print(before, blas())\n"
    )
    env = {k: v for k, v in os.environ.items() if not k.endswith("_NUM_THREADS")} | {"OPENBLAS_NUM_THREADS": "2"}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True)
    assert out.stdout.strip() == "[2] [1]"
