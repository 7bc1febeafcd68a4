"""Typed Python clients of the perception service: :class:`PerceptionClient` and :class:`AsyncPerceptionClient`.

Both send one frame to ``POST /v1/perceive`` as multipart form data (fields ``rgb``, ``depth``, ``segments``
and the JSON ``options``) and parse the answer into :class:`service.results.PerceptionResponse`.

Images may be given as encoded bytes (PNG or JPEG), as paths to such files, or as numpy arrays, which are
encoded to lossless PNG with OpenCV (3-channel arrays are therefore read as BGR, OpenCV's channel order; depth
and segment arrays must be uint16 or uint8). Intrinsics are pixels, ``depth_scale`` depth units per metre.

Failures raise :class:`PerceptionError` carrying the HTTP status and the server's ``field`` and ``message``.
Connection errors, timeouts and 502/503/504 answers are retried ``retries`` times with exponential backoff
(``backoff * 2**attempt`` seconds, or the server's ``Retry-After-Ms`` or ``Retry-After`` when it sends one, capped at
:data:`MAX_RETRY_AFTER_S`); when they persist, :class:`ServiceUnavailable` is raised. Other answers (4xx: the
request is wrong; 500: a server bug) are raised at once, never retried. Perception is a pure function of the
request, so retrying a POST is safe.
"""

from __future__ import annotations

import asyncio
import json
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import httpx
import numpy as np
from pydantic import ValidationError

from service.errors import FieldError
from service.imaging import JPEG_SIGNATURE, PNG_SIGNATURE
from service.options import OPTION_KEYS
from service.results import PerceptionResponse

#: An image argument: encoded PNG/JPEG bytes, a path to such a file, or an array to encode as PNG.
ImageInput = bytes | str | Path | np.ndarray

#: HTTP statuses that mean "try again later" and are retried.
RETRY_STATUSES = frozenset({502, 503, 504})
#: Longest wait (seconds) honoured from a ``Retry-After`` header.
MAX_RETRY_AFTER_S = 10.0
#: Default timeout (seconds) for connecting, and for each read/write of a request.
DEFAULT_TIMEOUT_S = 30.0

_IMAGE_FIELDS = ("rgb", "depth", "segments")


class PerceptionError(FieldError):
    """The service refused or failed a request.

    ``status``: HTTP status, None when no answer came (connection error, timeout). ``field``: the request field
    at fault as the server names it (e.g. ``"depth"``, ``"options.fx"``), None when not about one field.
    """

    def __init__(self, status: int | None, field: str | None, message: str):
        super().__init__(field, message)
        self.status = status  # type: ignore[assignment]

    def __str__(self) -> str:
        where = f" [{self.field}]" if self.field else ""
        return f"{self.status if self.status is not None else 'no answer'}{where}: {self.message}"

    def to_dict(self) -> dict[str, Any]:
        """``{"status", "field", "message"}``, the error record the batch client writes."""
        return {"status": self.status, "field": self.field, "message": self.message}


class ServiceUnavailable(PerceptionError):  # noqa: N818 - the name the API docs use
    """The service could not be reached, timed out, or answered 502/503/504, on every attempt."""


def encode_image(image: ImageInput, field: str) -> bytes:
    """Encoded image bytes from bytes, a path or an array (encoded to PNG). ``field`` names it in errors."""
    if isinstance(image, bytes | bytearray | memoryview):
        data = bytes(image)
    elif isinstance(image, str | Path):
        path = Path(image)
        if not path.is_file():
            raise FileNotFoundError(f"{field}: no such image file: {path}")
        data = path.read_bytes()
    elif isinstance(image, np.ndarray):
        if image.dtype not in (np.uint8, np.uint16):
            raise ValueError(f"{field}: arrays must be uint8 or uint16 to encode as PNG, got {image.dtype}")
        if image.ndim not in (2, 3) or (image.ndim == 3 and image.shape[2] not in (1, 3, 4)):
            raise ValueError(f"{field}: array shape {image.shape} is not (H, W) or (H, W, 1|3|4)")
        ok, buffer = cv2.imencode(".png", image)
        if not ok:
            raise ValueError(f"{field}: OpenCV could not encode the array as PNG")
        data = buffer.tobytes()
    else:
        raise TypeError(f"{field}: expected bytes, a path or a numpy array, got {type(image).__name__}")
    if not data:
        raise ValueError(f"{field}: the image is empty")
    return data


