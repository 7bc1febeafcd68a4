"""service.imaging: decoding and validating request images with OpenCV."""

from __future__ import annotations

import numpy as np
import pytest

from service.imaging import (
    ImageError,
    ImageTooLargeError,
    decode_depth,
    decode_intensity,
    decode_segments,
    header_size,
)
from tests.api_fixtures import jpeg, png

LIMIT = 4096 * 4096
rng = np.random.default_rng(0)


def test_intensity_from_colour_grey_and_jpeg():
    bgr = rng.integers(0, 256, (30, 40, 3), dtype=np.uint8)
    grey = decode_intensity(png(bgr), LIMIT)
    assert grey.shape == (30, 40) and grey.dtype == np.uint8
    expected = np.round(0.114 * bgr[..., 0] + 0.587 * bgr[..., 1] + 0.299 * bgr[..., 2])
    assert np.abs(grey.astype(int) - expected).max() <= 1
    flat = np.full((30, 40), 77, np.uint8)
    assert np.array_equal(decode_intensity(png(flat), LIMIT), flat)
    assert np.abs(decode_intensity(jpeg(flat), LIMIT).astype(int) - 77).max() <= 2


@pytest.mark.parametrize(
    ("image", "message"),
    [
        (np.zeros((8, 8), np.uint16), "8-bit"),
        (np.zeros((8, 8, 4), np.uint8), "1 or 3 channels"),
    ],
)
def test_intensity_rejects_bit_depth_and_channels(image, message):
    with pytest.raises(ImageError, match=message) as info:
        decode_intensity(png(image), LIMIT)
    assert info.value.field == "rgb"


def test_depth_must_be_single_channel_16_bit_png():
    depth = rng.integers(0, 5000, (20, 30), dtype=np.uint16)
    assert np.array_equal(decode_depth(png(depth), LIMIT), depth)
    with pytest.raises(ImageError, match="16-bit"):
        decode_depth(png(depth.astype(np.uint8)), LIMIT)
    with pytest.raises(ImageError, match="1 channel"):
        decode_depth(png(np.zeros((20, 30, 3), np.uint16)), LIMIT)
    with pytest.raises(ImageError, match="not a PNG"):
        decode_depth(jpeg(np.zeros((20, 30), np.uint8)), LIMIT)


def test_segments_8_or_16_bit_to_int32():
    seg8 = rng.integers(0, 5, (10, 12), dtype=np.uint8)
    seg16 = (seg8.astype(np.uint16) * 1000).astype(np.uint16)
    for seg in (seg8, seg16):
        out = decode_segments(png(seg), LIMIT)
        assert out.dtype == np.int32 and np.array_equal(out, seg)
    with pytest.raises(ImageError, match="1 channel") as info:
        decode_segments(png(np.zeros((10, 12, 3), np.uint8)), LIMIT)
    assert info.value.field == "segments"


def test_header_size_matches_png_and_jpeg():
    image = np.zeros((37, 53, 3), np.uint8)
    assert header_size(png(image)) == (53, 37)
    assert header_size(jpeg(image)) == (53, 37)
    assert header_size(b"GIF89a...") is None


def test_pixel_limit_is_checked_before_decoding():
    data = png(np.zeros((100, 100), np.uint8))
    with pytest.raises(ImageTooLargeError, match="100x100"):
        decode_intensity(data, max_pixels=100 * 99)
    assert decode_intensity(data, max_pixels=100 * 100).shape == (100, 100)


@pytest.mark.parametrize(
    ("data", "message"),
    [
        (b"", "empty"),
        (b"not an image at all", "not a PNG or JPEG"),
        (png(np.zeros((50, 50), np.uint8))[:40], "cannot be decoded|unreadable"),
        (b"\xff\xd8\xff\xe0\x00\x10JFIF", "unreadable"),
    ],
)
def test_undecodable_bytes(data, message):
    with pytest.raises(ImageError, match=message):
        decode_intensity(data, LIMIT)
