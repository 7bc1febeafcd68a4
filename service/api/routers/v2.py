"""KServe V2 / Open Inference Protocol (REST): server and model metadata, readiness, raw tensor inference.

``POST /v2/models/{name}/infer`` runs already-normalised inputs ``(N, C, 96, 96)`` FP32 through the model
(via the same micro-batcher as ``/v1/perceive``); tensor ``data`` is flat, row-major. Bad requests are 400.
"""

from __future__ import annotations

import math
from importlib.metadata import PackageNotFoundError, version
from typing import Annotated, Any, Literal

import numpy as np
from fastapi import APIRouter, Depends
from fastapi.responses import JSONResponse
from pydantic import BaseModel, ConfigDict, Field

from service.api.descriptions import TensorMetadata, model_tensors
from service.api.errors import ErrorResponse, error_example
from service.api.state import ServiceState, get_state
from service.crops import CROP_SIZE
from service.errors import FieldError, OverloadedError
from service.model import INPUT_NAME, PartModel

router = APIRouter(prefix="/v2", tags=["v2 (KServe Open Inference Protocol)"])

SERVER_NAME = "part-perception"
FiniteFloat = Annotated[float, Field(allow_inf_nan=False)]

try:
    SERVER_VERSION = version("part-perception")
except PackageNotFoundError:  # running from a source tree that is not installed
    SERVER_VERSION = "0.1.0"


class ServerMetadata(BaseModel):
    name: str = Field(examples=[SERVER_NAME])
    version: str = Field(examples=["0.1.0"])
    extensions: list[str] = Field(default_factory=list)


class ServerLive(BaseModel):
    live: bool


class ServerReady(BaseModel):
    ready: bool


class ModelReady(BaseModel):
    name: str
    ready: bool


class ModelMetadataV2(BaseModel):
    name: str = Field(examples=["part-perception"])
    versions: list[str] = Field(examples=[["1.0.0"]])
    platform: Literal["onnx"] = "onnx"
    inputs: list[TensorMetadata]
    outputs: list[TensorMetadata]


class InferInputTensor(BaseModel):
    model_config = ConfigDict(extra="forbid")

    name: str = Field(examples=[INPUT_NAME])
    shape: list[Annotated[int, Field(ge=0)]] = Field(examples=[[1, 6, CROP_SIZE, CROP_SIZE]])
    datatype: str = Field(description="Only FP32 is accepted.", examples=["FP32"])
    parameters: dict[str, Any] | None = None
    data: list[FiniteFloat] = Field(description="Flat, row-major tensor contents.")


class RequestedOutput(BaseModel):
    model_config = ConfigDict(extra="forbid")

    name: str = Field(examples=["full_part"])
    parameters: dict[str, Any] | None = None


class InferRequest(BaseModel):
    model_config = ConfigDict(extra="forbid")

    id: str | None = None
    parameters: dict[str, Any] | None = None
    inputs: list[InferInputTensor] = Field(min_length=1)
    outputs: list[RequestedOutput] | None = Field(default=None, description="Outputs to return (default: all).")


class InferOutputTensor(BaseModel):
    name: str
    shape: list[int]
    datatype: Literal["FP32"] = "FP32"
    data: list[float]


class InferResponse(BaseModel):
    model_name: str
    model_version: str
    id: str | None = None
    outputs: list[InferOutputTensor]


_NOT_FOUND = {
    404: {
        "model": ErrorResponse,
        "description": "No model of that name.",
        "content": {"application/json": {"example": error_example("name", "unknown model 'resnet'")}},
    },
    503: {"model": ErrorResponse, "description": "The model is not loaded yet."},
}
_METADATA_EXAMPLE = {
    "name": "part-perception",
    "versions": ["1.0.0"],
    "platform": "onnx",
    "inputs": [{"name": "input", "datatype": "FP32", "shape": [-1, 6, 96, 96]}],
    "outputs": [
        {"name": "object_class", "datatype": "FP32", "shape": [-1, 8]},
        {"name": "full_part", "datatype": "FP32", "shape": [-1, 28]},
    ],
}
_INFER_EXAMPLE = {
    "id": "42",
    "inputs": [{"name": "input", "shape": [1, 6, 96, 96], "datatype": "FP32", "data": [0.12, -0.5, 0.33]}],
    "outputs": [{"name": "full_part"}],
}
_INFER_RESPONSE_EXAMPLE = {
    "model_name": "part-perception",
    "model_version": "1.0.0",
    "id": "42",
    "outputs": [
        {
            "name": "object_class",
            "shape": [1, 8],
            "datatype": "FP32",
            "data": [0.6, 0.1, 0.1, 0.05, 0.05, 0.04, 0.03, 0.03],
        }
    ],
}


def _model(state: ServiceState, name: str) -> PartModel:
    model = state.model
    if model is None:
        raise OverloadedError("the model is still loading")
    if name != model.metadata.name:
        raise FieldError("name", f"unknown model {name!r}; this server serves {model.metadata.name!r}", status=404)
    return model


@router.get(
    "",
    response_model=ServerMetadata,
    summary="Server metadata",
    responses={
        200: {"content": {"application/json": {"example": {"name": SERVER_NAME, "version": "0.1.0", "extensions": []}}}}
    },
)
async def server_metadata() -> ServerMetadata:
    return ServerMetadata(name=SERVER_NAME, version=SERVER_VERSION)


