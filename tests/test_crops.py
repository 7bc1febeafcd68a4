import cv2
import numpy as np
import pytest

from service.camera import Intrinsics
from service.crops import (
    CHANNELS,
    CROP_SIZE,
    channel_statistics,
    crop_box,
    crop_object,
    expand_channels,
    nearest_index,
    normalise,
    part_inputs,
)

H, W = 480, 640


def _frame(segments):
    rng = np.random.default_rng(0)
    intensity = rng.integers(0, 256, (H, W), dtype=np.uint8)
    z = np.full((H, W), 1.5, np.float32)  # a wall facing the camera: normals (0, 0, -1)
    return intensity, z, segments


def test_shapes_dtype_and_mask_values():
    seg = np.zeros((H, W), np.int32)
    seg[100:200, 200:260] = 4
    seg[200:300, 200:260] = 7
    crop = crop_object(*_frame(seg), [4, 7], Intrinsics())
    x = part_inputs(crop, CHANNELS)
    assert x.shape == (2, len(CHANNELS), CROP_SIZE, CROP_SIZE) and x.dtype == np.float32
    for k in range(2):
        assert set(np.unique(x[k, 0])) == {0.0, 1.0, 2.0}
    # The part marked 2 in sample 0 is the upper half of the object, in sample 1 the lower half.
    rows0 = np.flatnonzero((x[0, 0] == 2).any(axis=1))
    rows1 = np.flatnonzero((x[1, 0] == 2).any(axis=1))
    assert rows0.mean() < rows1.mean()
    # Depth relative to the object: flat object -> 0; normals inside the object only.
    assert np.allclose(x[:, 2], 0)
    nz = x[0, 5]
    assert np.allclose(nz[x[0, 0] > 0], -1) and np.all(nz[x[0, 0] == 0] == 0)


def test_crop_is_square_and_centred_with_margin():
    mask = np.zeros((H, W), bool)
    mask[100:200, 300:340] = True
    u0, v0, side = crop_box(mask)
    assert side == 120  # 100 px tall + 10% each side
    assert v0 == 90 and u0 == 320 - 60


def test_part_touching_the_border_is_padded():
    seg = np.zeros((H, W), np.int32)
    seg[0:50, 0:40] = 1
    seg[50:120, 0:40] = 2
    crop = crop_object(*_frame(seg), [1, 2], Intrinsics())
    assert crop.box[0] < 0 and crop.box[1] < 0
    x = part_inputs(crop, ("mask", "intensity"))
    assert (x[0, 0] == 2).any() and (x[1, 0] == 2).any()
    assert x[0, 1, 0, 0] == 0  # padding outside the image is 0


def test_one_pixel_part_stays_visible():
    seg = np.zeros((H, W), np.int32)
    seg[50:450, 100:500] = 1
    seg[300, 300] = 2
    crop = crop_object(*_frame(seg), [1, 2], Intrinsics())
    x = part_inputs(crop, ("mask",))
    assert (x[1, 0] == 2).sum() >= 1
    assert (x[0, 0] == 2).sum() > 1000


def test_single_part_object():
    seg = np.zeros((H, W), np.int32)
    seg[200:260, 300:320] = 9
    x = part_inputs(crop_object(*_frame(seg), [9], Intrinsics()), CHANNELS)
    assert x.shape[0] == 1
    assert set(np.unique(x[0, 0])) == {0.0, 2.0}


