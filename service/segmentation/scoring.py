"""Scores of a segmentation against per-pixel truth (the benchmark, the tests and the evaluation share them).

Objects (truth ids k > 0 in an (H, W) image; predicted objects as masks or an id image):
- a truth object is *found* when a predicted object overlaps it with IoU >= 0.5 (IoU over pixels);
  recall = found / truth objects, precision = predicted objects matching some truth object / predicted.
- over- and under-segmentation as pixel rates in the manner of the OSD literature (Richtsfeld et al.,
  IROS 2012; used by Ückermann et al. and by LCCP's evaluation): with G_i the truth objects and S_j the
  predicted regions, ``over = 1 - sum_i max_j |G_i & S_j| / sum_i |G_i|`` (the share of truth-object pixels
  outside the region that covers most of their object) and ``under = sum_j |S_j - G_best(j)| / sum_j |S_j|``
  over the regions that touch a truth object (the share of their pixels outside the truth object they
  overlap most: another object, the table, unannotated surfaces).
- and as counts: a truth object is *over-segmented* when two or more regions each hold at least 10% of its
  pixels and have most of their own pixels in it; a region *under-segments* when it holds at least 10% of
  each of two or more truth objects (rates over the truth objects and over the regions touching one).

Parts (truth part ids k > 0 per pixel of the object, 0 = not an object): each segment takes the truth part
that covers most of its object pixels; part accuracy is the share of truth-object pixels whose segment's
majority part is their own part (pixels without a segment count as wrong).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: A region must hold this share of a truth object to count in the over/under-segmentation counts.
SIGNIFICANT = 0.1


@dataclass
class ObjectScores:
    """Counts for one or more frames; add them up with ``+``."""

    truth: int = 0
    predicted: int = 0
    found: int = 0
    matched_predictions: int = 0
    over_segmented: int = 0
    under_segmenting: int = 0
    regions_on_truth: int = 0
    truth_pixels: int = 0
    truth_pixels_outside_best: int = 0
    region_pixels: int = 0
    region_pixels_outside_best: int = 0

    def __add__(self, other: ObjectScores) -> ObjectScores:
        return ObjectScores(**{k: getattr(self, k) + getattr(other, k) for k in self.__dataclass_fields__})

    @property
    def recall(self) -> float:
        return self.found / self.truth if self.truth else float("nan")

    @property
    def precision(self) -> float:
        return self.matched_predictions / self.predicted if self.predicted else float("nan")

    @property
    def over_pixels(self) -> float:
        return self.truth_pixels_outside_best / self.truth_pixels if self.truth_pixels else float("nan")

    @property
    def under_pixels(self) -> float:
        return self.region_pixels_outside_best / self.region_pixels if self.region_pixels else float("nan")

    @property
    def over_rate(self) -> float:
        return self.over_segmented / self.truth if self.truth else float("nan")

    @property
    def under_rate(self) -> float:
        return self.under_segmenting / self.regions_on_truth if self.regions_on_truth else float("nan")

    def summary(self) -> str:
        return (
            f"recall {100 * self.recall:.1f}% ({self.found}/{self.truth}), precision {100 * self.precision:.1f}% "
            f"({self.matched_predictions}/{self.predicted}), over-seg {100 * self.over_rate:.1f}% of objects "
            f"/ {100 * self.over_pixels:.1f}% of pixels, under-seg {100 * self.under_rate:.1f}% of regions "
            f"/ {100 * self.under_pixels:.1f}% of pixels"
        )


def overlap_by_id(predicted: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """(P + 1, T + 1) pixel counts of every predicted region id on every truth id, indexed by the ids themselves
    (row / column 0 = none). For small non-negative ids, e.g. object indices (:func:`object_ids`)."""
    p, t = int(predicted.max(initial=0)) + 1, int(truth.max(initial=0)) + 1
    return np.bincount(predicted.ravel() * t + truth.ravel(), minlength=p * t).reshape(p, t)


def iou_by_id(predicted: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """(P + 1, T + 1) IoU over pixels of every predicted region id against every truth id, indexed as
    :func:`overlap_by_id`."""
    return iou_of_overlap(overlap_by_id(predicted, truth))


def iou_of_overlap(both: np.ndarray) -> np.ndarray:
    """The IoU of every pair from the pixel counts :func:`overlap_by_id` gives."""
    area_p, area_t = both.sum(1, keepdims=True), both.sum(0, keepdims=True)
    return both / np.maximum(area_p + area_t - both, 1)


def object_ids(segments: np.ndarray, objects: list[list[int]]) -> np.ndarray:
    """(H, W) int32 object index 1..len(objects) per pixel from a segment image and each object's segment ids."""
    lut = np.zeros(int(segments.max(initial=0)) + 1, dtype=np.int32)
    for k, ids in enumerate(objects, start=1):
        lut[ids] = k
    return lut[segments]


