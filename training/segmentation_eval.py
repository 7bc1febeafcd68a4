"""Evaluation of the mask-free mode (``part-train evaluate --segmentation auto``): the service's own
segmentation of each frame, then its answers, scored against per-pixel truth.

Frames come from a frame folder in the plain layout with per-pixel truth: room frames as
``part-train generate --frames`` writes them (``NAME.instances.png`` object ids, ``NAME.parts.png`` full
part + 1; ``NAME.truth.json`` lists room frames' objects with class and rotation, and gives a single-object
frame's at its top, its one object id 1), or older single-object frames generated with ``--clean-segments
--frames`` (one segment per visible part: ``NAME.segments.png`` is the per-pixel part truth, the whole object
one instance). Each frame is sent with rgb and depth only.

Figures (objects match at IoU >= 0.5 over pixels, each truth object to at most one prediction):
- objects found: recall over truth objects with at least ``min_pixels`` visible pixels (the segmenter
  keeps no smaller object), also over those at least half visible; precision over predicted objects, and
  over those answered one of the 8 classes (what a robot would act on; fragments of floor, walls or
  clutter answered ``unknown`` are not false alarms);
- class of found objects (``unknown`` included when the model knows it), and of the 8 classes alone;
- per-pixel full part over the truth pixels of objects of the 8 classes (a pixel is right when the part
  label of the predicted segment covering it is its truth part; uncovered pixels are wrong);
- rotation AUC (1 - mean error / 180) over found objects of the 8 classes;
- where the misses are: a truth object not found is *not covered* when under half its pixels lie in predicted
  objects, *merged* when the predicted object holding most of it has under half its own pixels on it (it took in
  another object or support with it), *split* otherwise; a predicted object matching none is a *fragment* when
  over half its pixels lie on one truth object, *support or background* when over half lie on none, else
  *across objects*; and the bound on per-pixel part accuracy that the segments set: the share of the 8 classes'
  truth pixels covered by a segment, and right when each segment takes its majority truth part;
- the same over what the sensor measured: the share of the 8 classes' truth pixels without a depth reading (an
  object nearer than the sensor's range, a dark or glancing surface: no segmenter can label them from depth),
  per-pixel full part over those with one, and objects found and precision with each truth object cut to its
  pixels with a reading (scored when at least ``min_pixels`` of them remain).
"""

from __future__ import annotations

import json
from collections import Counter
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from service.frame_folders import FrameFiles, list_frames, load_options
from service.fusion import angular_error
from service.imaging import decode_depth
from service.labels import FULL_PARTS, UNKNOWN
from service.model import PartModel
from service.options import parse_options
from service.pipeline import EncodedFrame, Perceiver
from service.segmentation.scoring import iou_of_overlap, overlap_by_id, part_accuracy

#: IoU over pixels at which a predicted object is the truth object.
MATCH_IOU = 0.5


@dataclass
class _Truth:
    instances: np.ndarray  # (H, W) int, 0 = none
    parts: np.ndarray  # (H, W) int, full-part index + 1, 0 = none (unknown objects: 29)
    objects: dict[int, dict[str, Any]]  # instance id -> {"class", "rotation", "visible_fraction"}


