"""Fusing part predictions into object answers: the part vote for the object class and rotation.

The rule (documented in the README): each classified part i gets a weight
``w_i = sqrt(pixels_i) * max_f p_i(f)``, the square root of its pixel count times its full-part
confidence. Slivers (few pixels) and unsure parts therefore barely move the answer, while one
large part cannot outvote all the others the way a pure pixel count would let it.

- Object class: ``score(c) = sum_i w_i * sum_{f in parts of c} p_i(f)``, normalised to sum to 1. The parts of a
  class come from the model's own lists (``service.labels.part_classes``): a model of the open taxonomy has
  the full part ``unknown``, whose share is the class ``unknown``'s.
- Rotation (binned): bin probabilities summed with the same weights; the winning bin's angle is the
  circular mean of the centres of it and its two neighbours, weighted by their fused probability.
- Rotation (regression): weighted circular mean of the parts' angles.
- Part labels (:func:`answered_parts`): each part is answered the most likely full part of its object's answered
  class (and the most likely reduced part among that class's): the part and the object say one thing. The parts
  of an object answered ``unknown`` keep their own most likely part. The full-part head's own ranking stays in
  each part's ``top_k``.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from service import labels


def part_weights(pixels: np.ndarray, full_probs: np.ndarray) -> np.ndarray:
    """Vote weights (P,) from pixel counts (P,) and full-part probabilities (P, F)."""
    return np.sqrt(np.asarray(pixels, dtype=np.float64)) * full_probs.max(axis=1)


def vote_object_class(
    full_probs: np.ndarray, weights: np.ndarray, part_classes: Sequence[int] | None = None
) -> np.ndarray:
    """Object-class shares (K,) from full-part probabilities (P, F) and weights (P,).

    ``part_classes``: (F,) the class index of each full part, from the model's lists
    (``service.labels.part_classes(meta.classes, meta.full_parts)``); None takes the taxonomy whose full-part
    count is F (28: the 8 classes, 29: the open taxonomy's 9, ``unknown`` last).
    """
    if part_classes is None:
        known = {len(t.full_parts): t for t in (labels.CLOSED, labels.OPEN)}
        if full_probs.shape[1] not in known:
            raise ValueError(f"full-part probabilities have {full_probs.shape[1]} columns: pass part_classes")
        part_classes = known[full_probs.shape[1]].full_to_class
    part_classes = np.asarray(part_classes, dtype=np.int64)
    if part_classes.shape != (full_probs.shape[1],):
        raise ValueError(f"part_classes needs one class per full part ({full_probs.shape[1]})")
    n_classes = int(part_classes.max()) + 1
    per_class = np.zeros((full_probs.shape[0], n_classes))
    np.add.at(per_class.T, part_classes, full_probs.T)
    scores = weights @ per_class
    total = scores.sum()
    return scores / total if total > 0 else np.full(n_classes, 1 / n_classes)


def answered_parts(
    full_probs: np.ndarray, part_classes: Sequence[int], object_class: int, unknown_class: int | None = None
) -> np.ndarray:
    """(P,) index of the full part each part is answered: the most likely (``full_probs`` (P, F)) of the full
    parts whose class (``part_classes`` (F,), as :func:`vote_object_class`) is ``object_class``. The parts of an
    object answered ``unknown_class`` (the open taxonomy's ``unknown``) keep their own most likely part: the
    parts of something unknown may still be parts the model knows (a stool's seat)."""
    if object_class == unknown_class:
        return np.argmax(full_probs, axis=1)
    return _most_likely_of(full_probs, np.flatnonzero(np.asarray(part_classes) == object_class), "full", object_class)


def answered_reduced(
    reduced_probs: np.ndarray,
    part_classes: Sequence[int],
    part_reduced: Sequence[int],
    object_class: int,
    unknown_class: int | None = None,
) -> np.ndarray:
    """(P,) index of the reduced part each part is answered: the most likely (``reduced_probs`` (P, R)) of the
    reduced parts of ``object_class``'s full parts (``part_reduced`` (F,): each full part's reduced part,
    ``service.labels.part_reduced``); of an object answered ``unknown_class``, its own most likely."""
    if object_class == unknown_class:
        return np.argmax(reduced_probs, axis=1)
    of_class = np.unique(np.asarray(part_reduced)[np.asarray(part_classes) == object_class])
    return _most_likely_of(reduced_probs, of_class, "reduced", object_class)


def _most_likely_of(probs: np.ndarray, allowed: np.ndarray, kind: str, object_class: int) -> np.ndarray:
    """(P,) the column of ``allowed`` (ascending indices into ``probs``' columns) each row of ``probs`` gives the
    highest probability."""
    if allowed.size == 0:
        raise ValueError(f"no {kind} part of class {object_class}")
    return allowed[np.argmax(probs[:, allowed], axis=1)]


def circular_mean_degrees(angles: np.ndarray, weights: np.ndarray) -> float:
    """Weighted circular mean of angles in degrees, in [0, 360)."""
    rad = np.deg2rad(angles)
    mean = np.rad2deg(np.arctan2(weights @ np.sin(rad), weights @ np.cos(rad)))
    return float(mean % 360.0)


def fuse_rotation_bins(bin_probs: np.ndarray, weights: np.ndarray) -> tuple[float, int, float]:
    """(degrees, winning bin, its fused probability) from bin probabilities (P, B) and weights (P,)."""
    n_bins = bin_probs.shape[1]
    fused = weights @ bin_probs
    fused = fused / fused.sum() if fused.sum() > 0 else np.full(n_bins, 1 / n_bins)
    best = int(np.argmax(fused))
    width = 360.0 / n_bins
    neighbours = np.array([best - 1, best, best + 1]) % n_bins
    degrees = circular_mean_degrees((neighbours + 0.5) * width, fused[neighbours])
    return degrees, best, float(fused[best])


def fuse_rotation(values: np.ndarray, weights: np.ndarray, mode: str) -> tuple[float, int | None, float | None]:
    """An object's rotation from its parts' rotation outputs: the one decoding of the model's rotation head.

    ``values``: (P, B) bin probabilities (``mode`` "binned", :func:`fuse_rotation_bins`) or (P, 1) degrees
    (``mode`` "regression", :func:`circular_mean_degrees`); ``weights``: (P,) vote weights (one part alone:
    ``np.ones(1)``). Returns (degrees in [0, 360), winning bin, its fused probability); bin and probability
    are None for regression.
    """
    if mode == "regression":
        return circular_mean_degrees(values[:, 0], weights), None, None
    return fuse_rotation_bins(values, weights)


def angular_error(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The paper's rotation error e(a, b) = min(|a - b|, 360 - |a - b|), degrees in [0, 180]."""
    d = np.abs(np.asarray(a, dtype=np.float64) - np.asarray(b, dtype=np.float64)) % 360.0
    return np.minimum(d, 360.0 - d)
