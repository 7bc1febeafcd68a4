"""Segment masks as a real bottom-up segmenter gives them, made from the ground-truth part image.

Input: ``part_index`` (H, W) int, full-part index + 1 per pixel, 0 = ground/background (from
``training.render``). Output: a uint16 segment-id image (0 = background) and ``labels``: segment id
-> full-part index (the part most of the segment's pixels belong to).

Corruptions (each with a configurable probability; :meth:`SegmenterConfig.clean` turns all off):

- split: a part's connected components become separate segments (e.g. each chair leg), and a
  large segment may be cut in two by a random straight line;
- merge: a small segment is merged into the neighbour it shares most border with;
- ragged borders: pixels at borders between segments take a neighbour's id, object pixels at the
  object's outline drop to background;
- slivers: small segments of a few pixels along borders;
- drop: small segments become background (at least one segment is always kept).

Segment ids are shuffled random numbers, unrelated to part indices.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import cv2
import numpy as np

_NEIGHBOURS = ((-1, 0), (1, 0), (0, -1), (0, 1))


@dataclass(frozen=True)
class SegmenterConfig:
    """Corruption probabilities (per part/segment/frame as noted) and sizes in pixels."""

    #: Per part: its connected components become separate segments (else one segment per part).
    p_split_components: float = 0.6
    #: Per segment larger than ``cut_min_pixels``: cut in two by a random line through its centroid.
    p_cut: float = 0.15
    cut_min_pixels: int = 1500
    #: Per segment smaller than ``merge_max_fraction`` of the object: merged into a neighbour.
    p_merge: float = 0.25
    merge_max_fraction: float = 0.08
    #: Per frame: ragged borders, with ``ragged_iterations`` rounds of neighbour-id flips.
    p_ragged: float = 0.6
    ragged_iterations: int = 3
    ragged_flip: float = 0.35
    #: Per frame: up to ``max_slivers`` small border segments of ``sliver_radius_px`` pixels radius.
    p_slivers: float = 0.5
    max_slivers: int = 4
    sliver_radius_px: tuple[int, int] = (1, 3)
    #: Per segment smaller than ``drop_max_fraction`` of the object: becomes background.
    p_drop: float = 0.05
    drop_max_fraction: float = 0.25
    #: Components smaller than this join their part's largest segment instead of standing alone.
    min_component_pixels: int = 12
    #: Pixels without a depth reading are never part of a segment.
    mask_invalid_depth: bool = True

    @classmethod
    def clean(cls, mask_invalid_depth: bool = False) -> SegmenterConfig:
        """One segment per visible part (possibly disconnected), no corruption."""
        return replace(
            cls(),
            p_split_components=0.0,
            p_cut=0.0,
            p_merge=0.0,
            p_ragged=0.0,
            p_slivers=0.0,
            p_drop=0.0,
            mask_invalid_depth=mask_invalid_depth,
        )


def _split(part_index: np.ndarray, rng: np.random.Generator, cfg: SegmenterConfig) -> np.ndarray:
    """Initial segments (int32, 0 = background, 1..n): parts, optionally split into components."""
    seg = np.zeros(part_index.shape, dtype=np.int32)
    next_id = 1
    for part in np.unique(part_index[part_index > 0]):
        mask = part_index == part
        if rng.random() < cfg.p_split_components:
            n, comp, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
            sizes = stats[1:, cv2.CC_STAT_AREA]
            main = 1 + int(np.argmax(sizes))
            big = [k for k in range(1, n) if k == main or sizes[k - 1] >= cfg.min_component_pixels]
            lookup = np.zeros(n, dtype=np.int32)
            lookup[1:] = next_id  # small components stay with the main one
            for offset, k in enumerate(big):
                lookup[k] = next_id + offset
            lookup[main] = next_id
            seg[mask] = lookup[comp[mask]]
            next_id += len(big)
        else:
            seg[mask] = next_id
            next_id += 1
    return seg


def _cut(seg: np.ndarray, rng: np.random.Generator, cfg: SegmenterConfig) -> np.ndarray:
    """Cut large segments in two along a random line through their centroid."""
    next_id = int(seg.max()) + 1
    for sid in range(1, next_id):
        vs, us = np.nonzero(seg == sid)
        if len(vs) < cfg.cut_min_pixels or rng.random() >= cfg.p_cut:
            continue
        angle = rng.uniform(0.0, np.pi)
        side = (us - us.mean()) * np.cos(angle) + (vs - vs.mean()) * np.sin(angle) > 0
        seg[vs[side], us[side]] = next_id
        next_id += 1
    return seg


def _shifted(seg: np.ndarray, dv: int, du: int) -> np.ndarray:
    """``seg`` shifted so that out[v, u] = seg[v + dv, u + du] (0 outside)."""
    out = np.zeros_like(seg)
    h, w = seg.shape
    out[max(-dv, 0) : h - max(dv, 0), max(-du, 0) : w - max(du, 0)] = seg[
        max(dv, 0) : h - max(-dv, 0), max(du, 0) : w - max(-du, 0)
    ]
    return out


def _merge(seg: np.ndarray, rng: np.random.Generator, cfg: SegmenterConfig) -> np.ndarray:
    """Merge small segments into the neighbour they share the longest border with."""
    ids, counts = np.unique(seg[seg > 0], return_counts=True)
    if len(ids) < 2:
        return seg
    limit = cfg.merge_max_fraction * counts.sum()
    pairs = []
    for dv, du in ((0, 1), (1, 0)):
        a, b = seg, _shifted(seg, dv, du)
        border = (a > 0) & (b > 0) & (a != b)
        pairs.append(np.stack([a[border], b[border]], axis=1))
    pairs = np.concatenate(pairs)
    pairs = np.concatenate([pairs, pairs[:, ::-1]])
    lookup = np.arange(int(seg.max()) + 1)
    for sid, count in zip(ids, counts, strict=True):
        if count > limit or rng.random() >= cfg.p_merge:
            continue
        nbrs = pairs[pairs[:, 0] == sid, 1]
        nbrs = nbrs[lookup[nbrs] != lookup[sid]]
        if nbrs.size == 0:
            continue
        values, shared = np.unique(lookup[nbrs], return_counts=True)
        target = values[np.argmax(shared)]
        lookup[lookup == lookup[sid]] = target
    return lookup[seg].astype(np.int32)


def _ragged(seg: np.ndarray, rng: np.random.Generator, cfg: SegmenterConfig) -> np.ndarray:
    """Random neighbour-id flips at segment borders; erosion of the object's outline."""
    for _ in range(cfg.ragged_iterations):
        dv, du = _NEIGHBOURS[rng.integers(len(_NEIGHBOURS))]
        nbr = _shifted(seg, dv, du)
        border = (seg > 0) & (nbr != seg)
        flip = border & (rng.random(seg.shape) < cfg.ragged_flip)
        seg = np.where(flip, nbr, seg)
    return seg


