"""Admission control: a bounded number of requests in flight and waiting, and a deadline for waiting.

As Triton's per-model queue bound and TorchServe's job queue: at most ``max_in_flight`` requests are
worked on at once and at most ``max_queue`` wait for a place; a request past those is refused at once,
and one that waited longer than ``timeout_ms`` is refused instead of served late. Refusals raise
:class:`service.errors.OverloadedError` (the HTTP layer answers 503 with ``Retry-After``), so under
overload some clients get a fast "busy, retry" and the rest fresh answers.

The ``Retry-After`` each refused client gets is its turn in a virtual queue, as a web waiting room
estimates a wait from its position and the measured throughput: refused clients are given return times
one service interval (1 / requests completed a second) apart, after the ones refused before them and the
requests already in the queue (``Retry-After-Ms`` carries the turn to the millisecond, ``Retry-After`` in
whole seconds, rounded up). Clients that honour it come back about when a place is free instead of all at
once a second later, so the server spends its CPU on answers, not on refusing the same clients again.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import time
from collections.abc import AsyncIterator, Callable

from service.errors import OverloadedError


class Admission:
    """``max_in_flight``: requests worked on at once. ``max_queue``: requests waiting beyond those.
    ``timeout_ms``: longest wait for a place, milliseconds (also the deadline a request must start by).
    ``on_refuse(reason)``: called with ``"queue_full"`` or ``"timeout"`` for every refusal (metrics).
    ``max_retry_after_s``: the longest wait a refusal suggests, seconds. Use from one event loop."""

    #: Completions (timestamps) the throughput is measured over, and the longest time span they may cover (s).
    RATE_WINDOW = 64
    RATE_HORIZON_S = 5.0

    def __init__(
        self,
        max_in_flight: int,
        max_queue: int,
        timeout_ms: float,
        on_refuse: Callable[[str], None] | None = None,
        max_retry_after_s: float = 30.0,
    ):
        if max_in_flight < 1 or max_queue < 0 or timeout_ms <= 0:
            raise ValueError("max_in_flight >= 1, max_queue >= 0 and timeout_ms > 0 are required")
        self.max_in_flight = max_in_flight
        self.max_queue = max_queue
        self.timeout_ms = timeout_ms
        self.on_refuse = on_refuse
        self.max_retry_after_s = max_retry_after_s
        self.in_flight = 0
        self.waiting = 0
        self._slots: asyncio.Semaphore | None = None  # made on first use, on the serving loop
        self._completed: collections.deque[float] = collections.deque(maxlen=self.RATE_WINDOW)
        self._next_return = 0.0  # perf_counter time the last refused client was told to come back at

    def throughput(self, now: float | None = None) -> float | None:
        """Requests completed a second over the recent completions, or None before there are enough."""
        now = time.perf_counter() if now is None else now
        recent = [t for t in self._completed if now - t <= self.RATE_HORIZON_S]
        if len(recent) < 2 or recent[-1] <= recent[0]:
            return None
        return (len(recent) - 1) / (recent[-1] - recent[0])

    def retry_after_s(self, now: float | None = None) -> float:
        """The wait given to the client refused now (seconds): one service interval after the turn of the client
        refused before it, and no sooner than the requests in flight and waiting now are done; capped at
        ``max_retry_after_s``. Each call takes a turn."""
        now = time.perf_counter() if now is None else now
        rate = self.throughput(now)
        interval = 1.0 / rate if rate else 1.0 / self.max_in_flight
        turn = max(self._next_return, now + (self.in_flight + self.waiting) * interval) + interval
        self._next_return = min(turn, now + self.max_retry_after_s)
        return self._next_return - now

    def _refuse(self, reason: str, message: str) -> OverloadedError:
        if self.on_refuse is not None:
            self.on_refuse(reason)
        return OverloadedError(message, retry_after_s=self.retry_after_s())

    @contextlib.asynccontextmanager
    async def admit(self, arrived: float | None = None) -> AsyncIterator[None]:
        """Hold a place for the body of the ``async with``. ``arrived``: ``time.perf_counter()`` when the
        request came in (default now); its wait counts from then."""
        if self._slots is None:
            self._slots = asyncio.Semaphore(self.max_in_flight)
        if self.in_flight >= self.max_in_flight and self.waiting >= self.max_queue:
            raise self._refuse(
                "queue_full",
                f"the service is busy: {self.in_flight} requests in flight and {self.waiting} waiting; retry later",
            )
        arrived = time.perf_counter() if arrived is None else arrived
        left_s = self.timeout_ms / 1000 - (time.perf_counter() - arrived)
        self.waiting += 1
        try:
            if left_s <= 0:
                raise TimeoutError
            await asyncio.wait_for(self._slots.acquire(), timeout=left_s)
        except TimeoutError:
            raise self._refuse(
                "timeout", f"the request waited more than {self.timeout_ms:g} ms for the service; retry later"
            ) from None
        finally:
            self.waiting -= 1
        self.in_flight += 1
        try:
            yield
        finally:
            self.in_flight -= 1
            self._slots.release()
            self._completed.append(time.perf_counter())
