"""The one orchestrator from an RGB-D frame and its segment mask to part labels, object class and rotation.

Plain Python over numpy arrays, no HTTP: the API, the batch client (``--offline``, Ray) and the
evaluation all call :class:`Perceiver`. It follows KServe's split: :meth:`Perceiver.preprocess`
(validation, the segment scan and its bounds, object grouping), the network inputs made in bounded
chunks (:meth:`Perceiver.input_chunks`: normals, crops, normalisation), ``predict`` (batched ONNX
calls), :meth:`Perceiver.postprocess` (labels, vote, rotation).

The stages are written once, in :meth:`Perceiver._stages`, as a sequence of steps; two drivers run
them: :meth:`Perceiver.perceive` in the calling thread and :meth:`Perceiver.perceive_async`, which
runs the CPU steps through an ``offload`` callable (a thread pool), all steps between two model calls in
one offloaded call (one thread, the frame's arrays in that core's caches), and the model through an
awaitable ``predict`` (the HTTP layer's micro-batcher). Both give the same answer, the same checks and the
same ``timings_ms`` (milliseconds per stage).
"""

from __future__ import annotations

import time
from collections.abc import Awaitable, Callable, Generator, Iterator, Sequence
from concurrent.futures import Executor, wait
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from service.camera import DEFAULT_DEPTH_SCALE, Intrinsics, depth_to_metres
from service.crops import CROP_SIZE, crop_object, normalise, part_inputs, square_box
from service.errors import FieldError
from service.fusion import answered_parts, answered_reduced, fuse_rotation, part_weights, vote_object_class
from service.imaging import MAX_PIXELS, NPY_SIGNATURE, decode_depth, decode_intensity, decode_segments
from service.labels import UNKNOWN, part_classes, part_reduced
from service.model import ModelError, PartModel
from service.options import PerceiveOptions
from service.results import (
    LabelProbability,
    ModelInfo,
    ObjectClassResult,
    ObjectResult,
    PartResult,
    PerceptionResponse,
    RotationResult,
    SegmentationImage,
)
from service.segmentation import SegmenterParams, segment_frame

#: Segments smaller than this many pixels are reported as ``too_small`` and not classified.
MIN_PIXELS = 16
#: With depth-based inputs, segments whose share of pixels with a depth reading is below this are ``no_depth``.
MIN_DEPTH_FRACTION = 0.2
#: A chunk of network inputs ends with an object once it holds this many rows (:meth:`Perceiver.input_chunks`).
CHUNK_AT_OBJECT = 4
#: Smallest image side in pixels (normal estimation needs a 3x3 neighbourhood).
MIN_IMAGE_SIDE = 3
_DEPTH_CHANNELS = {"depth", "normal_x", "normal_y", "normal_z"}

Outputs = dict[str, np.ndarray]


@dataclass(frozen=True)
class Limits:
    """Bounds on the work of one frame, checked before any crop is made.

    ``max_segments``: most segments in a frame; ``max_segments_per_object``: most segments in one object;
    ``chunk_parts``: most parts whose network inputs exist at once (about 0.9 MB each for 6 channels), so
    the memory of a frame is bounded whatever its size; ``max_pixels``: largest image decoded.
    """

    max_segments: int = 256
    max_segments_per_object: int = 64
    chunk_parts: int = 32
    max_pixels: int = MAX_PIXELS


@dataclass
class Frame:
    """One decoded frame.

    ``intensity``: (H, W) uint8 grey. ``depth``: (H, W) uint16, ``depth_scale`` units per metre, 0 = no
    reading. ``segments``: (H, W) integer segment ids, 0 = not part of an object; None: the pipeline segments
    the frame itself (:mod:`service.segmentation`). ``intrinsics``: pixels.
    """

    intensity: np.ndarray
    depth: np.ndarray
    segments: np.ndarray | None
    intrinsics: Intrinsics = field(default_factory=Intrinsics)
    depth_scale: float = DEFAULT_DEPTH_SCALE


@dataclass(frozen=True)
class EncodedFrame:
    """One frame as a client sends it: the image files' bytes (PNG / JPEG / .npy) and the validated options;
    ``segments`` None: the pipeline segments the frame itself."""

    rgb: bytes
    depth: bytes
    segments: bytes | None
    options: PerceiveOptions = field(default_factory=PerceiveOptions)


@dataclass(frozen=True)
class Prediction:
    """What ``predict`` gives for one chunk of inputs: the heads' outputs and its timings (milliseconds)."""

    outputs: Outputs
    model_ms: float
    queue_ms: float = 0.0


