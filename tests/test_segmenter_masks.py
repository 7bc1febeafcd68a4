"""Rows from the bottom-up segmenter (training.segmenter_masks): off, the data stay byte-identical; on, segmenter
rows follow the corrupted-truth rows, their labels are the majority truth part of each segment (checked against
the per-pixel truth), purity lies in (0, 1], unmatched objects are unknown rows in rooms, and a seed gives the
same bytes."""

from __future__ import annotations

import dataclasses
import json

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from service.camera import Intrinsics, depth_to_metres
from service.crops import crop_object
from service.labels import CLASS_INDEX, CLASSES, UNKNOWN
from service.segmentation import SegmenterParams, segment_frame
from tests.test_rooms import SINGLE, SINGLE_HASHES  # the single-object settings and data it pins
from training import data_engine
from training.segmenter_masks import MASK_FROM_SEGMENTER, MASK_FROM_TRUTH, UNKNOWN_PART, segmenter_objects

SINGLE_ON = dataclasses.replace(SINGLE, segmenter_masks=SegmenterParams())
#: Every object the rules and the merge find, without the objectness: some match no truth object.
ALL_OBJECTS = SegmenterParams(min_object_probability=0)
ROOM_ON = data_engine.Settings(
    seed=2,
    counts={"train": 3, "val": 0, "test": 0},
    shard_size=3,
    scenes_kind="room",
    instances_per_kind=10,
    segmenter_masks=ALL_OBJECTS,
)
_TRUTH_KEYS = ("dense", "object_mask", "part_masks", "part_label", "part_segment_id", "part_pixels", "scene_class")


@pytest.fixture(scope="module")
def single_off(tmp_path_factory):
    out = tmp_path_factory.mktemp("single_off")
    return out, data_engine.generate(out, SINGLE, workers=1, progress=False)


@pytest.fixture(scope="module")
def single_on(tmp_path_factory):
    out = tmp_path_factory.mktemp("single_on")
    return out, data_engine.generate(out, SINGLE_ON, workers=1, progress=False)


@pytest.fixture(scope="module")
def room_on(tmp_path_factory):
    out = tmp_path_factory.mktemp("room_on")
    return out, data_engine.generate(out, ROOM_ON, workers=1, frames=True, progress=False)


def _majority(segments: np.ndarray, sid: int, truth: np.ndarray) -> tuple[int, float, int]:
    values = truth[segments == sid]
    counts = np.bincount(values)
    return int(counts.argmax()), float(counts.max() / values.size), int(values.size)


def _part_truth(part_index: np.ndarray) -> np.ndarray:
    """Per-pixel full part, pixels on no object = unknown (as a rendered part_index or NAME.parts.png gives it)."""
    part = part_index.astype(np.int64) - 1
    return np.where(part < 0, UNKNOWN_PART, part)


def test_option_off_leaves_the_data_and_settings_unchanged(single_off):
    out, manifest = single_off
    assert manifest["data_hash"] in SINGLE_HASHES
    assert "segmenter_masks" not in json.loads((out / "settings.json").read_text())
    assert "row_mask_source" not in data_engine.load_split(out, "train")


def test_segmenter_rows_follow_the_unchanged_truth_rows(single_off, single_on):
    (off, _), (on, manifest) = single_off, single_on
    stored = json.loads((on / "settings.json").read_text())["segmenter_masks"]
    assert stored == manifest["settings"]["segmenter_masks"] == SegmenterParams().to_dict()
    assert data_engine.Settings.from_json(manifest["settings"]) == SINGLE_ON
    pairs = []
    for split in data_engine.SPLITS:
        pairs += zip(data_engine.iter_shards(off, split), data_engine.iter_shards(on, split), strict=True)
    assert len(pairs) == 4
    for before, after in pairs:  # per shard: its corrupted-truth rows, then its segmenter rows
        rows, parts = len(before["scene_class"]), len(before["part_label"])
        source = after["row_mask_source"]
        assert (source[:rows] == MASK_FROM_TRUTH).all() and (source[rows:] == MASK_FROM_SEGMENTER).all()
        for key in _TRUTH_KEYS:
            n = parts if key.startswith("part_") else rows
            assert np.array_equal(after[key][:n], before[key]), key
        assert np.array_equal(after["object_scene"][:rows], np.arange(rows))
        assert ((after["part_purity"] > 0) & (after["part_purity"] <= 1)).all()
        assert ((after["row_purity"] > 0) & (after["row_purity"] <= 1)).all()
        assert len(after["part_purity"]) == len(after["part_label"]) and len(source) == len(after["dense"])
        seg_rows = np.flatnonzero(source == MASK_FROM_SEGMENTER)
        assert seg_rows.size >= 1
        # single-object scenes: every segmenter row is the scene's object (unmatched ones are dropped)
        scenes = after["object_scene"][seg_rows]
        assert np.array_equal(after["scene_class"][seg_rows], after["scene_class"][scenes])
        assert np.array_equal(after["scene_instance"][seg_rows], after["scene_instance"][scenes])