def _content_type(data: bytes) -> str:
    if data.startswith(PNG_SIGNATURE):
        return "image/png"
    if data.startswith(JPEG_SIGNATURE):
        return "image/jpeg"
    if data.startswith(b"\x93NUMPY"):
        return "application/x-npy"
    return "application/octet-stream"


def build_options(**options: Any) -> dict[str, Any]:
    """The ``options`` JSON of a request from :class:`service.options.PerceiveOptions` fields (``fx``, ``fy``,
    ``cx``, ``cy`` pixels, ``depth_scale``, ``objects``, ``top_k``); options left None are omitted (the server's
    defaults apply). An unknown name is a TypeError."""
    unknown = sorted(set(options) - OPTION_KEYS)
    if unknown:
        raise TypeError(f"unknown perceive option(s) {unknown}; allowed: {sorted(OPTION_KEYS)}")
    values: dict[str, Any] = {k: v for k, v in options.items() if v is not None}
    if "objects" in values:
        values["objects"] = [[int(i) for i in group] for group in values["objects"]]
    return values


@dataclass(frozen=True)
class _Request:
    """One request's multipart content, built once and sent on every attempt."""

    files: dict[str, tuple[str, bytes, str]]
    data: dict[str, str]

    @classmethod
    def build(cls, images: Sequence[ImageInput | None], options: dict[str, Any]) -> _Request:
        files = {}
        for field, image in zip(_IMAGE_FIELDS, images, strict=True):
            if image is None and field == "segments":  # mask-free: the service segments the frame
                continue
            content = encode_image(image, field)
            files[field] = (field, content, _content_type(content))
        return cls(files=files, data={"options": json.dumps(options)})


def error_from_response(response: httpx.Response) -> PerceptionError:
    """The :class:`PerceptionError` for an error answer, using the service's ``{"error": {field, message}}``
    body, FastAPI's ``{"detail": ...}``, or the raw text."""
    status = response.status_code
    kind = ServiceUnavailable if status in RETRY_STATUSES else PerceptionError
    try:
        body = response.json()
    except ValueError:
        body = None
    if isinstance(body, dict) and isinstance(body.get("error"), dict):
        error = body["error"]
        return kind(status, error.get("field"), str(error.get("message", "")))
    if isinstance(body, dict) and "detail" in body:
        return kind(status, None, json.dumps(body["detail"]) if not isinstance(body["detail"], str) else body["detail"])
    text = response.text.strip() or response.reason_phrase
    return kind(status, None, text[:500])


def parse_response(response: httpx.Response) -> PerceptionResponse:
    """The answer of ``POST /v1/perceive`` as a :class:`PerceptionResponse`; :class:`PerceptionError` when the
    body is not one (e.g. a proxy's page or a server of another version)."""
    try:
        return PerceptionResponse.model_validate_json(response.content)
    except ValidationError as exc:
        raise PerceptionError(response.status_code, None, f"unexpected response body: {exc}") from exc