@dataclass
class MaskFreeScores:
    """Counts over frames; :meth:`summary` turns them into the figures."""

    truth: int = 0
    truth_half_visible: int = 0
    found: int = 0
    found_half_visible: int = 0
    predicted: int = 0
    matched: int = 0
    predicted_named: int = 0  # predicted objects answered one of the 8 classes
    matched_named: int = 0  # ... of those, the ones on a truth object
    class_right: int = 0
    class_right_known: int = 0
    found_known: int = 0
    unknown_truth_found: int = 0
    unknown_answered: int = 0
    part_pixels: int = 0
    part_pixels_right: int = 0
    rotation_errors: list[float] = field(default_factory=list)
    segment_ms: list[float] = field(default_factory=list)
    part_pixels_covered: int = 0  # ... of those, covered by a segment
    part_pixels_measured: int = 0  # ... of those, with a depth reading
    part_pixels_measured_right: int = 0  # ... and right
    truth_measured: int = 0  # truth objects scored over their pixels with a depth reading
    found_measured: int = 0
    part_pixels_bound: int = 0  # ... and right if each segment took its majority truth part
    missed: Counter = field(default_factory=Counter)  # "not covered" | "merged" | "split" -> truth objects
    unmatched: Counter = field(default_factory=Counter)  # "fragment" | "support or background" | "across objects"
    truth_by_class: Counter = field(default_factory=Counter)  # truth class -> truth objects counted
    answers: Counter = field(default_factory=Counter)  # (truth class, answer or "none") -> found objects

    def per_class(self) -> dict[str, dict[str, Any]]:
        """Per truth class: objects, found, found and answered right, and every answer given to its found ones."""
        out = {}
        for name, n in sorted(self.truth_by_class.items()):
            answers = {said: k for (truth, said), k in sorted(self.answers.items()) if truth == name}
            found, right = sum(answers.values()), answers.get(name, 0)
            out[name] = {"objects": n, "found": found, "right": right, "answers": answers}
        return out

    def summary(self) -> dict[str, Any]:
        def share(a: int, b: int) -> float:
            return a / b if b else float("nan")

        errors = np.array(self.rotation_errors)
        return {
            "recall": share(self.found, self.truth),
            "recall_half_visible": share(self.found_half_visible, self.truth_half_visible),
            "precision": share(self.matched, self.predicted),
            "precision_named": share(self.matched_named, self.predicted_named),
            "class_of_found": share(self.class_right, self.found),
            "class_of_found_8_classes": share(self.class_right_known, self.found_known),
            "unknown_answered_unknown": share(self.unknown_answered, self.unknown_truth_found),
            "part_pixels": share(self.part_pixels_right, self.part_pixels),
            "rotation_auc": float(1 - errors.mean() / 180) if errors.size else float("nan"),
            "rotation_under_10": float((errors < 10).mean()) if errors.size else float("nan"),
            "part_pixels_covered": share(self.part_pixels_covered, self.part_pixels),
            "part_pixels_bound": share(self.part_pixels_bound, self.part_pixels),
            "part_pixels_unmeasured": share(self.part_pixels - self.part_pixels_measured, self.part_pixels),
            "part_pixels_measured": share(self.part_pixels_measured_right, self.part_pixels_measured),
            "recall_measured": share(self.found_measured, self.truth_measured),
            "precision_measured": share(self.found_measured, self.predicted),
            "missed": dict(self.missed),
            "unmatched": dict(self.unmatched),
            "objects": self.truth,
            "segment_ms_median": float(np.median(self.segment_ms)) if self.segment_ms else float("nan"),
            "per_class": self.per_class(),
        }


def _read_truth(files: FrameFiles) -> _Truth | None:
    """Per-pixel truth of a room frame, or of a clean-segment single-object frame; None without it."""
    truth = json.loads(files.truth.read_text()) if files.truth.is_file() else None
    if truth is None:
        return None
    instances_png = files.folder / f"{files.name}.instances.png"
    if instances_png.is_file():
        instances = cv2.imread(str(instances_png), cv2.IMREAD_UNCHANGED).astype(np.int64)
        parts = cv2.imread(str(files.folder / f"{files.name}.parts.png"), cv2.IMREAD_UNCHANGED).astype(np.int64)
        if "objects" in truth:
            objects = {int(o["id"]): o for o in truth["objects"]}
        else:  # a single-object frame
            objects = {1: {"class": truth["class"], "rotation": truth.get("rotation"), "visible_fraction": 1.0}}
        return _Truth(instances, parts, objects)
    if not files.segments.is_file() or "parts" not in truth:  # single object: clean segments are the parts
        return None
    segments = cv2.imread(str(files.segments), cv2.IMREAD_UNCHANGED).astype(np.int64)
    lut = np.zeros(int(segments.max()) + 1, np.int64)
    for sid, label in truth["parts"].items():
        lut[int(sid)] = FULL_PARTS.index(label) + 1
    obj = {"class": truth["class"], "rotation": truth.get("rotation"), "visible_fraction": 1.0}
    return _Truth((segments > 0).astype(np.int64), lut[segments], {1: obj})


def _said(obj) -> str | None:
    return obj.object_class.label if obj.object_class else None


