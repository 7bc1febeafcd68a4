"""service.imaging: decoding and validating request images with OpenCV."""

from __future__ import annotations

import io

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
        (b"not an image at all", "not a PNG, JPEG or .npy"),
        (png(np.zeros((50, 50), np.uint8))[:40], "cannot be decoded|unreadable"),
        (b"\xff\xd8\xff\xe0\x00\x10JFIF", "unreadable"),
    ],
)
def test_undecodable_bytes(data, message):
    with pytest.raises(ImageError, match=message):
        decode_intensity(data, LIMIT)


def npy(array: np.ndarray) -> bytes:
    buffer = io.BytesIO()
    np.save(buffer, array, allow_pickle=False)
    return buffer.getvalue()


def npy_with_header(header: str, body: bytes = b"", version: bytes = b"\x01\x00") -> bytes:
    """A hand-made .npy file: magic, version, header length, the header dict text, then ``body``."""
    text = header.encode("latin1") + b"\n"
    length = len(text).to_bytes(2 if version == b"\x01\x00" else 4, "little")
    return b"\x93NUMPY" + version + length + text + body


def test_npy_headers_are_parsed_once_and_never_stand_for_another_file():
    """The parse of a header is kept by its bytes: the same header over other data gives that data; another
    header (shape, order, version) its own array; a header made bad after a good one still fails."""
    first, second = (rng.integers(0, 5000, (30, 40), dtype=np.uint16) for _ in range(2))
    assert np.array_equal(decode_depth(npy(first), LIMIT), first)
    assert np.array_equal(decode_depth(npy(second), LIMIT), second)
    assert np.array_equal(decode_depth(npy(first[:20]), LIMIT), first[:20])
    assert np.array_equal(decode_depth(npy(np.asfortranarray(first)), LIMIT), first)
    header = "{'descr': '<u2', 'fortran_order': False, 'shape': (30, 40), }"
    for version in (b"\x01\x00", b"\x02\x00"):
        assert np.array_equal(decode_depth(npy_with_header(header, first.tobytes(), version), LIMIT), first)
    for _ in range(2):
        with pytest.raises(ImageError, match="unreadable .npy header"):
            decode_depth(npy_with_header(header.replace("(30, 40)", "(30, 40"), first.tobytes()), LIMIT)


def test_npy_images_decode_as_their_png_twins():
    rgb = rng.integers(0, 256, (30, 40, 3), dtype=np.uint8)
    # .npy colour arrays are RGB; the PNG path reads the file's BGR order: both give the same grey.
    assert np.array_equal(decode_intensity(npy(rgb), LIMIT), decode_intensity(png(rgb[..., ::-1]), LIMIT))
    grey = rgb[..., 0]
    assert np.array_equal(decode_intensity(npy(grey), LIMIT), grey)
    assert np.array_equal(decode_intensity(npy(grey[..., None]), LIMIT), grey)
    depth = rng.integers(0, 5000, (30, 40), dtype=np.uint16)
    out = decode_depth(npy(depth), LIMIT)
    assert out.dtype == np.uint16 and np.array_equal(out, depth)
    for seg in (grey % 5, depth % 7):
        out = decode_segments(npy(seg), LIMIT)
        assert out.dtype == np.int32 and np.array_equal(out, seg)


def test_npy_byte_order_and_fortran_order_are_loaded():
    depth = rng.integers(0, 60000, (20, 30), dtype=np.uint16)
    big_endian = decode_depth(npy(depth.astype(">u2")), LIMIT)
    assert big_endian.dtype == np.uint16 and np.array_equal(big_endian, depth)
    fortran = decode_depth(npy(np.asfortranarray(depth)), LIMIT)
    assert fortran.flags.c_contiguous and np.array_equal(fortran, depth)
    rgb = np.asfortranarray(rng.integers(0, 256, (20, 30, 3), dtype=np.uint8))
    assert np.array_equal(decode_intensity(npy(rgb), LIMIT), decode_intensity(npy(np.ascontiguousarray(rgb)), LIMIT))


def test_npy_in_c_order_is_a_read_only_view_of_the_received_bytes():
    depth = rng.integers(0, 60000, (20, 30), dtype=np.uint16)
    data = npy(depth)
    view = decode_depth(data, LIMIT)
    assert np.shares_memory(view, np.frombuffer(data, np.uint8)) and not view.flags.writeable
    grey = decode_intensity(npy(depth.astype(np.uint8)), LIMIT)
    assert not grey.flags.writeable and np.array_equal(grey, depth.astype(np.uint8))
    for stored in (depth.astype(">u2"), np.asfortranarray(depth)):  # copied once into native C order
        data = npy(stored)
        copy = decode_depth(data, LIMIT)
        assert not np.shares_memory(copy, np.frombuffer(data, np.uint8)) and np.array_equal(copy, depth)