@dataclass
class _Part:
    segment_id: int
    pixels: int
    status: str
    reason: str | None = None
    row: int | None = None  # row of this part in the concatenated network inputs


@dataclass
class _Object:
    segment_ids: list[int]
    parts: list[_Part]
    box: tuple[int, int, int]  # the square crop window (u0, v0, side), image pixels
    bbox: list[int]  # [u0, v0, u1, v1] of its pixels, u1 and v1 exclusive
    centroid_m: list[float] | None  # median of its points, metres, camera frame

    @property
    def rows(self) -> list[int]:
        return [p.row for p in self.parts if p.row is not None]


@dataclass
class Prepared:
    """Output of :meth:`Perceiver.preprocess`: the frame, its objects and the bookkeeping of their parts."""

    frame: Frame
    z: np.ndarray  # (H, W) float32 metres, NaN = no reading
    objects: list[_Object]
    unassigned: list[int]
    rows: int  # parts to classify
    timings_ms: dict[str, float]
    segmented: bool = False  # the pipeline made ``frame.segments`` itself


def _check_frame(frame: Frame) -> None:
    if frame.segments is None:
        raise FieldError("segments", "the frame has no segment mask to plan from")
    if frame.intensity.ndim != 2 or frame.depth.ndim != 2 or frame.segments.ndim != 2:
        raise FieldError("rgb", "intensity, depth and segments must be single-channel 2-D images")
    if frame.depth.shape != frame.segments.shape:
        raise FieldError("segments", f"size {frame.segments.shape[::-1]} differs from depth {frame.depth.shape[::-1]}")
    if frame.intensity.shape != frame.depth.shape:
        raise FieldError("rgb", f"size {frame.intensity.shape[::-1]} differs from depth {frame.depth.shape[::-1]}")
    if min(frame.depth.shape) < MIN_IMAGE_SIDE:
        raise FieldError(
            "depth", f"must be at least {MIN_IMAGE_SIDE}x{MIN_IMAGE_SIDE} pixels, got {frame.depth.shape[::-1]}"
        )
    if not np.issubdtype(frame.segments.dtype, np.integer) or (frame.segments.size and frame.segments.min() < 0):
        raise FieldError("segments", "must hold non-negative integer segment ids")
    if not frame.depth_scale > 0:
        raise FieldError("options.depth_scale", "must be positive")


def group_objects(present: Sequence[int], objects: Sequence[Sequence[int]] | None) -> list[list[int]]:
    """Validate the request's object grouping against the segment ids present in the mask.

    Default (``objects`` None): all segments form one object.
    """
    if not present:
        raise FieldError("segments", "the mask has no segments (all pixels are 0)")
    if objects is None:
        return [list(present)]
    present_set, seen = set(present), set()
    groups = []
    for k, group in enumerate(objects):
        ids = [int(i) for i in group]
        if not ids:
            raise FieldError("options.objects", f"object {k} lists no segment ids")
        missing = sorted(set(ids) - present_set)
        if missing:
            raise FieldError("options.objects", f"object {k} lists segment ids absent from the mask: {missing}")
        repeated = sorted(seen & set(ids))
        if repeated or len(set(ids)) != len(ids):
            raise FieldError("options.objects", f"object {k} repeats segment ids {repeated or ids}")
        seen |= set(ids)
        groups.append(ids)
    return groups


# Steps the stages yield to a driver: run a function, run several side by side, or predict a chunk.
@dataclass(frozen=True)
class _Run:
    fn: Callable[..., Any]
    args: tuple = ()

    def run(self) -> Any:
        return self.fn(*self.args)


@dataclass(frozen=True)
class _RunAll:
    runs: tuple[_Run, ...]
    side_by_side: bool = False  # worth a thread each in perceive_async (PNG work: decodes, the segmentation's encode)

    def run(self) -> list:
        """The runs one after the other, here."""
        return [run.run() for run in self.runs]


@dataclass(frozen=True)
class _Done:
    response: PerceptionResponse


@dataclass(frozen=True)
class _Predict:
    """A model call on ``inputs``; ``meanwhile``: CPU work to run beside it (the next chunk's crops), whose result
    comes back beside the prediction: ``(prediction, result)``."""

    inputs: np.ndarray
    meanwhile: _Run | None = None


_Stages = Generator[Any, Any, PerceptionResponse]


