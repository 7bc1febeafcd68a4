"""The outer ASGI middleware: admission control of the work endpoints, and of every HTTP request its request
id, access log, metrics and a last-resort 500."""

from __future__ import annotations

import asyncio
import json
import re
import time
import uuid
from collections.abc import Callable

from starlette.datastructures import Headers, MutableHeaders
from starlette.exceptions import HTTPException
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from service.admission import Admission
from service.api.errors import error_response
from service.api.json_logging import get_logger, request_id
from service.api.metrics import Metrics
from service.errors import OverloadedError

REQUEST_ID_HEADER = "X-Request-ID"
_VALID_REQUEST_ID = re.compile(r"^[A-Za-z0-9._:\-]{1,128}$")
_log = get_logger("http")


def _endpoint(scope: Scope) -> str:
    """The matched route's path template (bounded label values for metrics), "unmatched" otherwise."""
    route = scope.get("route")
    return getattr(route, "path", None) or "unmatched"


def _declared_length(headers: Headers) -> int | None:
    """The request's ``Content-Length`` in bytes (0 without one), None when it is not a number."""
    try:
        return int(headers.get("content-length", "0"))
    except ValueError:
        return None


class BodyTooLarge(HTTPException):
    """The streamed request body passed the limit (an HTTPException: FastAPI's body parsing re-raises it)."""

    def __init__(self, limit: int):
        super().__init__(413, f"request body is larger than the limit of {limit} bytes")


class RequestMiddleware:
    """Takes the client's ``X-Request-ID`` (or makes one) and returns it, logs one JSON line per request,
    counts it in :class:`Metrics`, enforces ``max_body_bytes`` (a declared ``Content-Length`` above it: 413
    before anything is read; a longer streamed body raises :class:`BodyTooLarge` from ``receive``, which the
    HTTP error handler turns into a 413), and turns an unhandled exception into a JSON 500 instead of a
    dropped connection (logged with its traceback)."""

    def __init__(self, app: ASGIApp, metrics: Metrics, max_body_bytes: int):
        self.app = app
        self.metrics = metrics
        self.max_body_bytes = max_body_bytes

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        headers = Headers(scope=scope)
        given = headers.get(REQUEST_ID_HEADER)
        rid = given if given and _VALID_REQUEST_ID.match(given) else uuid.uuid4().hex
        token = request_id.set(rid)
        start = time.perf_counter()
        status = 500
        started = False

        async def send_with_id(message: Message) -> None:
            nonlocal status, started
            if message["type"] == "http.response.start":
                started = True
                status = message["status"]
                MutableHeaders(scope=message)[REQUEST_ID_HEADER] = rid
            await send(message)

        received = 0

        async def receive_with_limit() -> Message:
            nonlocal received
            message = await receive()
            if message["type"] == "http.request":
                received += len(message.get("body", b""))
                if received > self.max_body_bytes:
                    raise BodyTooLarge(self.max_body_bytes)
            return message

        self.metrics.in_flight.inc()
        try:
            declared = _declared_length(headers)
            if declared is not None and declared > self.max_body_bytes:
                message = f"request body is larger than the limit of {self.max_body_bytes} bytes"
                await error_response(413, "body", message)(scope, receive, send_with_id)
            else:
                await self.app(scope, receive_with_limit, send_with_id)
        except Exception:
            _log.exception("unhandled error", extra={"method": scope["method"], "path": scope["path"]})
            status = 500
            if not started:
                response = error_response(500, None, "internal server error", headers={REQUEST_ID_HEADER: rid})
                await response(scope, receive, send)
        finally:
            seconds = time.perf_counter() - start
            self.metrics.in_flight.dec()
            endpoint = _endpoint(scope)
            self.metrics.observe_request(endpoint, scope["method"], status, seconds)
            _log.info(
                "request",
                extra={
                    "method": scope["method"],
                    "path": scope["path"],
                    "endpoint": endpoint,
                    "status": status,
                    "duration_ms": round(seconds * 1000, 3),
                    "client": (scope.get("client") or ("-",))[0],
                },
            )
            request_id.reset(token)


