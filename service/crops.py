"""Part samples: the one function pair that turns a frame's object into network inputs.

Training (``training``) and serving (``service.pipeline``) both call :func:`crop_object`
and :func:`part_inputs`, so a model sees at training time exactly what it sees served.

Channels, all on a square ``CROP_SIZE`` x ``CROP_SIZE`` crop around the object:

- ``mask``: 0 background, 1 the rest of the object, 2 the part in question.
- ``intensity``: grey value in [0, 1] (8-bit / 255); 0 outside the image.
- ``depth``: camera-frame z minus the object's median z, metres; 0 off the object or without reading.
- ``normal_x``, ``normal_y``, ``normal_z``: unit surface normal, camera frame; 0 off the object or undefined.

Raw channels are normalised with :func:`normalise` and the statistics stored in the model.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from service.camera import Intrinsics
from service.normals import normals_at

CROP_SIZE = 96
#: Margin added on each side of the object's bounding box, as a fraction of its longer side.
CROP_MARGIN = 0.1
#: All channel names, in the order a model's input lists them.
CHANNELS: tuple[str, ...] = ("mask", "intensity", "depth", "normal_x", "normal_y", "normal_z")
#: Input groups as a training run selects them.
CHANNEL_GROUPS: dict[str, tuple[str, ...]] = {
    "mask": ("mask",),
    "intensity": ("intensity",),
    "depth": ("depth",),
    "normals": ("normal_x", "normal_y", "normal_z"),
}
_DENSE = ("intensity", "depth", "normal_x", "normal_y", "normal_z")


@dataclass
class ObjectCrop:
    """One object's crop, shared by all its parts.

    ``dense``: (5, S, S) float32 raw channels ``intensity, depth, normal_x, normal_y, normal_z``.
    ``object_mask``: (S, S) bool, pixels of any of the object's segments.
    ``part_masks``: (P, S, S) bool, one per segment in ``segment_ids`` order.
    ``segment_ids``: (P,) int64.
    ``box``: (u0, v0, side) of the square crop window in image pixels (may extend past the image).
    """

    dense: np.ndarray
    object_mask: np.ndarray
    part_masks: np.ndarray
    segment_ids: np.ndarray
    box: tuple[int, int, int]


def expand_channels(groups: Sequence[str]) -> tuple[str, ...]:
    """Input groups (``mask``, ``intensity``, ``depth``, ``normals``) -> channel names in canonical order."""
    unknown = set(groups) - set(CHANNEL_GROUPS)
    if unknown:
        raise ValueError(f"unknown input group(s) {sorted(unknown)}; choose from {list(CHANNEL_GROUPS)}")
    wanted = {c for g in groups for c in CHANNEL_GROUPS[g]}
    return tuple(c for c in CHANNELS if c in wanted)


def crop_box(object_mask: np.ndarray, margin: float = CROP_MARGIN) -> tuple[int, int, int]:
    """Square window (u0, v0, side) in pixels around the True pixels of ``object_mask``, with a margin."""
    rows = np.flatnonzero(object_mask.any(axis=1))
    cols = np.flatnonzero(object_mask.any(axis=0))
    if rows.size == 0:
        raise ValueError("the object has no pixels")
    return square_box(int(rows[0]), int(rows[-1]) + 1, int(cols[0]), int(cols[-1]) + 1, margin)


def square_box(v_lo: int, v_hi: int, u_lo: int, u_hi: int, margin: float = CROP_MARGIN) -> tuple[int, int, int]:
    """:func:`crop_box` of an object whose pixels span rows [v_lo, v_hi) and columns [u_lo, u_hi)."""
    side = max(v_hi - v_lo, u_hi - u_lo)
    side = max(int(np.ceil(side * (1 + 2 * margin))), 1)
    u0 = int((u_lo + u_hi - side) // 2)
    v0 = int((v_lo + v_hi - side) // 2)
    return u0, v0, side


def _window(image: np.ndarray, box: tuple[int, int, int]) -> np.ndarray:
    """The ``box`` window of ``image`` (H, W[, C]), zero-padded where it leaves the image."""
    u0, v0, side = box
    h, w = image.shape[:2]
    out = np.zeros((side, side) + image.shape[2:], dtype=image.dtype)
    su, sv = max(u0, 0), max(v0, 0)
    eu, ev = min(u0 + side, w), min(v0 + side, h)
    if eu > su and ev > sv:
        out[sv - v0 : ev - v0, su - u0 : eu - u0] = image[sv:ev, su:eu]
    return out


def _member(labels: np.ndarray, ids: np.ndarray) -> np.ndarray:
    """``np.isin(labels, ids)`` for non-negative integer ``labels``: a table lookup (uint16 segment images: a
    table of at most 65,536 entries) instead of a sort of the window's pixels."""
    if labels.dtype.kind != "u" or labels.dtype.itemsize > 2:
        return np.isin(labels, ids)
    table = np.zeros(1 << (8 * labels.dtype.itemsize), dtype=bool)
    table[ids[(ids >= 0) & (ids < table.size)]] = True
    return table[labels]