def _advance(stages: _Stages, result: Any) -> _Predict | _RunAll | _Done:
    """Send ``result`` into ``stages`` and run its CPU steps here until it asks for a model call or for steps side
    by side (returned to the driver), or answers (:class:`_Done`)."""
    try:
        while True:
            step = stages.send(result)
            if isinstance(step, _Predict) or (isinstance(step, _RunAll) and step.side_by_side):
                return step
            result = step.run()
    except StopIteration as done:
        return _Done(done.value)


class Perceiver:
    """The pipeline around one loaded model.

    ``min_pixels``: smallest segment (pixels) that is classified. ``min_depth_fraction``: smallest share of
    a segment's pixels with depth for models that read depth or normals. ``limits``: bounds on one frame's
    work. ``observe(response, parts)``: called with every answer and its number of parts (metrics).
    """

    def __init__(
        self,
        model: PartModel,
        min_pixels: int = MIN_PIXELS,
        min_depth_fraction: float = MIN_DEPTH_FRACTION,
        limits: Limits = Limits(),
        observe: Callable[[PerceptionResponse, int], None] | None = None,
    ):
        if "full_part" not in model.metadata.heads:
            raise ModelError(
                f"the pipeline needs a model with a 'full_part' head, {model.path} has {model.metadata.heads}"
            )
        self.model = model
        self.meta = model.metadata
        self.min_pixels = min_pixels
        self.min_depth_fraction = min_depth_fraction
        self.limits = limits
        self.observe = observe
        params = SegmenterParams.from_dict(self.meta.segmenter) if self.meta.segmenter else SegmenterParams()
        # The segmenter keeps within the limits, so a frame sent without a mask never fails them.
        self.segmenter_params = replace(
            params,
            max_segments=min(params.max_segments, limits.max_segments),
            max_parts_per_object=min(params.max_parts_per_object, limits.max_segments_per_object),
        )
        self.part_classes = part_classes(self.meta.classes, self.meta.full_parts)  # the vote's class of each part
        self.unknown_class = self.meta.classes.index(UNKNOWN) if self.meta.knows_unknown else None
        self.part_reduced = None  # each full part's reduced part, for the answered reduced parts
        if "reduced_part" in self.meta.heads:
            self.part_reduced = part_reduced(self.meta.reduced_parts, self.meta.full_parts)
        self.needs_depth = bool(_DEPTH_CHANNELS & set(self.meta.channels))
        self.needs_normals = any(c.startswith("normal_") for c in self.meta.channels)

    # -- the drivers ------------------------------------------------------------------------------

    def perceive(
        self,
        frame: Frame | EncodedFrame,
        objects: Sequence[Sequence[int]] | None = None,
        top_k: int | None = None,
        return_segmentation: bool = False,
        beside: Executor | None = None,
    ) -> PerceptionResponse:
        """The whole pipeline for one frame in the calling thread. An :class:`EncodedFrame` is decoded first and
        brings its own ``objects``, ``top_k`` and ``return_segmentation`` (the arguments override them). A
        frame without segments is segmented first (``timings_ms["segment"]``; the answer's ``segmentation``).

        ``beside``: an executor (e.g. a thread pool of one) for the work that can run beside the calling thread's
        (the colour decode beside the depth's decode and segmentation of a frame sent without a mask, the
        segmentation's encode beside the crops, each model call beside the next chunk's crops): OpenCV's PNG codecs
        and onnxruntime release the interpreter lock, so a second core shortens the frame. None: all of it here,
        one step after the other."""
        stages = self._stages(frame, objects, top_k, return_segmentation)
        result = None
        while True:
            step = _advance(stages, result)
            if isinstance(step, _Done):
                return step.response
            if isinstance(step, _Predict):
                result = self._predict_here(step, beside)
            elif beside is None:  # steps side by side: here, one after the other
                result = step.run()
            else:
                result = _run_beside(step, beside)

    async def perceive_async(
        self,
        frame: Frame | EncodedFrame,
        predict: Callable[[np.ndarray], Awaitable[Prediction]],
        offload: Callable[..., Awaitable[Any]],
        objects: Sequence[Sequence[int]] | None = None,
        top_k: int | None = None,
        return_segmentation: bool = False,
    ) -> PerceptionResponse:
        """:meth:`perceive` for an event loop: ``offload(fn, *args)`` runs the CPU steps (e.g. in a thread pool),
        those up to the next model call in one call; PNG work side by side, one call each (the image decodes, or
        for a frame sent without a mask the colour decode beside the depth's decode and segmentation; the
        segmentation's encode beside the first chunk's crops); ``predict(inputs)`` each model call, gathered with
        the offloaded crops of the next chunk.

        One offloaded call per stretch of steps, not one per step: with a pool of two threads, handing each step
        to whichever thread is free moved the frame's arrays between the cores' caches and cost 2.3 ms of CPU a
        frame (a 640x480 frame of 4 parts: 10.5 ms against 8.2 in the calling thread)."""
        import asyncio

        stages = self._stages(frame, objects, top_k, return_segmentation)
        result = None
        while True:
            step = await offload(_advance, stages, result)
            if isinstance(step, _Done):
                return step.response
            if isinstance(step, _Predict) and step.meanwhile is None:
                result = await predict(step.inputs)
            elif isinstance(step, _Predict):  # the model call beside the next chunk's crops
                result = tuple(
                    await asyncio.gather(predict(step.inputs), offload(step.meanwhile.fn, *step.meanwhile.args))
                )
            else:  # _RunAll side by side
                done = await asyncio.gather(*(offload(r.fn, *r.args) for r in step.runs), return_exceptions=True)
                for outcome in done:  # the first bad field in request order wins
                    if isinstance(outcome, BaseException):
                        raise outcome
                result = done

    # -- the stages, written once -----------------------------------------------------------------

    def _stages(self, frame: Frame | EncodedFrame, objects, top_k, return_segmentation: bool) -> _Stages:
        t_start = time.perf_counter()
        timings: dict[str, float] = {}
        unknown_below = 0.0
        segmented, z = frame.segments is None, None
        if isinstance(frame, EncodedFrame):
            options = frame.options
            objects = options.objects if objects is None else objects
            top_k = options.top_k if top_k is None else top_k
            return_segmentation = options.return_segmentation or return_segmentation
            unknown_below = options.unknown_below
            if unknown_below > 0 and not self.meta.knows_unknown:
                raise FieldError("options.unknown_below", "needs a model that knows `unknown`; this one has 8 classes")
            frame, objects, z = yield from self._decode(frame, objects, timings)
        top_k = 3 if top_k is None else top_k

        if frame.segments is None:
            t0 = time.perf_counter()
            frame, objects, z = yield _Run(self.segment, (frame,))
            timings["segment"] = (time.perf_counter() - t0) * 1000
        t0 = time.perf_counter()
        prepared = yield _Run(self.preprocess, (frame, objects, segmented, z))
        chunks = self.input_chunks(prepared)
        preprocess_ms = (time.perf_counter() - t0) * 1000
        model_ms = queue_ms = 0.0
        parts: list[Outputs] = []
        # The segmentation image is encoded beside the first chunk's crops (PNG of 16-bit ids: ~3 ms at 640x480),
        # each model call beside the next chunk's crops.
        encode = [_Run(SegmentationImage.from_array, (frame.segments,))] if segmented or return_segmentation else []
        segmentation = None
        t0 = time.perf_counter()
        inputs, *encoded = yield _RunAll((_Run(next, (chunks, None)), *encode), side_by_side=bool(encode))
        if encoded:
            segmentation, encode = encoded[0], []
        preprocess_ms += (time.perf_counter() - t0) * 1000
        predicted = 0  # rows through the model so far
        while inputs is not None:
            predicted += len(inputs)
            prediction, inputs, crops_ms = yield from self._predict_step(
                inputs, None if predicted == prepared.rows else chunks
            )
            preprocess_ms += crops_ms
            if not all(np.isfinite(v).all() for v in prediction.outputs.values()):
                raise FieldError("options", "the frame's values are outside the model's numeric range")
            parts.append(prediction.outputs)
            model_ms += prediction.model_ms
            queue_ms += prediction.queue_ms
        if predicted != prepared.rows:
            raise RuntimeError("input_chunks made fewer rows than the frame's parts")
        timings.update(preprocess=preprocess_ms, queue=queue_ms, model=model_ms)
        outputs = {h: np.concatenate([p[h] for p in parts]) for h in parts[0]} if parts else self._no_outputs()
        prepared.timings_ms.update(timings)
        response = self.postprocess(prepared, outputs, top_k, unknown_below)
        if encode:  # no chunk to encode it beside
            segmentation = yield encode[0]
        response.segmentation = segmentation
        response.timings_ms["total"] = (time.perf_counter() - t_start) * 1000
        if self.observe is not None:
            self.observe(response, sum(len(o.parts) for o in prepared.objects))
        return response

    def _predict_step(self, inputs: np.ndarray, chunks: Iterator[np.ndarray] | None) -> _Stages:
        """The stage of one model call: (its :class:`Prediction`, the next chunk made beside it or None when
        ``chunks`` is None (the last chunk), the milliseconds that chunk took)."""
        if chunks is None:
            return (yield _Predict(inputs)), None, 0.0
        prediction, (next_inputs, crops_ms) = yield _Predict(inputs, _Run(_timed_next, (chunks,)))
        return prediction, next_inputs, crops_ms

    def _predict_here(self, step: _Predict, beside: Executor | None) -> Prediction | tuple:
        """A model call in the calling thread; its ``meanwhile`` run, if any, here after it, or here beside it
        while ``beside`` runs the model (onnxruntime releases the interpreter lock)."""

        def predict() -> Prediction:
            t0 = time.perf_counter()
            outputs = self.model.predict(step.inputs)
            return Prediction(outputs, model_ms=(time.perf_counter() - t0) * 1000)

        if step.meanwhile is None:
            return predict()
        if beside is None:
            return predict(), step.meanwhile.run()
        model_call = beside.submit(predict)
        try:
            result = step.meanwhile.run()
        finally:
            wait([model_call])
        return model_call.result(), result

    def _no_outputs(self) -> Outputs:
        return {h: np.zeros((0, self.meta.output_width(h)), np.float32) for h in self.meta.heads}

    def _decode(self, frame: EncodedFrame, objects, timings: dict[str, float]) -> _Stages:
        """The stage that decodes an encoded frame: (the :class:`Frame`, its objects, its depth in metres or None).
        A frame sent without a mask is segmented from its depth image alone, beside the colour image's decode
        (``timings["decode"]``: until both images are decoded; ``timings["segment"]``)."""
        limit, options = self.limits.max_pixels, frame.options
        compressed = any(not data.startswith(NPY_SIGNATURE) for data in (frame.rgb, frame.depth))
        t0 = time.perf_counter()
        if frame.segments is None:
            segment = (frame.depth, limit, options.intrinsics(), options.depth_scale)
            runs = (_Run(_decoded_at, (decode_intensity, frame.rgb, limit)), _Run(self._decode_segment, segment))
            (intensity, rgb_at), (segmented, depth_at, segment_ms) = yield _RunAll(runs, side_by_side=compressed)
            timings.update(decode=(max(rgb_at, depth_at) - t0) * 1000, segment=segment_ms)
            found, objects, z = segmented
            return replace(found, intensity=intensity), objects, z
        decodes = (
            _Run(decode_intensity, (frame.rgb, limit)),
            _Run(decode_depth, (frame.depth, limit)),
            _Run(decode_segments, (frame.segments, limit)),
        )
        intensity, depth, segments = yield _RunAll(decodes, side_by_side=compressed)
        timings["decode"] = (time.perf_counter() - t0) * 1000
        return Frame(intensity, depth, segments, options.intrinsics(), options.depth_scale), objects, None

    # -- segment (frames sent without a mask) ----------------------------------------------------

    def _decode_segment(
        self, data: bytes, max_pixels: int, intrinsics: Intrinsics, depth_scale: float
    ) -> tuple[tuple[Frame, list[list[int]], np.ndarray], float, float]:
        """Decode a depth image and :meth:`segment` it: (the frame (intensity still empty), its objects, its depth
        in metres), the ``perf_counter`` time the decode ended (seconds), and the segmentation's milliseconds."""
        depth = decode_depth(data, max_pixels)
        decoded_at = time.perf_counter()
        empty = np.zeros((0, 0), np.uint8)
        found = self.segment(Frame(empty, depth, None, intrinsics, depth_scale))
        return found, decoded_at, (time.perf_counter() - decoded_at) * 1000

    def segment(self, frame: Frame) -> tuple[Frame, list[list[int]], np.ndarray]:
        """The frame with the segments the bottom-up segmenter finds (with the model's segmenter parameters),
        its objects, and the depth in metres it segmented (for :meth:`preprocess`). A depth image without any
        valid reading is a :class:`FieldError` naming ``depth``."""
        if frame.depth.ndim != 2:
            raise FieldError("depth", "must be a single-channel 2-D image")
        z = depth_to_metres(frame.depth, frame.depth_scale)
        found = segment_frame(z, frame.intrinsics, self.segmenter_params)
        return replace(frame, segments=found.segments), found.objects, z

    # -- preprocess -------------------------------------------------------------------------------

    def preprocess(
        self,
        frame: Frame,
        objects: Sequence[Sequence[int]] | None = None,
        segmented: bool = False,
        z: np.ndarray | None = None,
    ) -> Prepared:
        """Validate the frame and plan its work from the object pixels alone (most of a frame is background):
        segment sizes, the bounds of :class:`Limits`, object grouping, crop boxes and boxes, centroids, which
        parts are classified. ``segmented``: the segments are the pipeline's own, so none found is no error.
        ``z``: the frame's depth in metres when the caller has it already (:meth:`segment`)."""
        t0 = time.perf_counter()
        _check_frame(frame)
        w = frame.segments.shape[1]
        where = np.flatnonzero(frame.segments.ravel() != 0)  # ascending: row-major pixel indices
        ids_at = frame.segments.ravel()[where]
        counts = np.bincount(ids_at)
        present = np.flatnonzero(counts)
        if present.size > self.limits.max_segments:
            raise FieldError(
                "segments", f"has {present.size} segments, more than the limit of {self.limits.max_segments}"
            )
        pixels = {int(i): int(counts[i]) for i in present}
        groups = [] if segmented and not pixels else group_objects(list(pixels), objects)
        for k, group in enumerate(groups):
            if len(group) > self.limits.max_segments_per_object:
                raise FieldError(
                    "segments",
                    f"object {k} has {len(group)} segments, more than the limit of "
                    f"{self.limits.max_segments_per_object} per object",
                )
        assigned = {i for g in groups for i in g}
        unassigned = [i for i in pixels if i not in assigned]
        if self.needs_depth:
            with_depth = np.bincount(ids_at[frame.depth.ravel()[where] > 0], minlength=len(counts))

        if z is None:
            z = depth_to_metres(frame.depth, frame.depth_scale)
        planned, row = [], 0
        one = len(groups) == 1 and not unassigned  # the one object is every object pixel
        pixel_sets = [where] if one else _pixels_by_object(where, ids_at, groups, len(counts))
        for group, at in zip(groups, pixel_sets, strict=True):
            rows, cols = np.divmod(at, w)
            v0, v1, u0, u1 = int(rows[0]), int(rows[-1]) + 1, int(cols.min()), int(cols.max()) + 1
            box = square_box(v0, v1, u0, u1)
            parts = []
            for sid in group:
                part = self._screen(sid, pixels[sid], with_depth[sid] if self.needs_depth else pixels[sid])
                if part.status == "classified":
                    part.row, row = row, row + 1
                parts.append(part)
            centroid = _centroid(z.ravel()[at], rows, cols, frame.intrinsics)
            planned.append(_Object(group, parts, box, [u0, v0, u1, v1], centroid))
        timings = {"preprocess": (time.perf_counter() - t0) * 1000}
        return Prepared(
            frame=frame, z=z, objects=planned, unassigned=unassigned, rows=row, timings_ms=timings, segmented=segmented
        )

    def _screen(self, segment_id: int, pixels: int, with_depth: int) -> _Part:
        """Whether a segment is classified, or why not."""
        if pixels < self.min_pixels:
            return _Part(segment_id, pixels, "too_small", f"segment has {pixels} pixels, fewer than {self.min_pixels}")
        share = with_depth / pixels
        if self.needs_depth and share < self.min_depth_fraction:
            reason = f"{share:.0%} of its pixels have depth, fewer than {self.min_depth_fraction:.0%}"
            return _Part(segment_id, pixels, "no_depth", reason)
        return _Part(segment_id, pixels, "classified")

    def input_chunks(self, prepared: Prepared) -> Iterator[np.ndarray]:
        """Normalised network inputs of the classified parts, in row order, at most ``limits.chunk_parts`` rows
        (N, C, 96, 96) at a time: each object is cropped once and its parts' inputs written into the chunk being
        filled, so the parts of several small objects share one model call; a chunk also ends with an object once
        it holds :data:`CHUNK_AT_OBJECT` rows, so that its model call runs beside the next object's crops."""
        frame, meta, size = prepared.frame, self.meta, self.limits.chunk_parts
        shape = (len(meta.channels), CROP_SIZE, CROP_SIZE)
        chunk, filled, left = None, 0, prepared.rows

        def finished() -> np.ndarray:
            done = chunk[:filled]
            normalise(done, meta.mean, meta.scale, out=done)
            if not np.isfinite(done).all():
                raise FieldError("options", "depth_scale and intrinsics give non-finite network inputs for this frame")
            return done

        for obj in prepared.objects:
            keep = np.array([k for k, p in enumerate(obj.parts) if p.row is not None], dtype=np.int64)
            if not keep.size:
                continue
            crop = crop_object(
                frame.intensity,
                prepared.z,
                frame.segments,
                obj.segment_ids,
                frame.intrinsics,
                box=obj.box,
                normals=self.needs_normals,
            )
            start = 0
            while start < keep.size:
                if chunk is None:
                    chunk, filled = np.empty((min(size, left), *shape), dtype=np.float32), 0
                take = min(len(chunk) - filled, keep.size - start)
                part_inputs(crop, meta.channels, keep[start : start + take], out=chunk[filled : filled + take])
                start, filled, left = start + take, filled + take, left - take
                if filled == len(chunk) or (start == keep.size and filled >= CHUNK_AT_OBJECT):
                    yield finished()
                    chunk = None

    def inputs(self, prepared: Prepared) -> np.ndarray:
        """All of :meth:`input_chunks` in one array (N, C, 96, 96): for tests and benchmarks of small frames."""
        chunks = list(self.input_chunks(prepared))
        c = len(self.meta.channels)
        return np.concatenate(chunks) if chunks else np.zeros((0, c, CROP_SIZE, CROP_SIZE), np.float32)

    # -- postprocess ------------------------------------------------------------------------------

    def postprocess(
        self, prepared: Prepared, outputs: Outputs, top_k: int = 3, unknown_below: float = 0.0
    ) -> PerceptionResponse:
        """Turn the model's outputs for the prepared parts (rows in order) into the response; objects whose winning
        class has a vote share under ``unknown_below`` are answered ``unknown`` (models that know it)."""
        t0 = time.perf_counter()
        results = [self._object_result(obj, outputs, top_k, unknown_below) for obj in prepared.objects]
        timings = dict(prepared.timings_ms)
        timings["postprocess"] = (time.perf_counter() - t0) * 1000
        return PerceptionResponse(
            model=ModelInfo(name=self.meta.name, version=self.meta.version),
            objects=results,
            unassigned_segment_ids=prepared.unassigned,
            timings_ms=timings,
        )

    def _object_result(self, obj: _Object, outputs: Outputs, top_k: int, unknown_below: float = 0.0) -> ObjectResult:
        """The object's answer: its class voted by its parts, their fused rotation, and each part answered the most
        likely part of that class (``service.fusion.answered_parts``: of an object answered ``unknown``, its own most
        likely part; the full-part head's ranking in ``top_k``)."""
        full = outputs["full_part"]
        rows = np.array(obj.rows, dtype=np.int64)
        pix = np.array([p.pixels for p in obj.parts if p.row is not None])
        object_class = rotation = None
        answered: dict[int, tuple[int, int | None]] = {}  # row -> (full part, reduced part) answered
        weight_of_row: dict[int, float] = {}
        if rows.size:
            weights = part_weights(pix, full[rows])
            weight_of_row = dict(zip(rows.tolist(), weights.tolist(), strict=True))
            votes = vote_object_class(full[rows], weights, self.part_classes)
            best = int(np.argmax(votes))
            if votes[best] < unknown_below and self.unknown_class is not None:
                best = self.unknown_class
            object_class = ObjectClassResult(
                label=self.meta.classes[best],
                probability=float(votes[best]),
                votes={c: float(v) for c, v in zip(self.meta.classes, votes, strict=True)},
            )
            full_answer = answered_parts(full[rows], self.part_classes, best, self.unknown_class).tolist()
            reduced_answer: list[int | None] = [None] * rows.size
            if self.part_reduced is not None:
                reduced = outputs["reduced_part"][rows]
                reduced_answer = answered_reduced(
                    reduced, self.part_classes, self.part_reduced, best, self.unknown_class
                ).tolist()
            answered = dict(zip(rows.tolist(), zip(full_answer, reduced_answer, strict=True), strict=True))
            if "rotation" in outputs:
                rotation = self._rotation(outputs["rotation"][rows], weights)
        parts = [
            self._part_result(p, outputs, top_k, weight_of_row[p.row], *answered[p.row])
            if p.row is not None
            else _unclassified(p)
            for p in obj.parts
        ]
        return ObjectResult(
            segment_ids=obj.segment_ids,
            bbox=obj.bbox,
            centroid_m=obj.centroid_m,
            object_class=object_class,
            rotation=rotation,
            parts=parts,
        )

    def _part_result(
        self, part: _Part, outputs: Outputs, top_k: int, weight: float, full_part: int, reduced_part: int | None
    ) -> PartResult:
        """One classified part answered ``full_part`` and ``reduced_part`` (indices into the model's lists), with
        the heads' probabilities of them and the full-part head's ``top_k`` most likely parts."""
        meta = self.meta
        probs = outputs["full_part"][part.row]
        order = np.argsort(-probs)[:top_k]
        reduced_label = reduced_probability = None
        if reduced_part is not None:
            reduced_label = meta.reduced_parts[reduced_part]
            reduced_probability = float(outputs["reduced_part"][part.row][reduced_part])
        return PartResult(
            segment_id=part.segment_id,
            pixels=part.pixels,
            status="classified",
            label=meta.full_parts[full_part],
            probability=float(probs[full_part]),
            reduced_label=reduced_label,
            reduced_probability=reduced_probability,
            top_k=[LabelProbability(label=meta.full_parts[i], probability=float(probs[i])) for i in order],
            weight=weight,
        )

    def _rotation(self, values: np.ndarray, weights: np.ndarray) -> RotationResult:
        mode = self.meta.rotation["mode"]
        degrees, best, probability = fuse_rotation(values, weights, mode)
        width = float(self.meta.rotation["bin_width_degrees"]) if mode == "binned" else None
        return RotationResult(degrees=degrees, bin=best, bin_width_degrees=width, probability=probability)


