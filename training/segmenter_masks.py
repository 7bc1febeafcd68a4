"""Training rows from the bottom-up segmenter: what the service will be served, labelled from the truth.

With ``Settings.segmenter_masks`` (``part-train generate --segmenter-masks``) the data engine runs
``service.segmentation.segment_frame`` on each scene's noisy depth (metres, camera frame, the intrinsics the
frame is written with) and adds every object it finds as a shard row, after the rows made from corrupted
truth (:func:`add_segmenter_rows`):

- **Object match:** a segmenter object is matched to the truth value (truth object id, or 0 = floor, walls,
  background) that covers the most of its pixels; when that is 0 it matches no truth object (background
  clutter, a wall sliver). ``row_purity``: the share of its pixels on the matched object.
- **Part label:** each of its segments takes the truth full part that covers the most of its pixels, pixels
  on no object counting as the unknown part (:data:`UNKNOWN_PART`); ``part_purity``: that part's share of the
  segment's pixels, in (0, 1]. A segment spanning two parts is kept: the classifier meets it when served.
- **Unmatched objects** become rows of class ``unknown`` (8) in room scenes (the service sees them and must
  answer ``unknown``) and are dropped in single-object scenes.

Crops come from ``service.crops.crop_object`` on the segmenter's segment image, as the service makes them.
Rows from corrupted truth get their purity measured against the same per-pixel truth.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from service.camera import Intrinsics, depth_to_metres
from service.crops import ObjectCrop, crop_object
from service.labels import CLASS_INDEX, CLASSES
from service.segmentation import SegmenterParams, segment_frame
from training.shapes.distractors import UNKNOWN_PART  # the unknown part (28): distractors, tables, no object

#: ``row_mask_source`` values.
MASK_FROM_TRUTH = 0
MASK_FROM_SEGMENTER = 1
_UNKNOWN_CLASS = len(CLASSES)


@dataclass
class SegmenterObject:
    """One object the segmenter found, matched and labelled against the per-pixel truth.

    ``object_id``: the matched truth object id (1 in single-object scenes), 0 = none; ``purity``: the share
    of its pixels on that object. Per segment id (``crop.segment_ids``): ``labels`` its majority full part,
    ``part_purity`` that part's share of its pixels, ``pixels`` its full-resolution pixel count.
    """

    object_id: int
    purity: float
    labels: dict[int, int]
    part_purity: dict[int, float]
    pixels: dict[int, int]
    crop: ObjectCrop


def part_truth(part_index: np.ndarray) -> np.ndarray:
    """Per-pixel full part (H, W) int64 from a rendered ``part_index`` (full part + 1, 0 = none); pixels on
    no object become :data:`UNKNOWN_PART`."""
    part = part_index.astype(np.int64) - 1
    part[part < 0] = UNKNOWN_PART
    return part


def truth_counts(segments: np.ndarray, ids: Sequence[int], truth: np.ndarray) -> dict[int, np.ndarray]:
    """Per segment id in ``ids``: its pixel counts (V,) of each ``truth`` value (non-negative ints, (H, W)).
    One pass over the frame for all ids."""
    lookup = np.zeros(int(segments.max(initial=0)) + 1, dtype=np.int64)  # segment id -> slot + 1, 0 = other
    for slot, sid in enumerate(ids, start=1):
        if 0 < sid < len(lookup):
            lookup[sid] = slot
    slots = lookup[segments]
    inside = slots > 0
    n_values = int(truth.max(initial=0)) + 1
    table = np.bincount(slots[inside] * n_values + truth[inside], minlength=(len(ids) + 1) * n_values)
    return dict(zip(ids, table.reshape(len(ids) + 1, n_values)[1:], strict=True))


def segmenter_objects(
    intensity: np.ndarray,
    z: np.ndarray,
    intrinsics: Intrinsics,
    instance: np.ndarray,
    part_index: np.ndarray,
    params: SegmenterParams,
    keep_unmatched: bool,
) -> list[SegmenterObject]:
    """Segment a frame bottom-up and match and label its objects (module docstring), largest first.

    ``z``: (H, W) float32 camera-frame depth in metres, NaN = no reading; ``instance``: (H, W) truth object
    id, 0 = none; ``part_index``: as rendered; ``keep_unmatched``: keep objects that match no truth object."""
    seg = segment_frame(z, intrinsics, params, intensity=intensity)
    parts = part_truth(part_index)
    instance = instance.astype(np.int64)
    every = sorted(int(i) for group in seg.objects for i in group)
    owners, by_part = truth_counts(seg.segments, every, instance), truth_counts(seg.segments, every, parts)
    out = []
    for group in seg.objects:
        ids = sorted(int(i) for i in group if owners[int(i)].sum())  # every segment keeps pixels; be safe
        if not ids:
            continue
        owned = np.sum([owners[i] for i in ids], axis=0)
        object_id = int(owned.argmax())
        if object_id == 0 and not keep_unmatched:
            continue
        table = np.stack([by_part[i] for i in ids])
        totals = table.sum(axis=1)
        best = table.argmax(axis=1)
        out.append(
            SegmenterObject(
                object_id=object_id,
                purity=float(owned[object_id] / owned.sum()),
                labels={i: int(b) for i, b in zip(ids, best, strict=True)},
                part_purity={i: float(t[b] / n) for i, t, b, n in zip(ids, table, best, totals, strict=True)},
                pixels={i: int(n) for i, n in zip(ids, totals, strict=True)},
                crop=crop_object(intensity, z, seg.segments, ids, intrinsics),
            )
        )
    return out


def measured_purity(labels: dict[int, int], object_id: int, owners: dict, by_part: dict) -> tuple[float, dict]:
    """(row purity, {segment id: part purity}) of a corrupted-truth object with segments ``labels`` (id -> full
    part): the share of its segments' pixels on truth object ``object_id`` and, per segment, the share of its
    pixels with its label. ``owners`` / ``by_part``: :func:`truth_counts` of the frame's segments against the
    instance and part truth."""
    owned = np.sum([owners[i] for i in labels], axis=0)
    return _share(owned, object_id), {i: _share(by_part[i], label) for i, label in labels.items()}


def _share(counts: np.ndarray, value: int) -> float:
    """Share of ``value`` in a histogram ``counts`` (0 when it is empty or lacks the value)."""
    total = int(counts.sum())
    return float(counts[value] / total) if total and value < len(counts) else 0.0


_ROOM_FIELDS = ("object_visible_fraction", "object_cut", "object_kind", "object_pose")


@dataclass
class _Row:
    scene: int
    class_index: int
    rotation_deg: float
    instance_id: str
    seed: int
    obj: SegmenterObject
    #: Room shards only: visible fraction, cut, kind, pose of the matched truth object; none: (1, False, "", ""),
    #: counted as whole, so a trainer's minimum visible fraction (meant for hidden truth objects) keeps the row.
    truth: tuple = (1.0, False, "", "")


def add_segmenter_rows(arrays: dict[str, np.ndarray], samples: Sequence, params: SegmenterParams) -> None:
    """Add the segmenter's rows of ``samples`` (``SceneSample`` or ``RoomSample``, the shard's scenes in order)
    to the shard ``arrays`` built from them (in place), after their corrupted-truth rows, with the fields
    ``row_mask_source``, ``row_purity``, ``part_purity`` (and ``object_scene`` in single-object shards)."""
    room = "object_id" in arrays
    rows: list[_Row] = []
    truth_rows: list[tuple] = []
    for scene, sample in enumerate(samples):
        frame = sample.frame
        z = depth_to_metres(sample.noisy_depth)
        parts = part_truth(frame.part_index)
        instance = frame.instance.astype(np.int64) if room else (frame.part_index > 0).astype(np.int64)
        found = segmenter_objects(frame.intensity, z, frame.intrinsics, instance, frame.part_index, params, room)
        groups = (
            [(o.labels, o.object_id) for o in sample.objects if o.crop is not None] if room else [(sample.labels, 1)]
        )
        every = sorted(i for labels, _ in groups for i in labels)
        owners, by_part = truth_counts(sample.segments, every, instance), truth_counts(sample.segments, every, parts)
        truth_rows += [measured_purity(labels, object_id, owners, by_part) for labels, object_id in groups]
        if room:
            truth = {o.object_id: o for o in sample.objects}
            for obj in found:
                o = truth.get(obj.object_id)
                if o is None:
                    rows.append(_Row(scene, _UNKNOWN_CLASS, 0.0, "", int(sample.seed), obj))
                else:
                    fields = (o.visible_fraction, o.cut, o.kind, o.pose)
                    index = CLASS_INDEX.get(o.class_name, _UNKNOWN_CLASS)
                    rows.append(_Row(scene, index, o.rotation_deg, o.instance_id, int(sample.seed), obj, fields))
        else:
            index = CLASS_INDEX[frame.class_name]
            rows += [_Row(scene, index, frame.rotation_deg, frame.instance_id, int(sample.seed), o) for o in found]
    _append(arrays, rows, truth_rows, room)


def _append(arrays: dict[str, np.ndarray], rows: list[_Row], truth_rows: list[tuple], room: bool) -> None:
    n_truth = len(arrays["scene_class"])
    if not room:
        arrays["object_scene"] = np.arange(n_truth, dtype=np.int32)
    truth_parts = zip(arrays["part_scene"], arrays["part_segment_id"], strict=True)
    part_purity = [truth_rows[r][1][int(s)] for r, s in truth_parts]
    new: dict[str, list] = {key: [] for key in arrays}
    for number, row in enumerate(rows, start=n_truth):
        obj = row.obj
        new["dense"].append(obj.crop.dense)
        new["object_mask"].append(obj.crop.object_mask)
        for j, sid in enumerate(int(s) for s in obj.crop.segment_ids):
            new["part_masks"].append(obj.crop.part_masks[j])
            new["part_scene"].append(number)
            new["part_label"].append(obj.labels[sid])
            new["part_segment_id"].append(sid)
            new["part_pixels"].append(obj.pixels[sid])
            part_purity.append(obj.part_purity[sid])
            if room:
                new["part_class"].append(row.class_index)
        new["scene_class"].append(row.class_index)
        new["scene_rotation"].append(row.rotation_deg)
        new["scene_instance"].append(row.instance_id)
        new["scene_seed"].append(row.seed)
        new["object_scene"].append(row.scene)
        if room:
            for key, value in zip(_ROOM_FIELDS, row.truth, strict=True):
                new[key].append(value)
            new["object_id"].append(obj.object_id)
    for key, values in new.items():
        old = arrays[key]
        if not values:
            continue
        if old.dtype.kind == "U":  # keep the longer strings: concatenate promotes the width
            arrays[key] = np.concatenate([old, np.asarray(values, dtype=str)])
        else:
            arrays[key] = np.concatenate([old, np.asarray(np.stack(values) if old.ndim > 1 else values, old.dtype)])
    arrays["row_mask_source"] = np.asarray([MASK_FROM_TRUTH] * n_truth + [MASK_FROM_SEGMENTER] * len(rows), np.int8)
    purity = [r for r, _ in truth_rows] + [row.obj.purity for row in rows]
    arrays["row_purity"] = np.asarray(purity, dtype=np.float32)
    arrays["part_purity"] = np.asarray(part_purity, dtype=np.float32)
