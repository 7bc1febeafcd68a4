"""Evaluate an exported ONNX model through the runtime path (``service.model.PartModel``).

Two evaluations, each written as ``results.json``, ``report.md`` and PNG figures into an output folder:

- :func:`evaluate_split`: every part of a dataset split (default ``test``: instances never seen in
  training), inputs built by ``part_inputs`` and normalised with the model's own statistics. Per head:
  accuracy, per-class precision/recall/F1, confusion matrix (the paper's figures 6-8); rotation: errors
  ``e = min(|a - b|, 360 - |a - b|)`` degrees, AUC accuracy ``1 - mean(e) / 180``, shares under 10 and 25
  degrees and the fraction-under-error curve (figure 5), overall and per class; the object class voted
  by each object's parts (``service.fusion.vote_object_class``, figure 8) and the object's fused rotation;
  the parts as the service answers them (``service.fusion.answered_parts``: the most likely part of the voted
  class) beside the heads' own argmax.
  Part accuracy is also given over the segments the service classifies (at least
  ``service.pipeline.MIN_PIXELS`` pixels; smaller ones it answers ``too_small``), and rotation also
  symmetry-aware (``training.symmetry``: the error to the nearest symmetric copy of the truth,
  instances of continuous symmetry left out).
- Room scenes (a split with ``unknown`` objects; rows = the frames' ``objects`` groups): labels of the open
  taxonomy (``service.labels.OPEN``, also for a closed model, which never answers ``unknown``), the ``room``
  section (:func:`room_metrics`): the voted class of the objects of the 8 classes, the share of unknown
  objects voted ``unknown``, full part on the parts of the 8 classes, the voted class by visible fraction and
  cut / not cut; rotation is scored on the 8 classes' parts and objects only.
- :func:`evaluate_frames`: frames in the plain layout with ``NAME.truth.json`` through
  ``service.pipeline.Perceiver`` (normals, crops, model, vote), scored by ``service.accuracy``.
"""

from __future__ import annotations

import json
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure

from service.accuracy import ROTATION_THRESHOLDS, ConfusionMatrix, accuracy_report, rotation_summary
from service.frame_folders import encoded_frame, list_frames, load_request, load_truth
from service.fusion import (
    angular_error,
    answered_parts,
    answered_reduced,
    fuse_rotation,
    part_weights,
    vote_object_class,
)
from service.labels import CLASSES, UNKNOWN, Taxonomy, part_classes, part_reduced, taxonomy
from service.model import PartModel
from service.pipeline import MIN_PIXELS, Perceiver
from training.data_engine import load_split
from training.part_dataset import UNKNOWN_CLASS, PartsDataset, select_rows
from training.segmenter_masks import MASK_FROM_SEGMENTER, MASK_FROM_TRUTH
from training.symmetry import CONTINUOUS, dataset_orders, symmetric_error

#: Edges of the visible-fraction bins of :func:`room_metrics` (share of the object in view).
VISIBLE_BINS = (0.0, 0.15, 0.3, 0.5, 0.7, 0.9, 1.0)
_TITLES = {
    "object_class": "Object class (object-class head)",
    "full_part": "Full parts",
    "reduced_part": "Reduced parts",
    "object_class_vote": "Object class by part vote",
    "full_part_as_reduced": "Reduced parts (from the full-part head)",
    "full_part_as_class": "Object class of each part (from the full-part head)",
    "full_part_served": f"Full parts, segments of >= {MIN_PIXELS} px (classified by the service)",
    "reduced_part_served": f"Reduced parts, segments of >= {MIN_PIXELS} px (classified by the service)",
    "full_part_answered": "Full parts as answered (the most likely part of the voted class)",
    "reduced_part_answered": "Reduced parts as answered (the most likely of the voted class's)",
}


# --------------------------------------------------------------------------- metrics


def _ratio(a: np.ndarray, b: np.ndarray) -> list[float | None]:
    return [float(x / y) if y > 0 else None for x, y in zip(a, b, strict=True)]


