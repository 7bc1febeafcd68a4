"""Request models and parsing of ``POST /v1/perceive`` (multipart form or JSON with base64 images).

Both encodings end in the same :class:`service.pipeline.EncodedFrame`: the three image files as bytes and
validated :class:`service.options.PerceiveOptions`. Every parsing error is a :class:`service.errors.FieldError`
naming the field.
"""

from __future__ import annotations

import base64
import binascii

from pydantic import BaseModel, ConfigDict, Field, ValidationError
from starlette.datastructures import FormData, UploadFile

from service.errors import FieldError
from service.options import PerceiveOptions, first_error, parse_options
from service.pipeline import EncodedFrame

IMAGE_FIELDS = ("rgb", "depth", "segments")
#: Image fields a request may leave out: without ``segments`` the service segments the frame itself.
OPTIONAL_FIELDS = ("segments",)


class PerceiveJSONRequest(BaseModel):
    """``POST /v1/perceive`` as JSON: the images as base64 of their PNG / JPEG / .npy files."""

    model_config = ConfigDict(extra="forbid")

    rgb: str = Field(description="Base64 of an 8-bit PNG or JPEG, 1 or 3 channels.")
    depth: str = Field(description="Base64 of a single-channel 16-bit PNG.")
    segments: str | None = Field(
        default=None,
        description="Base64 of a single-channel 8- or 16-bit PNG, the size of `depth`; left out, the service "
        "segments the frame itself.",
    )
    options: PerceiveOptions | None = None


async def parse_multipart(form: FormData) -> EncodedFrame:
    """Image files and options from a parsed ``multipart/form-data`` body."""
    unknown = sorted(set(form.keys()) - {*IMAGE_FIELDS, "options"})
    if unknown:
        raise FieldError(unknown[0], f"unknown form field; expected {[*IMAGE_FIELDS, 'options']}")
    files = {}
    for name in IMAGE_FIELDS:
        values = form.getlist(name)
        if not values and name in OPTIONAL_FIELDS:
            files[name] = None
            continue
        if not values:
            raise FieldError(name, "required form field is missing")
        if len(values) > 1:
            raise FieldError(name, "form field given more than once")
        value = values[0]
        if not isinstance(value, UploadFile):
            raise FieldError(name, "must be sent as a file part (with a filename)")
        files[name] = await value.read()
    options = form.getlist("options")
    if len(options) > 1:
        raise FieldError("options", "form field given more than once")
    text = options[0] if options else None
    if isinstance(text, UploadFile):
        text = (await text.read()).decode("utf-8", errors="replace")
    return EncodedFrame(**files, options=parse_options(text))


def parse_json(body: bytes) -> EncodedFrame:
    """Images and options from an ``application/json`` body with base64 images."""
    try:
        request = PerceiveJSONRequest.model_validate_json(body)
    except ValidationError as exc:
        errors = exc.errors()
        if errors[0]["type"] == "json_invalid":
            raise FieldError("body", f"is not valid JSON: {errors[0]['msg']}", status=400) from None
        field, message = first_error(errors)
        raise FieldError(field, message) from None
    files = {}
    for name in IMAGE_FIELDS:
        if getattr(request, name) is None:
            files[name] = None
            continue
        try:
            files[name] = base64.b64decode(getattr(request, name), validate=True)
        except (binascii.Error, ValueError) as exc:
            raise FieldError(name, f"is not valid base64: {exc}") from None
    return EncodedFrame(**files, options=request.options or PerceiveOptions())
