"""Perceive processes: whole perceive requests run in a pool of processes, each with its own loaded model.

The pipeline is numpy, OpenCV and onnxruntime driven from Python: many small array operations that hold the
interpreter lock, so in one process two frames worked on side by side mostly take turns. With
``--perceive-processes N`` (``Settings.perceive_processes``) the HTTP worker still receives and parses each
request on its event loop, then hands the encoded frame to one of N processes, which decodes, segments,
crops, classifies and answers it (:meth:`service.pipeline.Perceiver.perceive`, the same answer as in-process)
and sends the response back. Frames go to whichever process is free, request by request, so the load is
even however the clients' connections are spread (``--workers`` spreads connections, not requests). The frame's
image files travel in a shared-memory block (``multiprocessing.shared_memory``, :class:`SharedBlocks`), reused
from request to request; only its name, the files' sizes and the options go through the pool's pipe (a 2.1 MB body
through the pipe took 4.3 ms against 0.45 ms for a small one: pickled, written and read back in chunks). Where no
block can be made (``/dev/shm`` full or missing) the frame goes through the pipe, with a warning logged once.

What the pool gives up: cross-request micro-batching (each process calls the model once per frame chunk). Each
process keeps a thread for the work of a frame that can run beside its own (the colour decode beside the depth's
decode and segmentation, the segmentation's encode beside the crops, each model call beside the next chunk's
crops), as the in-process driver does. The
processes start with the ``spawn`` method (onnxruntime's threads do not survive a fork) and load the model before
the service reports ready (an app given its model object, ``create_app(model=...)``, starts them with its first
request). A process that dies breaks the pool: the request in flight answers 503, and the next request gets a
fresh pool.
"""

from __future__ import annotations

import asyncio
import itertools
import multiprocessing
import os
import threading
from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from multiprocessing.shared_memory import SharedMemory
from pathlib import Path

from service.api.json_logging import get_logger
from service.errors import FieldError, OverloadedError
from service.options import PerceiveOptions
from service.pipeline import EncodedFrame, Limits, Perceiver
from service.results import PerceptionResponse

_log = get_logger("processes")

#: The perceiver of this process and its thread for the work beside the frame's own (in a pool's child only).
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


#: The shared-memory blocks this child has attached, by name, most recently used last (in a pool's child only).
_ATTACHED: dict[str, SharedMemory] = {}
#: Most blocks a child keeps attached (the parent keeps at most ``PerceiverPool``'s ``in_flight`` for reuse).
_MOST_ATTACHED = 16


def _perceive(frame: EncodedFrame) -> PerceptionResponse:
    """The answer of one frame, in a pool's child."""
    if _PERCEIVER is None:
        raise RuntimeError("this process has no model: it was not started by PerceiverPool")
    return _PERCEIVER.perceive(frame, beside=_BESIDE)


def _perceive_shared(
    block: str, reuse: bool, sizes: tuple[int, int, int | None], options: PerceiveOptions
) -> PerceptionResponse:
    """The answer of the frame whose rgb, depth and segments (None: none sent) files lie one after the other at
    the start of the shared-memory block named ``block``, of ``sizes`` bytes each. ``reuse``: the parent keeps the
    block for later frames, so it stays attached here (else it is closed once read)."""
    shared = _ATTACHED.pop(block, None) or SharedMemory(block)
    ends = itertools.accumulate((size or 0 for size in sizes), initial=0)
    rgb, depth, segments = (bytes(shared.buf[a:b]) for a, b in itertools.pairwise(ends))
    if reuse:
        _ATTACHED[block] = shared
        while len(_ATTACHED) > _MOST_ATTACHED:  # the oldest: a block the parent has let go of, most likely
            _ATTACHED.pop(next(iter(_ATTACHED))).close()
    else:
        shared.close()
    return _perceive(EncodedFrame(rgb, depth, segments if sizes[2] is not None else None, options))


