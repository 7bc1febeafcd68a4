"""The one error shape of the API, ``{"error": {"field": ..., "message": ...}}``, and its handlers.

Bad input is a 4xx naming the field at fault; only genuine bugs are a 500 (the catch-all lives in
:class:`service.api.middleware.RequestMiddleware`, so the worker keeps serving).
"""

from __future__ import annotations

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from pydantic import BaseModel, Field
from starlette.exceptions import HTTPException as StarletteHTTPException

from service.api.batching import BatcherClosedError
from service.errors import FieldError, OverloadedError
from service.options import first_error


class ErrorDetail(BaseModel):
    field: str | None = Field(description="The request field at fault (dotted path), null when none is.")
    message: str


class ErrorResponse(BaseModel):
    error: ErrorDetail


def error_response(status: int, field: str | None, message: str, headers: dict | None = None) -> JSONResponse:
    return JSONResponse({"error": {"field": field, "message": message}}, status_code=status, headers=headers)


def error_example(field: str | None, message: str) -> dict:
    return {"error": {"field": field, "message": message}}


#: Documented error responses of the request-taking endpoints.
ERROR_RESPONSES: dict[int | str, dict] = {
    400: {
        "model": ErrorResponse,
        "description": "Malformed body.",
        "content": {
            "application/json": {
                "example": error_example("body", "is not valid JSON: Invalid JSON: EOF while parsing a value")
            }
        },
    },
    413: {
        "model": ErrorResponse,
        "description": "Body or image too large.",
        "content": {
            "application/json": {
                "example": error_example("rgb", "has 8000x8000 pixels, more than the limit of 4194304")
            }
        },
    },
    415: {
        "model": ErrorResponse,
        "description": "Unsupported media type.",
        "content": {
            "application/json": {
                "example": error_example("content-type", "must be multipart/form-data or application/json")
            }
        },
    },
    422: {
        "model": ErrorResponse,
        "description": "A field is missing or invalid.",
        "content": {"application/json": {"example": error_example("depth", "must be 16-bit, got 8-bit")}},
    },
}


async def _field_error(request: Request, exc: FieldError) -> JSONResponse:
    headers = exc.retry_headers() if isinstance(exc, OverloadedError) else None
    return error_response(exc.status, exc.field, exc.message, headers=headers)


async def _closed(request: Request, exc: BatcherClosedError) -> JSONResponse:
    return error_response(503, None, str(exc))


async def _validation_error(request: Request, exc: RequestValidationError) -> JSONResponse:
    field, message = first_error(exc.errors())
    # The Open Inference Protocol answers every bad request with 400.
    status = 400 if request.url.path.startswith("/v2/") else 422
    if exc.errors() and exc.errors()[0].get("type") == "json_invalid":
        status, field = 400, "body"
    return error_response(status, field, message)


async def _http_error(request: Request, exc: StarletteHTTPException) -> JSONResponse:
    field = "body" if exc.status_code in (400, 413) else None
    message = exc.detail if isinstance(exc.detail, str) else str(exc.detail)
    return error_response(exc.status_code, field, message, headers=getattr(exc, "headers", None))


def install_error_handlers(app: FastAPI) -> None:
    app.add_exception_handler(FieldError, _field_error)
    app.add_exception_handler(BatcherClosedError, _closed)
    app.add_exception_handler(RequestValidationError, _validation_error)
    app.add_exception_handler(StarletteHTTPException, _http_error)