def classification_summary(cm: ConfusionMatrix) -> dict[str, Any]:
    """Accuracy and per-class precision, recall, F1 and support of a confusion matrix (None where undefined)."""
    counts = cm.counts
    tp = np.diag(counts).astype(np.float64)
    precision = _ratio(tp, counts.sum(axis=0))
    recall = _ratio(tp, counts.sum(axis=1))
    per_class = {}
    for i, label in enumerate(cm.labels):
        p, r = precision[i], recall[i]
        f1 = 2 * p * r / (p + r) if p is not None and r is not None and p + r > 0 else None
        per_class[label] = {"precision": p, "recall": r, "f1": f1, "support": int(counts[i].sum())}
    total = cm.total
    return {
        "count": total,
        "accuracy": float(tp.sum() / total) if total else None,
        "per_class": per_class,
        "confusion": cm.to_dict(),
    }


def _classification(truth: np.ndarray, predicted: np.ndarray, labels: Sequence[str]) -> dict[str, Any]:
    """:func:`classification_summary` of label indices ``truth`` against ``predicted``."""
    return classification_summary(ConfusionMatrix.from_indices(labels, truth, predicted))


def decode_rotation(values: np.ndarray, mode: str) -> np.ndarray:
    """Degrees per part from the model's rotation output: ``service.fusion.fuse_rotation`` for each part
    alone (the service's decoding)."""
    return np.array([fuse_rotation(row[None], np.ones(1), mode)[0] for row in values])


# --------------------------------------------------------------------------- split evaluation


def predict_split(model: PartModel, ds: PartsDataset, batch_size: int = 512) -> dict[str, np.ndarray]:
    """Model outputs for every part of ``ds`` (inputs normalised with the model's statistics)."""
    outputs: dict[str, list[np.ndarray]] = {h: [] for h in model.metadata.heads}
    for start in range(0, len(ds), batch_size):
        batch = model.predict(ds.inputs(np.arange(start, min(start + batch_size, len(ds)))))
        for head, values in batch.items():
            outputs[head].append(values)
    return {h: np.concatenate(v) for h, v in outputs.items()}


def split_metrics(
    outputs: dict[str, np.ndarray],
    ds: PartsDataset,
    rotation: dict,
    orders: np.ndarray | None = None,
    knows_unknown: bool = False,
) -> dict[str, Any]:
    """All split measures (see the module docstring) from the model's outputs for ``ds``'s parts.

    ``orders``: (len(ds),) rotational symmetry order of each part's instance (``training.symmetry``), for
    the symmetry-aware rotation scores; None leaves them out. ``knows_unknown``: the model's taxonomy is the
    open one (its outputs have the ``unknown`` column last).
    """
    known = taxonomy(knows_unknown or ds.has_unknown)
    results: dict[str, Any] = {"parts": len(ds)} | _part_metrics(outputs, ds, known)
    objects = _objects(outputs, ds, rotation["mode"], taxonomy(knows_unknown))
    results["objects"] = len(objects["first"])
    labels = {"full_part": known.full_parts, "reduced_part": known.reduced_parts}
    for head, names in labels.items():
        if f"answered_{head}" in objects:
            results[f"{head}_answered"] = _classification(ds.targets[head], objects[f"answered_{head}"], names)
    if "voted" in objects:
        truth = ds.targets["object_class"][objects["first"]]
        results["object_class_vote"] = _classification(truth, objects["voted"], known.classes)
    if "rotation" in outputs:
        results["rotation"] = _rotation_metrics(outputs["rotation"], ds, rotation["mode"], objects, orders)
    if ds.has_unknown:
        results["room"] = room_metrics(outputs, ds, objects)
    return results


def _part_metrics(outputs: dict[str, np.ndarray], ds: PartsDataset, known: Taxonomy) -> dict[str, Any]:
    """Per head: every part, the parts the service classifies, and the full-part head read as reduced/class."""
    t = ds.targets
    labels = {"object_class": known.classes, "full_part": known.full_parts, "reduced_part": known.reduced_parts}
    results = {}
    for head in labels:
        if head in outputs:
            results[head] = _classification(t[head], outputs[head].argmax(1), labels[head])
    served = ds.pixels >= MIN_PIXELS
    for head in ("full_part", "reduced_part"):
        if head in outputs:
            summary = _classification(t[head][served], outputs[head][served].argmax(1), labels[head])
            results[f"{head}_served"] = summary | {"share_of_parts": float(served.mean())}
    if "full_part" in outputs:
        full_pred = outputs["full_part"].argmax(1)
        derived = {
            "full_part_as_reduced": (np.asarray(known.full_to_reduced), "reduced_part"),
            "full_part_as_class": (np.asarray(known.full_to_class), "object_class"),
        }
        for key, (mapping, target) in derived.items():
            results[key] = _classification(t[target], mapping[full_pred], labels[target])
    return results


