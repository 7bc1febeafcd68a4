"""Micro-batching of model calls across concurrent requests.

Requests submit their prepared inputs (N, C, 96, 96); one worker thread takes the first waiting
request, gathers others that are already waiting or, while other requests are announced (being
decoded and preprocessed, see :meth:`MicroBatcher.announce`), arrive within ``max_delay_ms`` (up to
``max_batch`` rows), runs one ``predict`` on the concatenation and hands each request its slice of
the outputs. A lone request therefore never waits for company that is not coming. While a batch
runs, new requests queue, so under load batches grow without extra delay.
A request larger than ``max_batch`` rows runs alone, never split: all parts of a frame share one call.

The worker is a plain thread that resolves each request's asyncio future on the request's own event
loop, so the event loop never blocks on the model and the batcher works from any loop.
"""

from __future__ import annotations

import asyncio
import contextlib
import queue
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field

import numpy as np

Outputs = dict[str, np.ndarray]


class BatcherClosedError(RuntimeError):
    """The batcher is shutting down and takes no more requests."""


@dataclass
class BatchResult:
    """One request's share of a batch: its outputs and how long it queued and the model ran, milliseconds."""

    outputs: Outputs
    queue_ms: float
    model_ms: float
    batch_rows: int


@dataclass
class _Item:
    inputs: np.ndarray
    loop: asyncio.AbstractEventLoop
    future: asyncio.Future
    submitted: float = field(default_factory=time.perf_counter)

    @property
    def rows(self) -> int:
        return int(self.inputs.shape[0])


_STOP = object()


def _resolve(future: asyncio.Future, result: BatchResult | None, error: BaseException | None) -> None:
    if future.done():  # the request was cancelled (client gone) while it waited
        return
    if error is not None:
        future.set_exception(error)
    else:
        future.set_result(result)


class Announcement:
    """One request's mark from :meth:`MicroBatcher.announce`."""

    def __init__(self, batcher: MicroBatcher):
        self._batcher: MicroBatcher | None = batcher

    def withdraw(self) -> None:
        """End the mark (again: nothing)."""
        batcher, self._batcher = self._batcher, None
        if batcher is not None:
            with batcher._lock:
                batcher._announced -= 1


class MicroBatcher:
    """Batches ``predict(inputs (N, C, 96, 96)) -> {head: (N, K)}`` calls across requests.

    ``max_batch``: most rows (parts) in one call. ``max_delay_ms``: longest wait for more requests
    after the first one of a batch. ``on_batch(rows, requests, seconds)``: called after every model call.
    """

    def __init__(
        self,
        predict: Callable[[np.ndarray], Outputs],
        max_batch: int = 64,
        max_delay_ms: float = 1.0,
        on_batch: Callable[[int, int, float], None] | None = None,
    ):
        if max_batch < 1 or max_delay_ms < 0:
            raise ValueError("max_batch must be >= 1 and max_delay_ms >= 0")
        self._predict = predict
        self.max_batch = max_batch
        self.max_delay = max_delay_ms / 1000.0
        self._on_batch = on_batch
        self._queue: queue.SimpleQueue = queue.SimpleQueue()
        self._carry: _Item | object | None = None
        self._thread: threading.Thread | None = None
        self._lock = threading.Lock()
        self._closed = False
        self._announced = 0

    def _ensure_started(self) -> None:
        with self._lock:
            if self._closed:
                raise BatcherClosedError("the service is shutting down")
            if self._thread is None:
                self._thread = threading.Thread(target=self._run, name="part-batcher", daemon=True)
                self._thread.start()

    @contextlib.contextmanager
    def announce(self) -> Iterator[Announcement]:
        """Mark a request on its way to :meth:`submit` (while its frame is prepared): batches wait up to
        ``max_delay_ms`` for more requests only while some are announced. The request withdraws its mark when
        it submits (:meth:`Announcement.withdraw`), so that no batch waits for a request already in it."""
        with self._lock:
            self._announced += 1
        announcement = Announcement(self)
        try:
            yield announcement
        finally:
            announcement.withdraw()

    async def submit(self, inputs: np.ndarray) -> BatchResult:
        """Queue ``inputs`` for the next batch and wait for its outputs (raises what ``predict`` raised)."""
        if inputs.shape[0] == 0:  # nothing to classify: no model call, no queueing
            return BatchResult(self._predict(inputs), 0.0, 0.0, 0)
        self._ensure_started()
        loop = asyncio.get_running_loop()
        item = _Item(inputs, loop, loop.create_future())
        self._queue.put(item)
        return await item.future

    def close(self, timeout: float | None = None) -> None:
        """Stop taking requests, finish the queued ones, and stop the worker thread (blocking)."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            thread = self._thread
        self._queue.put(_STOP)
        if thread is not None:
            thread.join(timeout)

    def _next(self, timeout: float | None) -> _Item | object | None:
        if self._carry is not None:
            item, self._carry = self._carry, None
            return item
        try:
            return self._queue.get(timeout=timeout) if timeout is None or timeout > 0 else self._queue.get_nowait()
        except queue.Empty:
            return None

    def _run(self) -> None:
        while True:
            first = self._next(None)
            if first is _STOP:
                return
            batch, rows = [first], first.rows
            deadline = time.perf_counter() + self.max_delay
            while rows < self.max_batch:
                item = self._next(deadline - time.perf_counter() if self._announced else 0)
                if item is None:
                    break
                if item is _STOP or rows + item.rows > self.max_batch:
                    self._carry = item
                    break
                batch.append(item)
                rows += item.rows
            self._execute(batch, rows)

    def _execute(self, batch: list[_Item], rows: int) -> None:
        start = time.perf_counter()
        try:
            inputs = batch[0].inputs if len(batch) == 1 else np.concatenate([b.inputs for b in batch])
            outputs = self._predict(inputs)
        except Exception as exc:  # handed to every waiting request, whose handler reports it
            for item in batch:
                self._call(item, None, exc)
            return
        seconds = time.perf_counter() - start
        offset = 0
        for item in batch:
            share = {head: values[offset : offset + item.rows] for head, values in outputs.items()}
            offset += item.rows
            result = BatchResult(share, (start - item.submitted) * 1000, seconds * 1000, rows)
            self._call(item, result, None)
        if self._on_batch is not None:
            self._on_batch(rows, len(batch), seconds)

    @staticmethod
    def _call(item: _Item, result: BatchResult | None, error: BaseException | None) -> None:
        # RuntimeError: the request's event loop is already closed, nobody is waiting.
        with contextlib.suppress(RuntimeError):
            item.loop.call_soon_threadsafe(_resolve, item.future, result, error)