class _Exchange:
    """The request logic both clients share (sans I/O): retries and their waits, error answers, the perceive
    request. A transport sends what it builds and hands each outcome (a response or a transport error) to
    :meth:`outcome`, which returns the response, raises, or returns the seconds to wait before the next attempt.
    """

    def __init__(self, url: str, retries: int, backoff: float):
        if retries < 0:
            raise ValueError("retries must be >= 0")
        if backoff < 0:
            raise ValueError("backoff must be >= 0")
        self.url = url.rstrip("/")
        self.retries = retries
        self.backoff = backoff

    @property
    def attempts(self) -> range:
        return range(self.retries + 1)

    def outcome(self, attempt: int, result: httpx.Response | httpx.TransportError) -> httpx.Response | float:
        """The response to return, or the seconds to wait before attempt ``attempt + 1``; raises when the
        outcome is final and an error."""
        last = attempt == self.retries
        if isinstance(result, httpx.TransportError):
            if last:
                raise _transport_error(result, self.url) from result
            return self._delay(attempt, None)
        if result.status_code in RETRY_STATUSES and not last:
            return self._delay(attempt, result)
        if result.is_error:
            raise error_from_response(result)
        return result

    def _delay(self, attempt: int, response: httpx.Response | None) -> float:
        if response is not None:
            for header, unit in (("retry-after-ms", 1000.0), ("retry-after", 1.0)):
                if header in response.headers:
                    try:
                        return min(max(float(response.headers[header]) / unit, 0.0), MAX_RETRY_AFTER_S)
                    except ValueError:
                        continue  # an HTTP date: the next header, or the exponential delay
        return self.backoff * 2**attempt

    @staticmethod
    def perceive_request(rgb: ImageInput, depth: ImageInput, segments: ImageInput | None, options: dict) -> _Request:
        return _Request.build((rgb, depth, segments), build_options(**options))

    def not_ready(self, timeout_s: float) -> ServiceUnavailable:
        return ServiceUnavailable(None, None, f"{self.url} not ready after {timeout_s:g} s")


def _transport_error(exc: httpx.TransportError, url: str) -> ServiceUnavailable:
    if isinstance(exc, httpx.TimeoutException):
        return ServiceUnavailable(None, None, f"timed out talking to {url}: {type(exc).__name__}")
    return ServiceUnavailable(None, None, f"cannot reach {url}: {type(exc).__name__}: {exc}")


def _timeout(timeout: float | httpx.Timeout) -> httpx.Timeout:
    return timeout if isinstance(timeout, httpx.Timeout) else httpx.Timeout(timeout)


def _content(request: _Request | None) -> dict[str, Any]:
    return {"files": request.files, "data": request.data} if request else {}


class PerceptionClient:
    """Blocking client. ``url``: the service root (e.g. ``http://localhost:8000``). ``timeout``: seconds (or an
    ``httpx.Timeout``) per connect/read/write. ``retries``: extra attempts after a retryable failure;
    ``backoff``: first wait in seconds, doubled each attempt. ``transport``: an httpx transport to use instead of
    the network (tests, in-process apps). Use as a context manager, or call :meth:`close`."""

    def __init__(
        self,
        url: str,
        timeout: float | httpx.Timeout = DEFAULT_TIMEOUT_S,
        retries: int = 3,
        backoff: float = 0.2,
        *,
        transport: httpx.BaseTransport | None = None,
        headers: dict[str, str] | None = None,
    ):
        self._exchange = _Exchange(url, retries, backoff)
        self.url = self._exchange.url
        self._http = httpx.Client(base_url=self.url, timeout=_timeout(timeout), transport=transport, headers=headers)

    def __enter__(self) -> PerceptionClient:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    def close(self) -> None:
        self._http.close()

    def _send(self, method: str, path: str, request: _Request | None = None) -> httpx.Response:
        for attempt in self._exchange.attempts:
            try:
                result = self._http.request(method, path, **_content(request))
            except httpx.TransportError as exc:
                result = exc
            outcome = self._exchange.outcome(attempt, result)
            if isinstance(outcome, httpx.Response):
                return outcome
            time.sleep(outcome)
        raise AssertionError("unreachable: the last attempt returns or raises")

    def perceive(self, rgb: ImageInput, depth: ImageInput, segments: ImageInput, **options: Any) -> PerceptionResponse:
        """Part labels, object class and rotation for one frame. ``options``: ``fx``, ``fy``, ``cx``, ``cy``
        (pixels), ``depth_scale``, ``objects``, ``top_k`` (see the module docstring for the images)."""
        request = self._exchange.perceive_request(rgb, depth, segments, options)
        return parse_response(self._send("POST", "/v1/perceive", request))

    def model_info(self) -> dict[str, Any]:
        """The loaded model's description (``GET /v1/model``): name, version, channels, heads, ..."""
        return self._send("GET", "/v1/model").json()

    def ready(self) -> bool:
        """Whether the service has loaded its model and takes requests (one attempt, no retries)."""
        try:
            return self._http.get("/v1/health/ready").status_code == 200
        except httpx.TransportError:
            return False

    def wait_until_ready(self, timeout_s: float = 30.0, interval_s: float = 0.1) -> None:
        """Poll :meth:`ready` until it is true; :class:`ServiceUnavailable` after ``timeout_s`` seconds."""
        deadline = time.monotonic() + timeout_s
        while not self.ready():
            if time.monotonic() > deadline:
                raise self._exchange.not_ready(timeout_s)
            time.sleep(interval_s)


