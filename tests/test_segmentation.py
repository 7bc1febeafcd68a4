"""The bottom-up segmenter: synthetic planes and boxes with known answers, real frames, bad input, bounds."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from service.camera import Intrinsics
from service.errors import FieldError as FrameError
from service.segmentation import Segmentation, SegmenterParams, segment_frame
from service.segmentation.planes import outline_mask, reaches_outline
from service.segmentation.scoring import object_ids, part_accuracy, score_objects

INTR = Intrinsics()
W, H = 640, 480
REAL = Path(__file__).resolve().parents[2] / "shared" / "data" / "real"


def camera(height: float = 1.2, tilt_deg: float = 35.0, yaw_deg: float = 0.0):
    """Camera centre and camera-to-world rotation (world z up), looking along +y turned by ``yaw_deg``."""
    t, y = np.radians(tilt_deg), np.radians(yaw_deg)
    forward = np.array([np.sin(y) * np.cos(t), np.cos(y) * np.cos(t), -np.sin(t)])
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    return np.array([0.0, 0.0, height]), np.stack([right, down, forward], axis=1)


def render(boxes, cam=None, floor: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Camera-frame depth (H, W) float32 metres (0 = nothing) and the index + 1 of the box seen (0 = floor)."""
    origin, rotation = cam if cam is not None else camera()
    u, v = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))
    rays = np.stack([(u - INTR.cx) / INTR.fx, (v - INTR.cy) / INTR.fy, np.ones_like(u)], axis=-1) @ rotation.T
    depth = np.full((H, W), np.inf)
    which = np.zeros((H, W), dtype=np.int32)
    with np.errstate(divide="ignore", invalid="ignore"):
        if floor:
            t = -origin[2] / rays[..., 2]
            depth = np.where((t > 0) & (t < 8.0), t, depth)
        for k, (lo, hi) in enumerate(boxes, start=1):
            t0, t1 = (np.array(lo) - origin) / rays, (np.array(hi) - origin) / rays
            near = np.nanmax(np.minimum(t0, t1), axis=-1)
            far = np.nanmin(np.maximum(t0, t1), axis=-1)
            hit = (near <= far) & (near > 0) & (near < depth)
            depth = np.where(hit, near, depth)
            which[hit] = k
    depth[~np.isfinite(depth)] = 0
    return depth.astype(np.float32), which


def noisy(depth: np.ndarray, seed: int = 0) -> np.ndarray:
    """Kinect-like axial noise (sigma 0.0012 + 0.0019 (z - 0.4)^2 m) and millimetre steps."""
    rng = np.random.default_rng(seed)
    z = depth + rng.normal(size=depth.shape) * (0.0012 + 0.0019 * (depth - 0.4) ** 2)
    return np.where(depth > 0, np.round(z * 1000) / 1000, 0).astype(np.float32)


BOX = ((-0.2, 2.0, 0.0), (0.2, 2.4, 0.35))
#: An L seen from the front: a long low box and a tall box standing on its far end, touching.
L_BOXES = [((-0.35, 1.9, 0.0), (0.35, 2.3, 0.2)), ((-0.35, 2.3, 0.0), (0.35, 2.5, 0.55))]


def only_object(seg: Segmentation) -> list[int]:
    assert len(seg.objects) == 1, f"expected one object, got {seg.objects}"
    return seg.objects[0]


def test_a_box_on_a_floor_is_one_object_with_its_faces_joined():
    depth, which = render([BOX])
    seg = segment_frame(noisy(depth), INTR)
    ids = only_object(seg)
    assert len(ids) == 1  # top and sides meet convexly: one part
    found = np.isin(seg.segments, ids)
    truth = which == 1
    assert (found & truth).sum() / (found | truth).sum() > 0.85
    assert len(seg.planes) == 1
    _, rotation = camera()
    up_in_camera = rotation.T @ np.array([0.0, 0.0, 1.0])
    assert np.dot(seg.planes[0].normal, up_in_camera) > 0.99  # the floor, facing the camera
    assert seg.planes[0].offset == pytest.approx(1.2, abs=0.02)  # the camera is 1.2 m above it


