"""Decoding and validating the request images (PNG / JPEG bytes) with OpenCV.

Image sizes are read from the file header before anything is decoded, so a small file that would
decompress into a huge image is refused without allocating it. Every error names the request field.
"""

from __future__ import annotations

import struct

import cv2
import numpy as np

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
JPEG_SIGNATURE = b"\xff\xd8"
#: JPEG start-of-frame markers (baseline, progressive, lossless, ...); 0xC4, 0xC8, 0xCC are not frames.
_JPEG_SOF = {0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}
#: JPEG markers that carry no length field.
_JPEG_STANDALONE = {0x01, 0xD8, *range(0xD0, 0xD8)}


class ImageError(ValueError):
    """An image that cannot be used; ``field`` names the request field."""

    def __init__(self, field: str, message: str):
        super().__init__(f"{field}: {message}")
        self.field = field
        self.message = message


class ImageTooLargeError(ImageError):
    """An image with more pixels than the configured limit."""


def image_format(data: bytes) -> str | None:
    """``"png"``, ``"jpeg"`` or None from the file signature."""
    if data.startswith(PNG_SIGNATURE):
        return "png"
    if data.startswith(JPEG_SIGNATURE):
        return "jpeg"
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


def decode_image(data: bytes, field: str, max_pixels: int, formats: tuple[str, ...] = ("png", "jpeg")) -> np.ndarray:
    """Decode image bytes unchanged (bit depth and channels as stored, no EXIF rotation).

    Raises :class:`ImageError` for empty, unsupported or undecodable data and :class:`ImageTooLargeError`
    when width x height exceeds ``max_pixels``.
    """
    if not data:
        raise ImageError(field, "is empty")
    fmt = image_format(data)
    allowed = " or ".join(f.upper() for f in formats)
    if fmt not in formats:
        raise ImageError(field, f"is not a {allowed} file")
    size = header_size(data)
    if size is None or 0 in size:
        raise ImageError(field, f"has an unreadable {fmt.upper()} header")
    width, height = size
    if width * height > max_pixels:
        raise ImageTooLargeError(field, f"has {width}x{height} pixels, more than the limit of {max_pixels}")
    image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if image is None or image.size == 0:
        raise ImageError(field, f"cannot be decoded as {fmt.upper()}")
    return image


def _channels(image: np.ndarray) -> int:
    return 1 if image.ndim == 2 else image.shape[2]


def decode_intensity(data: bytes, max_pixels: int, field: str = "rgb") -> np.ndarray:
    """PNG/JPEG, 8-bit, 1 or 3 channels (BGR as OpenCV stores it) -> (H, W) uint8 grey."""
    image = decode_image(data, field, max_pixels)
    if image.dtype != np.uint8:
        raise ImageError(field, f"must be 8-bit, got {image.dtype.itemsize * 8}-bit")
    channels = _channels(image)
    if channels == 1:
        return image if image.ndim == 2 else image[:, :, 0]
    if channels == 3:
        return cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    raise ImageError(field, f"must have 1 or 3 channels, got {channels}")


def decode_depth(data: bytes, max_pixels: int, field: str = "depth") -> np.ndarray:
    """Single-channel 16-bit PNG -> (H, W) uint16 (depth units, 0 = no reading)."""
    image = decode_image(data, field, max_pixels, formats=("png",))
    if _channels(image) != 1:
        raise ImageError(field, f"must have 1 channel, got {_channels(image)}")
    if image.dtype != np.uint16:
        raise ImageError(field, f"must be 16-bit, got {image.dtype.itemsize * 8}-bit")
    return image.reshape(image.shape[:2])


def decode_segments(data: bytes, max_pixels: int, field: str = "segments") -> np.ndarray:
    """Single-channel 8- or 16-bit PNG -> (H, W) int32 segment ids (0 = not part of an object)."""
    image = decode_image(data, field, max_pixels, formats=("png",))
    if _channels(image) != 1:
        raise ImageError(field, f"must have 1 channel, got {_channels(image)}")
    if image.dtype not in (np.uint8, np.uint16):
        raise ImageError(field, f"must be 8- or 16-bit, got {image.dtype}")
    return image.reshape(image.shape[:2]).astype(np.int32)