def score_frame(perceiver: Perceiver, files: FrameFiles, scores: MaskFreeScores, min_pixels: int = 300) -> None:
    """Perceive one frame mask-free and add its counts to ``scores``."""
    truth = _read_truth(files)
    if truth is None:
        return
    options = {k: v for k, v in load_options(files).items() if k != "objects"}
    encoded = EncodedFrame(files.rgb.read_bytes(), files.depth.read_bytes(), None, parse_options(options))
    answer = perceiver.perceive(encoded)
    scores.segment_ms.append(answer.timings_ms.get("segment", float("nan")))
    segments = answer.segmentation.to_array().astype(np.int64)
    region = np.zeros(int(segments.max()) + 1, np.int64)
    part_label = np.zeros(int(segments.max()) + 1, np.int64)  # full-part index + 1 of each segment, 0 = none
    names = perceiver.meta.full_parts
    for k, obj in enumerate(answer.objects, start=1):
        for part in obj.parts:
            region[part.segment_id] = k
            if part.label is not None:
                part_label[part.segment_id] = names.index(part.label) + 1  # the model's list extends FULL_PARTS
    predicted = region[segments]
    overlap = overlap_by_id(predicted, truth.instances)
    matches = match_objects(iou_of_overlap(overlap), overlap.sum(axis=0), truth.objects, min_pixels)
    taken = {best for best in matches.values() if best}
    scores.predicted += len(answer.objects)
    for tid, best in matches.items():
        info = truth.objects[tid]
        half = (info.get("visible_fraction") or 0) >= 0.5
        scores.truth += 1
        scores.truth_by_class[info["class"]] += 1
        scores.truth_half_visible += half
        if not best:
            scores.missed[_why_missed(overlap, tid)] += 1
            continue
        scores.found += 1
        scores.found_half_visible += half
        obj = answer.objects[best - 1]
        said = _said(obj)
        scores.answers[(info["class"], said or "none")] += 1
        scores.class_right += said == info["class"]
        if info["class"] == UNKNOWN:
            scores.unknown_truth_found += 1
            scores.unknown_answered += said == UNKNOWN
        else:
            scores.found_known += 1
            scores.class_right_known += said == info["class"]
            if obj.rotation is not None and info.get("rotation") is not None:
                scores.rotation_errors.append(float(angular_error(obj.rotation.degrees, info["rotation"])))
    scores.matched += len(taken)
    for k in set(range(1, len(answer.objects) + 1)) - taken:
        scores.unmatched[_what_unmatched(overlap, k)] += 1
    named = {k for k, obj in enumerate(answer.objects, start=1) if _said(obj) not in (None, UNKNOWN)}
    scores.predicted_named += len(named)
    scores.matched_named += len(named & taken)
    known = (truth.parts > 0) & (truth.parts <= len(FULL_PARTS))
    right = known & (part_label[segments] == truth.parts)
    scores.part_pixels += int(known.sum())
    scores.part_pixels_right += int(right.sum())
    scores.part_pixels_covered += int((known & (segments > 0)).sum())
    scores.part_pixels_bound += part_accuracy(segments, np.where(known, truth.parts, 0))[0]
    measured = decode_depth(encoded.depth, max_pixels=predicted.size) > 0
    scores.part_pixels_measured += int((known & measured).sum())
    scores.part_pixels_measured_right += int((right & measured).sum())
    seen = overlap_by_id(predicted, np.where(measured, truth.instances, 0))
    seen_matches = match_objects(iou_of_overlap(seen), seen.sum(axis=0), truth.objects, min_pixels)
    scores.truth_measured += len(seen_matches)
    scores.found_measured += sum(1 for best in seen_matches.values() if best)


def match_objects(
    iou: np.ndarray, sizes: np.ndarray, truth_ids: Iterable[int], min_pixels: int = 300
) -> dict[int, int]:
    """The predicted object each scored truth object is matched to (0 = missed), by truth id in ``truth_ids`` order.

    ``iou``: (P + 1, T + 1) IoU of predicted objects 1..P with truth ids 0..T; ``sizes``: (T + 1,) pixels of each
    truth id. Truth ids without a column or under ``min_pixels`` pixels are not scored; each scored one takes the
    prediction not yet taken with the highest IoU, when that is at least ``MATCH_IOU``."""
    matches: dict[int, int] = {}
    taken: set[int] = set()
    for tid in truth_ids:
        if tid >= iou.shape[1] or sizes[tid] < min_pixels:
            continue
        best_iou, best = max(((iou[k, tid], k) for k in range(1, iou.shape[0]) if k not in taken), default=(0.0, 0))
        matches[tid] = best if best_iou >= MATCH_IOU else 0
        if matches[tid]:
            taken.add(best)
    return matches


