"""Response models of the perception API, shared by the pipeline, the HTTP layer and the clients."""

from __future__ import annotations

from typing import Literal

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
    label: str | None = Field(description="Full part, `<class>.<part>`.", examples=["chair.leg"])
    probability: float | None = Field(ge=0, le=1, examples=[0.91])
    reduced_label: str | None = Field(description="Reduced part (same-named parts merged).", examples=["leg"])
    reduced_probability: float | None = Field(ge=0, le=1, examples=[0.95])
    top_k: list[LabelProbability] = Field(description="Most likely full parts, best first.")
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
    object_class: ObjectClassResult | None = Field(description="Null when no part could be classified.")
    rotation: RotationResult | None = Field(description="Null without a rotation head or classified part.")
    parts: list[PartResult]


class ModelInfo(BaseModel):
    name: str = Field(examples=["part-perception"])
    version: str = Field(examples=["1.0.0"])


class PerceptionResponse(BaseModel):
    model: ModelInfo
    objects: list[ObjectResult]
    unassigned_segment_ids: list[int] = Field(
        default_factory=list, description="Segment ids present in the mask but listed in no object of `objects`."
    )
    timings_ms: dict[str, float] = Field(default_factory=dict, examples=[{"preprocess": 4.1, "model": 2.3}])