def room_metrics(outputs: dict[str, np.ndarray], ds: PartsDataset, objects: dict[str, np.ndarray]) -> dict:
    """The room-scene figures: objects of the 8 classes voted right, unknown objects voted ``unknown``, full
    part on the 8 classes' parts (the head's argmax and as answered), and the vote's accuracy by visible fraction
    (:data:`VISIBLE_BINS`) and cut."""
    first = objects["first"]
    truth = ds.targets["object_class"][first]
    results: dict[str, Any] = {"objects_known": int((truth != UNKNOWN_CLASS).sum())}
    results["objects_unknown"] = int((truth == UNKNOWN_CLASS).sum())
    if "voted" in objects:
        right = objects["voted"] == truth
        known = truth != UNKNOWN_CLASS
        results["vote_known"] = float(right[known].mean()) if known.any() else None
        results["unknown_answered_unknown"] = float(right[~known].mean()) if (~known).any() else None
        visible, cut = ds.visible_fraction[first], ds.cut[first]
        edges = np.asarray(VISIBLE_BINS)
        which = np.clip(np.searchsorted(edges, visible, side="right") - 1, 0, len(edges) - 2)
        error = angular_error(objects["fused"], ds.targets["rotation"][first]) if "fused" in objects else None
        results["vote_by_visible_fraction"] = [
            {"from": float(edges[b]), "to": float(edges[b + 1])} | _vote_shares(right, which == b, known, error)
            for b in range(len(edges) - 1)
        ]
        results["vote_by_cut"] = {
            name: _vote_shares(right, sel, known, error) for name, sel in (("cut", cut), ("not_cut", ~cut))
        }
    if "full_part" in outputs:
        parts_known = ds.targets["object_class"] != UNKNOWN_CLASS
        predicted = outputs["full_part"].argmax(1)[parts_known]
        results["full_part_known"] = _share(predicted == ds.targets["full_part"][parts_known])
        answered = objects["answered_full_part"][parts_known]
        results["full_part_known_answered"] = _share(answered == ds.targets["full_part"][parts_known])
        results["parts_known"] = int(parts_known.sum())
    return results


def _share(right: np.ndarray) -> float | None:
    return float(right.mean()) if right.size else None


def _vote_shares(right: np.ndarray, selected: np.ndarray, known: np.ndarray, error: np.ndarray | None) -> dict:
    """Objects selected (and of them of the 8 classes), the share voted right among those of the 8 classes and
    among the unknown ones, and (with ``error``, the fused rotations' errors in degrees) the rotation AUC of
    those of the 8 classes."""
    shares = {
        "objects": int(selected.sum()),
        "objects_known": int((selected & known).sum()),
        "known": _share(right[selected & known]),
        "unknown": _share(right[selected & ~known]),
    }
    if error is not None:
        errors = error[selected & known]
        shares["rotation_auc"] = float(1 - errors.mean() / 180) if errors.size else None
    return shares


