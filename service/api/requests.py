"""Request models and parsing of ``POST /v1/perceive`` (multipart form or JSON with base64 images).

Both encodings end in the same :class:`service.pipeline.EncodedFrame`: the three image files as bytes and
validated :class:`service.options.PerceiveOptions`. Every parsing error is a :class:`service.errors.FieldError`
naming the field.

A multipart body is parsed as it streams in by python-multipart's parser (the one Starlette's forms use), each
part's bytes kept as views of the received chunks and joined once at the part's end: one copy of a multi-megabyte
``.npy`` frame, where Starlette's form spools every file part into a temporary file (on disk beyond 1 MB) and
copies it three times.
"""

from __future__ import annotations

import base64
import binascii
from collections.abc import AsyncIterator

from pydantic import BaseModel, ConfigDict, Field, ValidationError
from python_multipart import MultipartParser
from python_multipart.exceptions import FormParserError
from python_multipart.multipart import parse_options_header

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


#: The fields of a multipart perceive request.
FORM_FIELDS = (*IMAGE_FIELDS, "options")


class _FormParts:
    """python-multipart callbacks that collect the parts of one form: ``{name: (filename or None, bytes)}``.

    Only the fields of :data:`FORM_FIELDS`, each once, at most ``max_parts`` parts: anything else is refused at
    the part's headers, before its data is kept."""

    def __init__(self, max_parts: int):
        self.max_parts = max_parts
        self.parts: dict[str, tuple[str | None, bytes]] = {}
        self._header: list[bytes] = []
        self._value: list[bytes] = []
        self._disposition = b""
        self._data: list[memoryview] = []
        self._name: str | None = None
        self._filename: str | None = None
        self._count = 0

    def callbacks(self) -> dict:
        return {
            "on_part_begin": self._part_begin,
            "on_header_field": lambda data, start, end: self._header.append(data[start:end]),
            "on_header_value": lambda data, start, end: self._value.append(data[start:end]),
            "on_header_end": self._header_end,
            "on_headers_finished": self._headers_finished,
            "on_part_data": lambda data, start, end: self._data.append(memoryview(data)[start:end]),
            "on_part_end": self._part_end,
        }

    def _part_begin(self) -> None:
        self._count += 1
        if self._count > self.max_parts:
            raise FieldError("body", f"has more than {self.max_parts} form parts", status=400)
        self._disposition, self._data = b"", []

    def _header_end(self) -> None:
        if b"".join(self._header).lower() == b"content-disposition":
            self._disposition = b"".join(self._value)
        self._header, self._value = [], []

    def _headers_finished(self) -> None:
        _, params = parse_options_header(self._disposition)
        if b"name" not in params:
            raise FieldError("body", "has a form part without a Content-Disposition name", status=400)
        name = params[b"name"].decode("utf-8", errors="replace")
        if name not in FORM_FIELDS:
            raise FieldError(name, f"unknown form field; expected {list(FORM_FIELDS)}")
        if name in self.parts:
            raise FieldError(name, "form field given more than once")
        filename = params.get(b"filename")
        self._name, self._filename = name, None if filename is None else filename.decode("utf-8", errors="replace")

    def _part_end(self) -> None:
        self.parts[self._name] = (self._filename, b"".join(self._data))
        self._name, self._data = None, []


async def parse_multipart(content_type: str, chunks: AsyncIterator[bytes], max_parts: int) -> EncodedFrame:
    """Image files and options from a ``multipart/form-data`` body (``content_type`` its header with the boundary)
    read from ``chunks`` as they arrive. The image fields must be file parts (with a filename); ``options`` may be
    a plain field or a file."""
    _, params = parse_options_header(content_type)
    if not params.get(b"boundary"):
        raise FieldError("content-type", "multipart/form-data without a boundary", status=400)
    form = _FormParts(max_parts)
    try:
        parser = MultipartParser(params[b"boundary"], form.callbacks())
        async for chunk in chunks:
            parser.write(chunk)
        parser.finalize()
    except FormParserError as exc:
        raise FieldError("body", f"is not valid multipart/form-data: {exc}", status=400) from None
    files = {}
    for name in IMAGE_FIELDS:
        if name not in form.parts and name in OPTIONAL_FIELDS:
            files[name] = None
            continue
        if name not in form.parts:
            raise FieldError(name, "required form field is missing")
        filename, data = form.parts[name]
        if filename is None:
            raise FieldError(name, "must be sent as a file part (with a filename)")
        files[name] = data
    options = form.parts.get("options")
    text = None if options is None else options[1].decode("utf-8", errors="replace")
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
