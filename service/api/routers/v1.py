"""``POST /v1/perceive`` (multipart or JSON) and ``GET /v1/model``.

A perceive request: body parsing on the event loop, decoding (the three images side by side) and
preprocessing in the thread pool, the model call through the micro-batcher, postprocessing, with each
stage's time in ``timings_ms``; or, with perceive processes (``Settings.perceive_processes``), all of it after
the parsing in one of those processes.
"""

from __future__ import annotations

import time

from fastapi import APIRouter, Depends, Request, Response

from service.api.descriptions import ModelDescription, describe_model
from service.api.errors import ERROR_RESPONSES, error_example
from service.api.requests import parse_json, parse_multipart
from service.api.state import ServiceState, get_perceiver, get_state
from service.errors import FieldError
from service.pipeline import EncodedFrame, Perceiver
from service.results import PerceptionResponse

router = APIRouter(prefix="/v1", tags=["v1"])

#: A 24x24 frame with two segments, as the JSON request example (the multipart request sends the same PNGs).
EXAMPLE_FRAME = {
    "rgb": "iVBORw0KGgoAAAANSUhEUgAAABgAAAAYCAAAAADFHGIkAAAAE0lEQVQoz2O0YcEOmEbBKCAfAAByIgUYRiiqCQAAAABJRU5ErkJggg==",  # noqa: E501
    "depth": "iVBORw0KGgoAAAANSUhEUgAAABgAAAAYEAAAAACVjL5nAAAAKklEQVQ4y2NkvcNAEmBiYBhsGljgrBkM//HC8kHrh1ENoxqopYFxGORpANHuEfOLZy8EAAAAAElFTkSuQmCC",  # noqa: E501
    "segments": "iVBORw0KGgoAAAANSUhEUgAAABgAAAAYCAAAAADFHGIkAAAAHElEQVQoz2NgoD1ghBNI9D8gZsKlY1SClhL0AAAGqgEgVh9jqgAAAABJRU5ErkJggg==",  # noqa: E501
    "options": {
        "fx": 525.0,
        "fy": 525.0,
        "cx": 11.5,
        "cy": 11.5,
        "depth_scale": 1000,
        "objects": [[1, 2]],
        "top_k": 2,
    },
}

_PERCEPTION_EXAMPLE = {
    "model": {"name": "part-perception", "version": "1.0.0"},
    "objects": [
        {
            "segment_ids": [1, 2],
            "bbox": [212, 96, 431, 402],
            "centroid_m": [0.12, -0.05, 1.84],
            "object_class": {"label": "chair", "probability": 0.81, "votes": {"chair": 0.81, "lamp": 0.05}},
            "rotation": {"degrees": 125.0, "bin": 12, "bin_width_degrees": 10.0, "probability": 0.42},
            "parts": [
                {
                    "segment_id": 1,
                    "pixels": 128,
                    "status": "classified",
                    "reason": None,
                    "label": "chair.back",
                    "probability": 0.77,
                    "reduced_label": "back",
                    "reduced_probability": 0.8,
                    "top_k": [
                        {"label": "chair.back", "probability": 0.77},
                        {"label": "chair.seat", "probability": 0.1},
                    ],
                    "weight": 8.71,
                },
                {
                    "segment_id": 2,
                    "pixels": 9,
                    "status": "too_small",
                    "reason": "segment has 9 pixels, fewer than 16",
                    "label": None,
                    "probability": None,
                    "reduced_label": None,
                    "reduced_probability": None,
                    "top_k": [],
                    "weight": 0.0,
                },
            ],
        }
    ],
    "unassigned_segment_ids": [],
    "timings_ms": {
        "receive": 0.4,
        "decode": 0.9,
        "preprocess": 4.1,
        "queue": 0.3,
        "model": 2.3,
        "postprocess": 0.4,
        "total": 8.6,
    },
}

_MULTIPART_SCHEMA = {
    "type": "object",
    "required": ["rgb", "depth"],
    "properties": {
        "rgb": {"type": "string", "format": "binary", "description": "8-bit PNG or JPEG, 1 or 3 channels."},
        "depth": {
            "type": "string",
            "format": "binary",
            "description": "Single-channel 16-bit PNG, `depth_scale` units per metre, 0 = no reading.",
        },
        "segments": {
            "type": "string",
            "format": "binary",
            "description": (
                "Single-channel 8- or 16-bit PNG, size of `depth`; 0 = no object, k = segment k. Optional: "
                "without it the service segments the frame itself and answers its `segmentation`."
            ),
        },
        "options": {
            "type": "string",
            "description": "JSON of `PerceiveOptions` (intrinsics, depth_scale, objects, top_k).",
            "examples": ['{"fx": 525, "fy": 525, "cx": 319.5, "cy": 239.5, "depth_scale": 1000, "top_k": 3}'],
        },
    },
}