class AsyncPerceptionClient:
    """The asyncio twin of :class:`PerceptionClient` (same arguments and methods, awaitable), over
    ``httpx.AsyncClient``; ``transport`` may be an ``httpx.ASGITransport`` to call an app in-process.
    ``max_connections``: size of the connection pool."""

    def __init__(
        self,
        url: str,
        timeout: float | httpx.Timeout = DEFAULT_TIMEOUT_S,
        retries: int = 3,
        backoff: float = 0.2,
        *,
        transport: httpx.AsyncBaseTransport | None = None,
        headers: dict[str, str] | None = None,
        max_connections: int = 100,
    ):
        self._exchange = _Exchange(url, retries, backoff)
        self.url = self._exchange.url
        limits = httpx.Limits(max_connections=max_connections, max_keepalive_connections=max_connections)
        self._http = httpx.AsyncClient(
            base_url=self.url, timeout=_timeout(timeout), transport=transport, headers=headers, limits=limits
        )

    async def __aenter__(self) -> AsyncPerceptionClient:
        return self

    async def __aexit__(self, *exc_info: object) -> None:
        await self.aclose()

    async def aclose(self) -> None:
        await self._http.aclose()

    async def _send(self, method: str, path: str, request: _Request | None = None) -> httpx.Response:
        for attempt in self._exchange.attempts:
            try:
                result = await self._http.request(method, path, **_content(request))
            except httpx.TransportError as exc:
                result = exc
            outcome = self._exchange.outcome(attempt, result)
            if isinstance(outcome, httpx.Response):
                return outcome
            await asyncio.sleep(outcome)
        raise AssertionError("unreachable: the last attempt returns or raises")

    async def perceive(
        self, rgb: ImageInput, depth: ImageInput, segments: ImageInput | None = None, **options: Any
    ) -> PerceptionResponse:
        """See :meth:`PerceptionClient.perceive`."""
        request = self._exchange.perceive_request(rgb, depth, segments, options)
        return parse_response(await self._send("POST", "/v1/perceive", request))

    async def model_info(self) -> dict[str, Any]:
        """See :meth:`PerceptionClient.model_info`."""
        return (await self._send("GET", "/v1/model")).json()

    async def ready(self) -> bool:
        """See :meth:`PerceptionClient.ready`."""
        try:
            return (await self._http.get("/v1/health/ready")).status_code == 200
        except httpx.TransportError:
            return False

    async def wait_until_ready(self, timeout_s: float = 30.0, interval_s: float = 0.1) -> None:
        """See :meth:`PerceptionClient.wait_until_ready`."""
        deadline = time.monotonic() + timeout_s
        while not await self.ready():
            if time.monotonic() > deadline:
                raise self._exchange.not_ready(timeout_s)
            await asyncio.sleep(interval_s)
