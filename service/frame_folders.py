"""Frame folders in the plain layout (docs/conventions.md): listing frames, loading their files, decoding them.

A frame ``NAME`` is ``NAME.rgb.png`` (or ``.rgb.jpg``), ``NAME.depth.png`` (uint16, ``depth_scale`` units per
metre), ``NAME.segments.png`` (uint8/uint16 segment ids, 0 = background), each image also as a NumPy ``.npy`` file
(``NAME.rgb.npy``: uint8 (H, W) or (H, W, 3) RGB; ``NAME.depth.npy``; ``NAME.segments.npy``), the optional request
options ``NAME.json`` (``fx``, ``fy``, ``cx``, ``cy`` in pixels, ``depth_scale``, ``objects``, ``top_k``) and the
optional ground truth ``NAME.truth.json``. Problems with one frame's files raise :class:`service.errors.FieldError`
naming the file or field at fault, so a batch can record them and go on.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from service.errors import FieldError
from service.options import OPTION_KEYS, parse_options
from service.pipeline import EncodedFrame

#: File name endings of each image field, in order of preference when a frame has several.
IMAGE_SUFFIXES = {
    "rgb": (".rgb.png", ".rgb.jpg", ".rgb.jpeg", ".rgb.npy"),
    "depth": (".depth.png", ".depth.npy"),
    "segments": (".segments.png", ".segments.npy"),
}
_SUFFIXES = (*(s for suffixes in IMAGE_SUFFIXES.values() for s in suffixes), ".truth.json")


@dataclass(frozen=True)
class FrameFiles:
    """The paths of one frame ``name`` in ``folder``; any of them may be missing on disk."""

    folder: Path
    name: str

    def _image(self, field: str) -> Path:
        """The first existing file of ``field`` in :data:`IMAGE_SUFFIXES` order, else the ``.png`` path."""
        for suffix in IMAGE_SUFFIXES[field]:
            path = self.folder / f"{self.name}{suffix}"
            if path.is_file():
                return path
        return self.folder / f"{self.name}{IMAGE_SUFFIXES[field][0]}"

    @property
    def rgb(self) -> Path:
        """The first existing ``NAME.rgb.{png,jpg,jpeg,npy}``, else the ``.png`` path."""
        return self._image("rgb")

    @property
    def depth(self) -> Path:
        """``NAME.depth.png`` or ``NAME.depth.npy``."""
        return self._image("depth")

    @property
    def segments(self) -> Path:
        """``NAME.segments.png`` or ``NAME.segments.npy``."""
        return self._image("segments")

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
    segments: bytes | None  # None: no mask, the service segments the frame itself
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
        raise FieldError(field, f"cannot read {path.name}: {exc}") from None


def load_options(files: FrameFiles) -> dict[str, Any]:
    """The frame's request options from ``NAME.json`` ({} when absent); unknown keys are an error."""
    if not files.options.is_file():
        return {}
    options = _read_json(files.options, "options")
    if not isinstance(options, dict):
        raise FieldError("options", f"{files.options.name} must hold a JSON object")
    unknown = sorted(set(options) - OPTION_KEYS)
    if unknown:
        raise FieldError("options", f"{files.options.name} has unknown keys {unknown}; allowed: {sorted(OPTION_KEYS)}")
    return options


def load_request(files: FrameFiles) -> FrameRequest:
    """Read the frame's images (as bytes, not decoded) and options; a frame without a segment mask is sent
    mask-free (``segments`` None)."""
    images = {}
    for field in ("rgb", "depth", "segments"):
        path = getattr(files, field)
        if path.is_file():
            images[field] = path.read_bytes()
        elif field == "segments":
            images[field] = None
        else:
            raise FieldError(field, f"missing file {path.name}")
    return FrameRequest(name=files.name, options=load_options(files), **images)


def load_truth(files: FrameFiles) -> dict[str, Any] | None:
    """The frame's ground truth ``{"class", "parts": {segment id: full part}, "rotation"?, "instance"?}``, or
    None without a truth file. ``parts`` keys are segment ids as strings; ``rotation`` is degrees."""
    if not files.truth.is_file():
        return None
    truth = _read_json(files.truth, "truth")
    if not isinstance(truth, dict) or not isinstance(truth.get("class"), str):
        raise FieldError("truth", f"{files.truth.name} must be an object with a string 'class'")
    parts = truth.get("parts", {})
    if not isinstance(parts, dict) or not all(isinstance(v, str) and "." in v for v in parts.values()):
        raise FieldError("truth", f"{files.truth.name}: 'parts' must map segment ids to '<class>.<part>' labels")
    if truth.get("rotation") is not None and not isinstance(truth["rotation"], int | float):
        raise FieldError("truth", f"{files.truth.name}: 'rotation' must be a number of degrees")
    return truth


def encoded_frame(request: FrameRequest) -> EncodedFrame:
    """The pipeline's :class:`service.pipeline.EncodedFrame` of ``request``: its options validated exactly as
    the service validates them (defaults filled in)."""
    return EncodedFrame(request.rgb, request.depth, request.segments, parse_options(request.options))