#: The request body: both media types, for clients that can and cannot send multipart.
PERCEIVE_REQUEST_BODY = {
    "requestBody": {
        "required": True,
        "content": {
            "multipart/form-data": {
                "schema": _MULTIPART_SCHEMA,
                "encoding": {
                    "rgb": {"contentType": "image/png, image/jpeg, application/x-npy"},
                    "depth": {"contentType": "image/png, application/x-npy"},
                    "segments": {"contentType": "image/png, application/x-npy"},
                },
            },
            "application/json": {
                "schema": {"$ref": "#/components/schemas/PerceiveJSONRequest"},
                "examples": {"two-segments": {"summary": "A 24x24 frame with two segments", "value": EXAMPLE_FRAME}},
            },
        },
    }
}

#: Most parts a perceive form may have (it needs 4).
_MAX_FORM_FIELDS = 8


async def _read_request(request: Request, state: ServiceState) -> EncodedFrame:
    media = request.headers.get("content-type", "").split(";")[0].strip().lower()
    if media == "multipart/form-data":
        return await parse_multipart(request.headers["content-type"], request.stream(), _MAX_FORM_FIELDS)
    if media == "application/json":
        body = await request.body()
        return await state.offload(parse_json, body)
    raise FieldError(
        "content-type", f"must be multipart/form-data or application/json, got {media or 'none'!r}", status=415
    )


@router.post(
    "/perceive",
    response_model=PerceptionResponse,
    summary="Recognise the objects of one RGB-D frame through their parts",
    description=(
        "Send the frame as `multipart/form-data` (image files) or as `application/json` (base64 images), "
        "with or without a segment mask: without one the service finds the objects and their parts itself "
        "and answers its `segmentation`. Every segment gets an answer: classified parts carry labels, too "
        "small segments and segments without depth carry a `reason`; every object its box, centroid, class "
        "and rotation. Errors name the field at fault."
    ),
    openapi_extra=PERCEIVE_REQUEST_BODY,
    responses={
        200: {"content": {"application/json": {"example": _PERCEPTION_EXAMPLE}}},
        **ERROR_RESPONSES,
        503: {
            "description": (
                "The model is not loaded yet, or the service is busy: the queue of waiting requests is full or "
                "the request waited longer than the service's request timeout. Retry after `Retry-After` seconds "
                "(`Retry-After-Ms` milliseconds)."
            ),
            "headers": {
                "Retry-After": {"description": "Seconds to wait before retrying.", "schema": {"type": "integer"}},
                "Retry-After-Ms": {
                    "description": "The same wait in milliseconds (the refused client's turn; not rounded up).",
                    "schema": {"type": "integer"},
                },
            },
            "content": {
                "application/json": {
                    "example": error_example(
                        None, "the service is busy: 8 requests in flight and 16 waiting; retry later"
                    )
                }
            },
        },
    },
)
async def perceive(
    request: Request,
    state: ServiceState = Depends(get_state),
    perceiver: Perceiver = Depends(get_perceiver),
) -> Response:
    arrived = time.perf_counter()
    try:
        encoded = await _read_request(request, state)
        receive_ms = (time.perf_counter() - arrived) * 1000
        if state.pool is not None:  # a perceive process answers it
            response = await state.pool.perceive(encoded)
            parts = [part for obj in response.objects for part in obj.parts]
            state.metrics.observe_response(response, len(parts))
            classified = sum(part.status == "classified" for part in parts)
            if classified:  # each frame its own batch
                state.metrics.observe_batch(classified, 1, response.timings_ms["model"] / 1000)
        else:
            with state.batcher.announce() as announcement:  # a batch about to run may wait for this request's parts

                async def predict(inputs):
                    announcement.withdraw()  # its parts are in: no batch waits for them any more
                    return await state.predict(inputs)

                response = await perceiver.perceive_async(encoded, predict, state.offload)
    finally:
        state.served += 1
    response.timings_ms = {"receive": receive_ms, **response.timings_ms}
    response.timings_ms["total"] = (time.perf_counter() - arrived) * 1000
    # Serialised here, once: handed the model, FastAPI would dump it to a dict, validate that again and encode it
    # (0.3-0.5 ms a frame against 0.02-0.06 ms); ``response_model`` above still documents the answer.
    return Response(response.model_dump_json(), media_type="application/json")


@router.get(
    "/model",
    response_model=ModelDescription,
    summary="The served model: labels, inputs, outputs, version and metadata",
    responses={
        200: {
            "content": {
                "application/json": {
                    "example": {
                        "name": "part-perception",
                        "version": "1.0.0",
                        "platform": "onnx",
                        "channels": ["mask", "intensity", "depth", "normal_x", "normal_y", "normal_z"],
                        "inputs": [{"name": "input", "datatype": "FP32", "shape": [-1, 6, 96, 96]}],
                        "outputs": [{"name": "full_part", "datatype": "FP32", "shape": [-1, 28]}],
                        "labels": {
                            "classes": ["chair"],
                            "full_parts": ["chair.leg"],
                            "reduced_parts": ["leg"],
                        },
                        "rotation": {"mode": "binned", "bins": 36, "bin_width_degrees": 10.0},
                        "metadata": {
                            "mean": [0.5],
                            "scale": [1.0],
                            "data_hash": "3f2a",
                            "created": "",
                            "command": "",
                        },
                    }
                }
            }
        },
        503: {"description": "The model is not loaded yet."},
    },
)
async def model(perceiver: Perceiver = Depends(get_perceiver)) -> ModelDescription:
    return describe_model(perceiver.model)
