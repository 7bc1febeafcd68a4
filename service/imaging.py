"""Decoding and validating the request images: PNG / JPEG bytes with OpenCV, raw NumPy ``.npy`` arrays with numpy.

Image sizes are read from the file header before anything is decoded, so a small file that would
decompress into a huge image is refused without allocating it; a ``.npy`` header must also claim exactly
the bytes that follow it, and only plain arrays of the expected dtype and rank are loaded (never pickles).
Every error names the request field.
"""

from __future__ import annotations

import functools
import io
import math
import struct
import tokenize

import cv2
import numpy as np

from service.errors import FieldError, TooLargeError

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
JPEG_SIGNATURE = b"\xff\xd8"
#: The first bytes of every NumPy ``.npy`` file (its media type is :data:`NPY_MEDIA_TYPE`).
NPY_SIGNATURE = b"\x93NUMPY"
NPY_MEDIA_TYPE = "application/x-npy"
#: Longest ``.npy`` header read (numpy's own default limit), in bytes.
NPY_MAX_HEADER = 10_000
#: Largest image decoded by default (width x height pixels); the service's ``--max-pixels``. RGB-D sensors give
#: up to 1920x1080; 2048x2048 keeps the largest request within 1 s and 500 MB (benchmarks/bench_hostile.py).
MAX_PIXELS = 2048 * 2048
#: JPEG start-of-frame markers (baseline, progressive, lossless, ...); 0xC4, 0xC8, 0xCC are not frames.
_JPEG_SOF = {0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}
#: JPEG markers that carry no length field.
_JPEG_STANDALONE = {0x01, 0xD8, *range(0xD0, 0xD8)}


class ImageError(FieldError):
    """An image that cannot be used; ``field`` names the request field."""


class ImageTooLargeError(ImageError, TooLargeError):
    """An image with more pixels than the configured limit (HTTP 413)."""


def image_format(data: bytes) -> str | None:
    """``"png"``, ``"jpeg"``, ``"npy"`` or None from the file signature."""
    if data.startswith(PNG_SIGNATURE):
        return "png"
    if data.startswith(JPEG_SIGNATURE):
        return "jpeg"
    if data.startswith(NPY_SIGNATURE):
        return "npy"
    return None


def header_size(data: bytes) -> tuple[int, int] | None:
    """(width, height) in pixels from a PNG or JPEG header, None when the header cannot be read."""
    fmt = image_format(data)
    if fmt == "png":
        if len(data) < 24 or data[12:16] != b"IHDR":
            return None
        return struct.unpack(">II", data[16:24])
    if fmt == "jpeg":
        i = 2
        while i + 4 <= len(data):
            if data[i] != 0xFF:
                return None
            marker = data[i + 1]
            if marker == 0xFF:  # fill byte
                i += 1
                continue
            if marker in _JPEG_STANDALONE:
                i += 2
                continue
            (length,) = struct.unpack(">H", data[i + 2 : i + 4])
            if marker in _JPEG_SOF:
                if i + 9 > len(data):
                    return None
                height, width = struct.unpack(">HH", data[i + 5 : i + 9])
                return width, height
            if length < 2:
                return None
            i += 2 + length
    return None


_FORMAT_NAMES = {"png": "PNG", "jpeg": "JPEG", "npy": ".npy"}
#: What numpy's header parser raises for a malformed header (it tokenizes and literal-evals the header text).
_NPY_HEADER_ERRORS = (ValueError, TypeError, SyntaxError, RecursionError, OverflowError, tokenize.TokenError)


def npy_header(data: bytes, field: str) -> tuple[tuple[int, ...], bool, np.dtype, int]:
    """(shape, Fortran order, dtype, offset of the array data in bytes) of a ``.npy`` file (format 1.0 or 2.0),
    read with numpy's header parser and nothing else of the file touched.

    A robot sends the same header with every frame, so parses are kept by the header's bytes
    (:func:`_parse_npy_header`): numpy literal-evaluates the header text, about 0.15 ms a field."""
    # Magic and version (8 bytes), the header's length (2 bytes in format 1.0, 4 in 2.0, little-endian), the header.
    size = {b"\x01\x00": 2, b"\x02\x00": 4}.get(bytes(data[6:8]), 0)
    end = 8 + size + int.from_bytes(data[8 : 8 + size], "little")
    try:
        return _parse_npy_header(bytes(data[: min(end, 8 + 4 + NPY_MAX_HEADER)]))
    except _NPY_HEADER_ERRORS as exc:
        raise ImageError(field, f"has an unreadable .npy header: {str(exc).splitlines()[0]}") from None