def _objects(outputs: dict[str, np.ndarray], ds: PartsDataset, mode: str, known: Taxonomy) -> dict[str, np.ndarray]:
    """Per object (scene): ``first`` (index of its first part), ``voted`` (the part vote for the class, figure 8;
    with a full-part head) and ``fused`` (its fused rotation in degrees; with a rotation head); per part
    ``answered_full_part`` and ``answered_reduced_part`` (as the service answers them, within the voted class)."""
    scenes, first = np.unique(ds.scene, return_index=True)
    order = np.argsort(ds.scene, kind="stable")
    groups = np.split(order, np.searchsorted(ds.scene[order], scenes)[1:])
    has_full, has_rotation = "full_part" in outputs, "rotation" in outputs
    has_reduced = has_full and "reduced_part" in outputs
    part_classes_of_model = part_classes(known.classes, known.full_parts)
    reduced_of_model = part_reduced(known.reduced_parts, known.full_parts)
    unknown = known.classes.index(UNKNOWN) if known.knows_unknown else None
    voted, fused = np.empty(len(scenes), np.int64), np.empty(len(scenes))
    answered = {head: np.empty(len(ds), np.int64) for head in ("full_part", "reduced_part")}
    for k, rows in enumerate(groups):
        if has_full:
            full = outputs["full_part"][rows]
            weights = part_weights(ds.pixels[rows], full)
            voted[k] = int(np.argmax(vote_object_class(full, weights, part_classes_of_model)))
            answered["full_part"][rows] = answered_parts(full, part_classes_of_model, voted[k], unknown)
            if has_reduced:
                reduced = outputs["reduced_part"][rows]
                answered["reduced_part"][rows] = answered_reduced(
                    reduced, part_classes_of_model, reduced_of_model, voted[k], unknown
                )
        else:  # without part probabilities, rotation is fused by evidence alone
            weights = np.sqrt(ds.pixels[rows].astype(np.float64))
        if has_rotation:
            fused[k] = fuse_rotation(outputs["rotation"][rows], weights, mode)[0]
    result = {"first": first}
    if has_full:
        result |= {"voted": voted, "answered_full_part": answered["full_part"]}
    if has_reduced:
        result["answered_reduced_part"] = answered["reduced_part"]
    if has_rotation:
        result["fused"] = fused
    return result


def _rotation_metrics(
    values: np.ndarray, ds: PartsDataset, mode: str, objects: dict[str, np.ndarray], orders: np.ndarray | None
) -> dict[str, Any]:
    """Rotation errors of the parts and the fused objects, plain and (with ``orders``) symmetry-aware; objects of
    the 8 classes only (an unknown object's rotation is not learnt)."""
    t, first = ds.targets, objects["first"]
    part_deg = decode_rotation(values, mode)
    known = t["object_class"] != UNKNOWN_CLASS
    part_err = angular_error(part_deg, t["rotation"])[known]
    obj_err = angular_error(objects["fused"], t["rotation"][first])[known[first]]
    results = {"mode": mode} | _rotation_summaries(part_err, obj_err, t["object_class"][known])
    if orders is not None:
        results["symmetry_aware"] = _symmetric_rotation(
            part_deg, objects["fused"], t, first, np.asarray(orders, np.int64)
        )
    return results


def _rotation_summaries(part_err: np.ndarray, obj_err: np.ndarray, part_class: np.ndarray) -> dict[str, Any]:
    """:func:`rotation_summary` of the parts' errors, the objects' errors and the parts' errors per class."""
    return {
        "parts": rotation_summary(part_err, curve_step=1.0),
        "objects": rotation_summary(obj_err, curve_step=1.0),
        "per_class": {c: rotation_summary(part_err[part_class == i], curve_step=1.0) for i, c in enumerate(CLASSES)},
    }


def _symmetric_rotation(
    part_deg: np.ndarray, fused: np.ndarray, t: dict, first: np.ndarray, orders: np.ndarray
) -> dict[str, Any]:
    """Rotation summaries with ``training.symmetry.symmetric_error``, continuous-symmetry instances left out."""
    defined = orders != CONTINUOUS
    part_err = symmetric_error(part_deg[defined], t["rotation"][defined], orders[defined])
    obj_defined = defined[first]
    obj_err = symmetric_error(fused[obj_defined], t["rotation"][first][obj_defined], orders[first][obj_defined])
    counts = np.bincount(orders[first], minlength=2)
    return _rotation_summaries(part_err, obj_err, t["object_class"][defined]) | {
        "left_out_parts": int((~defined).sum()),
        "objects_by_order": {("continuous" if n == CONTINUOUS else str(n)): int(c) for n, c in enumerate(counts) if c},
    }


#: ``row_mask_source`` of each ``mask_source`` choice (None: every row).
MASK_SOURCES = {"truth": MASK_FROM_TRUTH, "segmenter": MASK_FROM_SEGMENTER, "all": None}


def select_mask_source(arrays: dict[str, np.ndarray], mask_source: str) -> dict[str, np.ndarray]:
    """The rows of ``arrays`` whose masks came from ``mask_source`` (:data:`MASK_SOURCES`); data without the
    field hold corrupted-truth rows only."""
    if mask_source not in MASK_SOURCES:
        raise ValueError(f"mask_source must be one of {list(MASK_SOURCES)}, got {mask_source!r}")
    wanted = MASK_SOURCES[mask_source]
    source = arrays.get("row_mask_source", np.full(len(arrays["scene_class"]), MASK_FROM_TRUTH))
    return arrays if wanted is None else select_rows(arrays, source == wanted)


