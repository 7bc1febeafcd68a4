"""Admission control: a bounded number of requests in flight and waiting, and a deadline for waiting.

As Triton's per-model queue bound and TorchServe's job queue: at most ``max_in_flight`` requests are
worked on at once and at most ``max_queue`` wait for a place; a request past those is refused at once,
and one that waited longer than ``timeout_ms`` is refused instead of served late. Refusals raise
:class:`service.errors.OverloadedError` (the HTTP layer answers 503 with ``Retry-After``), so under
overload some clients get a fast "busy, retry" and the rest fresh answers.
"""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections.abc import AsyncIterator, Callable

from service.errors import OverloadedError


class Admission:
    """``max_in_flight``: requests worked on at once. ``max_queue``: requests waiting beyond those.
    ``timeout_ms``: longest wait for a place, milliseconds (also the deadline a request must start by).
    ``on_refuse(reason)``: called with ``"queue_full"`` or ``"timeout"`` for every refusal (metrics).
    Use from one event loop."""

    def __init__(
        self,
        max_in_flight: int,
        max_queue: int,
        timeout_ms: float,
        on_refuse: Callable[[str], None] | None = None,
    ):
        if max_in_flight < 1 or max_queue < 0 or timeout_ms <= 0:
            raise ValueError("max_in_flight >= 1, max_queue >= 0 and timeout_ms > 0 are required")
        self.max_in_flight = max_in_flight
        self.max_queue = max_queue
        self.timeout_ms = timeout_ms
        self.on_refuse = on_refuse
        self.in_flight = 0
        self.waiting = 0
        self._slots: asyncio.Semaphore | None = None  # made on first use, on the serving loop

    @property
    def retry_after_s(self) -> float:
        """The wait suggested to refused clients: about one deadline, at least a second."""
        return max(1.0, self.timeout_ms / 1000)

    def _refuse(self, reason: str, message: str) -> OverloadedError:
        if self.on_refuse is not None:
            self.on_refuse(reason)
        return OverloadedError(message, retry_after_s=self.retry_after_s)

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
