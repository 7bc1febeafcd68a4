"""Frame folders in the plain layout (docs/conventions.md): listing frames, loading their files, decoding them.

A frame ``NAME`` is ``NAME.rgb.png`` (or ``.rgb.jpg``), ``NAME.depth.png`` (uint16, ``depth_scale`` units per
metre), ``NAME.segments.png`` (uint8/uint16 segment ids, 0 = background), the optional request options
``NAME.json`` (``fx``, ``fy``, ``cx``, ``cy`` in pixels, ``depth_scale``, ``objects``, ``top_k``) and the optional
ground truth ``NAME.truth.json``. Problems with one frame's files raise :class:`service.pipeline.FrameError`
naming the file or field at fault, so a batch can record them and go on.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from service.api.errors import ApiError
from service.api.requests import PerceiveOptions, parse_options_text
from service.imaging import ImageError, decode_depth, decode_intensity, decode_segments
from service.pipeline import Frame, FrameError

#: Keys allowed in ``NAME.json``: the request options of ``POST /v1/perceive``.
OPTION_KEYS = frozenset(PerceiveOptions.model_fields)
#: Largest image (width x height pixels) decoded, as the service's default limit.
MAX_PIXELS = 4096 * 4096
_RGB_SUFFIXES = (".rgb.png", ".rgb.jpg", ".rgb.jpeg")
_SUFFIXES = (*_RGB_SUFFIXES, ".depth.png", ".segments.png", ".truth.json")


@dataclass(frozen=True)
class FrameFiles:
    """The paths of one frame ``name`` in ``folder``; any of them may be missing on disk."""

    folder: Path
    name: str

    @property
    def rgb(self) -> Path:
        """The first existing ``NAME.rgb.{png,jpg,jpeg}``, else the ``.png`` path."""
        for suffix in _RGB_SUFFIXES:
            path = self.folder / f"{self.name}{suffix}"
            if path.is_file():
                return path
        return self.folder / f"{self.name}.rgb.png"

    @property
    def depth(self) -> Path:
        return self.folder / f"{self.name}.depth.png"

    @property
    def segments(self) -> Path:
        return self.folder / f"{self.name}.segments.png"

    @property
    def options(self) -> Path:
        return self.folder / f"{self.name}.json"

    @property
    def truth(self) -> Path:
        return self.folder / f"{self.name}.truth.json"


@dataclass(frozen=True)
class FrameRequest:
    """One frame's encoded images (PNG/JPEG bytes) and its request options, as sent to the service."""

    name: str
    rgb: bytes
    depth: bytes
    segments: bytes
    options: dict[str, Any]


def list_frames(folder: str | Path) -> list[FrameFiles]:
    """All frames of ``folder``, sorted by name: every ``NAME`` with at least one image or truth file."""
    folder = Path(folder)
    if not folder.is_dir():
        raise NotADirectoryError(f"not a folder of frames: {folder}")
    names = set()
    for path in folder.iterdir():
        for suffix in _SUFFIXES:
            if path.name.endswith(suffix) and len(path.name) > len(suffix):
                names.add(path.name[: -len(suffix)])
    return [FrameFiles(folder, name) for name in sorted(names)]


def _read_json(path: Path, field: str) -> Any:
    try:
        return json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise FrameError(field, f"cannot read {path.name}: {exc}") from None


def load_options(files: FrameFiles) -> dict[str, Any]:
    """The frame's request options from ``NAME.json`` ({} when absent); unknown keys are an error."""
    if not files.options.is_file():
        return {}
    options = _read_json(files.options, "options")
    if not isinstance(options, dict):
        raise FrameError("options", f"{files.options.name} must hold a JSON object")
    unknown = sorted(set(options) - OPTION_KEYS)
    if unknown:
        raise FrameError("options", f"{files.options.name} has unknown keys {unknown}; allowed: {sorted(OPTION_KEYS)}")
    return options


def load_request(files: FrameFiles) -> FrameRequest:
    """Read the frame's three images (as bytes, not decoded) and options."""
    images = {}
    for field in ("rgb", "depth", "segments"):
        path = getattr(files, field)
        if not path.is_file():
            raise FrameError(field, f"missing file {path.name}")
        images[field] = path.read_bytes()
    return FrameRequest(name=files.name, options=load_options(files), **images)


def load_truth(files: FrameFiles) -> dict[str, Any] | None:
    """The frame's ground truth ``{"class", "parts": {segment id: full part}, "rotation"?, "instance"?}``, or
    None without a truth file. ``parts`` keys are segment ids as strings; ``rotation`` is degrees."""
    if not files.truth.is_file():
        return None
    truth = _read_json(files.truth, "truth")
    if not isinstance(truth, dict) or not isinstance(truth.get("class"), str):
        raise FrameError("truth", f"{files.truth.name} must be an object with a string 'class'")
    parts = truth.get("parts", {})
    if not isinstance(parts, dict) or not all(isinstance(v, str) and "." in v for v in parts.values()):
        raise FrameError("truth", f"{files.truth.name}: 'parts' must map segment ids to '<class>.<part>' labels")
    if truth.get("rotation") is not None and not isinstance(truth["rotation"], int | float):
        raise FrameError("truth", f"{files.truth.name}: 'rotation' must be a number of degrees")
    return truth


def decode_images(
    rgb: bytes, depth: bytes, segments: bytes, max_pixels: int = MAX_PIXELS
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(intensity (H, W) uint8, depth (H, W) uint16, segments (H, W) int32) from encoded images, decoded and
    checked the way the service does (:mod:`service.imaging`)."""
    try:
        return (
            decode_intensity(rgb, max_pixels),
            decode_depth(depth, max_pixels),
            decode_segments(segments, max_pixels),
        )
    except ImageError as exc:
        raise FrameError(exc.field, exc.message) from None


def parse_options(request: FrameRequest) -> PerceiveOptions:
    """The request's options validated exactly as the service validates them (defaults filled in)."""
    try:
        return parse_options_text(json.dumps(request.options))
    except ApiError as exc:
        raise FrameError(exc.field or "options", exc.message) from None


def decode_frame(request: FrameRequest, options: PerceiveOptions | None = None) -> Frame:
    """The pipeline's :class:`Frame` for ``request``, with the intrinsics and depth scale of ``options``
    (default: :func:`parse_options` of the request)."""
    options = options or parse_options(request)
    intensity, depth, segments = decode_images(request.rgb, request.depth, request.segments)
    return Frame(intensity, depth, segments, options.intrinsics(), options.depth_scale)
