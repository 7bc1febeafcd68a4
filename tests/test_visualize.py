"""Overlay pictures: segment tints, outlines, labels, banner."""

from __future__ import annotations

import itertools

import cv2
import numpy as np
import pytest

from service.labels import CLASS_PARTS, FULL_PARTS
from service.results import PerceptionResponse
from service.visualize import label_box, label_colour, place_labels, render_overlay, write_overlay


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
                    "bbox": [130, 20, 290, 140],
                    "centroid_m": None,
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
    overlay = render_overlay(intensity, segments, response)
    # The legend panel on the right, the banner of the objects under the picture.
    assert overlay.shape[0] > 200 and overlay.shape[1] >= 300 + 88 and overlay.dtype == np.uint8
    image = overlay[:200, :300]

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
    assert np.all(overlay[200:] > 240, axis=2).any()  # the banner with the object class
    assert np.all(image[21:30, 131:160] == 30, axis=2).any()  # the object's dark tag inside its box's corner


def test_labels_never_overlap_and_the_larger_segments_keep_theirs():
    assert place_labels([[(0, 0, 10, 10)], [(5, 5, 15, 15), (20, 0, 30, 10)], [(0, 0, 4, 4)]]) == [0, 1, None]
    assert place_labels([[(0, 0, 10, 10)]], taken=[(9, 9, 20, 20)]) == [None]
    # A crowd of small segments beside a large one: the largest segment's label goes first, at its centroid.
    intensity = np.full((120, 160), 90, np.uint8)
    segments = np.zeros((120, 160), np.int32)
    segments[40:100, 20:140] = 1
    for k in range(12):
        segments[5 + 3 * k : 7 + 3 * k, 60:70] = k + 2  # thin stripes, each too small for its own label
    parts = [_part(1, "chair.seat", 7200)] + [_part(k, "chair.leg", 20) for k in range(2, 14)]
    response = PerceptionResponse.model_validate(
        {
            "model": {"name": "m", "version": "1"},
            "objects": [
                {
                    "segment_ids": list(range(1, 14)), "bbox": [20, 5, 140, 100], "centroid_m": None,
                    "object_class": {"label": "chair", "probability": 0.9, "votes": {"chair": 0.9}},
                    "rotation": None, "parts": parts,
                }
            ],
        }
    )  # fmt: skip
    image = render_overlay(intensity, segments, response)[:120, :160]
    seat = label_box(image.shape, "chair.seat 0.75", 80, 70, max(0.4, 120 / 960))
    assert np.all(image[seat[1] : seat[3], seat[0] : seat[2]] > 240, axis=2).any()  # at its centroid


def test_legend_lists_the_part_colours():
    intensity, segments, response = _scene()
    legend = render_overlay(intensity, segments, response)[:, 300:]
    for label in ("chair.back", "chair.seat", None):  # None: the unclassified sliver, grey
        colour = np.array(label_colour(label))
        assert np.all(legend == colour, axis=2).sum() >= 25, label  # a swatch of that colour
    assert not np.all(legend == np.array(label_colour("chair.leg")), axis=2).any()  # only the labels present
    # A label longer than the panel's usual width widens it rather than run past its edge.
    response.objects[0].parts[0].label = "four_legged.body"
    wide = render_overlay(intensity, segments, response)[:200, 300:]
    assert wide.shape[1] > legend.shape[1]
    assert (np.all(wide > 240, axis=2).any(axis=0).nonzero()[0].max()) < wide.shape[1] - 2  # the text ends inside


def _marks(image: np.ndarray) -> tuple[int, int]:
    """Pixels of the right (green) and wrong (red) mark colours."""
    green = np.all(np.abs(image.astype(int) - (60, 180, 40)) < 30, axis=2).sum()
    red = np.all(np.abs(image.astype(int) - (40, 40, 220)) < 30, axis=2).sum()
    return int(green), int(red)


def test_truth_marks_parts_and_object_right_or_wrong():
    intensity, segments, response = _scene()
    assert _marks(render_overlay(intensity, segments, response)[:, :300]) == (0, 0)  # no truth, no marks
    truth = {"class": "chair", "parts": {"1": "chair.seat", "2": "chair.leg", "3": "chair.leg"}}
    green, red = _marks(render_overlay(intensity, segments, response, truth)[:, :300])
    assert green > 0 and red > 0  # seat and class right, back wrong (the sliver is unclassified: no mark)
    wrong_class = {"class": "table", "parts": {"1": "chair.back", "2": "chair.leg"}}
    green, red_all = _marks(render_overlay(intensity, segments, response, wrong_class)[:, :300])
    assert green == 0 and red_all > red


def test_rotation_arrow_points_along_the_rotation():
    intensity, segments, response = _scene()
    one = (segments == 1).astype(np.int32)  # the seat alone: box u 40-99, v 120-179
    obj = response.objects[0]
    tips = {}
    for degrees in (0.0, 180.0):
        answer = response.model_copy(deep=True)
        answer.objects[0] = obj.model_copy(update={"segment_ids": [1], "parts": obj.parts[:1]})
        answer.objects[0].rotation.degrees = degrees
        image = render_overlay(intensity, one, answer)[:, :300]
        arrow = np.all(np.abs(image.astype(int) - (0, 212, 255)) < 40, axis=2)
        vs, us = np.nonzero(arrow)
        assert us.size > 10
        tips[degrees] = us.mean()
    assert tips[0.0] > 70 > tips[180.0]  # 0 deg points to the image right, 180 to the left of the centre u 69.5


def test_overlay_refuses_mismatched_images():
    intensity, segments, response = _scene()
    with pytest.raises(ValueError, match="differ in size"):
        render_overlay(intensity[:100], segments, response)


def test_write_overlay_writes_a_png(tmp_path):
    intensity, segments, response = _scene()
    path = write_overlay(tmp_path / "sub" / "frame.png", intensity, segments, response)
    written = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    np.testing.assert_array_equal(written, render_overlay(intensity, segments, response))
