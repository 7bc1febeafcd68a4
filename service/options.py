"""The request options of one frame (``options`` of ``POST /v1/perceive``, ``NAME.json`` of a frame folder).

One validated model, :class:`PerceiveOptions`, for every entry point: the HTTP layer, the frame-folder
reader and the batch client all parse options here, so a frame's options mean the same everywhere.
Parsing errors are :class:`service.errors.FieldError` naming the option (``options.fx``).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Annotated, Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from service.camera import DEFAULT_DEPTH_SCALE, Intrinsics
from service.errors import FieldError
from service.labels import FULL_PARTS

SegmentId = Annotated[int, Field(ge=1, le=65535)]
_LIMIT = 1e6  # sane magnitude bound for intrinsics, pixels
_MIN_FOCAL = 1.0  # pixels: a shorter focal length would see more than a half-space
_MIN_DEPTH_SCALE = 1e-3  # depth units per metre: one unit = 1 km
_DEFAULT = Intrinsics()


class PerceiveOptions(BaseModel):
    """Camera intrinsics (pixels), depth scale (depth units per metre), object grouping, ``top_k``,
    ``unknown_below`` and ``return_segmentation``."""

    model_config = ConfigDict(extra="forbid")

    fx: float = Field(
        default=_DEFAULT.fx, ge=_MIN_FOCAL, le=_LIMIT, allow_inf_nan=False, description="Focal length x, pixels."
    )
    fy: float = Field(
        default=_DEFAULT.fy, ge=_MIN_FOCAL, le=_LIMIT, allow_inf_nan=False, description="Focal length y, pixels."
    )
    cx: float = Field(
        default=_DEFAULT.cx, ge=-_LIMIT, le=_LIMIT, allow_inf_nan=False, description="Principal point x, pixels."
    )
    cy: float = Field(
        default=_DEFAULT.cy, ge=-_LIMIT, le=_LIMIT, allow_inf_nan=False, description="Principal point y, pixels."
    )
    depth_scale: float = Field(
        default=DEFAULT_DEPTH_SCALE,
        ge=_MIN_DEPTH_SCALE,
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
    unknown_below: float = Field(
        default=0.0,
        ge=0.0,
        le=1.0,
        allow_inf_nan=False,
        description="Answer `unknown` for an object whose winning class has a vote share below this (its `votes` "
        "stay as they are; `probability` is then the vote share of `unknown`). 0 = the model's own answer. For a "
        "robot that would rather miss an object than act on a wrong one; needs a model that knows `unknown`.",
    )
    return_segmentation: bool = Field(
        default=False,
        description="Also answer the segment mask (`segmentation`) when `segments` was sent; a frame sent "
        "without `segments` always gets the service's own.",
    )

    def intrinsics(self) -> Intrinsics:
        return Intrinsics(fx=self.fx, fy=self.fy, cx=self.cx, cy=self.cy)


#: The option names (keys of ``NAME.json`` and of the ``options`` JSON).
OPTION_KEYS = frozenset(PerceiveOptions.model_fields)


def first_error(errors: Sequence[Mapping[str, Any]], prefix: str | None = None) -> tuple[str, str]:
    """(dotted field path, message) of the first pydantic error; ``loc`` ``("body", "options", "top_k")``
    becomes ``"options.top_k"``; ``prefix`` is put in front."""
    first = errors[0]
    loc = [str(p) for p in first.get("loc", ())]
    if loc and loc[0] == "body":
        loc = loc[1:]
    if prefix:
        loc = [prefix, *loc]
    message = first.get("msg", "invalid value")
    if len(errors) > 1:
        message += f" (and {len(errors) - 1} more error(s))"
    return ".".join(loc) or (prefix or "body"), message


def parse_options(value: str | bytes | Mapping[str, Any] | None) -> PerceiveOptions:
    """Options from JSON text (the multipart ``options`` field; absent or blank = defaults) or a mapping."""
    try:
        if value is None or (isinstance(value, str | bytes) and not value.strip()):
            return PerceiveOptions()
        if isinstance(value, str | bytes):
            return PerceiveOptions.model_validate_json(value)
        return PerceiveOptions.model_validate(dict(value))
    except ValidationError as exc:
        errors = exc.errors()
        if errors[0]["type"] == "json_invalid":
            raise FieldError("options", f"is not valid JSON: {errors[0]['msg']}") from None
        raise FieldError(*first_error(errors, prefix="options")) from None
