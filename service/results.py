"""Response models of the perception API, shared by the pipeline, the HTTP layer and the clients."""

from __future__ import annotations

import base64
from typing import Literal

import cv2
import numpy as np
from pydantic import BaseModel, Field

PartStatus = Literal["classified", "too_small", "no_depth"]


class LabelProbability(BaseModel):
    label: str = Field(examples=["chair.leg"])
    probability: float = Field(ge=0, le=1, examples=[0.91])


class PartResult(BaseModel):
    """One segment's answer. Unclassified segments (``status`` other than ``classified``) carry a
    ``reason`` and null labels."""

    segment_id: int = Field(examples=[3])
    pixels: int = Field(description="Segment size in image pixels.", examples=[1840])
    status: PartStatus = Field(examples=["classified"])
    reason: str | None = Field(default=None, examples=[None])
    label: str | None = Field(
        description="Full part, `<class>.<part>`: the most likely part of the object's answered class (of an "
        "object answered `unknown`, the part's own most likely, `unknown` or a part of any class).",
        examples=["chair.leg"],
    )
    probability: float | None = Field(ge=0, le=1, description="The full-part head's probability of `label`.")
    reduced_label: str | None = Field(
        description="Reduced part (same-named parts merged): the most likely of the answered class's (of an "
        "object answered `unknown`, its own most likely).",
        examples=["leg"],
    )
    reduced_probability: float | None = Field(ge=0, le=1, examples=[0.95])
    top_k: list[LabelProbability] = Field(
        description="The full-part head's most likely parts of any class, best first (its own ranking: the first "
        "may be of another class than the object's answer)."
    )
    weight: float = Field(ge=0, description="This part's weight in the object's vote and rotation.", examples=[38.2])


class ObjectClassResult(BaseModel):
    label: str = Field(examples=["chair"])
    probability: float = Field(ge=0, le=1, examples=[0.88])
    votes: dict[str, float] = Field(description="Normalised part-vote share of every class.")


class RotationResult(BaseModel):
    """Rotation about the world vertical axis from the canonical pose, as seen from the camera."""

    degrees: float = Field(ge=0, lt=360, examples=[125.0])
    bin: int | None = Field(description="Winning bin (binned models), bin k covers [k*w, (k+1)*w).", examples=[12])
    bin_width_degrees: float | None = Field(examples=[10.0])
    probability: float | None = Field(ge=0, le=1, description="Fused probability of the winning bin.")


class ObjectResult(BaseModel):
    segment_ids: list[int] = Field(examples=[[1, 2, 3]])
    bbox: list[int] = Field(
        min_length=4,
        max_length=4,
        description="The object's pixels' box `[u0, v0, u1, v1]` in image pixels; u1 and v1 exclusive.",
        examples=[[212, 96, 431, 402]],
    )
    centroid_m: list[float] | None = Field(
        min_length=3,
        max_length=3,
        description="Median of the object's points `[x, y, z]`, metres, camera frame (x right, y down, z forward); "
        "null when none of its pixels has depth.",
        examples=[[0.12, -0.05, 1.84]],
    )
    object_class: ObjectClassResult | None = Field(description="Null when no part could be classified.")
    rotation: RotationResult | None = Field(description="Null without a rotation head or classified part.")
    parts: list[PartResult]


class ModelInfo(BaseModel):
    name: str = Field(examples=["part-perception"])
    version: str = Field(examples=["1.0.0"])


class SegmentationImage(BaseModel):
    """A segment mask as the answer carries it: a 16-bit single-channel PNG, base64, 0 = no object, k = the
    segment id that ``parts[].segment_id`` refers to."""

    encoding: Literal["png16"] = "png16"
    width: int = Field(ge=1, examples=[640])
    height: int = Field(ge=1, examples=[480])
    data: str = Field(description="Base64 of the PNG file.")

    @classmethod
    def from_array(cls, segments: np.ndarray) -> SegmentationImage:
        """Encode (H, W) non-negative integer segment ids below 65,536."""
        ok, png = cv2.imencode(".png", np.ascontiguousarray(segments, dtype=np.uint16))
        if not ok:
            raise ValueError("OpenCV could not encode the segmentation as PNG")
        h, w = segments.shape
        return cls(width=w, height=h, data=base64.b64encode(png.tobytes()).decode("ascii"))

    def to_array(self) -> np.ndarray:
        """The (height, width) uint16 segment ids."""
        image = cv2.imdecode(np.frombuffer(base64.b64decode(self.data), np.uint8), cv2.IMREAD_UNCHANGED)
        if image is None or image.shape != (self.height, self.width):
            raise ValueError("the segmentation is not a PNG of the stated size")
        return image.astype(np.uint16, copy=False)


class PerceptionResponse(BaseModel):
    model: ModelInfo
    objects: list[ObjectResult]
    segmentation: SegmentationImage | None = Field(
        default=None,
        description="The segment mask the answer refers to: always when the service segmented the frame itself "
        "(no `segments` sent), on request (`return_segmentation`) otherwise.",
    )
    unassigned_segment_ids: list[int] = Field(
        default_factory=list, description="Segment ids present in the mask but listed in no object of `objects`."
    )
    timings_ms: dict[str, float] = Field(default_factory=dict, examples=[{"preprocess": 4.1, "model": 2.3}])