def _slivers(seg: np.ndarray, rng: np.random.Generator, cfg: SegmenterConfig) -> np.ndarray:
    """Add a few small segments centred on border pixels of the object's segments."""
    border = np.zeros(seg.shape, dtype=bool)
    for dv, du in _NEIGHBOURS:
        border |= (seg > 0) & (_shifted(seg, dv, du) != seg)
    vs, us = np.nonzero(border)
    if len(vs) == 0:
        return seg
    next_id = int(seg.max()) + 1
    for _ in range(int(rng.integers(1, cfg.max_slivers + 1))):
        k = rng.integers(len(vs))
        radius = int(rng.integers(cfg.sliver_radius_px[0], cfg.sliver_radius_px[1] + 1))
        disc = np.zeros(seg.shape, dtype=np.uint8)
        cv2.circle(disc, (int(us[k]), int(vs[k])), radius, 1, thickness=-1)
        region = (disc > 0) & (seg > 0)
        if region.any():
            seg = np.where(region, next_id, seg)
            next_id += 1
    return seg


def segment(
    part_index: np.ndarray,
    seed: int,
    config: SegmenterConfig = SegmenterConfig(),
    valid_depth: np.ndarray | None = None,
) -> tuple[np.ndarray, dict[int, int]]:
    """Segment-id image (uint16, 0 = background) and {segment id: full-part index} from ``part_index``.

    ``part_index``: (H, W) int, full-part index + 1, 0 = background. ``valid_depth``: (H, W) bool,
    pixels with a depth reading (others are left out of every segment when ``mask_invalid_depth``).
    Deterministic in ``seed``.
    """
    if part_index.ndim != 2:
        raise ValueError(f"part_index must be (H, W), got {part_index.shape}")
    rng = np.random.default_rng([int(seed), 3])
    parts_full = part_index.astype(np.int32)
    if config.mask_invalid_depth and valid_depth is not None:
        parts_full = np.where(valid_depth, parts_full, 0)
    out = np.zeros(part_index.shape, dtype=np.uint16)
    rows = np.flatnonzero(parts_full.any(axis=1))
    cols = np.flatnonzero(parts_full.any(axis=0))
    if rows.size == 0:
        return out, {}
    # Work inside the object's bounding box (with a margin for slivers' discs).
    v0, v1 = max(rows[0] - 4, 0), rows[-1] + 5
    u0, u1 = max(cols[0] - 4, 0), cols[-1] + 5
    parts = parts_full[v0:v1, u0:u1]

    seg = _split(parts, rng, config)
    if config.p_cut > 0:
        seg = _cut(seg, rng, config)
    if config.p_merge > 0:
        seg = _merge(seg, rng, config)
    if rng.random() < config.p_ragged:
        seg = _ragged(seg, rng, config)
    if rng.random() < config.p_slivers:
        seg = _slivers(seg, rng, config)

    ids = np.unique(seg[seg > 0])
    if config.p_drop > 0 and len(ids) > 1:
        sizes = np.bincount(seg.ravel(), minlength=int(seg.max()) + 1)[ids]
        small = sizes < config.drop_max_fraction * sizes.sum()
        drop = ids[(rng.random(len(ids)) < config.p_drop) & small]
        if len(drop) == len(ids):
            drop = drop[1:]
        seg[np.isin(seg, drop)] = 0
        ids = np.setdiff1d(ids, drop)

    # Majority part of each segment, then shuffled random ids.
    n_parts = int(parts.max()) + 1
    inside = seg > 0
    pair_counts = np.bincount(
        seg[inside].astype(np.int64) * n_parts + parts[inside], minlength=(int(seg.max()) + 1) * n_parts
    ).reshape(-1, n_parts)
    new_ids = rng.choice(np.arange(1, 65536), size=len(ids), replace=False)
    lookup = np.zeros(int(seg.max()) + 1, dtype=np.uint16)
    labels: dict[int, int] = {}
    for sid, new in zip(ids, new_ids, strict=True):
        lookup[sid] = new
        labels[int(new)] = int(np.argmax(pair_counts[sid, 1:]))
    out[v0:v1, u0:u1] = lookup[seg]
    return out, labels
