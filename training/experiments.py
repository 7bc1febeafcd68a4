"""The paper's experiments table: our measured results beside the paper's figures.

Each experiment is a training run (``training/experiments.sh``) evaluated on the test split by
``part-train evaluate``; this module reads their ``results.json`` files and writes the Markdown table.
"""

from __future__ import annotations

import json
from pathlib import Path

#: (experiment, run directory under the runs root, how to read our figure, the paper's figure).
EXPERIMENTS: tuple[tuple[str, str, str, str], ...] = (
    ("object class, intensity only", "exp-class-intensity", "object_class", "85.3%"),
    ("rotation AUC, binned", "exp-rotation-binned", "rotation_auc", "69.5%"),
    ("rotation AUC, regression", "exp-rotation-regression", "rotation_auc", "61.8%"),
    ("rotation under 10 degrees, binned", "exp-rotation-binned", "rotation_under_10", "36.8%"),
    ("rotation under 10 degrees, regression", "exp-rotation-regression", "rotation_under_10", "11.4%"),
    ("full part, mask only", "exp-full-mask", "full_part", "82.3%"),
    ("reduced part, mask only", "exp-reduced-mask", "reduced_part", "85.4%"),
    ("object class voted from parts (full part, mask only)", "exp-full-mask", "object_class_vote", "88.2%"),
)

#: Rows for the shipped model (all inputs, all heads).
BEST_ROWS: tuple[tuple[str, str], ...] = (
    ("object class voted from parts", "object_class_vote"),
    ("object class (object-class head, per part)", "object_class"),
    ("full part", "full_part"),
    ("reduced part", "reduced_part"),
    ("rotation AUC, binned (per part)", "rotation_auc"),
    ("rotation under 10 degrees (per part)", "rotation_under_10"),
    ("rotation AUC, fused over the object's parts", "rotation_auc_objects"),
    ("rotation under 10 degrees, fused", "rotation_under_10_objects"),
)


def measure(results: dict, key: str) -> float | None:
    """One figure of an evaluation's ``results.json`` as a fraction, or None when the run lacks it."""
    if key.startswith("rotation_"):
        rot = results.get("rotation")
        if rot is None:
            return None
        summary = rot["objects"] if key.endswith("_objects") else rot["parts"]
        return summary["auc"] if key.startswith("rotation_auc") else summary["share_under_10"]
    entry = results.get(key)
    return None if entry is None else entry["accuracy"]


def _pct(value: float | None) -> str:
    return "not run" if value is None else f"{100 * value:.1f}%"


def _load(path: Path) -> dict | None:
    return json.loads(path.read_text()) if path.is_file() else None


def experiments_report(runs: Path, best_results: Path) -> str:
    """The Markdown table of ``EXPERIMENTS`` from ``runs/<run>/eval/results.json`` and the best model's results."""
    lines = [
        "# The paper's experiments on our data",
        "",
        "Each run is a short training by `training/experiments.sh` (one process, 2 threads; the time and",
        "training-part budget it was given are in `EXP_MIN`/`EXP_PARTS`), evaluated on the test split:",
        "instances never seen in training. Ours beside the paper's figures (Gressmann et al. 2017).",
        "",
        "| experiment | ours | paper | run |",
        "|---|---:|---:|---|",
    ]
    for title, run, key, paper in EXPERIMENTS:
        results = _load(runs / run / "eval" / "results.json")
        lines.append(f"| {title} | {_pct(measure(results, key) if results else None)} | {paper} | `{run}` |")
    best = _load(best_results)
    lines += ["", "Shipped model, all inputs (mask + intensity + depth + normals), all heads:", ""]
    lines += ["| measure | ours |", "|---|---:|"]
    for title, key in BEST_ROWS:
        lines.append(f"| {title} | {_pct(measure(best, key) if best else None)} |")
    return "\n".join(lines) + "\n"
