"""Overlay pictures: segment tints, outlines, labels, banner."""

from __future__ import annotations

import itertools

import cv2
import numpy as np
import pytest

from service.labels import CLASS_PARTS, FULL_PARTS
from service.results import PerceptionResponse
from service.visualize import label_colour, render_overlay, write_overlay


def _part(segment_id: int, label: str | None, pixels: int = 100) -> dict:
    return {
        "segment_id": segment_id, "pixels": pixels, "status": "classified" if label else "too_small",
        "reason": None if label else "tiny", "label": label, "probability": 0.75 if label else None,
        "reduced_label": label.split(".")[1] if label else None, "reduced_probability": 0.8 if label else None,
        "top_k": [], "weight": 1.0,
    }  # fmt: skip


def _scene():
    """A 200x300 grey image with a square seat (id 1), a ring-shaped back (id 2) and a sliver (id 3)."""
    intensity = np.full((200, 300), 90, np.uint8)
    segments = np.zeros((200, 300), np.int32)
    segments[120:180, 40:100] = 1
    cv2.circle(segments, (200, 80), 50, 2, thickness=12)  # hollow: its centroid is outside it
    segments[10:12, 280:290] = 3
    response = PerceptionResponse.model_validate(
        {
            "model": {"name": "m", "version": "1"},
            "objects": [
                {
                    "segment_ids": [1, 2, 3],
                    "object_class": {"label": "chair", "probability": 0.9, "votes": {"chair": 0.9}},
                    "rotation": {"degrees": 125.0, "bin": 12, "bin_width_degrees": 10.0, "probability": 0.4},
                    "parts": [_part(1, "chair.seat"), _part(2, "chair.back"), _part(3, None, pixels=20)],
                }
            ],
        }
    )
    return intensity, segments, response


def test_label_colours_are_stable_and_tell_parts_apart():
    colours = [label_colour(p) for p in FULL_PARTS]
    assert len(set(colours)) == len(FULL_PARTS)
    assert colours == [label_colour(p) for p in FULL_PARTS]
    for cls, parts in CLASS_PARTS.items():  # the parts of one object are far apart in colour
        for a, b in itertools.combinations(parts, 2):
            assert np.abs(np.subtract(label_colour(f"{cls}.{a}"), label_colour(f"{cls}.{b}"))).sum() > 100
    assert label_colour(None) == (128, 128, 128)


def test_overlay_tints_segments_outlines_them_and_labels_them():
    intensity, segments, response = _scene()
    image = render_overlay(intensity, segments, response)
    assert image.shape == (200, 300, 3) and image.dtype == np.uint8

    background = image[100, 10]
    assert tuple(background) == (90, 90, 90)  # untouched away from segments and text
    seat = image[125:135, 45:55].reshape(-1, 3).mean(axis=0)  # a corner, away from the label text
    expected = 0.45 * np.array(label_colour("chair.seat")) + 0.55 * 90
    np.testing.assert_allclose(seat, expected, atol=2)
    assert not np.allclose(image[segments == 2].mean(axis=0), image[segments == 1].mean(axis=0), atol=10)

    # White label text lies over each labelled segment; the ring's label sits on the ring, not in its hole.
    white = np.all(image > 240, axis=2)
    assert white[120:180, 40:100].any()
    ring = cv2.dilate((segments == 2).astype(np.uint8), np.ones((15, 15), np.uint8)).astype(bool)
    hole = np.zeros_like(ring)
    cv2.circle(hole.view(np.uint8), (200, 80), 25, 1, thickness=-1)
    assert white[ring].any() and not white[hole & ~ring].any()
    assert white[:30, :150].any()  # the banner with the object class


def test_overlay_refuses_mismatched_images():
    intensity, segments, response = _scene()
    with pytest.raises(ValueError, match="differ in size"):
        render_overlay(intensity[:100], segments, response)


def test_write_overlay_writes_a_png(tmp_path):
    intensity, segments, response = _scene()
    path = write_overlay(tmp_path / "sub" / "frame.png", intensity, segments, response)
    written = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    np.testing.assert_array_equal(written, render_overlay(intensity, segments, response))