_DEPTH = np.zeros((10, 12), np.uint16)


@pytest.mark.parametrize(
    ("decoder", "data", "message"),
    [
        (decode_depth, npy(_DEPTH.astype(np.float32)), "array of uint16, got dtype float32"),
        (decode_depth, npy(_DEPTH.astype(np.uint8)), "array of uint16, got dtype uint8"),
        (decode_depth, npy(_DEPTH.astype(np.int16)), "array of uint16, got dtype int16"),
        (decode_intensity, npy(_DEPTH), "array of uint8, got dtype uint16"),
        (decode_segments, npy(_DEPTH.astype(np.int32)), "uint8 or uint16, got dtype int32"),
        (decode_segments, npy(np.zeros(3, [("a", "u1"), ("b", "u2")])), "got dtype"),
        (decode_depth, npy(np.zeros(120, np.uint16)), r"shape \(H, W\), got \(120,\)"),
        (decode_depth, npy(np.zeros((2, 10, 12), np.uint16)), r"shape \(H, W\), got \(2, 10, 12\)"),
        (decode_depth, npy(np.zeros((10, 12, 3), np.uint16)), r"shape \(H, W\), got"),
        (decode_intensity, npy(np.zeros((10, 12, 4), np.uint8)), r"\(H, W\) or \(H, W, 3\), got \(10, 12, 4\)"),
        (decode_intensity, npy(np.zeros((0, 12), np.uint8)), "no pixels"),
        (decode_depth, npy(np.uint16(7)), r"got \(\)"),
        (decode_depth, npy(_DEPTH)[:-1], "holds 239 bytes of .npy array data, its header claims"),
        (decode_depth, npy(_DEPTH) + b"\0\0", "holds 242 bytes"),
        (decode_depth, npy(_DEPTH)[:30], "unreadable .npy header"),
        (decode_depth, b"\x93NUMPY\x01", "unreadable .npy header"),
        (decode_depth, npy(_DEPTH).replace(b"\x93NUMPY\x01", b"\x93NUMPY\x03", 1), "version 3.0"),
        (decode_depth, npy_with_header("{'descr': '<u2', 'fortran_order': False}"), "unreadable .npy header"),
        (decode_depth, npy_with_header("__import__('os').system('true')"), "unreadable .npy header"),
        (decode_depth, npy_with_header("{'descr': '<u2', 'fortran_order': 0, 'shape': (2, 2)}"), "unreadable"),
        (decode_depth, npy_with_header("{'descr': 'nope', 'fortran_order': False, 'shape': (2, 2)}"), "unreadable"),
        (decode_depth, npy_with_header("{'descr': '<u2', 'fortran_order': False, 'shape': (-2, 2)}"), "no pixels"),
        (decode_depth, npy_with_header("{" + " " * 20000 + "}", version=b"\x02\x00"), "unreadable .npy header"),
    ],
)
def test_bad_npy_is_refused_naming_the_field(decoder, data, message):
    with pytest.raises(ImageError, match=message) as info:
        decoder(data, LIMIT, field="the_field")
    assert info.value.field == "the_field"
    assert not isinstance(info.value, ImageTooLargeError)


def test_pickled_npy_is_refused_without_unpickling(tmp_path):
    marker = tmp_path / "unpickled"
    buffer = io.BytesIO()
    np.save(buffer, np.array([_Marker(marker)], dtype=object), allow_pickle=True)
    with pytest.raises(ImageError, match="got dtype object"):
        decode_segments(buffer.getvalue(), LIMIT)
    assert not marker.exists()


class _Marker:
    """Unpickling it creates a file: proof that a pickle was (not) loaded."""

    def __init__(self, path):
        self.path = path

    def __reduce__(self):
        return (open, (str(self.path), "w"))


def test_npy_claiming_100_gb_is_refused_before_allocating():
    huge = npy_with_header("{'descr': '|u1', 'fortran_order': False, 'shape': (200000, 180000, 3)}", b"\0" * 64)
    with pytest.raises(ImageTooLargeError, match="180000x200000 pixels"):
        decode_intensity(huge, LIMIT)
    # Within the pixel limit but claiming far more bytes than sent: refused by the byte count, not loaded.
    claims_more = npy_with_header("{'descr': '<u2', 'fortran_order': False, 'shape': (4096, 4096)}", b"\0" * 64)
    with pytest.raises(ImageError, match="holds 64 bytes"):
        decode_depth(claims_more, LIMIT)
    with pytest.raises(ImageTooLargeError, match="12x10"):
        decode_depth(npy(_DEPTH), max_pixels=119)
