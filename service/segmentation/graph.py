"""Connected components and region adjacency on the patch grid with per-link cuts (OpenCV, no Python loops
over patches)."""

from __future__ import annotations

import cv2
import numpy as np


def components(
    nodes: np.ndarray, link_h: np.ndarray, link_v: np.ndarray, with_extent: bool = False
) -> tuple[int, np.ndarray] | tuple[int, np.ndarray, np.ndarray]:
    """Connected components of the ``nodes`` (R, C) bool of a grid graph whose edges are ``link_h``
    (R, C - 1: (r, c) - (r, c + 1)) and ``link_v`` (R - 1, C: (r, c) - (r + 1, c)).

    The graph is drawn into a (2R - 1, 2C - 1) image (nodes at even coordinates, an edge as the pixel
    between its nodes) and labelled with 4-connectivity. Returns (count, (R, C) int32 labels, 0 = not a
    node, 1..count in raster order of each component's first node); with ``with_extent`` also each
    component's longer bounding-box side in patches, (count + 1,) int (index 0 unused).
    """
    rows, cols = nodes.shape
    image = np.zeros((2 * rows - 1, 2 * cols - 1), dtype=np.uint8)
    image[::2, ::2] = nodes
    image[::2, 1::2] = link_h & nodes[:, :-1] & nodes[:, 1:]
    image[1::2, ::2] = link_v & nodes[:-1] & nodes[1:]
    if not with_extent:
        count, labels = cv2.connectedComponents(image, connectivity=4, ltype=cv2.CV_32S)
        return count - 1, labels[::2, ::2].copy()
    count, labels, stats, _ = cv2.connectedComponentsWithStats(image, connectivity=4, ltype=cv2.CV_32S)
    extent = (np.maximum(stats[:, cv2.CC_STAT_WIDTH], stats[:, cv2.CC_STAT_HEIGHT]) + 1) // 2
    extent[0] = 0
    return count - 1, labels[::2, ::2].copy(), extent


def relabel(labels: np.ndarray, mapping: np.ndarray) -> tuple[int, np.ndarray]:
    """Apply ``mapping`` (old id -> new id, 0 -> 0) and renumber the new ids 1..n in order of first use."""
    mapped = mapping[labels]
    used, first = np.unique(mapped, return_index=True)
    order = used[np.argsort(first)]
    order = order[order > 0]
    compact = np.zeros(int(mapped.max(initial=0)) + 1, dtype=np.int32)
    compact[order] = np.arange(1, len(order) + 1, dtype=np.int32)
    return len(order), compact[mapped]


def border_lengths(labels: np.ndarray, mask_h: np.ndarray, mask_v: np.ndarray) -> dict[tuple[int, int], int]:
    """Number of grid links between different non-zero labels, per unordered pair (a < b), counting only
    the links where ``mask_h`` (R, C - 1) / ``mask_v`` (R - 1, C) is True."""
    a = np.concatenate([labels[:, :-1][mask_h], labels[:-1][mask_v]])
    b = np.concatenate([labels[:, 1:][mask_h], labels[1:][mask_v]])
    keep = (a != b) & (a > 0) & (b > 0)
    lo, hi = np.minimum(a[keep], b[keep]), np.maximum(a[keep], b[keep])
    keys, counts = np.unique(lo.astype(np.int64) * (1 << 32) + hi, return_counts=True)
    return {(int(k >> 32), int(k & 0xFFFFFFFF)): int(c) for k, c in zip(keys, counts, strict=True)}