@functools.lru_cache(maxsize=64)
def _parse_npy_header(prefix: bytes) -> tuple[tuple[int, ...], bool, np.dtype, int]:
    """:func:`npy_header` of the file's first bytes, up to the end of its header; raises numpy's errors."""
    stream = io.BytesIO(prefix)
    readers = {(1, 0): np.lib.format.read_array_header_1_0, (2, 0): np.lib.format.read_array_header_2_0}
    version = np.lib.format.read_magic(stream)
    if version not in readers:
        raise ValueError(f"format version {version[0]}.{version[1]}; 1.0 and 2.0 are read")
    shape, fortran_order, dtype = readers[version](stream, max_header_size=NPY_MAX_HEADER)
    return shape, fortran_order, dtype, stream.tell()


def max_side(max_pixels: int) -> int:
    """The longest image side accepted with ``max_pixels`` (width x height): ``sqrt(2 x max_pixels)``, 2896 for
    2048 x 2048. An object's crop window is a square about its longer side, so a long thin image within the pixel
    limit (4 x 1,000,000) would otherwise make a window of 1.2 M x 1.2 M pixels; bounded so, a window has at most
    about 2.9 x ``max_pixels``."""
    return math.isqrt(2 * max_pixels)


def check_size(field: str, width: int, height: int, max_pixels: int) -> None:
    """:class:`ImageTooLargeError` (HTTP 413) naming ``field`` when the image has more than ``max_pixels`` pixels or
    a side longer than :func:`max_side`."""
    if width * height > max_pixels:
        raise ImageTooLargeError(field, f"has {width}x{height} pixels, more than the limit of {max_pixels}")
    if max(width, height) > max_side(max_pixels):
        raise ImageTooLargeError(
            field,
            f"is {width}x{height} pixels, a side longer than the limit of {max_side(max_pixels)} "
            f"(the square root of twice the pixel limit {max_pixels})",
        )


def load_npy(
    data: bytes, field: str, max_pixels: int, itemsizes: tuple[int, ...], channels: tuple[int, ...]
) -> np.ndarray:
    """A ``.npy`` array of unsigned integers (``itemsizes`` bytes each, any byte order, C or Fortran order),
    shape (H, W) or (H, W, C) with C in ``channels``, as a C-contiguous native-order array: a read-only view of
    ``data`` itself when it is stored so (C order, native byte order), else one copy.

    Everything is checked on the header before the array is made: dtype (no objects, so nothing is ever
    unpickled), rank, channels, the size limits (:func:`check_size`), and that the header claims exactly the bytes
    present.
    """
    shape, fortran_order, dtype, offset = npy_header(data, field)
    names = " or ".join(f"uint{8 * size}" for size in itemsizes)
    if dtype.kind != "u" or dtype.itemsize not in itemsizes:
        raise ImageError(field, f"must be a .npy array of {names}, got dtype {dtype}")
    allowed = ["(H, W)", *(f"(H, W, {c})" for c in channels if c > 1)]
    if len(shape) not in (2, 3) or (len(shape) == 3 and shape[2] not in channels):
        raise ImageError(field, f"must be a .npy array of shape {' or '.join(allowed)}, got {shape}")
    height, width = shape[:2]
    if height < 1 or width < 1:
        raise ImageError(field, f"has no pixels (.npy shape {shape})")
    check_size(field, width, height, max_pixels)
    claimed = math.prod(shape) * dtype.itemsize
    if len(data) - offset != claimed:
        raise ImageError(
            field, f"holds {len(data) - offset} bytes of .npy array data, its header claims {shape} {dtype}: {claimed}"
        )
    image = np.frombuffer(data, dtype, count=math.prod(shape), offset=offset).reshape(
        shape, order="F" if fortran_order else "C"
    )
    return np.ascontiguousarray(image, dtype=dtype.newbyteorder("="))