def _resize(image: np.ndarray, interpolation: int) -> np.ndarray:
    return cv2.resize(image, (CROP_SIZE, CROP_SIZE), interpolation=interpolation)


def _grey_crop(intensity: np.ndarray, box: tuple[int, int, int]) -> np.ndarray:
    """The intensity channel (S, S) float32: the window's grey values / 255, area-resized (bilinear when enlarged)."""
    grey = _window(intensity, box).astype(np.float32)
    grey /= 255.0
    return _resize(grey, cv2.INTER_AREA if box[2] > CROP_SIZE else cv2.INTER_LINEAR)


def _depth_crop(z: np.ndarray, obj_win: np.ndarray, box: tuple[int, int, int], sample: tuple, out: np.ndarray) -> None:
    """Writes the depth channel into ``out`` (S, S): at the sampled object pixels with a reading, z minus the
    object's median z (metres); elsewhere ``out`` is left as it is (0)."""
    z_win = _window(z.astype(np.float32, copy=False), box)
    valid = obj_win & (z_win > 0)  # NaN (no reading) compares False
    z_ref = float(np.median(z_win[valid])) if valid.any() else 0.0
    if np.isfinite(z_ref):
        np.subtract(z_win[sample], np.float32(z_ref), out=out, where=valid[sample])
    else:  # depths beyond float32 (see depth_to_metres): no reference to subtract, the inputs stay non-finite
        out[valid[sample]] = np.nan