def evaluate_split(
    model_path: str | Path,
    data_dir: str | Path,
    split: str = "test",
    out_dir: str | Path | None = None,
    batch_size: int = 512,
    threads: int = 0,
    symmetry: bool = True,
    mask_source: str = "truth",
) -> dict[str, Any]:
    """Evaluate ``model_path`` on every part of ``split``; write the report into ``out_dir`` if given.

    ``symmetry``: also score rotation symmetry-aware (the instances' orders are measured on their meshes
    once and cached in ``DIR/symmetry.json``, see ``training.symmetry.dataset_orders``). ``mask_source``:
    which rows of data made with ``--segmenter-masks``: ``truth`` (the corrupted-truth masks, the protocol of
    data without segmenter rows), ``segmenter`` (the service's own segmentation) or ``all``.
    """
    model = PartModel(model_path, intra_op_threads=threads)
    meta = model.metadata
    bins = int(meta.rotation.get("bins", 36))
    arrays = select_mask_source(load_split(Path(data_dir), split), mask_source)
    ds = PartsDataset(arrays, meta.channels, mean=meta.mean, scale=meta.scale, rotation_bins=bins)
    if len(ds) == 0:
        raise ValueError(f"{data_dir}: split {split!r} has no parts")
    t0 = time.perf_counter()
    outputs = predict_split(model, ds, batch_size)
    seconds = time.perf_counter() - t0
    orders = None
    if symmetry and "rotation" in outputs:  # unknown objects' instances are left out as of continuous symmetry
        known = ds.targets["object_class"] != UNKNOWN_CLASS
        by_instance = dataset_orders(data_dir, ds.instance[known])
        orders = np.full(len(ds), CONTINUOUS, dtype=np.int64)
        orders[known] = [by_instance[i] for i in ds.instance[known]]
    results = {
        "model": {"path": str(model_path), "name": meta.name, "version": meta.version, "data_hash": meta.data_hash},
        "data": {"dir": str(data_dir), "split": split},
        "samples_per_s": len(ds) / seconds,
    } | split_metrics(outputs, ds, meta.rotation, orders, meta.knows_unknown)
    if out_dir is not None:
        write_split_report(results, Path(out_dir))
    return results


# --------------------------------------------------------------------------- frame evaluation


def evaluate_frames(model_path: str | Path, frames_dir: str | Path, out_dir: str | Path | None = None) -> dict:
    """Run every frame of ``frames_dir`` that has a ``NAME.truth.json`` through ``service.pipeline`` and score it."""
    perceiver = Perceiver(PartModel(model_path))
    pairs, names = [], []
    for files in list_frames(frames_dir):
        truth = load_truth(files)
        if truth is None:
            continue
        request = load_request(files)
        response = perceiver.perceive(encoded_frame(request))
        pairs.append((truth, response))
        names.append(files.name)
    if not pairs:
        raise ValueError(f"{frames_dir}: no frames with a NAME.truth.json")
    report = accuracy_report(pairs)
    report["names"] = names
    report["model"] = {"path": str(model_path), "name": perceiver.meta.name, "version": perceiver.meta.version}
    if out_dir is not None:
        write_frames_report(report, Path(out_dir))
    return report


# --------------------------------------------------------------------------- figures and reports