def test_missing_depth_and_nan_normals_become_zero():
    seg = np.zeros((H, W), np.int32)
    seg[200:300, 300:400] = 1
    intensity, z, _ = _frame(seg)
    z[200:300, 300:350] = np.nan
    z[200:300, 350:400] = 2.0
    x = part_inputs(crop_object(intensity, z, seg, [1], Intrinsics()), CHANNELS)
    assert np.isfinite(x).all()
    assert np.isclose(x[0, 2].max(), 0.0)  # the only valid depth is the median itself
    no_depth = (x[0, 0] == 2) & (np.arange(CROP_SIZE) < CROP_SIZE // 2)[None, :]  # the left half has no depth
    assert no_depth.any() and np.all(x[0, 3:6][:, no_depth] == 0)
    assert np.all(x[0, 5][x[0, 0] == 2] <= 0)  # facing the camera where defined


def test_empty_object_raises():
    seg = np.zeros((H, W), np.int32)
    with pytest.raises(ValueError):
        crop_object(*_frame(seg), [1], Intrinsics())


def test_statistics_map_into_unit_range():
    rng = np.random.default_rng(1)
    raw = rng.normal(3, 2, size=(20, 2, 8, 8)).astype(np.float32)
    mean, scale = channel_statistics(raw)
    y = normalise(raw, mean, scale)
    assert np.allclose(y.mean(axis=(0, 2, 3)), 0, atol=1e-5)
    assert np.isclose(np.abs(y).max(), 1.0)
    assert y.min() >= -1 - 1e-6 and y.max() <= 1 + 1e-6


def test_expand_channels():
    assert expand_channels(["normals", "mask"]) == ("mask", "normal_x", "normal_y", "normal_z")
    with pytest.raises(ValueError, match="unknown"):
        expand_channels(["colour"])


@pytest.mark.parametrize("side", [1, 2, 7, 50, 95, 96, 97, 100, 191, 192, 288, 289, 479, 640, 1000])
def test_nearest_index_samples_as_cv2_nearest_resize(side):
    image = np.arange(side * side, dtype=np.float32).reshape(side, side)
    resized = cv2.resize(image, (CROP_SIZE, CROP_SIZE), interpolation=cv2.INTER_NEAREST)
    index = nearest_index(side)
    assert np.array_equal(image[np.ix_(index, index)], resized)


def _one_resize_a_part(seg_win: np.ndarray, ids: np.ndarray) -> np.ndarray:
    return np.stack(
        [
            cv2.resize((seg_win == i).astype(np.float32), (CROP_SIZE, CROP_SIZE), interpolation=cv2.INTER_AREA) > 0
            for i in ids
        ]
    )


def test_part_masks_equal_one_area_resize_a_part():
    """All parts at once (bits OR-ed over OpenCV's area spans) give exactly the masks of one INTER_AREA resize a
    part: windows from enlarged to beyond the spans' limit, 1 to 70 parts, one-pixel parts, ids in any order, of 16
    bits and more."""
    from service.crops import _part_masks

    rng = np.random.default_rng(0)
    sides = [50, 96, 97, 100, 191, 192, 193, 288, 289, 300, 479, 577, 640, 1000, 1024, 1025, 1300]
    for trial in range(2 * 17 + 20):
        side = sides[trial % len(sides)] if trial < 2 * len(sides) else int(rng.integers(97, 700))
        seg = np.zeros((side, side), np.int64)
        for _ in range(int(rng.integers(1, 71 if trial < 17 else 20))):
            sid = int(rng.integers(1, 60000 if trial % 3 else 10**7))  # 16-bit ids, and larger ones
            if rng.random() < 0.3:
                seg[rng.integers(0, side), rng.integers(0, side)] = sid
            else:
                r0, c0 = rng.integers(0, side, 2)
                h, w = rng.integers(1, side // 3 + 2, 2)
                seg[r0 : r0 + h, c0 : c0 + w] = sid
        present = np.unique(seg[seg > 0])
        ids = rng.permutation(present)[: max(1, len(present) - int(rng.integers(0, 2)))]
        ours = _part_masks(seg, np.isin(seg, ids), ids)
        assert ours.dtype == bool and np.array_equal(ours, _one_resize_a_part(seg, ids)), (side, len(ids))


def test_area_spans_are_those_of_opencvs_own_area_resize():
    """The spans :func:`service.crops._area_spans` computes by OpenCV's rule are the pixels OpenCV's INTER_AREA
    resize weighs (read off its resize of an identity matrix), for window sides from 97 to 1100 and large ones."""
    from service.crops import _area_spans

    for side in [*range(CROP_SIZE + 1, 1101), 1500, 2048, 2458, 2896, 3476]:
        weighs = cv2.resize(np.eye(side, dtype=np.float32), (CROP_SIZE, side), interpolation=cv2.INTER_AREA) > 0
        starts, shared = _area_spans(side)
        ends = side - 1 - weighs[::-1].argmax(axis=0)
        assert np.array_equal(starts, weighs.argmax(axis=0)), side
        assert np.array_equal(weighs.sum(axis=0), ends - starts + 1), side
        assert np.array_equal(shared, np.flatnonzero(ends[:-1] == starts[1:])), side


@pytest.mark.parametrize("dtype", [np.uint8, np.uint16, np.int32, np.int64])
def test_member_equals_isin(dtype):
    from service.crops import _member

    labels = np.random.default_rng(0).integers(0, 200, size=(37, 53)).astype(dtype)
    ids = np.array([0, 3, 199, 250, 70000], dtype=np.int64)  # ids beyond the dtype's range match nothing
    assert np.array_equal(_member(labels, ids), np.isin(labels, ids))
