"""Perceive processes: whole perceive requests run in a pool of processes, each with its own loaded model.

The pipeline is numpy, OpenCV and onnxruntime driven from Python: many small array operations that hold the
interpreter lock, so in one process two frames worked on side by side mostly take turns. With
``--perceive-processes N`` (``Settings.perceive_processes``) the HTTP worker still receives and parses each
request on its event loop, then hands the encoded frame to one of N processes, which decodes, segments,
crops, classifies and answers it (:meth:`service.pipeline.Perceiver.perceive`, the same answer as in-process)
and sends the response back. Frames go to whichever process is free, request by request, so the load is
even however the clients' connections are spread (``--workers`` spreads connections, not requests).

What the pool gives up: cross-request micro-batching (each process calls the model once per frame chunk). Each
process keeps a thread for the PNG work of a frame that can run beside its own (the colour decode beside the
depth's decode and segmentation, the segmentation's encode beside the crops), as the in-process driver does. The
processes start with the ``spawn`` method
(onnxruntime's threads do not survive a fork) and load the model before the service reports ready (an app
given its model object, ``create_app(model=...)``, starts them with its first request). A process
that dies breaks the pool: the request in flight answers 503, and the next request gets a fresh pool.
"""

from __future__ import annotations

import asyncio
import multiprocessing
import os
import threading
from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path

from service.errors import OverloadedError
from service.pipeline import EncodedFrame, Limits, Perceiver
from service.results import PerceptionResponse

#: The perceiver of this process and its thread for PNG work beside the frame's (in a pool's child only).
_PERCEIVER: Perceiver | None = None
_BESIDE: ThreadPoolExecutor | None = None


def _load(model_path: str, onnx_threads: int, opencv_threads: int, limits: Limits, loaded) -> None:
    """Pool initializer: load the model into this child process, then put its pid on the ``loaded`` queue."""
    global _PERCEIVER, _BESIDE
    import cv2

    from service.model import PartModel

    cv2.setNumThreads(opencv_threads)
    _PERCEIVER = Perceiver(PartModel(model_path, intra_op_threads=onnx_threads, spinning=False), limits=limits)
    _BESIDE = ThreadPoolExecutor(1, thread_name_prefix="beside")
    loaded.put(os.getpid())


def _perceive(frame: EncodedFrame) -> PerceptionResponse:
    if _PERCEIVER is None:
        raise RuntimeError("this process has no model: it was not started by PerceiverPool")
    return _PERCEIVER.perceive(frame, beside=_BESIDE)


def _nothing() -> None:
    """A call that makes the pool start a process."""


class PerceiverPool:
    """``processes`` child processes, each serving ``model_path`` with ``onnx_threads`` onnxruntime threads
    (0: one; the processes are the parallelism) and ``opencv_threads`` OpenCV threads, within ``limits``."""

    def __init__(
        self,
        model_path: Path,
        processes: int,
        limits: Limits,
        onnx_threads: int = 0,
        opencv_threads: int = 1,
        start_timeout_s: float = 120.0,
    ):
        if processes < 1:
            raise ValueError(f"processes must be >= 1, got {processes}")
        self.processes = processes
        self.start_timeout_s = start_timeout_s
        self._context = multiprocessing.get_context("spawn")
        self._initargs = (str(model_path), onnx_threads or 1, opencv_threads, limits)
        self._executor: ProcessPoolExecutor | None = None
        self._lock = threading.Lock()
        self.pids: list[int] = []

    def start(self) -> None:
        """Start every process and wait until each has loaded its model (blocking). A child whose model does not
        load breaks the pool: :class:`BrokenProcessPool`; none loaded within ``start_timeout_s``: TimeoutError."""
        with self._lock:
            if self._executor is not None:
                return
            loaded = self._context.Queue()
            executor = ProcessPoolExecutor(
                self.processes, mp_context=self._context, initializer=_load, initargs=(*self._initargs, loaded)
            )
            try:
                calls = [executor.submit(_nothing) for _ in range(self.processes)]  # a process each: none is idle yet
                for call in calls:
                    call.result(timeout=self.start_timeout_s)
                self.pids = sorted(loaded.get(timeout=self.start_timeout_s) for _ in range(self.processes))
            except BaseException:
                executor.shutdown(wait=False, cancel_futures=True)
                raise
            finally:
                loaded.close()
            self._executor = executor

    async def perceive(self, frame: EncodedFrame) -> PerceptionResponse:
        """The answer of one frame from a free process (raises what the pipeline raised; a dead process: 503)."""
        executor = self._executor
        if executor is None:
            try:
                await asyncio.to_thread(self.start)
            except (BrokenProcessPool, TimeoutError):
                raise OverloadedError("the perceive processes could not be started; retry later") from None
            executor = self._executor
        try:
            return await asyncio.get_running_loop().run_in_executor(executor, _perceive, frame)
        except BrokenProcessPool:
            self._discard(executor)
            raise OverloadedError(
                "a perceive process stopped; a fresh one is started for the next request: retry"
            ) from None

    def _discard(self, executor: ProcessPoolExecutor) -> None:
        """Forget a broken executor (the next request starts a fresh one)."""
        with self._lock:
            if self._executor is executor:
                self._executor, self.pids = None, []
        executor.shutdown(wait=False, cancel_futures=True)

    def close(self) -> None:
        """Finish the frames in flight and stop the processes (blocking)."""
        with self._lock:
            executor, self._executor, self.pids = self._executor, None, []
        if executor is not None:
            executor.shutdown(wait=True)