def test_segmenter_labels_are_the_majority_truth_part(single_on):
    out, _ = single_on
    arrays = next(data_engine.iter_shards(out, "train"))  # train scenes 0-2
    spec = data_engine.scene_instances(SINGLE, "train", data_engine.split_instances(SINGLE)["train"])[0]
    sample = data_engine.make_scene(
        data_engine.TargetCache().get(spec), data_engine.scene_seed(SINGLE.seed, "train", 0), with_crop=False
    )
    z = depth_to_metres(sample.noisy_depth)
    seg = segment_frame(z, sample.frame.intrinsics)
    truth = _part_truth(sample.frame.part_index)
    on_object = (sample.frame.part_index > 0).astype(np.int64)
    rows = np.flatnonzero((arrays["row_mask_source"] == MASK_FROM_SEGMENTER) & (arrays["object_scene"] == 0))
    assert rows.size >= 1
    groups = [sorted(g) for g in seg.objects]
    for row in rows:
        parts = np.flatnonzero(arrays["part_scene"] == row)
        ids = arrays["part_segment_id"][parts].tolist()
        assert sorted(ids) in groups
        owner, share, _ = _majority(np.where(np.isin(seg.segments, ids), 1, 0), 1, on_object)
        assert owner == 1 and arrays["row_purity"][row] == pytest.approx(share, abs=1e-6)
        crop = crop_object(sample.frame.intensity, z, seg.segments, ids, sample.frame.intrinsics)
        assert np.array_equal(arrays["dense"][row], crop.dense.astype(np.float16))
        assert np.array_equal(arrays["part_masks"][parts], crop.part_masks)
        for p, sid in zip(parts, ids, strict=True):
            label, purity, pixels = _majority(seg.segments, sid, truth)
            assert arrays["part_label"][p] == label
            assert arrays["part_purity"][p] == pytest.approx(purity, abs=1e-6)
            assert arrays["part_pixels"][p] == pixels


def test_room_rows_match_truth_objects_and_keep_unmatched_as_unknown(room_on):
    out, _ = room_on
    arrays = next(data_engine.iter_shards(out, "train"))
    source = arrays["row_mask_source"]
    unknown = len(CLASSES)
    unmatched = 0
    for scene in range(ROOM_ON.counts["train"]):
        name = out / "frames" / f"train-{scene:06d}"
        options = json.loads(name.with_suffix(".json").read_text())
        intr = Intrinsics(options["fx"], options["fy"], options["cx"], options["cy"])
        depth = cv2.imread(f"{name}.depth.png", cv2.IMREAD_UNCHANGED)
        instances = cv2.imread(f"{name}.instances.png", cv2.IMREAD_UNCHANGED).astype(np.int64)
        parts = _part_truth(cv2.imread(f"{name}.parts.png", cv2.IMREAD_UNCHANGED))
        truth = {o["id"]: o for o in json.loads(name.with_suffix(".truth.json").read_text())["objects"]}
        frame_segments = cv2.imread(f"{name}.segments.png", cv2.IMREAD_UNCHANGED)
        mine = arrays["object_scene"] == scene
        # frames keep the corrupted-truth masks: their segment ids are those of the scene's truth rows
        truth_ids = arrays["part_segment_id"][np.isin(arrays["part_scene"], np.flatnonzero(mine & (source == 0)))]
        assert set(np.unique(frame_segments[frame_segments > 0]).tolist()) == set(truth_ids.tolist())
        seg = segment_frame(depth_to_metres(depth), intr, ALL_OBJECTS)
        for row in np.flatnonzero(mine & (source == MASK_FROM_SEGMENTER)):
            rows_parts = np.flatnonzero(arrays["part_scene"] == row)
            ids = arrays["part_segment_id"][rows_parts].tolist()
            owner, _, _ = _majority(np.where(np.isin(seg.segments, ids), 1, 0), 1, instances)
            assert arrays["object_id"][row] == owner
            if owner == 0:
                unmatched += 1
                assert arrays["scene_class"][row] == unknown and arrays["scene_instance"][row] == ""
                assert arrays["object_visible_fraction"][row] == 1.0 and not arrays["object_cut"][row]
            else:
                expected = truth[owner]["class"]
                assert arrays["scene_class"][row] == (unknown if expected == UNKNOWN else CLASS_INDEX[expected])
                assert arrays["scene_instance"][row] == truth[owner]["instance"]
            assert (arrays["part_class"][rows_parts] == arrays["scene_class"][row]).all()
            for p, sid in zip(rows_parts, ids, strict=True):
                label, purity, _ = _majority(seg.segments, sid, parts)
                assert arrays["part_label"][p] == label
                assert arrays["part_purity"][p] == pytest.approx(purity, abs=1e-6)
    assert unmatched >= 1


