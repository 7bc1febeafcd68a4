"""Request models and parsing of ``POST /v1/perceive`` (multipart form or JSON with base64 images).

Both encodings end in the same :class:`PerceiveInput`: the three image files as bytes and validated
:class:`PerceiveOptions`. Every parsing error is an :class:`ApiError` naming the field.
"""

from __future__ import annotations

import base64
import binascii
from dataclasses import dataclass
from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field, ValidationError
from starlette.datastructures import FormData, UploadFile

from service.api.errors import ApiError, validation_error_field
from service.camera import DEFAULT_DEPTH_SCALE, Intrinsics
from service.labels import FULL_PARTS

IMAGE_FIELDS = ("rgb", "depth", "segments")
SegmentId = Annotated[int, Field(ge=1, le=65535)]
_LIMIT = 1e6  # sane magnitude bound for intrinsics, pixels


class PerceiveOptions(BaseModel):
    """Camera intrinsics (pixels), depth scale (depth units per metre), object grouping and ``top_k``."""

    model_config = ConfigDict(extra="forbid")

    fx: float = Field(default=525.0, gt=0, le=_LIMIT, allow_inf_nan=False, description="Focal length x, pixels.")
    fy: float = Field(default=525.0, gt=0, le=_LIMIT, allow_inf_nan=False, description="Focal length y, pixels.")
    cx: float = Field(default=319.5, ge=-_LIMIT, le=_LIMIT, allow_inf_nan=False, description="Principal point x.")
    cy: float = Field(default=239.5, ge=-_LIMIT, le=_LIMIT, allow_inf_nan=False, description="Principal point y.")
    depth_scale: float = Field(
        default=DEFAULT_DEPTH_SCALE,
        gt=0,
        le=_LIMIT,
        allow_inf_nan=False,
        description="Depth image units per metre (1000 = millimetres).",
    )
    objects: list[Annotated[list[SegmentId], Field(min_length=1, max_length=65535)]] | None = Field(
        default=None,
        max_length=65535,
        description="Segment ids of each object, one list per object. Default: all segments form one object.",
        examples=[[[1, 2, 3], [4, 5]]],
    )
    top_k: int = Field(default=3, ge=1, le=len(FULL_PARTS), description="Full-part candidates listed per part.")

    def intrinsics(self) -> Intrinsics:
        return Intrinsics(fx=self.fx, fy=self.fy, cx=self.cx, cy=self.cy)


class PerceiveJSONRequest(BaseModel):
    """``POST /v1/perceive`` as JSON: the three images as base64 of their PNG/JPEG files."""

    model_config = ConfigDict(extra="forbid")

    rgb: str = Field(description="Base64 of an 8-bit PNG or JPEG, 1 or 3 channels.")
    depth: str = Field(description="Base64 of a single-channel 16-bit PNG.")
    segments: str = Field(description="Base64 of a single-channel 8- or 16-bit PNG, the size of `depth`.")
    options: PerceiveOptions | None = None


@dataclass
class PerceiveInput:
    """A parsed perceive request: PNG/JPEG bytes of each image field and the options."""

    rgb: bytes
    depth: bytes
    segments: bytes
    options: PerceiveOptions


def parse_options_text(text: str | None) -> PerceiveOptions:
    """The multipart ``options`` field (a JSON string, absent or empty = defaults)."""
    if text is None or not text.strip():
        return PerceiveOptions()
    try:
        return PerceiveOptions.model_validate_json(text)
    except ValidationError as exc:
        field, message = validation_error_field(exc.errors(), prefix="options")
        raise ApiError(422, field, message) from None


async def parse_multipart(form: FormData) -> PerceiveInput:
    """Image files and options from a parsed ``multipart/form-data`` body."""
    unknown = sorted(set(form.keys()) - {*IMAGE_FIELDS, "options"})
    if unknown:
        raise ApiError(422, unknown[0], f"unknown form field; expected {[*IMAGE_FIELDS, 'options']}")
    files = {}
    for name in IMAGE_FIELDS:
        values = form.getlist(name)
        if not values:
            raise ApiError(422, name, "required form field is missing")
        if len(values) > 1:
            raise ApiError(422, name, "form field given more than once")
        value = values[0]
        if not isinstance(value, UploadFile):
            raise ApiError(422, name, "must be sent as a file part (with a filename)")
        files[name] = await value.read()
    options = form.getlist("options")
    if len(options) > 1:
        raise ApiError(422, "options", "form field given more than once")
    text = options[0] if options else None
    if isinstance(text, UploadFile):
        text = (await text.read()).decode("utf-8", errors="replace")
    return PerceiveInput(**files, options=parse_options_text(text))


def parse_json(body: bytes) -> PerceiveInput:
    """Images and options from an ``application/json`` body with base64 images."""
    try:
        request = PerceiveJSONRequest.model_validate_json(body)
    except ValidationError as exc:
        errors = exc.errors()
        if errors[0]["type"] == "json_invalid":
            raise ApiError(400, "body", f"is not valid JSON: {errors[0]['msg']}") from None
        field, message = validation_error_field(errors)
        raise ApiError(422, field, message) from None
    files = {}
    for name in IMAGE_FIELDS:
        try:
            files[name] = base64.b64decode(getattr(request, name), validate=True)
        except (binascii.Error, ValueError) as exc:
            raise ApiError(422, name, f"is not valid base64: {exc}") from None
    return PerceiveInput(**files, options=request.options or PerceiveOptions())
