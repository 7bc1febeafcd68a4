"""Accuracy of a batch's answers against the frames' ground truth (``NAME.truth.json``).

Measures, as in the paper:

- full part: share of truth segments whose predicted full part (``<class>.<part>``) equals the truth;
- reduced part: the same with both sides reduced to the part name after the dot (the prediction uses the model's
  reduced head when it has one, else the reduced name of its full label);
- object class: share of objects whose part-voted class equals the frame's truth class;
- rotation: errors ``e = service.fusion.angular_error`` in degrees, ``AUC = 1 - mean(e) / 180`` and the share of
  objects with ``e < 10`` and ``e < 25`` degrees (frames whose truth has a ``rotation``).

Segments the service left unclassified (``too_small``, ``no_depth``) and truth segments missing from the answer
are counted apart, not as errors. Confusion matrices have truth rows and predicted columns.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np
from rich.table import Table

from service.fusion import angular_error
from service.labels import CLASSES, FULL_PARTS, REDUCED_PARTS, full_to_reduced
from service.results import PerceptionResponse

#: Rotation error thresholds (degrees) whose share is reported.
ROTATION_THRESHOLDS = (10, 25)


class ConfusionMatrix:
    """Counts of (truth, predicted) label pairs; ``labels`` grows when a label outside it appears."""

    def __init__(self, labels: Sequence[str]):
        self.labels = list(labels)
        self._index = {label: i for i, label in enumerate(self.labels)}
        self.counts = np.zeros((len(self.labels), len(self.labels)), dtype=np.int64)

    def _slot(self, label: str) -> int:
        if label not in self._index:
            self._index[label] = len(self.labels)
            self.labels.append(label)
            self.counts = np.pad(self.counts, ((0, 1), (0, 1)))
        return self._index[label]

    @classmethod
    def from_indices(cls, labels: Sequence[str], truth: np.ndarray, predicted: np.ndarray) -> ConfusionMatrix:
        """The matrix of index pairs ``(truth[i], predicted[i])`` into ``labels`` (vectorised)."""
        cm = cls(labels)
        np.add.at(cm.counts, (np.asarray(truth, np.int64), np.asarray(predicted, np.int64)), 1)
        return cm

    def add(self, truth: str, predicted: str) -> None:
        t, p = self._slot(truth), self._slot(predicted)
        self.counts[t, p] += 1

    @property
    def total(self) -> int:
        return int(self.counts.sum())

    @property
    def accuracy(self) -> float | None:
        """Share on the diagonal; None when empty."""
        return float(np.trace(self.counts) / self.total) if self.total else None

    def to_dict(self) -> dict[str, Any]:
        """``{"labels": [...], "matrix": [[count]]}``, rows = truth, columns = prediction."""
        return {"labels": list(self.labels), "matrix": self.counts.tolist()}


def rotation_summary(errors: Sequence[float] | np.ndarray, curve_step: float | None = None) -> dict[str, Any]:
    """Rotation errors (degrees) summarised: AUC accuracy ``1 - mean(e) / 180``, mean and median error, shares
    under :data:`ROTATION_THRESHOLDS`; ``{"count": 0}`` when empty.

    ``curve_step`` (degrees) adds the fraction-under-error curve ``{"degrees": [0, step, ..., 180],
    "fraction": [share of errors <= d]}`` (the paper's figure 5).
    """
    e = np.asarray(errors, dtype=np.float64)
    if e.size == 0:
        return {"count": 0}
    summary = {
        "count": int(e.size),
        "auc": float(1.0 - e.mean() / 180.0),
        "mean_error_degrees": float(e.mean()),
        "median_error_degrees": float(np.median(e)),
    }
    summary.update({f"share_under_{t}": float((e < t).mean()) for t in ROTATION_THRESHOLDS})
    if curve_step is not None:
        degrees = np.arange(0.0, 180.0 + curve_step / 2, curve_step)
        fraction = np.searchsorted(np.sort(e), degrees, side="right") / e.size
        summary["curve"] = {"degrees": degrees.tolist(), "fraction": fraction.tolist()}
    return summary


def accuracy_report(pairs: Iterable[tuple[dict[str, Any], PerceptionResponse]]) -> dict[str, Any]:
    """The accuracy report over (truth, response) pairs, one per frame (see the module docstring)."""
    classes, full, reduced = ConfusionMatrix(CLASSES), ConfusionMatrix(FULL_PARTS), ConfusionMatrix(REDUCED_PARTS)
    frames = unclassified_parts = missing_parts = unclassified_objects = 0
    rotation_errors: list[float] = []
    for truth, response in pairs:
        frames += 1
        truth_parts = {int(k): v for k, v in truth.get("parts", {}).items()}
        answered = {p.segment_id: p for obj in response.objects for p in obj.parts}
        for segment_id, truth_label in truth_parts.items():
            part = answered.get(segment_id)
            if part is None:
                missing_parts += 1
            elif part.label is None:
                unclassified_parts += 1
            else:
                full.add(truth_label, part.label)
                reduced.add(full_to_reduced(truth_label), part.reduced_label or full_to_reduced(part.label))
        for obj in response.objects:
            if obj.object_class is None:
                unclassified_objects += 1
                continue
            classes.add(truth["class"], obj.object_class.label)
            if truth.get("rotation") is not None and obj.rotation is not None:
                rotation_errors.append(float(angular_error(obj.rotation.degrees, truth["rotation"])))
    return {
        "frames": frames,
        "full_part": {
            "count": full.total,
            "accuracy": full.accuracy,
            "unclassified": unclassified_parts,
            "missing": missing_parts,
        },
        "reduced_part": {"count": reduced.total, "accuracy": reduced.accuracy},
        "object_class": {"count": classes.total, "accuracy": classes.accuracy, "unclassified": unclassified_objects},
        "rotation": rotation_summary(rotation_errors) if rotation_errors else None,
        "confusion": {
            "object_class": classes.to_dict(),
            "full_part": full.to_dict(),
            "reduced_part": reduced.to_dict(),
        },
    }


def _percent(value: float | None) -> str:
    return "-" if value is None else f"{100 * value:.1f} %"


def summary_table(report: dict[str, Any]) -> Table:
    """A rich table of the report's headline figures."""
    table = Table(title=f"Accuracy over {report['frames']} frames with truth")
    table.add_column("measure")
    table.add_column("value", justify="right")
    table.add_column("n", justify="right")
    table.add_row("full part", _percent(report["full_part"]["accuracy"]), str(report["full_part"]["count"]))
    table.add_row("reduced part", _percent(report["reduced_part"]["accuracy"]), str(report["reduced_part"]["count"]))
    table.add_row("object class", _percent(report["object_class"]["accuracy"]), str(report["object_class"]["count"]))
    rotation = report["rotation"]
    if rotation:
        n = str(rotation["count"])
        table.add_row("rotation AUC", f"{rotation['auc']:.3f}", n)
        table.add_row("rotation mean error", f"{rotation['mean_error_degrees']:.1f} deg", n)
        for t in ROTATION_THRESHOLDS:
            table.add_row(f"rotation error < {t} deg", _percent(rotation[f"share_under_{t}"]), n)
    return table


def confusion_table(confusion: dict[str, Any], title: str) -> Table:
    """A rich table of a confusion matrix (rows truth, columns prediction), keeping only labels that occur."""
    labels, matrix = (
        confusion["labels"],
        np.asarray(confusion["matrix"], dtype=np.int64).reshape(len(confusion["labels"]), len(confusion["labels"])),
    )
    used = [i for i in range(len(labels)) if matrix[i].any() or matrix[:, i].any()]
    table = Table(title=title)
    table.add_column("truth \\ predicted")
    for i in used:
        table.add_column(labels[i], justify="right")
    for i in used:
        table.add_row(labels[i], *(str(matrix[i, j]) if matrix[i, j] else "." for j in used))
    return table