#: The endpoints that do work and so pass admission control (perceive, and KServe V2 infer).
_ADMITTED = re.compile(r"^/v1/perceive$|^/v2/models/[^/]+/infer$")


class AdmissionMiddleware:
    """Bounds the work endpoints with :class:`service.admission.Admission`, outside everything else so that a
    refusal costs next to nothing: a 503 with ``Retry-After``, counted in ``part_requests_refused_total`` and not
    logged one by one. The refused request's body is read and dropped (nothing parsed) so the connection stays
    open for the client's retry, which costs both sides less than a new connection each time; a body longer
    than ``max_body_bytes`` is not read but answered with ``Connection: close``. Other endpoints (health,
    metrics, docs) are never queued.

    ``Retry-After`` is held to per connection: a request refused on a connection before the turn its last
    refusal gave has its 503 sent at that turn, or ``max_hold_s`` later at most (an asyncio sleep, no CPU
    meanwhile), its ``Retry-After`` counting from then, and is counted in ``part_refusals_held_total``. A
    client that resends at once is so refused about once a turn instead of hundreds of times a second, which
    would spend the CPU the answers need; clients that honour ``Retry-After`` are never held. A request the
    service can take is admitted whenever it arrives. Behind a proxy whose upstream connections carry many
    clients' requests, a hold would delay other clients' refusals: ``max_hold_s`` 0 turns it off."""

    #: Connections remembered before the ones whose turn has passed are forgotten.
    PRUNE_AT = 1024

    def __init__(
        self,
        app: ASGIApp,
        admission: Admission,
        max_body_bytes: int,
        max_hold_s: float = 5.0,
        on_hold: Callable[[], None] | None = None,
    ):
        self.app = app
        self.admission = admission
        self.max_body_bytes = max_body_bytes
        self.max_hold_s = max_hold_s
        self.on_hold = on_hold
        self._turns: dict[tuple, float] = {}  # connection (client host, port) -> perf_counter time of its turn

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http" or scope["method"] != "POST" or not _ADMITTED.match(scope["path"]):
            await self.app(scope, receive, send)
            return
        try:
            async with self.admission.admit():
                await self.app(scope, receive, send)
        except OverloadedError as exc:
            keep_alive = await _dropped_body(scope, receive, self.max_body_bytes)
            await self._hold_early_retry(scope, exc)
            await _refuse(exc, send, keep_alive)

    async def _hold_early_retry(self, scope: Scope, exc: OverloadedError) -> None:
        """Sleep until the connection's last turn when this refusal came before it; record the new turn."""
        client = scope.get("client")
        if client is None or self.max_hold_s <= 0:
            return
        key, now = tuple(client), time.perf_counter()
        turn = now + exc.retry_after_s
        held_s = min(self._turns.get(key, now) - now, exc.retry_after_s, self.max_hold_s)
        if len(self._turns) >= self.PRUNE_AT:
            self._turns = {k: t for k, t in self._turns.items() if t > now}
        self._turns[key] = turn
        if held_s > 0:
            if self.on_hold is not None:
                self.on_hold()
            await asyncio.sleep(held_s)
            exc.retry_after_s = max(turn - time.perf_counter(), 0.001)


async def _dropped_body(scope: Scope, receive: Receive, limit: int) -> bool:
    """Read the request body and drop it; False (reading nothing more) when it declares or passes ``limit``
    bytes, or the client went away."""
    declared = _declared_length(Headers(scope=scope))
    if declared is None or declared > limit:
        return False
    received = 0
    while True:
        message = await receive()
        if message["type"] != "http.request":
            return False
        received += len(message.get("body", b""))
        if received > limit:
            return False
        if not message.get("more_body", False):
            return True


async def _refuse(exc: OverloadedError, send: Send, keep_alive: bool) -> None:
    body = json.dumps({"error": {"field": None, "message": exc.message}}).encode()
    headers = [
        (b"content-type", b"application/json"),
        (b"content-length", str(len(body)).encode()),
        *((k.lower().encode(), v.encode()) for k, v in exc.retry_headers().items()),
    ]
    if not keep_alive:
        headers.append((b"connection", b"close"))
    await send({"type": "http.response.start", "status": 503, "headers": headers})
    await send({"type": "http.response.body", "body": body})