def _pixels_by_object(
    where: np.ndarray, ids_at: np.ndarray, groups: list[list[int]], id_bound: int
) -> list[np.ndarray]:
    """The pixel indices ``where`` (ascending, of segment ids ``ids_at`` below ``id_bound``) of each object of
    ``groups``, each ascending: one stable sort by object for the frame (a radix sort of 16-bit keys), not one
    scan of every object pixel per object, which took 260 ms for 80 objects on a 2896 x 1448 frame."""
    object_of = np.full(id_bound, len(groups), dtype=np.uint16 if len(groups) < 1 << 16 else np.int64)
    for k, group in enumerate(groups):
        object_of[group] = k
    owner = object_of[ids_at]
    bounds = np.cumsum(np.bincount(owner, minlength=len(groups) + 1))
    return np.split(where[np.argsort(owner, kind="stable")], bounds[:-1])[: len(groups)]


def _run_beside(step: _RunAll, beside: Executor) -> list:
    """The results of ``step``'s runs, its first run here and the others in ``beside`` meanwhile; once all have
    ended, the first to fail in ``step``'s order raises (as :meth:`Perceiver.perceive_async`)."""
    first, *others = step.runs
    futures = [beside.submit(run.fn, *run.args) for run in others]
    try:
        results = [first.run()]
    finally:
        wait(futures)
    return results + [f.result() for f in futures]