def plot_confusion(confusion: dict, title: str, path: Path) -> None:
    """Row-normalised confusion matrix (truth rows, predicted columns) with counts, like figures 6-8."""
    labels = confusion["labels"]
    cm = np.asarray(confusion["matrix"], dtype=np.float64).reshape(len(labels), len(labels))
    share = cm / np.maximum(cm.sum(axis=1, keepdims=True), 1)
    n = len(labels)
    size = 4 + 0.32 * n
    fig = Figure(figsize=(size + 1.5, size))
    ax = fig.subplots()
    image = ax.imshow(share, cmap="Blues", vmin=0, vmax=1)
    ax.set_xticks(range(n), labels, rotation=90, fontsize=8 if n > 16 else 10)
    ax.set_yticks(range(n), labels, fontsize=8 if n > 16 else 10)
    ax.set_xlabel("predicted")
    ax.set_ylabel("truth")
    for i, j in zip(*np.nonzero(cm), strict=True):
        ax.text(j, i, f"{share[i, j]:.2f}", ha="center", va="center", fontsize=5 if n > 16 else 8,
                color="white" if share[i, j] > 0.5 else "black")  # fmt: skip
    accuracy = np.trace(cm) / cm.sum() if cm.sum() else float("nan")
    ax.set_title(f"{title}: accuracy {accuracy:.1%} (n = {int(cm.sum())})")
    fig.colorbar(image, ax=ax, fraction=0.046, pad=0.04, label="share of the truth row")
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def plot_rotation_curves(rotation: dict, path: Path) -> None:
    """Fraction of samples with error below x degrees, overall and per class (figure 5)."""
    fig = Figure(figsize=(7, 5))
    ax = fig.subplots()
    for key, style in (("parts", "k-"), ("objects", "k--")):
        curve = rotation[key].get("curve")
        if curve:
            ax.plot(curve["degrees"], curve["fraction"], style, lw=2.5,
                    label=f"all {key} (AUC {rotation[key]['auc']:.3f})")  # fmt: skip
    for name, summary in rotation["per_class"].items():
        if summary.get("curve"):
            ax.plot(summary["curve"]["degrees"], summary["curve"]["fraction"], lw=1,
                    label=f"{name} (AUC {summary['auc']:.3f})")  # fmt: skip
    for t in ROTATION_THRESHOLDS:
        ax.axvline(t, color="grey", lw=0.5, ls=":")
    ax.set_xlim(0, 180)
    ax.set_ylim(0, 1)
    ax.set_xlabel("rotation error e (degrees)")
    ax.set_ylabel("fraction of samples with error below e")
    ax.set_title(f"Rotation estimation ({rotation['mode']})")
    ax.legend(fontsize=8, loc="lower right")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def _pct(value: float | None) -> str:
    return "-" if value is None else f"{100 * value:.1f} %"


def _per_class_table(summary: dict) -> list[str]:
    lines = ["| label | precision | recall | F1 | support |", "|---|---:|---:|---:|---:|"]
    for label, m in summary["per_class"].items():
        lines.append(f"| {label} | {_pct(m['precision'])} | {_pct(m['recall'])} | {_pct(m['f1'])} | {m['support']} |")
    return lines


def _rotation_lines(summary: dict, label: str) -> str:
    if not summary.get("count"):
        return f"| {label} | - | - | - | - | 0 |"
    return (
        f"| {label} | {summary['auc']:.3f} | {summary['mean_error_degrees']:.1f} | "
        f"{_pct(summary['share_under_10'])} | {_pct(summary['share_under_25'])} | {summary['count']} |"
    )


def _rotation_table(summaries: dict) -> list[str]:
    """Markdown table of :func:`_rotation_summaries`: all parts, the fused objects, then each class."""
    return [
        "| samples | AUC | mean error (deg) | e < 10 | e < 25 | n |",
        "|---|---:|---:|---:|---:|---:|",
        _rotation_lines(summaries["parts"], "all parts"),
        _rotation_lines(summaries["objects"], "objects (fused)"),
        *(_rotation_lines(s, c) for c, s in summaries["per_class"].items()),
    ]


def _room_lines(room: dict) -> list[str]:
    """Markdown of :func:`room_metrics`."""
    lines = [
        "## Room scenes",
        "",
        f"{room['objects_known']} objects of the 8 classes, {room['objects_unknown']} unknown (distractors, tables).",
        "",
        "| measure | value |",
        "|---|---:|",
        f"| voted class, objects of the 8 classes | {_pct(room.get('vote_known'))} |",
        f"| unknown objects answered `unknown` | {_pct(room.get('unknown_answered_unknown'))} |",
        f"| full part, parts of the 8 classes ({room.get('parts_known', 0)}) | {_pct(room.get('full_part_known'))} |",
        f"| ... as answered (the most likely part of the voted class) | {_pct(room.get('full_part_known_answered'))} |",
    ]
    if "vote_by_visible_fraction" in room:
        lines += [
            "",
            "Voted class and fused rotation by visible fraction (share of the object in view) and by border cut"
            " (rotation AUC of the objects of the 8 classes, as the rotation table's `objects (fused)` row):",
            "",
            "| objects | n | 8 classes right | unknown answered `unknown` | rotation AUC |",
            "|---|---:|---:|---:|---:|",
            *(
                f"| visible {b['from']:.2f}-{b['to']:.2f} | {b['objects']} | {_pct(b['known'])} "
                f"| {_pct(b['unknown'])} | {_pct(b.get('rotation_auc'))} |"
                for b in room["vote_by_visible_fraction"]
            ),
            *(
                f"| {name.replace('_', ' ')} | {v['objects']} | {_pct(v['known'])} | {_pct(v['unknown'])} "
                f"| {_pct(v.get('rotation_auc'))} |"
                for name, v in room["vote_by_cut"].items()
            ),
        ]
    return lines