def test_an_l_of_two_boxes_meeting_concavely_is_two_parts_of_one_object():
    depth, which = render(L_BOXES)
    seg = segment_frame(noisy(depth), INTR)
    ids = only_object(seg)
    sizes = sorted(((seg.segments == i).sum(), i) for i in ids)[::-1]
    big = [i for _, i in sizes[:2]]
    assert sum(n for n, _ in sizes[:2]) > 0.97 * sum(n for n, _ in sizes)  # at most slivers besides
    boxes = {int(np.bincount(which[seg.segments == i]).argmax()) for i in big}
    assert boxes == {1, 2}  # the two large parts are the two boxes
    correct, total = part_accuracy(seg.segments, which)
    assert correct / total > 0.9


#: A box lying on a larger box, seen from 0.9 m up at 45 degrees, as the mOSD tabletop frames show them.
STACK = [((-0.2, 0.9, 0.0), (0.2, 1.2, 0.12)), ((-0.1, 0.95, 0.12), (0.12, 1.15, 0.22))]
#: The same lower box with a board 4 cm thick standing on it, edge on to the camera (a chair's back on its seat).
BOARD_ON_BOX = [STACK[0], ((-0.06, 1.0, 0.12), (0.06, 1.04, 0.3))]


@pytest.mark.parametrize("gap_m", [0.03, 0.0])
def test_a_box_lying_on_a_box_is_two_objects_by_the_stacking_rule(gap_m):
    depth, which = render(STACK, camera(height=0.9, tilt_deg=45))
    seg = segment_frame(noisy(depth), INTR, SegmenterParams(stack_gap_m=gap_m))
    scores = score_objects(object_ids(seg.segments, seg.objects), which)
    # The part cut separates the boxes either way; the stacking rule (off at 0) makes them two objects.
    assert (scores.found, scores.predicted) == ((2, 2) if gap_m else (1, 1)), scores.summary()


@pytest.mark.parametrize("min_width_m", [0.05, 0.03])
def test_a_thin_board_standing_on_a_box_stays_one_object_with_it(min_width_m):
    depth, which = render(BOARD_ON_BOX, camera(height=0.9, tilt_deg=45))
    seg = segment_frame(noisy(depth), INTR, SegmenterParams(stack_min_width_m=min_width_m))
    scores = score_objects(object_ids(seg.segments, seg.objects), which)
    # Its footprint is 4 cm wide: one object with the box by default, split off when 3 cm is wide enough.
    assert scores.predicted == (1 if min_width_m > 0.04 else 2), scores.summary()


def test_objects_apart_are_separate_and_a_tilted_camera_at_any_height_finds_the_floor():
    boxes = [BOX, ((0.5, 1.6, 0.0), (0.8, 1.9, 0.25))]
    depth, which = render(boxes, cam=camera(height=0.6, tilt_deg=15.0, yaw_deg=10.0))
    seg = segment_frame(noisy(depth, 1), INTR)
    scores = score_objects(object_ids(seg.segments, seg.objects), which)
    assert scores.found == 2 and scores.predicted == 2


#: A table (a 1.0 x 0.6 m top 0.72 m high on four legs) with a box standing on its top.
TABLE = [((-0.5, 2.0, 0.68), (0.5, 2.6, 0.72))] + [
    ((x, y, 0.0), (x + 0.04, y + 0.04, 0.68)) for x in (-0.45, 0.41) for y in (2.05, 2.51)
]
BOX_ON_TABLE = ((-0.1, 2.2, 0.72), (0.1, 2.4, 0.9))


def test_a_table_is_one_object_with_its_legs_and_what_stands_on_it_is_another():
    depth, which = render([*TABLE, BOX_ON_TABLE])
    seg = segment_frame(noisy(depth), INTR)
    table = np.isin(which, range(1, len(TABLE) + 1)).astype(np.int32)
    truth = table + 2 * (which == len(TABLE) + 1)
    scores = score_objects(object_ids(seg.segments, seg.objects), truth)
    assert scores.found == 2 and scores.predicted == 2, scores.summary()


def test_legs_under_a_top_out_of_view_are_one_object():
    cam = camera(height=0.5, tilt_deg=30.0)  # the image's upper edge cuts the legs 0.3 m above the floor
    depth, which = render(TABLE, cam=cam)
    assert not (which == 1).any()  # the top is out of view
    seg = segment_frame(noisy(depth), INTR)
    scores = score_objects(object_ids(seg.segments, seg.objects), (which > 0).astype(np.int32))
    assert scores.found == 1 and scores.predicted == 1, scores.summary()


