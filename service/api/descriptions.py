"""Response models of the health, model-description and metrics endpoints (v1 and KServe V2)."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, Field

from service.crops import CROP_SIZE
from service.model import INPUT_NAME, PartModel


class Liveness(BaseModel):
    status: Literal["live"] = "live"


class Readiness(BaseModel):
    status: Literal["ready", "loading", "failed"] = Field(examples=["ready"])
    model: str | None = Field(default=None, description="Name of the loaded model.", examples=["part-perception"])
    detail: str | None = Field(default=None, description="Why the model failed to load.", examples=[None])


class TensorMetadata(BaseModel):
    """A model input or output; -1 in ``shape`` is a variable dimension (the batch)."""

    name: str = Field(examples=[INPUT_NAME])
    datatype: Literal["FP32"] = "FP32"
    shape: list[int] = Field(examples=[[-1, 6, CROP_SIZE, CROP_SIZE]])


class Labels(BaseModel):
    classes: list[str]
    full_parts: list[str]
    reduced_parts: list[str]


class ModelDescription(BaseModel):
    """``GET /v1/model``: what the served model reads and answers."""

    name: str = Field(examples=["part-perception"])
    version: str = Field(examples=["1.0.0"])
    platform: Literal["onnx"] = "onnx"
    channels: list[str] = Field(description="Input channels in order.", examples=[["mask", "intensity", "depth"]])
    inputs: list[TensorMetadata]
    outputs: list[TensorMetadata]
    labels: Labels
    knows_unknown: bool = Field(
        description="Whether the model answers `unknown` for objects (and parts) that are none of the 8 classes: "
        "then `unknown` ends each label list (9 classes, 29 full parts, 17 reduced parts) and every object's "
        "`votes` hold an `unknown` share. False for models of the 8 classes only (e.g. 1.2.0).",
        examples=[True],
    )
    rotation: dict = Field(
        description="`{mode: binned, bins, bin_width_degrees}` or `{mode: regression}` (degrees).",
        examples=[{"mode": "binned", "bins": 36, "bin_width_degrees": 10.0}],
    )
    metadata: dict[str, str | list[float]] = Field(
        description="Normalisation statistics (`mean`, `scale` per channel), provenance (`data_hash`, ...)."
    )


def model_tensors(model: PartModel) -> tuple[list[TensorMetadata], list[TensorMetadata]]:
    """(inputs, outputs) of the model's graph as the API describes them."""
    meta = model.metadata
    inputs = [TensorMetadata(name=INPUT_NAME, shape=[-1, len(meta.channels), CROP_SIZE, CROP_SIZE])]
    outputs = [TensorMetadata(name=h, shape=[-1, meta.output_width(h)]) for h in meta.heads]
    return inputs, outputs


def describe_model(model: PartModel) -> ModelDescription:
    meta = model.metadata
    inputs, outputs = model_tensors(model)
    return ModelDescription(
        name=meta.name,
        version=meta.version,
        channels=meta.channels,
        inputs=inputs,
        outputs=outputs,
        labels=Labels(classes=meta.classes, full_parts=meta.full_parts, reduced_parts=meta.reduced_parts),
        knows_unknown=meta.knows_unknown,
        rotation=meta.rotation,
        metadata={
            "mean": meta.mean,
            "scale": meta.scale,
            "data_hash": meta.data_hash,
            "created": meta.created,
            "command": meta.command,
        },
    )