class SharedBlocks:
    """Shared-memory blocks that carry frames to the processes, reused from request to request.

    A fresh block costs a page fault for each of its pages on first touch, in both processes: for a 2.1 MB frame
    about as long as sending it through the pipe (4.5 against 4.3 ms), a reused one 0.7 ms. Blocks of at most
    ``largest_kept`` bytes are kept for reuse, at most ``most_kept`` of them; larger frames get a block of their
    own, unlinked once answered."""

    def __init__(self, most_kept: int, largest_kept: int = 8 << 20):
        self.most_kept = most_kept
        self.largest_kept = largest_kept
        self._free: list[SharedMemory] = []
        self._lock = threading.Lock()
        self._closed = False

    def kept(self, block: SharedMemory) -> bool:
        """Whether ``block`` may be kept for reuse once its frame is answered."""
        return block.size <= self.largest_kept

    def take(self, size: int) -> SharedMemory:
        """A block of at least ``size`` bytes that no request is using."""
        with self._lock:
            fitting = [b for b in self._free if b.size >= size]
            if fitting:
                block = min(fitting, key=lambda b: b.size)
                self._free.remove(block)
                return block
        rounded = -(-max(size, 1) // (1 << 20)) << 20  # whole MiB, so that a slightly larger frame fits next time
        return SharedMemory(create=True, size=rounded if rounded <= self.largest_kept else max(size, 1))

    def give_back(self, block: SharedMemory) -> None:
        """Keep ``block`` for the next request, or unlink it (too large, or enough are kept)."""
        with self._lock:
            if self.kept(block) and len(self._free) < self.most_kept and not self._closed:
                self._free.append(block)
                return
        _unlink(block)

    def close(self) -> None:
        """Unlink every kept block, and from now on each block given back."""
        with self._lock:
            blocks, self._free, self._closed = self._free, [], True
        for block in blocks:
            _unlink(block)


def _unlink(block: SharedMemory) -> None:
    block.close()
    block.unlink()


def _fill(block: SharedMemory, frame: EncodedFrame) -> tuple[int, int, int | None]:
    """Write the frame's image files one after the other at the start of ``block``; their sizes (bytes; None: no
    segments)."""
    at = 0
    for data in (frame.rgb, frame.depth, frame.segments or b""):
        block.buf[at : at + len(data)] = data
        at += len(data)
    return len(frame.rgb), len(frame.depth), None if frame.segments is None else len(frame.segments)


def _nothing() -> None:
    """A call that makes the pool start a process."""


class PerceiverPool:
    """``processes`` child processes, each serving ``model_path`` with ``onnx_threads`` onnxruntime threads
    (0: one; the processes are the parallelism) and ``opencv_threads`` OpenCV threads, within ``limits``.
    ``in_flight``: most frames handed to the pool at once (the service's ``max_in_flight``): that many shared-memory
    blocks are kept for reuse (0: ``processes + 1``)."""

    def __init__(
        self,
        model_path: Path,
        processes: int,
        limits: Limits,
        onnx_threads: int = 0,
        opencv_threads: int = 1,
        start_timeout_s: float = 120.0,
        in_flight: int = 0,
    ):
        if processes < 1:
            raise ValueError(f"processes must be >= 1, got {processes}")
        self.processes = processes
        self.start_timeout_s = start_timeout_s
        self._context = multiprocessing.get_context("spawn")
        self._initargs = (str(model_path), onnx_threads or 1, opencv_threads, limits)
        self._executor: ProcessPoolExecutor | None = None
        self._blocks = SharedBlocks(most_kept=in_flight or processes + 1)
        self._lock = threading.Lock()
        self.pids: list[int] = []
        self._warned = False  # about frames going through the pipe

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
            block = self._blocks.take(len(frame.rgb) + len(frame.depth) + len(frame.segments or b""))
        except OSError as exc:  # no room in /dev/shm (a container's small default, say): the pool's pipe instead
            if not self._warned:
                _log.warning("shared memory unavailable, frames go through the pipe", extra={"error": str(exc)})
                self._warned = True
            block = None
        answered = False
        try:
            loop = asyncio.get_running_loop()
            if block is None:
                answer = await loop.run_in_executor(executor, _perceive, frame)
            else:
                sizes = _fill(block, frame)
                reuse = self._blocks.kept(block)
                answer = await loop.run_in_executor(executor, _perceive_shared, block.name, reuse, sizes, frame.options)
            answered = True
            return answer
        except BrokenProcessPool:
            self._discard(executor)
            raise OverloadedError(
                "a perceive process stopped; a fresh one is started for the next request: retry"
            ) from None
        except FieldError:
            answered = True  # the process read the frame and found it bad: the block is free again
            raise
        finally:
            if block is not None and answered:
                self._blocks.give_back(block)
            elif block is not None:  # a request given up on (a client gone, a dead process) may leave it being read
                _unlink(block)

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
        self._blocks.close()
