"""Evaluation on real sensor frames (``part-train evaluate-real``): what a model says on real Kinect-class
frames, with the truth that exists for them.

- mOSD tabletop frames (``../shared/data/real/mosd-learn*``; ``NAME.objects.png``: 0 none, 1 the table,
  k >= 2 objects, none of which is of the 8 classes):
  * given masks: every truth object sent as one segment and one object; the share answered ``unknown``;
  * mask-free: the frame sent without a mask; objects found (a truth object covered by a predicted object
    at IoU >= 0.5), over- and under-segmentation as :mod:`service.segmentation.scoring` defines them, and
    the share of the found objects answered ``unknown``.
- hand-labelled chairs (``tests/data/real``; ``NAME.segments.png`` one id per part, ``NAME.truth.json``):
  * given masks: the voted class and the share of parts right;
  * mask-free: whether the predicted object that covers the labelled chair (IoU >= 0.5) is answered ``chair``.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from service.frame_folders import FrameFiles, list_frames, load_options, load_truth
from service.labels import UNKNOWN
from service.model import PartModel
from service.options import parse_options
from service.pipeline import EncodedFrame, Perceiver
from service.results import PerceptionResponse
from service.segmentation.scoring import ObjectScores, iou_by_id, object_ids, score_objects

#: IoU over pixels at which a predicted object is the truth object.
MATCH_IOU = 0.5


def _png(image: np.ndarray) -> bytes:
    ok, data = cv2.imencode(".png", image)
    if not ok:
        raise ValueError("OpenCV could not encode the mask")
    return data.tobytes()


def _send(perceiver: Perceiver, files: FrameFiles, segments: np.ndarray | None, objects=None) -> PerceptionResponse:
    options = {k: v for k, v in load_options(files).items() if k != "objects"}
    if objects is not None:
        options["objects"] = objects
    mask = _png(segments.astype(np.uint16)) if segments is not None else None
    encoded = EncodedFrame(files.rgb.read_bytes(), files.depth.read_bytes(), mask, parse_options(options))
    return perceiver.perceive(encoded)


def _label(answer_object) -> str | None:
    return answer_object.object_class.label if answer_object.object_class else None


def evaluate_mosd(perceiver: Perceiver, folder: str | Path) -> dict[str, Any]:
    """The mOSD figures of the module docstring over every ``*.objects.png`` frame of ``folder``."""
    given_unknown = given_total = found_unknown = found_total = 0
    scores = ObjectScores()
    labels: dict[str, int] = {}
    for files in list_frames(folder):
        truth_path = files.folder / f"{files.name}.objects.png"
        if not truth_path.is_file():
            continue
        truth = cv2.imread(str(truth_path), cv2.IMREAD_UNCHANGED).astype(np.int64)
        objects = np.where(truth >= 2, truth, 0)
        ids = [int(i) for i in np.unique(objects) if i > 0]
        if ids:
            answer = _send(perceiver, files, objects, [[i] for i in ids])
            for obj in answer.objects:
                label = _label(obj)
                labels[str(label)] = labels.get(str(label), 0) + 1
                given_total += 1
                given_unknown += label == UNKNOWN
        answer = _send(perceiver, files, None)
        segments = answer.segmentation.to_array()
        predicted = object_ids(segments, [o.segment_ids for o in answer.objects])
        scores = scores + score_objects(predicted, objects)
        iou = iou_by_id(predicted, objects)
        for k, obj in enumerate(answer.objects, start=1):
            matches = int((iou[k, ids] >= MATCH_IOU).sum()) if ids else 0
            found_total += matches
            found_unknown += matches * (_label(obj) == UNKNOWN)
    return {
        "given_objects": given_total,
        "given_answered_unknown": given_unknown / given_total if given_total else float("nan"),
        "given_labels": dict(sorted(labels.items(), key=lambda kv: -kv[1])),
        "mask_free": {
            "recall": scores.recall,
            "precision": scores.precision,
            "over_segmented_objects": scores.over_rate,
            "under_segmenting_regions": scores.under_rate,
            "over_pixels": scores.over_pixels,
            "under_pixels": scores.under_pixels,
            "found": scores.found,
            "truth": scores.truth,
            "found_answered_unknown": found_unknown / found_total if found_total else float("nan"),
        },
    }


def evaluate_chairs(perceiver: Perceiver, folder: str | Path) -> list[dict[str, Any]]:
    """Per hand-labelled frame of ``folder``: given-mask class and parts, and the mask-free answer."""
    rows = []
    for files in list_frames(folder):
        truth = load_truth(files)
        if truth is None or not files.segments.is_file():
            continue
        labelled = cv2.imread(str(files.segments), cv2.IMREAD_UNCHANGED).astype(np.int64)
        given = _send(perceiver, files, labelled)
        parts = [p for o in given.objects for p in o.parts]
        right = sum(p.label == truth["parts"].get(str(p.segment_id)) for p in parts)
        free = _send(perceiver, files, None)
        predicted = object_ids(free.segmentation.to_array(), [o.segment_ids for o in free.objects])
        with_chair = iou_by_id(predicted, (labelled > 0).astype(np.int64))[1:, 1]  # per predicted object
        best_iou, best = 0.0, None
        if with_chair.size and with_chair.max() > 0:
            k = int(with_chair.argmax())
            best_iou, best = float(with_chair[k]), free.objects[k]
        rows.append(
            {
                "frame": files.name,
                "given_class": _label(given.objects[0]) if given.objects else None,
                "given_parts_right": f"{right}/{len(parts)}",
                "mask_free_iou": round(best_iou, 3),
                "mask_free_class": _label(best) if best is not None and best_iou >= MATCH_IOU else None,
            }
        )
    return rows


def evaluate_real(model_path: str | Path, mosd: str | Path, chairs: str | Path) -> dict[str, Any]:
    perceiver = Perceiver(PartModel(model_path))
    return {"mosd": evaluate_mosd(perceiver, mosd), "chairs": evaluate_chairs(perceiver, chairs)}


def format_real(report: dict[str, Any], model_name: str) -> str:
    """The report as markdown."""
    m, free = report["mosd"], report["mosd"]["mask_free"]
    lines = [
        f"## Real frames: {model_name}",
        "",
        "| mOSD learn (45 frames) | value |",
        "|---|---:|",
        f"| truth objects sent as segments, answered unknown | {100 * m['given_answered_unknown']:.1f} % "
        f"(of {m['given_objects']}) |",
        f"| mask-free: objects found (IoU >= 0.5) | {100 * free['recall']:.1f} % ({free['found']}/{free['truth']}) |",
        f"| mask-free: predicted objects on a truth object (precision) | {100 * free['precision']:.1f} % |",
        f"| mask-free: over-segmented objects / under-segmenting regions | {100 * free['over_segmented_objects']:.1f} "
        f"% / {100 * free['under_segmenting_regions']:.1f} % |",
        f"| mask-free: over / under-segmentation, pixels | {100 * free['over_pixels']:.1f} % / "
        f"{100 * free['under_pixels']:.1f} % |",
        f"| mask-free: found objects answered unknown | {100 * free['found_answered_unknown']:.1f} % |",
        "",
        f"Labels given to the truth objects: {json.dumps(m['given_labels'])}",
        "",
        "| chair frame | given parts: class | parts right | mask-free: IoU with the chair | class |",
        "|---|---|---:|---:|---|",
    ]
    lines += [
        f"| {r['frame']} | {r['given_class']} | {r['given_parts_right']} | {r['mask_free_iou']:.2f} | "
        f"{r['mask_free_class']} |"
        for r in report["chairs"]
    ]
    return "\n".join(lines)