@pytest.mark.parametrize("strip_m", [0.02, 0.0])
def test_the_ground_is_the_floor_when_a_wall_is_the_largest_plane_and_a_table_seen_edge_on_is_one_object(strip_m):
    wall = ((-4.0, 3.0, 0.0), (4.0, 3.1, 4.0))  # fills most of the view of a low camera looking almost level
    depth, which = render([wall, *TABLE], cam=camera(height=0.9, tilt_deg=8.0))
    seg = segment_frame(noisy(depth), INTR, SegmenterParams(strip_spread_m=strip_m))
    assert (which == 1).sum() > (which == 0).sum()  # the wall shows more than the floor
    assert seg.planes[0].normal[1] < -0.3  # the ground faces up in the image, the wall does not
    table = np.isin(which, range(2, len(TABLE) + 2)).astype(np.int32)
    scores = score_objects(object_ids(seg.segments, seg.objects), table)
    if strip_m:  # the top's upper face, seen at a grazing angle, breaks into strips that join its front edge
        assert scores.found == 1 and scores.predicted == 1, scores.summary()
    else:
        assert scores.predicted > 1, scores.summary()


def test_a_table_top_that_shows_more_than_the_floor_is_a_top_and_what_stands_on_it_another_object():
    wall = ((-4.0, 2.2, 0.0), (4.0, 2.3, 4.0))
    top = ((-0.9, 0.7, 0.68), (0.9, 1.9, 0.72))  # a 1.8 x 1.2 m top right in front of the camera
    legs = [((x, y, 0.0), (x + 0.05, y + 0.05, 0.68)) for x in (-0.85, 0.8) for y in (0.75, 1.8)]
    box = ((-0.1, 1.2, 0.72), (0.1, 1.4, 0.92))
    depth, which = render([wall, top, *legs, box], cam=camera(height=1.3, tilt_deg=30.0))
    assert (which == 2).sum() > ((which == 0) & (depth > 0)).sum()  # more top than floor in view
    seg = segment_frame(noisy(depth), INTR)
    assert seg.planes[0].offset == max(p.offset for p in seg.planes if p.normal[1] < -0.3)  # the floor, lowest
    truth = np.isin(which, range(2, 7)).astype(np.int32) + 2 * (which == 7)
    scores = score_objects(object_ids(seg.segments, seg.objects), truth)
    assert scores.found == 2, scores.summary()  # the table and the box on it, apart


@pytest.mark.parametrize("rise_m", [0.1, 0.0])
def test_a_flat_base_cut_by_the_border_is_an_object_when_a_post_rises_from_it(rise_m):
    base = ((-0.3, 0.5, 0.0), (0.3, 1.0, 0.025))  # 2.5 cm high, cut by the image's bottom edge
    post = ((-0.03, 0.8, 0.025), (0.03, 0.86, 0.3))
    depth, which = render([base, post])
    seg = segment_frame(noisy(depth), INTR, SegmenterParams(sliver_max_rise_m=rise_m))
    scores = score_objects(object_ids(seg.segments, seg.objects), (which > 0).astype(np.int32))
    if rise_m:
        assert scores.found == 1 and scores.predicted == 1, scores.summary()
    else:  # without the exception it is a rim of floor the plane fit missed
        assert scores.predicted == 0, scores.summary()


#: A round-ish table (a 0.8 x 0.6 m top 0.05 m thick) on four thin legs.
THIN_TOP_TABLE = [((-0.4, 2.4, 0.65), (0.4, 3.0, 0.7))] + [
    ((x, y, 0.0), (x + 0.03, y + 0.03, 0.65)) for x in (-0.35, 0.32) for y in (2.45, 2.92)
]