@router.get(
    "/health/live",
    response_model=ServerLive,
    summary="Server liveness",
    responses={200: {"content": {"application/json": {"example": {"live": True}}}}},
)
async def server_live() -> ServerLive:
    return ServerLive(live=True)


@router.get(
    "/health/ready",
    response_model=ServerReady,
    summary="Server readiness (503 until the model is loaded)",
    responses={
        200: {"content": {"application/json": {"example": {"ready": True}}}},
        503: {"model": ServerReady, "content": {"application/json": {"example": {"ready": False}}}},
    },
)
async def server_ready(state: ServiceState = Depends(get_state)) -> ServerReady | JSONResponse:
    if state.model is None:
        return JSONResponse({"ready": False}, status_code=503)
    return ServerReady(ready=True)


@router.get(
    "/models/{name}",
    response_model=ModelMetadataV2,
    summary="Model metadata",
    responses={200: {"content": {"application/json": {"example": _METADATA_EXAMPLE}}}, **_NOT_FOUND},
)
async def model_metadata(name: str, state: ServiceState = Depends(get_state)) -> ModelMetadataV2:
    model = _model(state, name)
    inputs, outputs = model_tensors(model)
    return ModelMetadataV2(name=model.metadata.name, versions=[model.metadata.version], inputs=inputs, outputs=outputs)


@router.get(
    "/models/{name}/ready",
    response_model=ModelReady,
    summary="Model readiness",
    responses={
        200: {"content": {"application/json": {"example": {"name": "part-perception", "ready": True}}}},
        **_NOT_FOUND,
    },
)
async def model_ready(name: str, state: ServiceState = Depends(get_state)) -> ModelReady:
    model = _model(state, name)
    return ModelReady(name=model.metadata.name, ready=True)


def _input_array(tensor: InferInputTensor, channels: int) -> np.ndarray:
    expected = [channels, CROP_SIZE, CROP_SIZE]
    if tensor.name != INPUT_NAME:
        raise FieldError(
            "inputs.0.name", f"unknown input {tensor.name!r}; the model's input is {INPUT_NAME!r}", status=400
        )
    if tensor.datatype != "FP32":
        raise FieldError("inputs.0.datatype", f"must be 'FP32', got {tensor.datatype!r}", status=400)
    if len(tensor.shape) != 4 or tensor.shape[1:] != expected or tensor.shape[0] < 1:
        raise FieldError("inputs.0.shape", f"must be [N, {', '.join(map(str, expected))}] with N >= 1", status=400)
    if len(tensor.data) != math.prod(tensor.shape):
        raise FieldError(
            "inputs.0.data",
            f"has {len(tensor.data)} values, shape {tensor.shape} needs {math.prod(tensor.shape)}",
            status=400,
        )
    values = np.asarray(tensor.data, dtype=np.float64)  # checked before the cast, which would overflow to inf
    if values.size and not np.abs(values).max() <= np.finfo(np.float32).max:
        raise FieldError("inputs.0.data", "values must be finite FP32 numbers", status=400)
    return values.astype(np.float32).reshape(tensor.shape)


@router.post(
    "/models/{name}/infer",
    response_model=InferResponse,
    summary="Raw tensor inference on normalised inputs (N, C, 96, 96)",
    openapi_extra={
        "requestBody": {
            "content": {
                "application/json": {
                    "examples": {
                        "one-row": {
                            "summary": "One part; `data` shortened (it needs 6 x 96 x 96 values)",
                            "value": _INFER_EXAMPLE,
                        }
                    }
                }
            }
        }
    },
    responses={
        200: {"content": {"application/json": {"example": _INFER_RESPONSE_EXAMPLE}}},
        400: {
            "model": ErrorResponse,
            "description": "Bad tensor name, shape, datatype or data.",
            "content": {"application/json": {"example": error_example("inputs.0.shape", "must be [N, 6, 96, 96]")}},
        },
        **_NOT_FOUND,
    },
)
async def infer(name: str, body: InferRequest, state: ServiceState = Depends(get_state)) -> InferResponse:
    model = _model(state, name)
    meta = model.metadata
    if len(body.inputs) != 1:
        raise FieldError("inputs", f"the model takes exactly one input, got {len(body.inputs)}", status=400)
    wanted = [o.name for o in body.outputs] if body.outputs else list(meta.heads)
    for k, head in enumerate(wanted):
        if head not in meta.heads:
            raise FieldError(f"outputs.{k}.name", f"unknown output {head!r}; the model has {meta.heads}", status=400)
    inputs = _input_array(body.inputs[0], len(meta.channels))
    batch = await state.batcher.submit(inputs)
    if not all(np.isfinite(batch.outputs[h]).all() for h in wanted):
        raise FieldError("inputs.0.data", "the values are outside the model's numeric range", status=400)
    outputs = [
        InferOutputTensor(name=h, shape=list(batch.outputs[h].shape), data=batch.outputs[h].ravel().tolist())
        for h in wanted
    ]
    return InferResponse(model_name=meta.name, model_version=meta.version, id=body.id, outputs=outputs)