def _timed_next(chunks: Iterator[np.ndarray]) -> tuple[np.ndarray | None, float]:
    """The next chunk of ``chunks`` (None: none left) and the milliseconds it took to make."""
    t0 = time.perf_counter()
    return next(chunks, None), (time.perf_counter() - t0) * 1000


def _decoded_at(decode: Callable[..., np.ndarray], *args: Any) -> tuple[np.ndarray, float]:
    """``decode(*args)`` and the ``perf_counter`` time it ended (seconds)."""
    return decode(*args), time.perf_counter()


#: Most points whose median is an object's centroid (of larger objects, that many evenly spaced in pixel order).
CENTROID_POINTS = 8192


def _centroid(z: np.ndarray, rows: np.ndarray, cols: np.ndarray, k: Intrinsics) -> list[float] | None:
    """Median camera-frame point [x, y, z] (metres) of pixels (rows, cols) with depth ``z`` (NaN = none).

    Of an object with more than :data:`CENTROID_POINTS` such pixels, that many are taken, evenly spaced in
    row-major order: three medians of a 50,000-pixel object cost 1.5 ms, of the sample 0.35 ms, and the
    sample's median lies within a millimetre of the full one (tests/test_pipeline.py)."""
    valid = np.flatnonzero(np.isfinite(z))
    if not valid.size:
        return None
    if valid.size > CENTROID_POINTS:  # evenly spread, at a step that is no whole number (no aliasing with rows)
        valid = valid[np.linspace(0, valid.size - 1, CENTROID_POINTS).astype(np.int64)]
    z, rows, cols = z[valid], rows[valid], cols[valid]
    x = (cols - k.cx) * z / k.fx
    y = (rows - k.cy) * z / k.fy
    return [float(np.median(x)), float(np.median(y)), float(np.median(z))]


def _unclassified(part: _Part) -> PartResult:
    return PartResult(
        segment_id=part.segment_id,
        pixels=part.pixels,
        status=part.status,
        reason=part.reason,
        label=None,
        probability=None,
        reduced_label=None,
        reduced_probability=None,
        top_k=[],
        weight=0.0,
    )
