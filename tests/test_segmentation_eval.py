"""``part-train evaluate --segmentation auto``: room and single-object frames sent without masks, scored against
their per-pixel truth (the render's ``NAME.instances.png`` and ``NAME.parts.png``)."""

from __future__ import annotations

import dataclasses

import pytest

from training import data_engine
from training.segmentation_eval import evaluate_mask_free, format_summary

ROOM = data_engine.Settings(
    seed=2, counts={"train": 0, "val": 0, "test": 3}, shard_size=3, scenes_kind="room", instances_per_kind=10
)
SINGLE = data_engine.Settings(seed=3, counts={"train": 0, "val": 0, "test": 3}, classes=("chair", "vase"), shard_size=3)


CLEAN = dataclasses.replace(SINGLE, segmenter=data_engine.SegmenterConfig.clean(mask_invalid_depth=True))


@pytest.mark.parametrize("settings", [ROOM, SINGLE, CLEAN], ids=["room", "single", "single-clean-segments"])
def test_frames_without_masks_are_scored_against_their_truth(tmp_path, tiny_model_path, settings):
    data_engine.generate(tmp_path, settings, workers=1, frames=True, progress=False)
    summary = evaluate_mask_free(tiny_model_path, tmp_path / "frames")
    assert summary["objects"] >= 3  # every scene has at least one object of pixels enough to be found
    for key in ("recall", "precision", "part_pixels"):
        assert 0.0 <= summary[key] <= 1.0
    assert summary["recall"] > 0  # the segmenter finds some of them
    assert summary["segment_ms_median"] > 0
    per_class = summary["per_class"]  # per truth class: found, and every answer given to the found ones
    assert sum(c["objects"] for c in per_class.values()) == summary["objects"]
    assert sum(c["found"] for c in per_class.values()) == round(summary["recall"] * summary["objects"])
    assert all(sum(c["answers"].values()) == c["found"] >= c["right"] for c in per_class.values())
    # every truth object not found has its reason, every unmatched prediction what it lies on
    assert sum(summary["missed"].values()) == summary["objects"] - round(summary["recall"] * summary["objects"])
    assert set(summary["missed"]) <= {"not covered", "merged", "split"}
    assert set(summary["unmatched"]) <= {"fragment", "support or background", "across objects"}
    assert summary["part_pixels"] <= summary["part_pixels_bound"] + 1e-9  # no labelling beats the majority one
    assert summary["part_pixels_bound"] <= summary["part_pixels_covered"] <= 1.0
    # over what the sensor measured: segments hold only pixels with a depth reading, so every right pixel has one
    assert 0.0 <= summary["part_pixels_unmeasured"] < 1.0
    measured_share = 1.0 - summary["part_pixels_unmeasured"]
    assert summary["part_pixels_measured"] * measured_share == pytest.approx(summary["part_pixels"], abs=1e-9)
    assert 0.0 < summary["recall_measured"] <= 1.0 and 0.0 < summary["precision_measured"] <= 1.0
    assert "over what the sensor measured" in format_summary("x", summary)
    assert "| truth class |" in format_summary("x", summary)
    assert "where the misses are" in format_summary("x", summary)
    assert "objects found" in format_summary("x", summary)
