"""What one app instance holds while it serves: settings, metrics, the loaded model and its batcher."""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any, TypeVar

import cv2
import numpy as np
from fastapi import Depends, Request

from service.admission import Admission
from service.api.batching import MicroBatcher
from service.api.metrics import Metrics
from service.api.processes import PerceiverPool
from service.api.settings import Settings
from service.errors import OverloadedError
from service.model import PartModel
from service.pipeline import Perceiver, Prediction

T = TypeVar("T")


@dataclass
class ServiceState:
    """``status``: ``"loading"`` until the model is loaded, then ``"ready"`` (or ``"failed"``: ``error``)."""

    settings: Settings
    metrics: Metrics = field(default_factory=Metrics)
    status: str = "loading"
    error: str | None = None
    perceiver: Perceiver | None = None
    served: int = 0  # perceive requests answered (any status), for the idle memory trim
    pool: PerceiverPool | None = None  # the perceive processes (``settings.perceive_processes``), once started
    _batcher: MicroBatcher | None = None
    _executor: ThreadPoolExecutor | None = None

    def __post_init__(self) -> None:
        settings = self.settings
        self.admission = Admission(
            settings.max_in_flight, settings.max_queue, settings.request_timeout_ms, self.metrics.observe_refusal
        )

    def set_model(self, model: PartModel) -> None:
        self.perceiver = Perceiver(model, limits=self.settings.limits, observe=self.metrics.observe_response)
        self.status = "ready"

    async def offload(self, fn: Callable[..., T], *args: Any) -> T:
        """Run ``fn(*args)`` in the decode/preprocess thread pool."""
        return await asyncio.get_running_loop().run_in_executor(self.executor, fn, *args)

    async def predict(self, inputs: np.ndarray) -> Prediction:
        """One chunk of network inputs through the micro-batcher."""
        batch = await self.batcher.submit(inputs)
        return Prediction(batch.outputs, model_ms=batch.model_ms, queue_ms=batch.queue_ms)

    @property
    def executor(self) -> ThreadPoolExecutor:
        """The decode/preprocess thread pool (made on first use, again after :meth:`close`), and OpenCV's own
        threads set to ``settings.opencv_threads`` (for the whole process: it is OpenCV's one setting)."""
        if self._executor is None:
            cv2.setNumThreads(self.settings.opencv_threads or -1)  # -1: OpenCV's default, one per core
            self._executor = ThreadPoolExecutor(self.settings.preprocess_pool_size, thread_name_prefix="part-prep")
        return self._executor

    @property
    def batcher(self) -> MicroBatcher:
        """The model's micro-batcher (made on first use, again after :meth:`close`)."""
        if self._batcher is None:
            self._batcher = MicroBatcher(
                self.require_ready().model.predict,
                max_batch=self.settings.max_batch,
                max_delay_ms=self.settings.max_delay_ms,
                on_batch=self.metrics.observe_batch,
            )
        return self._batcher

    def set_failed(self, error: str) -> None:
        self.status, self.error = "failed", error

    @property
    def model(self) -> PartModel | None:
        return self.perceiver.model if self.perceiver is not None else None

    def require_ready(self) -> Perceiver:
        """The perceiver, or a 503 while the model loads (or when it failed to load)."""
        if self.perceiver is None:
            message = "the model is still loading" if self.status == "loading" else f"no model: {self.error}"
            raise OverloadedError(message)
        return self.perceiver

    def close(self) -> None:
        """Finish queued batches, then stop the threads (blocking)."""
        batcher, executor, self._batcher, self._executor = self._batcher, self._executor, None, None
        if self.pool is not None:  # stopped; a later request starts it again
            self.pool.close()
        if batcher is not None:
            batcher.close(timeout=self.settings.shutdown_timeout_s)
        if executor is not None:
            executor.shutdown(wait=True)


async def get_state(request: Request) -> ServiceState:
    """The app's state, as a FastAPI dependency (``Depends(get_state)``; tests may override it). Async, so that
    FastAPI calls it on the event loop instead of a worker thread."""
    return request.app.state.service


async def get_perceiver(state: ServiceState = Depends(get_state)) -> Perceiver:
    """The ready pipeline, as a FastAPI dependency: 503 while the model loads."""
    return state.require_ready()