def _part_masks(seg_win: np.ndarray, obj_win: np.ndarray, ids: np.ndarray) -> np.ndarray:
    """(P, S, S) bool: each segment of ``ids`` where an area resize (``cv2.INTER_AREA``) of its 0/1 window mask is
    above 0, i.e. where it covers any window pixel of a crop pixel's area: every part stays visible, down to a
    one-pixel segment. ``obj_win``: the window's pixels of any of ``ids``.

    A window larger than the crop is reduced for many parts at once: each part is one bit of a pixel's word, OR-ed
    over the window pixels that each crop pixel's area takes (:func:`_area_spans`). The same masks as one resize a
    part (tests/test_crops.py): 1.0 ms instead of 2.8 for 13 parts of a 300-pixel window, and for a frame-wide
    object's window of millions of pixels one byte a pixel for 8 parts, where one resize a part took 4 bytes a
    pixel and tens of milliseconds a part."""
    if seg_win.shape[0] <= CROP_SIZE:  # enlarged (or as large): one resize a part, of a small window
        return np.stack([_resize((seg_win == i).astype(np.float32), cv2.INTER_AREA) > 0 for i in ids])
    side = seg_win.shape[0]
    starts, shared = _area_spans(side)
    inside = seg_win[obj_win]
    if ids.max() < 1 << 16:  # each object pixel's bit from a table over the segment ids (16-bit masks: always)
        keys, key_of_pixel = ids, inside
    else:  # ... over the parts, by each pixel's index in ids
        order = np.argsort(ids)
        keys, key_of_pixel = np.arange(len(ids)), order[np.searchsorted(ids[order], inside)]
    # One word a window pixel, a bit a part: as narrow as the parts allow, bytes for windows over 1024 pixels.
    per_word = 8 if side > 1024 else min(64, max(8, 1 << (len(ids) - 1).bit_length()))
    word = np.dtype(f"uint{per_word}")
    width = -(-side * word.itemsize // 8) * 8 // word.itemsize  # columns padded to whole 8-byte groups
    out = np.empty((len(ids), CROP_SIZE, CROP_SIZE), dtype=bool)
    for first in range(0, len(ids), per_word):
        count = min(per_word, len(ids) - first)
        bit_of = np.zeros(int(keys.max()) + 1, dtype=word)  # this word's parts' bits, 0 for the others
        bit_of[keys[first : first + count]] = np.left_shift(word.type(1), np.arange(count, dtype=word))
        bits = np.zeros((side, width), dtype=word)
        bits[:, :side][obj_win] = bit_of[key_of_pixel]
        for _ in range(2):  # rows, then columns (transposed), OR-ed 8 bytes at a time: 9x faster than by byte
            wide = bits.view(np.uint64)
            reduced = np.bitwise_or.reduceat(wide, starts, axis=0)
            reduced[shared] |= wide[starts[shared + 1]]
            bits = np.ascontiguousarray(reduced.view(word)[:, :side].T)
        out[first : first + count] = (bits[None] >> np.arange(count, dtype=word)[:, None, None]) & word.type(1)
    return out


@functools.lru_cache(maxsize=4096)
def _area_spans(side: int) -> tuple[np.ndarray, np.ndarray]:
    """Which pixels of a ``side``-pixel window axis (``side`` > CROP_SIZE) each crop pixel's area takes, as
    ``cv2.resize`` with ``INTER_AREA`` weighs them: (CROP_SIZE,) first window pixel of each crop pixel, and the crop
    pixels whose area also takes the next one's first pixel (neighbouring areas share at most that one pixel).

    OpenCV's rule (``computeResizeAreaTab``), in the same double arithmetic: crop pixel ``d`` covers window
    coordinates ``[d * scale, (d + 1) * scale)``; a pixel cut by either end counts when over 0.001 of it is inside.
    tests/test_crops.py checks it against OpenCV's own resize of an identity matrix."""
    scale = 1.0 / (CROP_SIZE / side)
    lo = np.arange(CROP_SIZE) * scale
    hi = lo + scale
    last = np.minimum(np.floor(hi).astype(np.int64), side - 1)
    first = np.minimum(np.ceil(lo).astype(np.int64), last)
    starts = np.where(first - lo > 1e-3, first - 1, first)
    ends = np.where(hi - last > 1e-3, last, last - 1)
    if not (starts[0] == 0 and ends[-1] == side - 1 and np.isin(ends[:-1] - starts[1:], (-1, 0)).all()):
        raise RuntimeError(f"cv2.INTER_AREA's areas for a {side}-pixel window are not consecutive spans")
    return starts, np.flatnonzero(ends[:-1] == starts[1:])


def nearest_index(side: int) -> np.ndarray:
    """(CROP_SIZE,) window pixel each crop pixel samples, as ``cv2.resize`` with ``INTER_NEAREST`` picks it
    (``min(floor(x / (CROP_SIZE / side)), side - 1)``), so sampling equals that resize bit for bit."""
    step = 1.0 / (CROP_SIZE / side)
    return np.minimum(np.floor(np.arange(CROP_SIZE) * step).astype(np.int64), side - 1)


def crop_object(
    intensity: np.ndarray,
    z: np.ndarray,
    segments: np.ndarray,
    segment_ids: Sequence[int],
    intrinsics: Intrinsics,
    box: tuple[int, int, int] | None = None,
    normals: bool = True,
) -> ObjectCrop:
    """Crop one object (the union of ``segment_ids``) out of a frame.

    ``intensity``: (H, W) uint8. ``z``: (H, W) float32 camera-frame depth in metres, NaN = no reading.
    ``segments``: (H, W) integer segment ids, 0 = no object. ``intrinsics``: the camera's (pixels).
    ``box``: the object's :func:`crop_box`, when the caller already computed it. ``normals``: compute the
    normal channels (:func:`service.normals.normals_at`, only at the pixels the crop samples); False
    leaves them 0, for models that do not read them.
    """
    ids = np.asarray(list(segment_ids), dtype=np.int64)
    if ids.size == 0:
        raise ValueError("an object needs at least one segment id")
    if box is None:
        box = crop_box(_member(segments, ids))
    u0, v0, side = box
    index = nearest_index(side)
    sample = np.ix_(index, index)

    seg_win = _window(segments, box)
    obj_win = _member(seg_win, ids)
    obj_sampled = obj_win[sample]

    # Each channel's full-size window lives only while its channel is made: a frame-wide object's has millions
    # of pixels.
    dense = np.zeros((5, CROP_SIZE, CROP_SIZE), dtype=np.float32)
    dense[0] = _grey_crop(intensity, box)
    _depth_crop(z, obj_win, box, sample, out=dense[1])
    rows, cols = np.flatnonzero(obj_sampled.any(axis=1)), np.flatnonzero(obj_sampled.any(axis=0))
    if normals and rows.size:  # normals only inside the object's sampled extent: 0 elsewhere anyway
        r, c = slice(rows[0], rows[-1] + 1), slice(cols[0], cols[-1] + 1)
        n = normals_at(z, intrinsics, v0 + index[r], u0 + index[c])
        # Object pixels with a normal (a pixel without one is NaN in all three components); the rest stays 0.
        np.copyto(dense[2:5, r, c], n.transpose(2, 0, 1), where=obj_sampled[r, c] & ~np.isnan(n[..., 0]))

    part_masks = _part_masks(seg_win, obj_win, ids)
    object_mask = obj_sampled | part_masks.any(axis=0)
    return ObjectCrop(dense=dense, object_mask=object_mask, part_masks=part_masks, segment_ids=ids, box=box)


def part_inputs(
    crop: ObjectCrop, channels: Sequence[str], parts: np.ndarray | None = None, out: np.ndarray | None = None
) -> np.ndarray:
    """Raw (unnormalised) inputs (P, len(channels), S, S) float32 for the parts of ``crop`` at the indices
    ``parts`` (default: every part, in ``segment_ids`` order), written into ``out`` when given (a float32
    array of that shape, e.g. rows of a larger batch)."""
    part_masks = crop.part_masks if parts is None else crop.part_masks[parts]
    shape = (len(part_masks), len(channels), CROP_SIZE, CROP_SIZE)
    if out is None:
        out = np.empty(shape, dtype=np.float32)
    elif out.shape != shape or out.dtype != np.float32:
        raise ValueError(f"out must be float32 of shape {shape}, got {out.dtype} {out.shape}")
    for k, name in enumerate(channels):
        if name == "mask":
            out[:, k] = crop.object_mask[None].astype(np.float32)
            out[:, k][part_masks] = 2.0
        else:
            out[:, k] = crop.dense[_DENSE.index(name)][None]
    return out


def channel_statistics(raw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-channel mean and scale of raw inputs (N, C, S, S) so that ``(x - mean) / scale`` lies in [-1, 1]."""
    mean = raw.mean(axis=(0, 2, 3), dtype=np.float64)
    scale = np.abs(raw - mean[None, :, None, None]).max(axis=(0, 2, 3))
    return mean.astype(np.float32), np.where(scale > 0, scale, 1.0).astype(np.float32)


def normalise(raw: np.ndarray, mean: np.ndarray, scale: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """Zero-centre and scale raw inputs (N, C, S, S) with per-channel training statistics, float32; into
    ``out`` when given (``out=raw`` normalises a float32 batch in place)."""
    mean = np.asarray(mean, dtype=np.float32)[None, :, None, None]
    scale = np.asarray(scale, dtype=np.float32)[None, :, None, None]
    if out is None:
        return ((raw - mean) / scale).astype(np.float32, copy=False)
    np.subtract(raw, mean, out=out)
    return np.divide(out, scale, out=out)