@pytest.mark.parametrize("gap_m", [0.1, 0.0])
def test_a_tables_far_legs_under_its_top_seen_edge_on_join_it(gap_m):
    cam = camera(height=0.75, tilt_deg=10.0)  # the top's upper face at a grazing angle: its front face shows
    depth, which = render(THIN_TOP_TABLE, cam=cam)
    # The rule alone: the learned objectness drops legs left on their own too.
    seg = segment_frame(noisy(depth), INTR, SegmenterParams(post_gap_m=gap_m, min_object_probability=0))
    scores = score_objects(object_ids(seg.segments, seg.objects), (which > 0).astype(np.int32))
    if gap_m:
        assert scores.found == 1 and scores.predicted == 1, scores.summary()
    else:  # without the rule the far legs stay objects of their own
        assert scores.predicted > 1, scores.summary()


@pytest.mark.parametrize("gap_m", [0.6, 0.0])
def test_a_table_a_pole_in_front_cuts_in_two_is_one_object(gap_m):
    pole = ((-0.06, 1.5, 0.0), (0.06, 1.62, 1.6))  # in front of the table and taller than the view
    depth, which = render([*TABLE, pole])
    seg = segment_frame(noisy(depth), INTR, SegmenterParams(hidden_gap_m=gap_m))
    truth = np.isin(which, range(1, len(TABLE) + 1)).astype(np.int32) + 2 * (which == len(TABLE) + 1)
    scores = score_objects(object_ids(seg.segments, seg.objects), truth)
    if gap_m:
        assert scores.found == 2 and scores.predicted == 2, scores.summary()  # the table and the pole
    else:  # without the rule the table's halves either side of the pole are objects of their own
        assert scores.found == 1 and scores.predicted == 3, scores.summary()


def test_two_boxes_with_floor_between_them_behind_a_low_box_stay_two_objects():
    boxes = [((-0.45, 2.2, 0.0), (-0.15, 2.5, 0.4)), ((0.15, 2.2, 0.0), (0.45, 2.5, 0.4))]
    low = ((-0.25, 1.9, 0.0), (0.25, 2.0, 0.3))  # hides the gap's lower rows; the floor shows above it
    depth, which = render([*boxes, low])
    seg = segment_frame(noisy(depth), INTR)
    scores = score_objects(object_ids(seg.segments, seg.objects), which)
    assert scores.found == 3 and scores.predicted == 3, scores.summary()


@pytest.mark.parametrize("fraction", [0.01, 0.05])
def test_a_floor_seen_as_a_thin_band_below_a_wall_is_the_ground(fraction):
    wall = ((-4.0, 2.4, 0.0), (4.0, 2.5, 4.0))  # fills the view of a camera 1.5 m up looking almost level
    box = ((-0.1, 2.15, 0.0), (0.1, 2.3, 0.25))
    depth, which = render([wall, box], cam=camera(height=1.5, tilt_deg=9.0))
    assert ((which == 0) & (depth > 0)).sum() < 0.05 * (depth > 0).sum()  # the floor: under 5% of the readings
    # The rule alone: the learned objectness would drop the band's pieces too.
    params = SegmenterParams(ground_min_plane_fraction=fraction, min_object_probability=0)
    seg = segment_frame(noisy(depth), INTR, params)
    scores = score_objects(object_ids(seg.segments, seg.objects), (which == 2).astype(np.int32))
    if fraction < 0.05:
        assert len(seg.planes) == 2 and scores.found == 1 and scores.predicted == 1, scores.summary()
    else:  # held to the share of any further plane, the band is no support: its pieces become objects
        assert len(seg.planes) == 1 and scores.predicted > 1, scores.summary()


def test_a_plane_reaches_the_outline_by_the_share_of_its_pieces_that_touch_it():
    valid = np.ones((30, 40), dtype=bool)
    outline = outline_mask(valid, 2)
    wall = np.zeros_like(valid)
    wall[8:22, 10:30] = True  # 280 patches in mid-frame (a wall seen under a table, between its legs)
    wall[5:15, 0:6] = wall[5:15, 34:40] = True  # 120 patches of it beside the furniture, at the frame's sides
    cells = np.flatnonzero(wall)
    assert reaches_outline(cells, outline, 0.3) and not reaches_outline(cells, outline, 0.5)
    top = np.zeros_like(valid)
    top[10:20, 12:28] = True  # a box top in mid-frame
    assert not reaches_outline(np.flatnonzero(top), outline, 0.3)