def write_split_report(results: dict, out: Path) -> None:
    """``results.json``, ``report.md``, ``confusion_*.png`` and ``rotation_curve.png`` into ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.json").write_text(json.dumps(results, indent=1))
    m, d = results["model"], results["data"]
    lines = [
        f"# Evaluation of {m['name']} {m['version']} on `{d['dir']}` split `{d['split']}`",
        "",
        f"{results['parts']} parts of {results['objects']} objects; {results['samples_per_s']:.0f} parts/s.",
        "",
        "| measure | accuracy | n |",
        "|---|---:|---:|",
    ]
    keys = [k for k in _TITLES if k in results]
    lines += [f"| {_TITLES[k]} | {_pct(results[k]['accuracy'])} | {results[k]['count']} |" for k in keys]
    if "room" in results:
        lines += ["", *_room_lines(results["room"])]
    if "rotation" in results:
        rot = results["rotation"]
        lines += [
            "",
            f"## Rotation ({rot['mode']})",
            "",
            *_rotation_table(rot),
            "",
            "![rotation](rotation_curve.png)",
        ]
        sym = rot.get("symmetry_aware")
        if sym:
            orders = ", ".join(f"{n}: {c}" for n, c in sym["objects_by_order"].items())
            lines += [
                "",
                "### Symmetry-aware",
                "",
                "Error to the nearest symmetric copy of the true rotation (`training.symmetry`); parts of "
                f"instances with continuous symmetry left out ({sym['left_out_parts']} parts). "
                f"Objects by symmetry order: {orders}.",
                "",
                *_rotation_table(sym),
            ]
        plot_rotation_curves(rot, out / "rotation_curve.png")
    for key in (k for k in keys if not k.endswith(("_served", "_answered"))):
        png = f"confusion_{key}.png"
        plot_confusion(results[key]["confusion"], _TITLES[key], out / png)
        lines += ["", f"## {_TITLES[key]}", "", f"![{key}]({png})", "", *_per_class_table(results[key])]
    (out / "report.md").write_text("\n".join(lines) + "\n")


def write_frames_report(report: dict, out: Path) -> None:
    """``frames.json``, ``frames.md`` and ``frames_confusion_*.png`` into ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    (out / "frames.json").write_text(json.dumps(report, indent=1))
    m = report["model"]
    lines = [
        f"# Frame evaluation of {m['name']} {m['version']} through service.pipeline",
        "",
        f"{report['frames']} frames: {', '.join(report['names'])}.",
        "",
        "| measure | accuracy | n |",
        "|---|---:|---:|",
        *(
            f"| {title} | {_pct(report[key]['accuracy'])} | {report[key]['count']} |"
            for key, title in (
                ("full_part", "full part"),
                ("reduced_part", "reduced part"),
                ("object_class", "object class (part vote)"),
            )
        ),
        "",
        f"Unclassified parts: {report['full_part']['unclassified']}, missing: {report['full_part']['missing']}.",
    ]
    if report.get("rotation"):
        r = report["rotation"]
        lines += [
            "",
            f"Rotation: AUC {r['auc']:.3f}, mean error {r['mean_error_degrees']:.1f} deg, "
            f"e < 10: {_pct(r['share_under_10'])}, e < 25: {_pct(r['share_under_25'])} (n = {r['count']}).",
        ]
    for key, confusion in report["confusion"].items():
        png = f"frames_confusion_{key}.png"
        plot_confusion(confusion, f"Frames: {key.replace('_', ' ')}", out / png)
        lines += ["", f"![{key}]({png})"]
    (out / "frames.md").write_text("\n".join(lines) + "\n")
