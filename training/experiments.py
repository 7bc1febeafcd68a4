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
    ("rotation AUC, binned, symmetry-aware", "exp-rotation-binned", "rotation_auc_sym", "-"),
    ("rotation AUC, regression, symmetry-aware", "exp-rotation-regression", "rotation_auc_sym", "-"),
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
    ("full part, segments the service classifies (>= 16 px)", "full_part_served"),
    ("reduced part, segments the service classifies (>= 16 px)", "reduced_part_served"),
    ("rotation AUC, binned (per part)", "rotation_auc"),
    ("rotation under 10 degrees (per part)", "rotation_under_10"),
    ("rotation AUC, fused over the object's parts", "rotation_auc_objects"),
    ("rotation under 10 degrees, fused", "rotation_under_10_objects"),
    ("rotation AUC, symmetry-aware (per part)", "rotation_auc_sym"),
    ("rotation under 10 degrees, symmetry-aware (per part)", "rotation_under_10_sym"),
)

#: Evaluation folders of a run: the test split as generated (segmenter noise) and with clean segments.
EVALS = ("eval", "eval-clean")


def measure(results: dict, key: str) -> float | None:
    """One figure of an evaluation's ``results.json`` as a fraction, or None when the run lacks it.

    Rotation keys: ``rotation_{auc,under_10}[_objects][_sym]`` (``_sym``: the symmetry-aware scores).
    """
    if key.startswith("rotation_"):
        rot = results.get("rotation")
        if rot is not None and key.endswith("_sym"):
            rot = rot.get("symmetry_aware")
        if rot is None:
            return None
        summary = rot["objects"] if "_objects" in key else rot["parts"]
        return summary["auc"] if key.startswith("rotation_auc") else summary["share_under_10"]
    entry = results.get(key)
    return None if entry is None else entry["accuracy"]


def _pct(value: float | None) -> str:
    return "-" if value is None else f"{100 * value:.1f}%"


def _load(path: Path) -> dict | None:
    return json.loads(path.read_text()) if path.is_file() else None


def _cells(results: list[dict | None], key: str) -> str:
    return " | ".join("not run" if r is None else _pct(measure(r, key)) for r in results)


def experiments_report(runs: Path, best_results: Path, best_clean: Path | None = None) -> str:
    """The Markdown table of ``EXPERIMENTS`` from ``runs/<run>/{eval,eval-clean}/results.json`` and the
    shipped model's results on the test split (``best_results``) and its clean-segment twin (``best_clean``)."""
    lines = [
        "# The paper's experiments on our data",
        "",
        "Each run is a short training by `training/experiments.sh` (one process, 2 threads; the time and",
        "training-part budget it was given are in `EXP_MIN`/`EXP_PARTS`), evaluated on instances never",
        "seen in training: the test split as generated (segments corrupted like a real segmenter's:",
        "split, cut, merged, ragged, slivers) and the same scenes with one clean segment per visible",
        "part, the paper's protocol (its COSEG ground-truth segments). Ours beside the paper's figures",
        "(Gressmann et al. 2017). Symmetry-aware rotation: the error to the nearest symmetric copy of the",
        "truth, instances of continuous symmetry left out (`training.symmetry`).",
        "",
        "| experiment | ours, test split | ours, clean segments | paper | run |",
        "|---|---:|---:|---:|---|",
    ]
    for title, run, key, paper in EXPERIMENTS:
        results = [_load(runs / run / name / "results.json") for name in EVALS]
        lines.append(f"| {title} | {_cells(results, key)} | {paper} | `{run}` |")
    best = [_load(best_results), _load(best_clean) if best_clean else None]
    lines += ["", "Shipped model, all inputs (mask + intensity + depth + normals), all heads:", ""]
    lines += ["| measure | ours, test split | ours, clean segments |", "|---|---:|---:|"]
    for title, key in BEST_ROWS:
        lines.append(f"| {title} | {_cells(best, key)} |")
    return "\n".join(lines) + "\n"