def test_a_wall_is_support_but_a_cupboard_front_with_floor_behind_it_is_an_object():
    wall = ((-3.0, 3.5, 0.0), (3.0, 3.6, 3.0))
    cupboard = ((-0.6, 2.0, 0.0), (0.6, 2.4, 1.6))  # its front fills much of the view, the floor shows beyond
    depth, which = render([wall, cupboard], cam=camera(height=1.2, tilt_deg=20.0))
    seg = segment_frame(noisy(depth), INTR)
    scores = score_objects(object_ids(seg.segments, seg.objects), (which == 2).astype(np.int32))
    assert scores.found == 1 and scores.predicted == 1, scores.summary()


def test_a_part_floating_near_an_object_joins_it():
    stem = ((-0.02, 2.2, 0.0), (0.02, 2.24, 0.5))
    candle = ((0.08, 2.2, 0.45), (0.11, 2.23, 0.6))  # 6 cm from the stem, nothing under it (its arm not seen)
    depth, which = render([stem, candle])
    seg = segment_frame(noisy(depth), INTR)
    scores = score_objects(object_ids(seg.segments, seg.objects), (which > 0).astype(np.int32))
    assert scores.found == 1 and scores.predicted == 1, scores.summary()


@pytest.mark.parametrize("factor", [0.2, 0.0])
def test_a_small_objects_segment_leaves_out_the_floor_round_its_foot(factor):
    cup = ((-0.04, 2.0, 0.0), (0.04, 2.08, 0.1))  # 8 cm at 2 m: about 500 pixels, its 4-pixel patches coarse
    depth, which = render([cup])
    seg = segment_frame(noisy(depth), INTR, SegmenterParams(pixel_plane_distance_factor=factor))
    found, truth = seg.segments > 0, which == 1
    iou = (found & truth).sum() / (found | truth).sum()
    if factor:
        assert iou > 0.85 and (found & ~truth).sum() < 0.05 * truth.sum()
    else:  # the test off: the patches across its foot bring the floor with them
        assert iou < 0.8


def test_a_frame_that_is_all_floor_has_no_objects():
    depth, _ = render([])
    seg = segment_frame(noisy(depth), INTR)
    assert seg.objects == [] and not seg.segments.any()
    assert len(seg.planes) == 1


def test_a_one_pixel_object_is_no_object():
    depth, _ = render([])
    depth[300, 320] -= 0.3
    seg = segment_frame(depth, INTR)
    assert seg.objects == [] and not seg.segments.any()


@pytest.mark.parametrize("bad", [np.zeros((H, W)), np.full((H, W), np.nan), np.full((H, W), -1.0)])
def test_depth_without_a_valid_reading_is_a_frame_error_naming_depth(bad):
    with pytest.raises(FrameError) as info:
        segment_frame(bad, INTR)
    assert info.value.field == "depth" and "valid" in info.value.message


@pytest.mark.parametrize("bad", [np.ones((H, W, 3)), np.ones((5, 5)), np.array(["a"] * 400).reshape(20, 20)])
def test_malformed_depth_is_a_frame_error_naming_depth(bad):
    with pytest.raises(FrameError) as info:
        segment_frame(bad, INTR)
    assert info.value.field == "depth"


def test_intensity_of_another_shape_is_a_frame_error_naming_intensity():
    depth, _ = render([BOX])
    with pytest.raises(FrameError) as info:
        segment_frame(depth, INTR, intensity=np.zeros((10, 10), np.uint8))
    assert info.value.field == "intensity"


def test_output_is_well_formed_nan_free_and_deterministic():
    depth, _ = render([BOX] + L_BOXES[:1])
    z = noisy(depth, 3)
    z[::7, ::5] = np.nan  # missing readings, as NaN
    z[100:120, 100:300] = np.inf
    a, b = segment_frame(z, INTR), segment_frame(z, INTR)
    assert a.segments.dtype == np.uint16 and a.segments.shape == (H, W)
    assert np.array_equal(a.segments, b.segments) and a.objects == b.objects and a.planes == b.planes
    ids = sorted(i for obj in a.objects for i in obj)
    assert ids == list(range(1, len(ids) + 1))
    assert set(np.unique(a.segments)) == {0, *ids}
    assert not a.segments[~(np.isfinite(z) & (z > 0))].any()  # no segment where there is no reading
    assert all(np.isfinite(p.normal).all() and np.isfinite(p.offset) for p in a.planes)
    assert {"patches", "planes", "objects", "parts", "total"} <= set(a.timings_ms)


