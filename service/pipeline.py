"""``perceive(frame)``: from one RGB-D frame and its segment mask to part labels, object class and rotation.

Plain Python over numpy arrays, no HTTP: the API, the batch client's ``--offline`` mode and the
evaluation all call it. It follows KServe's split so the HTTP layer can micro-batch ``predict``
across requests: :meth:`Perceiver.preprocess` (validation, normals, crops, normalised inputs),
:meth:`PartModel.predict` (one batched ONNX call), :meth:`Perceiver.postprocess` (labels, vote, rotation).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from service.camera import DEFAULT_DEPTH_SCALE, Intrinsics, depth_to_metres
from service.crops import crop_object, normalise, part_inputs, square_box
from service.fusion import circular_mean_degrees, fuse_rotation_bins, part_weights, vote_object_class
from service.model import ModelError, PartModel
from service.results import (
    LabelProbability,
    ModelInfo,
    ObjectClassResult,
    ObjectResult,
    PartResult,
    PerceptionResponse,
    RotationResult,
)

#: Segments smaller than this many pixels are reported as ``too_small`` and not classified.
MIN_PIXELS = 16
#: With depth-based inputs, segments whose share of pixels with a depth reading is below this are ``no_depth``.
MIN_DEPTH_FRACTION = 0.2
#: Smallest image side in pixels (normal estimation needs a 3x3 neighbourhood).
MIN_IMAGE_SIDE = 3
_DEPTH_CHANNELS = {"depth", "normal_x", "normal_y", "normal_z"}


class FrameError(ValueError):
    """Bad request content; ``field`` names the request field at fault."""

    def __init__(self, field: str, message: str):
        super().__init__(f"{field}: {message}")
        self.field = field
        self.message = message


@dataclass
class Frame:
    """One request frame.

    ``intensity``: (H, W) uint8 grey. ``depth``: (H, W) uint16, ``depth_scale`` units per metre, 0 = no
    reading. ``segments``: (H, W) integer segment ids, 0 = not part of an object.
    """

    intensity: np.ndarray
    depth: np.ndarray
    segments: np.ndarray
    intrinsics: Intrinsics = field(default_factory=Intrinsics)
    depth_scale: float = DEFAULT_DEPTH_SCALE


@dataclass
class _Part:
    segment_id: int
    pixels: int
    status: str
    reason: str | None = None
    row: int | None = None  # row of this part in Prepared.inputs


@dataclass
class Prepared:
    """Output of :meth:`Perceiver.preprocess`: normalised inputs (N, C, 96, 96) and their bookkeeping."""

    objects: list[tuple[list[int], list[_Part]]]
    inputs: np.ndarray
    unassigned: list[int]
    timings_ms: dict[str, float]


def _check_frame(frame: Frame) -> None:
    if frame.intensity.ndim != 2 or frame.depth.ndim != 2 or frame.segments.ndim != 2:
        raise FrameError("rgb", "intensity, depth and segments must be single-channel 2-D images")
    if frame.depth.shape != frame.segments.shape:
        raise FrameError("segments", f"size {frame.segments.shape[::-1]} differs from depth {frame.depth.shape[::-1]}")
    if frame.intensity.shape != frame.depth.shape:
        raise FrameError("rgb", f"size {frame.intensity.shape[::-1]} differs from depth {frame.depth.shape[::-1]}")
    if min(frame.depth.shape) < MIN_IMAGE_SIDE:
        raise FrameError(
            "depth", f"must be at least {MIN_IMAGE_SIDE}x{MIN_IMAGE_SIDE} pixels, got {frame.depth.shape[::-1]}"
        )
    if not np.issubdtype(frame.segments.dtype, np.integer) or (frame.segments.size and frame.segments.min() < 0):
        raise FrameError("segments", "must hold non-negative integer segment ids")
    if not frame.depth_scale > 0:
        raise FrameError("options.depth_scale", "must be positive")


def group_objects(present: Sequence[int], objects: Sequence[Sequence[int]] | None) -> list[list[int]]:
    """Validate the request's object grouping against the segment ids present in the mask.

    Default (``objects`` None): all segments form one object.
    """
    if not present:
        raise FrameError("segments", "the mask has no segments (all pixels are 0)")
    if objects is None:
        return [list(present)]
    present_set, seen = set(present), set()
    groups = []
    for k, group in enumerate(objects):
        ids = [int(i) for i in group]
        if not ids:
            raise FrameError("options.objects", f"object {k} lists no segment ids")
        missing = sorted(set(ids) - present_set)
        if missing:
            raise FrameError("options.objects", f"object {k} lists segment ids absent from the mask: {missing}")
        repeated = sorted(seen & set(ids))
        if repeated or len(set(ids)) != len(ids):
            raise FrameError("options.objects", f"object {k} repeats segment ids {repeated or ids}")
        seen |= set(ids)
        groups.append(ids)
    return groups


class Perceiver:
    """The pipeline around one loaded model.

    ``min_pixels``: smallest segment (pixels) that is classified. ``min_depth_fraction``: smallest share of
    a segment's pixels with depth for models that read depth or normals.
    """

    def __init__(self, model: PartModel, min_pixels: int = MIN_PIXELS, min_depth_fraction: float = MIN_DEPTH_FRACTION):
        if "full_part" not in model.metadata.heads:
            raise ModelError(
                f"the pipeline needs a model with a 'full_part' head, {model.path} has {model.metadata.heads}"
            )
        self.model = model
        self.meta = model.metadata
        self.min_pixels = min_pixels
        self.min_depth_fraction = min_depth_fraction
        self.needs_depth = bool(_DEPTH_CHANNELS & set(self.meta.channels))
        self.needs_normals = any(c.startswith("normal_") for c in self.meta.channels)

    def preprocess(self, frame: Frame, objects: Sequence[Sequence[int]] | None = None) -> Prepared:
        """Validate the frame, crop each object (normals only at the pixels its crop samples), normalise."""
        t0 = time.perf_counter()
        _check_frame(frame)
        # Everything per segment from the object pixels alone (most of a frame is background).
        w = frame.segments.shape[1]
        where = np.flatnonzero(frame.segments.ravel() != 0)  # ascending: row-major pixel indices
        ids_at = frame.segments.ravel()[where]
        counts = np.bincount(ids_at)
        pixels = {int(i): int(counts[i]) for i in np.flatnonzero(counts)}
        groups = group_objects(list(pixels), objects)
        assigned = {i for g in groups for i in g}
        unassigned = [i for i in pixels if i not in assigned]

        z = depth_to_metres(frame.depth, frame.depth_scale)
        if self.needs_depth:
            with_depth = np.bincount(ids_at[frame.depth.ravel()[where] > 0], minlength=len(counts))
        prepared_objects, raws, row = [], [], 0
        for group in groups:
            member = np.zeros(len(counts), dtype=bool)
            member[group] = True
            at = where[member[ids_at]]
            cols = at % w
            box = square_box(int(at[0] // w), int(at[-1] // w) + 1, int(cols.min()), int(cols.max()) + 1)
            parts = []
            for sid in group:
                n = pixels[sid]
                if n < self.min_pixels:
                    parts.append(_Part(sid, n, "too_small", f"segment has {n} pixels, fewer than {self.min_pixels}"))
                    continue
                if self.needs_depth:
                    share = with_depth[sid] / n
                    if share < self.min_depth_fraction:
                        parts.append(
                            _Part(
                                sid,
                                n,
                                "no_depth",
                                f"{share:.0%} of its pixels have depth, fewer than {self.min_depth_fraction:.0%}",
                            )
                        )
                        continue
                parts.append(_Part(sid, n, "classified", row=row))
                row += 1
            crop = crop_object(
                frame.intensity, z, frame.segments, group, frame.intrinsics, box=box, normals=self.needs_normals
            )
            keep = [k for k, p in enumerate(parts) if p.status == "classified"]
            if keep:
                raws.append(part_inputs(crop, self.meta.channels)[keep])
            prepared_objects.append((group, parts))

        c = len(self.meta.channels)
        raw = np.concatenate(raws) if raws else np.zeros((0, c, 96, 96), np.float32)
        inputs = normalise(raw, np.array(self.meta.mean), np.array(self.meta.scale))
        if not np.isfinite(inputs).all():
            raise FrameError("options", "depth_scale and intrinsics give non-finite network inputs for this frame")
        timings = {"preprocess": (time.perf_counter() - t0) * 1000}
        return Prepared(objects=prepared_objects, inputs=inputs, unassigned=unassigned, timings_ms=timings)

    def postprocess(self, prepared: Prepared, outputs: dict[str, np.ndarray], top_k: int = 3) -> PerceptionResponse:
        """Turn the model's outputs for ``prepared.inputs`` into the response."""
        t0 = time.perf_counter()
        meta = self.meta
        full = outputs["full_part"]
        reduced = outputs.get("reduced_part")
        rotation = outputs.get("rotation")
        results = []
        for group, parts in prepared.objects:
            rows = np.array([p.row for p in parts if p.row is not None], dtype=np.int64)
            pix = np.array([p.pixels for p in parts if p.row is not None])
            weights = part_weights(pix, full[rows]) if rows.size else np.zeros(0)
            weight_of_row = dict(zip(rows.tolist(), weights.tolist(), strict=True))
            part_results = []
            for p in parts:
                if p.row is None:
                    part_results.append(
                        PartResult(
                            segment_id=p.segment_id,
                            pixels=p.pixels,
                            status=p.status,
                            reason=p.reason,
                            label=None,
                            probability=None,
                            reduced_label=None,
                            reduced_probability=None,
                            top_k=[],
                            weight=0.0,
                        )
                    )
                    continue
                probs = full[p.row]
                order = np.argsort(-probs)[:top_k]
                r_label, r_prob = None, None
                if reduced is not None:
                    r = int(np.argmax(reduced[p.row]))
                    r_label, r_prob = meta.reduced_parts[r], float(reduced[p.row, r])
                part_results.append(
                    PartResult(
                        segment_id=p.segment_id,
                        pixels=p.pixels,
                        status="classified",
                        label=meta.full_parts[order[0]],
                        probability=float(probs[order[0]]),
                        reduced_label=r_label,
                        reduced_probability=r_prob,
                        top_k=[LabelProbability(label=meta.full_parts[i], probability=float(probs[i])) for i in order],
                        weight=weight_of_row[p.row],
                    )
                )
            object_class = rot = None
            if rows.size:
                votes = vote_object_class(full[rows], weights)
                best = int(np.argmax(votes))
                object_class = ObjectClassResult(
                    label=meta.classes[best],
                    probability=float(votes[best]),
                    votes={c: float(v) for c, v in zip(meta.classes, votes, strict=True)},
                )
                rot = self._rotation(rotation[rows], weights) if rotation is not None else None
            results.append(ObjectResult(segment_ids=group, object_class=object_class, rotation=rot, parts=part_results))
        timings = dict(prepared.timings_ms)
        timings["postprocess"] = (time.perf_counter() - t0) * 1000
        return PerceptionResponse(
            model=ModelInfo(name=meta.name, version=meta.version),
            objects=results,
            unassigned_segment_ids=prepared.unassigned,
            timings_ms=timings,
        )

    def _rotation(self, values: np.ndarray, weights: np.ndarray) -> RotationResult:
        if self.meta.rotation["mode"] == "regression":
            return RotationResult(
                degrees=circular_mean_degrees(values[:, 0], weights), bin=None, bin_width_degrees=None, probability=None
            )
        degrees, best, prob = fuse_rotation_bins(values, weights)
        return RotationResult(
            degrees=degrees,
            bin=best,
            bin_width_degrees=float(self.meta.rotation["bin_width_degrees"]),
            probability=prob,
        )

    def perceive(
        self, frame: Frame, objects: Sequence[Sequence[int]] | None = None, top_k: int = 3
    ) -> PerceptionResponse:
        """The whole pipeline for one frame: preprocess, one batched model call, postprocess."""
        prepared = self.preprocess(frame, objects)
        t0 = time.perf_counter()
        outputs = self.model.predict(prepared.inputs)
        prepared.timings_ms["model"] = (time.perf_counter() - t0) * 1000
        return self.postprocess(prepared, outputs, top_k)
