"""Contact sheet: single-object rows per class, room rows (the generator's room scenes, whole frames,
instances in their class colours, ``unknown`` grey), and the command's options per scene kind."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from service.labels import FULL_PARTS, UNKNOWN
from training import data_engine
from training.cli import app
from training.contact_sheet import (
    CLASS_COLOURS,
    GREY,
    ROOM_TILE,
    TILE,
    contact_sheet,
    depth_range,
    room_sheet,
    room_tiles,
)

SEED = 1
CLASSES = ("vase", "goblet", "chair")
ROWS = 2


@pytest.fixture(scope="module")
def rooms():
    """The sheet's room scenes drawn again through the data engine, and the sheet itself."""
    settings = data_engine.Settings(seed=SEED, classes=CLASSES, scenes_kind="room")
    instances = data_engine.split_instances(settings)["train"]
    distractors = data_engine.split_distractors(settings)["train"]
    cache = data_engine.TargetCache()
    samples = [
        data_engine.room_scene(settings, "train", k * data_engine.ROOM_BLOCK, instances, distractors, cache)
        for k in range(ROWS)
    ]
    return samples, room_sheet(ROWS, SEED, CLASSES)


def test_single_object_sheet_has_a_row_per_class():
    sheet = contact_sheet(per_class=1, seed=SEED, classes=("vase", "iron"))
    assert sheet.shape == (22 + 2 * (22 + TILE) + 46, 4 * TILE, 3) and sheet.dtype == np.uint8


def test_room_rows_are_the_generators_scenes_as_whole_frames(rooms):
    samples, sheet = rooms
    width, height = ROOM_TILE
    assert sheet.shape == (22 + ROWS * (22 + height) + 26 + 46, 5 * width, 3) and sheet.dtype == np.uint8
    lo_hi = depth_range(samples, objects_only=False)
    for k, sample in enumerate(samples):
        top = 22 + k * (22 + height) + 22
        np.testing.assert_array_equal(sheet[top : top + height], room_tiles(sample, lo_hi))
        intensity = cv2.resize(sample.frame.intensity, ROOM_TILE, interpolation=cv2.INTER_NEAREST)
        np.testing.assert_array_equal(sheet[top : top + height, :width, 0], intensity)


def test_room_instances_take_their_class_colour_and_unknown_is_grey(rooms):
    samples, sheet = rooms
    width, height = ROOM_TILE
    seen = set()
    for k, sample in enumerate(samples):
        top = 22 + k * (22 + height) + 22
        instances = sheet[top : top + height, 2 * width : 3 * width]
        parts = sheet[top : top + height, 3 * width : 4 * width]
        ids = cv2.resize(sample.frame.instance, ROOM_TILE, interpolation=cv2.INTER_NEAREST)
        part_index = cv2.resize(sample.frame.part_index, ROOM_TILE, interpolation=cv2.INTER_NEAREST)
        background = instances[ids == 0]  # floor, walls and background: black but for the labels' white text
        lit = background.any(axis=1)
        assert lit.mean() < 0.02 and (background[lit] == background[lit][:, :1]).all()
        for obj in sample.objects:
            mine = ids == obj.object_id
            if mine.sum() < 50:
                continue
            expected = GREY if obj.class_name == UNKNOWN else CLASS_COLOURS[obj.class_name]
            colours, counts = np.unique(instances[mine], axis=0, return_counts=True)  # its label covers a few
            most = colours[np.argmax(counts)]
            assert (most == expected).all(), f"row {k} object {obj.object_id} ({obj.class_name}) is mostly {most}"
            seen.add(obj.class_name)
        unknown_part = part_index == len(FULL_PARTS) + 1
        assert (parts[unknown_part] == GREY).all()
    assert UNKNOWN in seen and seen - {UNKNOWN}, f"the rows should show both kinds of objects, saw {seen}"
    legend = sheet[22 + ROWS * (22 + height) :][:26]
    for colour in [*CLASS_COLOURS.values(), GREY]:
        assert (legend == colour).all(axis=2).sum() >= 14 * 14


runner = CliRunner()


@pytest.mark.parametrize(
    ("args", "says"),
    [
        (["--scenes-kind", "room", "--per-class", "2"], "--per-class does not apply to --scenes-kind room"),
        (["--rows", "2"], "--rows does not apply to --scenes-kind single"),
        (["--scenes-kind", "hall"], "--scenes-kind must be one of single, room"),
        (["--scenes-kind", "room", "--rows", "0"], "rows must be >= 1"),
    ],
)
def test_contact_sheet_refuses_options_of_the_other_kind(tmp_path, args, says):
    result = runner.invoke(app, ["contact-sheet", "--out", str(tmp_path / "s.png"), *args])
    assert result.exit_code == 2, result.output
    lines = result.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("Error: ") and says in lines[0]
    assert not (tmp_path / "s.png").exists()