def _why_missed(overlap: np.ndarray, tid: int) -> str:
    """Why truth object ``tid`` was not found, from the (P + 1, T + 1) pixel overlaps (module docstring)."""
    on_objects = overlap[1:, tid]
    if on_objects.sum() < 0.5 * overlap[:, tid].sum():
        return "not covered"
    holder = 1 + int(np.argmax(on_objects))
    return "merged" if overlap[holder, tid] < 0.5 * overlap[holder].sum() else "split"


def _what_unmatched(overlap: np.ndarray, k: int) -> str:
    """What predicted object ``k`` that matched no truth object lies on (module docstring)."""
    row = overlap[k]
    if row[0] > 0.5 * row.sum():
        return "support or background"
    return "fragment" if row[1:].max(initial=0) > 0.5 * row.sum() else "across objects"


def evaluate_mask_free(model_path: str | Path, frames: str | Path, limit: int | None = None) -> dict[str, Any]:
    """:class:`MaskFreeScores` summary of ``model_path`` over the frames of ``frames`` (at most ``limit``)."""
    perceiver = Perceiver(PartModel(model_path))
    scores = MaskFreeScores()
    for files in list_frames(frames)[:limit]:
        score_frame(perceiver, files, scores)
    return scores.summary()


def format_summary(name: str, summary: dict[str, Any]) -> str:
    """A summary as markdown: the figures, then per truth class what was found and how it was answered."""
    rows = [
        ("objects found (IoU >= 0.5), recall", summary["recall"]),
        ("... of objects at least half visible", summary["recall_half_visible"]),
        ("predicted objects matching a truth object (precision)", summary["precision"]),
        ("... of those answered one of the 8 classes", summary["precision_named"]),
        ("class of found objects", summary["class_of_found"]),
        ("class of found objects of the 8 classes", summary["class_of_found_8_classes"]),
        ("found unknown objects answered unknown", summary["unknown_answered_unknown"]),
        ("per-pixel full part (objects of the 8 classes)", summary["part_pixels"]),
        ("rotation AUC (found objects of the 8 classes)", summary["rotation_auc"]),
    ]
    lines = [f"### {name} ({summary['objects']} truth objects; segmentation {summary['segment_ms_median']:.1f} ms)"]
    lines += ["", "| measure | value |", "|---|---:|"]
    lines += [f"| {label} | {100 * value:.1f} % |" for label, value in rows]
    missed, unmatched = summary.get("missed", {}), summary.get("unmatched", {})
    lines += ["", "| where the misses are | objects |", "|---|---:|"]
    lines += [
        f"| truth objects not found: {why} | {missed.get(why, 0)} |" for why in ("not covered", "merged", "split")
    ]
    kinds = ("fragment", "support or background", "across objects")
    lines += [f"| predicted objects matching none: {what} | {unmatched.get(what, 0)} |" for what in kinds]
    bound = summary.get("part_pixels_bound", float("nan"))
    covered = summary.get("part_pixels_covered", float("nan"))
    lines += [
        f"| per-pixel part if every segment took its majority truth part (bound) | {100 * bound:.1f} % |",
        f"| ... pixels of the 8 classes covered by a segment | {100 * covered:.1f} % |",
    ]
    if "part_pixels_measured" in summary:
        lines += ["", "| over what the sensor measured (truth pixels with a depth reading) | value |", "|---|---:|"]
        lines += [
            f"| {label} | {100 * summary[key]:.1f} % |"
            for label, key in (
                ("truth pixels of the 8 classes without a depth reading", "part_pixels_unmeasured"),
                ("per-pixel full part over those with one", "part_pixels_measured"),
                ("objects found, each truth object cut to its pixels with a reading", "recall_measured"),
                ("... predicted objects matching one of those (precision)", "precision_measured"),
            )
        ]
    lines += ["", "| truth class | objects | found | found, answered right | answers of the found (count) |"]
    lines += ["|---|---:|---:|---:|---|"]
    for cls, c in summary.get("per_class", {}).items():
        answers = ", ".join(f"{said} {k}" for said, k in sorted(c["answers"].items(), key=lambda a: -a[1]))
        found = f"{c['found']} ({100 * c['found'] / c['objects']:.0f}%)"
        right = f"{c['right']} ({100 * c['right'] / c['found']:.0f}%)" if c["found"] else "0"
        lines.append(f"| {cls} | {c['objects']} | {found} | {right} | {answers} |")
    return "\n".join(lines)