def decode_image(
    data: bytes,
    field: str,
    max_pixels: int,
    formats: tuple[str, ...] = ("png", "jpeg", "npy"),
    npy_itemsizes: tuple[int, ...] = (1, 2),
    npy_channels: tuple[int, ...] = (1, 3),
) -> np.ndarray:
    """Decode image bytes unchanged (bit depth and channels as stored, no EXIF rotation): PNG and JPEG with
    OpenCV (3 channels in BGR order), ``.npy`` with :func:`load_npy` (channels as stored).

    Raises :class:`ImageError` for empty, unsupported or undecodable data and :class:`ImageTooLargeError`
    when width x height exceeds ``max_pixels`` or a side :func:`max_side`.
    """
    if not data:
        raise ImageError(field, "is empty")
    fmt = image_format(data)
    if fmt not in formats:
        names = [_FORMAT_NAMES[f] for f in formats]
        allowed = names[0] if len(names) == 1 else f"{', '.join(names[:-1])} or {names[-1]}"
        raise ImageError(field, f"is not a {allowed} file")
    if fmt == "npy":
        return load_npy(data, field, max_pixels, npy_itemsizes, npy_channels)
    size = header_size(data)
    if size is None or 0 in size:
        raise ImageError(field, f"has an unreadable {fmt.upper()} header")
    width, height = size
    check_size(field, width, height, max_pixels)
    image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if image is None or image.size == 0:
        raise ImageError(field, f"cannot be decoded as {fmt.upper()}")
    return image


def _channels(image: np.ndarray) -> int:
    return 1 if image.ndim == 2 else image.shape[2]


def decode_intensity(data: bytes, max_pixels: int, field: str = "rgb") -> np.ndarray:
    """8-bit, 1 or 3 channels -> (H, W) uint8 grey. PNG/JPEG colours are converted as stored in the file;
    a ``.npy`` (H, W, 3) array is read in RGB channel order."""
    image = decode_image(data, field, max_pixels, npy_itemsizes=(1,))
    if image.dtype != np.uint8:
        raise ImageError(field, f"must be 8-bit, got {image.dtype.itemsize * 8}-bit")
    channels = _channels(image)
    if channels == 1:
        return image if image.ndim == 2 else image[:, :, 0]
    if channels == 3:
        order = cv2.COLOR_RGB2GRAY if image_format(data) == "npy" else cv2.COLOR_BGR2GRAY
        return cv2.cvtColor(image, order)
    raise ImageError(field, f"must have 1 or 3 channels, got {channels}")


def decode_depth(data: bytes, max_pixels: int, field: str = "depth") -> np.ndarray:
    """Single-channel 16-bit PNG or (H, W) uint16 ``.npy`` -> (H, W) uint16 (depth units, 0 = no reading)."""
    image = decode_image(data, field, max_pixels, formats=("png", "npy"), npy_itemsizes=(2,), npy_channels=(1,))
    if _channels(image) != 1:
        raise ImageError(field, f"must have 1 channel, got {_channels(image)}")
    if image.dtype != np.uint16:
        raise ImageError(field, f"must be 16-bit, got {image.dtype.itemsize * 8}-bit")
    return image.reshape(image.shape[:2])


def decode_segments(data: bytes, max_pixels: int, field: str = "segments") -> np.ndarray:
    """Single-channel 8- or 16-bit PNG or (H, W) uint8/uint16 ``.npy`` -> (H, W) int32 segment ids (0 = not part
    of an object)."""
    image = decode_image(data, field, max_pixels, formats=("png", "npy"), npy_channels=(1,))
    if _channels(image) != 1:
        raise ImageError(field, f"must have 1 channel, got {_channels(image)}")
    if image.dtype not in (np.uint8, np.uint16):
        raise ImageError(field, f"must be 8- or 16-bit, got {image.dtype}")
    return image.reshape(image.shape[:2]).astype(np.int32)