def score_objects(predicted: np.ndarray, truth: np.ndarray) -> ObjectScores:
    """Scores of the predicted region ids (H, W) (0 = none) against truth object ids (H, W) (0 = none)."""
    if predicted.shape != truth.shape:
        raise ValueError(f"shapes differ: {predicted.shape} vs {truth.shape}")
    p_ids, p_inv = np.unique(predicted.ravel(), return_inverse=True)
    t_ids, t_inv = np.unique(truth.ravel(), return_inverse=True)
    table = np.zeros((len(p_ids), len(t_ids)), dtype=np.int64)
    np.add.at(table, (p_inv, t_inv), 1)
    p_size, t_size = table.sum(axis=1), table.sum(axis=0)
    pr = np.flatnonzero(p_ids > 0)
    tr = np.flatnonzero(t_ids > 0)
    inter = table[np.ix_(pr, tr)]  # (P, T) overlaps of predicted regions with truth objects
    union = p_size[pr, None] + t_size[None, tr] - inter
    iou = np.where(union > 0, inter / np.maximum(union, 1), 0.0)
    s = ObjectScores(truth=len(tr), predicted=len(pr))
    if len(tr) == 0 or len(pr) == 0:
        s.truth_pixels = int(t_size[tr].sum())
        s.truth_pixels_outside_best = s.truth_pixels
        return s
    s.found = int((iou.max(axis=0) >= 0.5).sum())
    s.matched_predictions = int((iou.max(axis=1) >= 0.5).sum())
    s.truth_pixels = int(t_size[tr].sum())
    s.truth_pixels_outside_best = int(s.truth_pixels - inter.max(axis=0).sum())
    on_truth = inter.sum(axis=1) > 0
    s.regions_on_truth = int(on_truth.sum())
    s.region_pixels = int(p_size[pr][on_truth].sum())
    s.region_pixels_outside_best = int(s.region_pixels - inter.max(axis=1)[on_truth].sum())
    holds = inter >= SIGNIFICANT * t_size[None, tr]
    mostly_in = inter * 2 > p_size[pr, None]
    s.over_segmented = int(((holds & mostly_in).sum(axis=0) >= 2).sum())
    s.under_segmenting = int((holds.sum(axis=1) >= 2).sum())
    return s


def part_accuracy(segments: np.ndarray, truth_parts: np.ndarray) -> tuple[int, int]:
    """(correct, total) truth-object pixels whose segment's majority truth part is their own part."""
    on = truth_parts > 0
    seg, part = segments[on].astype(np.int64), truth_parts[on].astype(np.int64)
    if seg.size == 0:
        return 0, 0
    n_parts = int(part.max()) + 1
    counts = np.bincount(seg * n_parts + part, minlength=(int(seg.max()) + 1) * n_parts).reshape(-1, n_parts)
    majority = counts.argmax(axis=1)
    correct = (seg > 0) & (majority[seg] == part)
    return int(correct.sum()), int(seg.size)