def test_segments_are_bounded_per_object_and_per_frame():
    depth, _ = render([BOX, *L_BOXES], cam=camera(height=1.0, tilt_deg=25.0))
    z = noisy(depth, 4)
    one_part = segment_frame(z, INTR, SegmenterParams(max_parts_per_object=1))
    assert one_part.objects and all(len(ids) == 1 for ids in one_part.objects)
    # A noisy frame cut into tiny parts still answers at most max_segments segments.
    rough = z + np.random.default_rng(5).normal(0, 0.01, z.shape).astype(np.float32) * (z > 0)
    params = SegmenterParams(min_part_px=0, concavity_tolerance_deg=0.0, max_segments=5)
    capped = segment_frame(rough, INTR, params)
    assert 0 < capped.n_segments <= 5 and int(capped.segments.max()) <= 5


def _studded_plane(period: int = 48, side: int = 32, proud_mm: int = 200) -> np.ndarray:
    """A plane 1.5-2.3 m away (metres) with square blocks ``proud_mm`` in front of it: many small objects."""
    yy, xx = np.mgrid[0:480, 0:640]
    depth = (1500 + (800 * yy) // 480).astype(np.float32)
    depth[(yy % period < side) & (xx % period < side)] -= proud_mm
    return depth / 1000.0


def test_an_object_joined_from_separate_pieces_keeps_to_the_part_cap():
    z = _studded_plane()
    free = segment_frame(z, Intrinsics(), SegmenterParams(max_parts_per_object=1000))
    assert max(len(ids) for ids in free.objects) > 24  # the joins made an object of many separate blocks
    capped = segment_frame(z, Intrinsics(), SegmenterParams(max_parts_per_object=24))
    assert capped.objects and max(len(ids) for ids in capped.objects) <= 24
    # Capping relabels pieces, it drops none: the same pixels are object pixels.
    assert np.array_equal(capped.segments > 0, free.segments > 0)


def test_the_closest_distance_of_two_point_sets_is_the_brute_force_one():
    from service.segmentation.objects import _closest_distance

    rng = np.random.default_rng(3)
    a, b = rng.normal(size=(300, 3)), rng.normal(size=(200, 3)) + 4.0
    brute = np.sqrt(((a[:, None] - b[None]) ** 2).sum(axis=2).min())
    assert _closest_distance(a, b) == pytest.approx(brute, abs=1e-9)
    assert _closest_distance(a, a) == pytest.approx(0.0, abs=1e-6)


def test_params_round_trip_and_reject_nonsense():
    params = SegmenterParams(patch_px=8, concavity_tolerance_deg=12.5)
    assert SegmenterParams.from_dict(json.loads(json.dumps(params.to_dict()))) == params
    with pytest.raises(ValueError, match="unknown"):
        SegmenterParams.from_dict({"patch_size": 4})
    for bad in ({"patch_px": 0}, {"min_part_px": -1}, {"concavity_tolerance_deg": float("nan")}, {"patch_px": 2.5}):
        with pytest.raises(ValueError):
            SegmenterParams(**bad)


def _real_frame(name: str):
    """Depth (metres), intrinsics and the mOSD object truth (None where there is none) of a shared real frame."""
    if not (REAL / f"{name}.depth.png").exists():
        pytest.skip(f"{REAL} not available")
    options = json.loads((REAL / f"{name}.json").read_text())
    depth = cv2.imread(str(REAL / f"{name}.depth.png"), cv2.IMREAD_UNCHANGED).astype(np.float32)
    truth = cv2.imread(str(REAL / f"{name}.objects.png"), cv2.IMREAD_UNCHANGED)
    intr = Intrinsics(options["fx"], options["fy"], options["cx"], options["cy"])
    return depth / options["depth_scale"], intr, truth


MOSD = [f"mosd-learn{k}" for k in (0, 5, 12, 20, 27, 36, 41)]


def test_on_real_mosd_frames_the_table_is_support_and_most_objects_are_found():
    total = None
    for name in MOSD:
        z, intr, truth = _real_frame(name)
        seg = segment_frame(z, intr)
        table = truth == 1
        assert (seg.segments[table] == 0).mean() > 0.97, name  # the table is a support surface
        assert seg.planes, name
        objects = np.where(truth >= 2, truth, 0).astype(np.int32)
        s = score_objects(object_ids(seg.segments, seg.objects), objects)
        total = s if total is None else total + s
    assert total.recall >= 0.7 and total.precision >= 0.6, total.summary()


#: Real mOSD frames of objects stacked on each other: a box on a box, a can on a can.
MOSD_STACKS = [f"mosd-learn{k}" for k in (17, 19, 25, 41, 42)]


@pytest.mark.parametrize("source", ["defaults", "shipped model"])
def test_on_real_mosd_frames_objects_stacked_on_each_other_are_found_apart(source):
    """Boxes on boxes and cans on cans (in learn19 the lower box shows on both sides of the upper one: two parts
    of one lower object), with the defaults and with the parameters the shipped model's service segments with."""
    from service.model import PartModel

    shipped = Path(__file__).resolve().parents[1] / "models" / "part-perception.onnx"
    base = (
        SegmenterParams() if source == "defaults" else SegmenterParams.from_dict(PartModel(shipped).metadata.segmenter)
    )
    found = {}
    for params in (base, dataclasses.replace(base, stack_gap_m=0.0)):
        total = None
        for name in MOSD_STACKS:
            z, intr, truth = _real_frame(name)
            seg = segment_frame(z, intr, params)
            s = score_objects(object_ids(seg.segments, seg.objects), np.where(truth >= 2, truth, 0).astype(np.int32))
            total = s if total is None else total + s
        found[params.stack_gap_m] = total
    with_rule, without = found[base.stack_gap_m], found[0.0]
    assert without.found <= 5 and with_rule.found == with_rule.truth == 10, (with_rule.summary(), without.summary())


@pytest.mark.parametrize("gap_m", [0.03, 0.0])
def test_the_real_office_chair_is_one_object_when_seat_and_back_over_the_base_join_it(gap_m):
    """The chair is seen from behind: its back hides the gas spring's top, so base and seat meet nowhere in view."""
    labelled_png = Path(__file__).parent / "data" / "real" / "pcl-office-chair.segments.png"
    z, intr, _ = _real_frame("pcl-office-chair")
    seg = segment_frame(z, intr, SegmenterParams(overhang_gap_m=gap_m, merge_min_probability=2.0))
    chair = (cv2.imread(str(labelled_png), cv2.IMREAD_UNCHANGED) > 0).astype(np.int32)
    scores = score_objects(object_ids(seg.segments, seg.objects), chair)
    # Seat, back and base (the hand-labelled chair): one object at IoU >= 0.5; the rule off (and the learned
    # merge, which also joins them: test_segmentation_merge), two pieces.
    assert scores.found == (1 if gap_m else 0), scores.summary()


def test_a_rendered_box_chair_is_one_object_cut_into_its_parts():
    from tests.test_render import box_chair
    from training.kinect import KinectNoise, apply_noise
    from training.render import prepare, render, sample_scene

    target = prepare(box_chair(), "chair/box")
    # A view from above the seat (seed 0); from low down, or with the seat edge-on, seat and back can merge.
    frame = render(target, sample_scene(target, 0))
    depth = apply_noise(frame.depth, 0, KinectNoise(), frame.cos_incidence)
    seg = segment_frame(depth.astype(np.float32) / 1000, frame.intrinsics)
    truth = np.where(depth > 0, frame.part_index, 0)
    scores = score_objects(object_ids(seg.segments, seg.objects), (truth > 0).astype(np.int32))
    assert scores.found == 1 and scores.predicted == 1
    assert len(seg.objects[0]) >= 3  # seat, back and legs are not one part
    correct, total = part_accuracy(seg.segments, truth)
    assert correct / total > 0.9


def test_docs_give_every_parameter_with_its_default():
    text = (Path(__file__).resolve().parents[1] / "docs" / "conventions.md").read_text()
    section = " ".join(text[text.index("## Bottom-up segmenter") :].split())
    for f in dataclasses.fields(SegmenterParams):
        value = getattr(SegmenterParams(), f.name)
        assert f"`{f.name}` {value:g}" in section, f.name