def test_unmatched_objects_are_dropped_unless_kept():
    spec = data_engine.scene_instances(SINGLE, "train", data_engine.split_instances(SINGLE)["train"])[1]
    sample = data_engine.make_scene(data_engine.TargetCache().get(spec), 5, with_crop=False)
    frame, z = sample.frame, depth_to_metres(sample.noisy_depth)
    nothing = np.zeros_like(frame.part_index)
    args = (frame.intensity, z, frame.intrinsics, nothing, nothing, SegmenterParams())
    assert segmenter_objects(*args, keep_unmatched=False) == []
    kept = segmenter_objects(*args, keep_unmatched=True)
    assert kept and all(o.object_id == 0 and o.purity == 1.0 for o in kept)
    assert all(set(o.labels.values()) == {UNKNOWN_PART} and set(o.part_purity.values()) == {1.0} for o in kept)
    matched = segmenter_objects(frame.intensity, z, frame.intrinsics, frame.part_index > 0, frame.part_index,
                                SegmenterParams(), keep_unmatched=False)  # fmt: skip
    assert matched and all(o.object_id == 1 for o in matched)


def test_segmenter_rows_are_deterministic(single_on, tmp_path):
    _, manifest = single_on
    other = tmp_path / "sharded"
    assert data_engine.generate(other, SINGLE_ON, workers=1, shard=(1, 2), progress=False) is None
    again = data_engine.generate(other, SINGLE_ON, workers=1, shard=(0, 2), progress=False)
    assert again["data_hash"] == manifest["data_hash"] not in SINGLE_HASHES


def test_cli_flag_stores_the_segmenter_parameters(tmp_path):
    from training.cli import app

    out = tmp_path / "cli"
    args = ["generate", "--out", str(out), "--scenes", "0", "--test-scenes", "1", "--classes", "vase"]
    result = CliRunner().invoke(app, [*args, "--workers", "1", "--no-progress", "--segmenter-masks"])
    assert result.exit_code == 0, result.output
    manifest = json.loads((out / "manifest.json").read_text())
    assert SegmenterParams.from_dict(manifest["settings"]["segmenter_masks"]) == SegmenterParams()
    refused = CliRunner().invoke(app, ["generate", "--out", str(tmp_path / "c"), "--coseg", "x", "--segmenter-masks"])
    assert refused.exit_code == 2


def test_cli_segmenter_params_change_the_stored_parameters_and_bad_ones_are_refused(tmp_path):
    from training.cli import app

    out = tmp_path / "cli"
    args = ["generate", "--out", str(out), "--scenes", "0", "--test-scenes", "1", "--classes", "vase"]
    args += ["--workers", "1", "--no-progress", "--segmenter-masks"]
    result = CliRunner().invoke(app, [*args, "--segmenter-params", '{"concavity_tolerance_deg": 4.0}'])
    assert result.exit_code == 0, result.output
    stored = SegmenterParams.from_dict(json.loads((out / "manifest.json").read_text())["settings"]["segmenter_masks"])
    assert stored == SegmenterParams(concavity_tolerance_deg=4.0)
    for bad in ('{"no_such_parameter": 1}', '{"patch_px": -1}', "[4]", "not json"):
        refused = CliRunner().invoke(app, [*args[:-1], "--out", str(tmp_path / "x"), "--segmenter-masks",
                                           "--segmenter-params", bad])  # fmt: skip
        assert refused.exit_code == 2 and "--segmenter-params" in refused.output, (bad, refused.output)
    without = CliRunner().invoke(app, [*args[:-1], "--segmenter-params", "{}"])
    assert without.exit_code == 2 and "--segmenter-masks" in without.output
