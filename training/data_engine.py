"""Dataset generation: instance split, per-scene pipeline, shards, manifest, loading.

Pipeline of one scene (seeded by its own scene seed): render (``training.render``) -> Kinect noise
(``training.kinect``) -> segment mask (``training.segmenter``) -> z in metres, back-projection and
normals at the pixels the crop samples (``service.camera``, ``service.normals``) -> the object's crop
(``service.crops.crop_object``), the same inputs the service computes at run time.

Layout of a dataset directory ``DIR``:

- ``DIR/shards/{split}-{k:05d}.npz``: scenes ``[k * shard_size, (k + 1) * shard_size)`` of a split,
  arrays ``dense`` (S, 5, 96, 96) float16, ``object_mask`` (S, 96, 96) bool, ``part_masks`` (P, 96, 96)
  bool, ``part_scene`` (P,) int32 (scene index within the shard), ``part_label`` (P,) int16 (full
  part), ``part_segment_id`` (P,) int32, ``part_pixels`` (P,) int32 (segment pixels at full
  resolution), ``scene_class`` (S,) int16, ``scene_rotation`` (S,) float32 degrees, ``scene_instance``
  (S,) str, ``scene_seed`` (S,) int64. Written atomically (temp file + rename) and byte-identical
  for the same settings whatever the number of workers or the sharding.
- Room scenes (``Settings.scenes_kind = "room"``, ``training.rooms``): one shard row per segmented object
  plus ``object_*`` and ``part_class`` arrays; frames add ``objects`` and per-pixel truth (docs/conventions.md).
- With ``Settings.segmenter_masks`` (``--segmenter-masks``): rows from the bottom-up segmenter
  (``service.segmentation``) follow each shard's corrupted-truth rows, with ``row_mask_source``, ``row_purity``
  and ``part_purity`` (``training.segmenter_masks``, docs/conventions.md); frames keep the corrupted-truth masks.
- ``DIR/settings.json``: the generator settings (a resumed or sharded run must use the same ones).
- ``DIR/manifest.json``: written once every shard exists: version, seed, counts, instances per
  split, settings, shard list and ``data_hash`` (sha256 over the shard files in order).
- ``DIR/frames/{split}-{index:06d}.*`` with ``--frames``: full frames in the plain layout of
  docs/conventions.md (rgb, noisy depth, segments, request options, truth).

Sizes (the paper's): 25,000 training scenes, 1000 test scenes and 1316 validation scenes (5% of
the 26,316 train + validation scenes). Instances: per class, 20% of ``catalogue(class, 120)`` are
test-only, the rest split 95/5 into train/validation.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
import multiprocessing
import os
import zipfile
from collections import OrderedDict
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from threadpoolctl import threadpool_limits

from service.camera import depth_to_metres
from service.crops import CROP_SIZE, ObjectCrop, crop_object
from service.labels import CLASS_INDEX, CLASSES, FULL_PARTS
from service.segmentation import SegmenterParams
from training.appearance import AppearanceConfig, randomise_appearance
from training.kinect import STRUCTURED_LIGHT_FIELDS, KinectNoise, apply_noise
from training.render import RenderedFrame, RenderTarget, SceneConfig, prepare, render, sample_scene
from training.rooms import RoomConfig, RoomSample, make_room_scene, part_name
from training.segmenter import SegmenterConfig, segment
from training.segmenter_masks import add_segmenter_rows
from training.shapes.distractors import KINDS, DistractorSpec

FORMAT_VERSION = 1
SPLITS: tuple[str, ...] = ("train", "val", "test")
PAPER_TRAIN_SCENES = 25_000
PAPER_TEST_SCENES = 1_000
#: Validation scenes as a fraction of train + validation.
VAL_FRACTION = 0.05
TEST_INSTANCE_FRACTION = 0.2
INSTANCES_PER_CLASS = 120
#: Instances per distractor kind (tables included) in room scenes; split like the classes' (20% test).
INSTANCES_PER_KIND = 60
SCENES_KINDS: tuple[str, ...] = ("single", "room")
#: Room scenes draw their instances from a sub-pool that changes every ``ROOM_BLOCK`` scenes (per class
#: ``ROOM_POOL`` instances, per distractor kind as many), so a worker's target cache serves a block.
ROOM_BLOCK = 20
ROOM_POOL = 3
_SPLIT_CODE = {"train": 0, "val": 1, "test": 2}
_ZIP_DATE = (1980, 1, 1, 0, 0, 0)


def default_counts(train: int = PAPER_TRAIN_SCENES) -> dict[str, int]:
    """Scene counts per split for ``train`` training scenes, scaled like the paper's sizes."""
    if train < 0:
        raise ValueError(f"train scenes must be >= 0, got {train}")
    if train == 0:  # an evaluation-only dataset: the caller gives the test (and validation) counts
        return {"train": 0, "val": 0, "test": 0}
    val = round(train * VAL_FRACTION / (1 - VAL_FRACTION))
    test = round(train * PAPER_TEST_SCENES / PAPER_TRAIN_SCENES)
    return {"train": train, "val": max(val, 1), "test": max(test, 1)}


@dataclass(frozen=True)
class Settings:
    """Everything that determines a dataset's bytes."""

    seed: int = 0
    counts: dict[str, int] = field(default_factory=default_counts)
    classes: tuple[str, ...] = CLASSES
    instances_per_class: int = INSTANCES_PER_CLASS
    shard_size: int = 100
    #: Consecutive scenes of a split that show the same instance (one BVH serves them all).
    scenes_per_instance: int = 5
    scene: SceneConfig = SceneConfig()
    noise: KinectNoise = KinectNoise()
    segmenter: SegmenterConfig = SegmenterConfig()
    #: "single" (the paper's: one object alone on the floor) or "room" (``training.rooms``).
    scenes_kind: str = "single"
    room: RoomConfig = RoomConfig()
    kinds: tuple[str, ...] = KINDS
    instances_per_kind: int = INSTANCES_PER_KIND
    #: Domain randomisation of the intensity image (``training.appearance``), off by default.
    appearance: AppearanceConfig = AppearanceConfig()
    #: Also make rows from ``service.segmentation.segment_frame`` with these parameters (None: off).
    segmenter_masks: SegmenterParams | None = None

    def __post_init__(self) -> None:
        unknown = set(self.classes) - set(CLASSES)
        if unknown or not self.classes:
            raise ValueError(f"unknown or no classes {sorted(unknown)}; choose from {CLASSES}")
        if set(self.counts) != set(SPLITS) or min(self.counts.values()) < 0:
            raise ValueError(f"counts must give a non-negative count for each of {SPLITS}")
        if self.shard_size < 1 or self.scenes_per_instance < 1:
            raise ValueError("shard_size and scenes_per_instance must be >= 1")
        if self.scenes_kind not in SCENES_KINDS:
            raise ValueError(f"scenes_kind must be one of {SCENES_KINDS}, got {self.scenes_kind!r}")
        if set(self.kinds) - set(KINDS):
            raise ValueError(f"unknown distractor kinds {sorted(set(self.kinds) - set(KINDS))}; choose from {KINDS}")

    def to_json(self) -> dict:
        """The settings as JSON; single-object settings leave the room fields out (same bytes as before rooms)."""
        data = dataclasses.asdict(self)
        if self.scenes_kind == "single":
            for key in ("scenes_kind", "room", "kinds", "instances_per_kind"):
                del data[key]
        if not self.appearance.enabled:
            del data["appearance"]
        if self.segmenter_masks is None:
            del data["segmenter_masks"]
        for key in STRUCTURED_LIGHT_FIELDS:  # the sensor extensions, left out at their defaults
            if data["noise"][key] == getattr(KinectNoise(), key):
                del data["noise"][key]
        return data

    @classmethod
    def from_json(cls, data: dict) -> Settings:
        def tuples(d: dict) -> dict:
            return {k: tuple(v) if isinstance(v, list) else v for k, v in d.items()}

        return cls(
            seed=data["seed"],
            counts=dict(data["counts"]),
            classes=tuple(data["classes"]),
            instances_per_class=data["instances_per_class"],
            shard_size=data["shard_size"],
            scenes_per_instance=data["scenes_per_instance"],
            scene=SceneConfig(**tuples(data["scene"])),
            noise=KinectNoise(**tuples(data["noise"])),
            segmenter=SegmenterConfig(**tuples(data["segmenter"])),
            scenes_kind=data.get("scenes_kind", "single"),
            room=RoomConfig(**tuples(data.get("room", {}))),
            kinds=tuple(data.get("kinds", KINDS)),
            instances_per_kind=data.get("instances_per_kind", INSTANCES_PER_KIND),
            appearance=AppearanceConfig(**tuples(data.get("appearance", {}))),
            segmenter_masks=SegmenterParams.from_dict(data["segmenter_masks"]) if "segmenter_masks" in data else None,
        )


# --------------------------------------------------------------------------- instances and scenes


def split_instances(settings: Settings) -> dict[str, list]:
    """Instance specs per split, disjoint; per class 20% test, the rest 95/5 train/val (seeded)."""
    from training.shapes import catalogue

    out: dict[str, list] = {s: [] for s in SPLITS}
    for class_name in settings.classes:
        specs = catalogue(class_name, settings.instances_per_class)
        _split_into(out, class_name, specs, [settings.seed, CLASS_INDEX[class_name], 11])
    return out


def split_distractors(settings: Settings) -> dict[str, list]:
    """Distractor (and table) specs per split, disjoint, split per kind like the classes' instances."""
    from training.shapes import distractors

    out: dict[str, list] = {s: [] for s in SPLITS}
    for kind in settings.kinds:
        specs = distractors.catalogue(kind, settings.instances_per_kind)
        _split_into(out, kind, specs, [settings.seed, 100 + KINDS.index(kind), 11])
    return out


def _split_into(out: dict[str, list], name: str, specs: list, seed: list[int]) -> None:
    """Append ``specs`` to ``out``'s splits: 20% test, the rest 95/5 train/val, by a permutation from ``seed``."""
    order = np.random.default_rng(seed).permutation(len(specs))
    n_test = max(1, round(TEST_INSTANCE_FRACTION * len(specs)))
    n_val = max(1, round(VAL_FRACTION * (len(specs) - n_test)))
    if len(specs) < n_test + n_val + 1:
        raise ValueError(f"{name}: {len(specs)} instances are too few for a train/val/test split")
    chosen = {
        "test": order[:n_test],
        "val": order[n_test : n_test + n_val],
        "train": order[n_test + n_val :],
    }
    for split, idx in chosen.items():
        out[split] += [specs[i] for i in sorted(idx)]


def scene_seed(seed: int, split: str, index: int, attempt: int = 0) -> int:
    """The seed of scene ``index`` of ``split`` (a 63-bit int), independent of workers and sharding."""
    state = np.random.SeedSequence([seed, _SPLIT_CODE[split], index, attempt]).generate_state(2)
    return int((int(state[0]) << 31) ^ int(state[1])) & ((1 << 63) - 1)


def scene_instances(settings: Settings, split: str, instances: Sequence) -> list:
    """Instance spec of every scene of ``split``: classes take turns scene by scene; the scenes of a
    class come in runs of ``scenes_per_instance`` per instance, cycling through the class's split
    instances in seeded shuffled rounds (so every instance is used equally often)."""
    by_class = {c: [s for s in instances if s.class_name == c] for c in settings.classes}
    n_classes = len(settings.classes)
    orders: dict[tuple[str, int], np.ndarray] = {}
    out = []
    for index in range(settings.counts[split]):
        class_name = settings.classes[index % n_classes]
        pool = by_class[class_name]
        if not pool:
            raise ValueError(f"no {split} instances of {class_name}")
        block = (index // n_classes) // settings.scenes_per_instance
        rnd, pos = divmod(block, len(pool))
        if (class_name, rnd) not in orders:
            rng = np.random.default_rng([settings.seed, _SPLIT_CODE[split], CLASS_INDEX[class_name], rnd])
            orders[class_name, rnd] = rng.permutation(len(pool))
        out.append(pool[orders[class_name, rnd][pos]])
    return out


# --------------------------------------------------------------------------- one scene


@dataclass
class SceneSample:
    """One generated scene: the clean render, the noisy depth, the segments and the object's crop."""

    frame: RenderedFrame
    noisy_depth: np.ndarray
    segments: np.ndarray
    labels: dict[int, int]
    seed: int
    crop: ObjectCrop | None = None
    #: Pixels of each segment (in ``labels`` order) at full resolution.
    pixels: dict[int, int] = field(default_factory=dict)


class TargetCache:
    """Prepared render targets by instance id, least recently used dropped beyond ``size``."""

    def __init__(self, size: int = 64) -> None:
        self.size = size
        self._items: OrderedDict[str, RenderTarget] = OrderedDict()

    def get(self, spec) -> RenderTarget:
        from training.shapes import build, distractors

        key = spec.instance_id
        if key in self._items:
            self._items.move_to_end(key)
            return self._items[key]
        target = prepare(distractors.build(spec) if isinstance(spec, DistractorSpec) else build(spec), key)
        self._items[key] = target
        if len(self._items) > self.size:
            self._items.popitem(last=False)
        return target


def make_scene(
    target: RenderTarget,
    seed: int,
    scene_config: SceneConfig = SceneConfig(),
    noise: KinectNoise = KinectNoise(),
    segmenter: SegmenterConfig = SegmenterConfig(),
    with_crop: bool = True,
    max_attempts: int = 8,
    appearance: AppearanceConfig = AppearanceConfig(),
) -> SceneSample:
    """Render, corrupt and crop one scene of ``target`` from ``seed``.

    A scene whose object ends up with no segment (hidden by noise, all segments dropped) is drawn
    again from a seed derived from ``seed``; the returned ``seed`` is the one that was used.
    """
    for attempt in range(max_attempts):
        used = seed if attempt == 0 else int(np.random.SeedSequence([seed, attempt]).generate_state(1)[0])
        frame = render(target, sample_scene(target, used, scene_config))
        if appearance.enabled:  # before the noise, whose dark dropout reads the randomised grey
            rng = np.random.default_rng([used, 4])
            grey, _ = randomise_appearance(frame.intensity, frame.part_index, rng, appearance, frame.depth)
            frame = dataclasses.replace(frame, intensity=grey)
        noisy = apply_noise(frame.depth, used, noise, frame.cos_incidence, frame.intensity)
        segments, labels = segment(frame.part_index, used, segmenter, valid_depth=noisy > 0)
        if labels:
            break
    else:
        raise RuntimeError(f"{target.instance_id}: no visible object in {max_attempts} attempts from seed {seed}")
    ids = sorted(labels)
    counts = np.bincount(segments.ravel(), minlength=max(ids) + 1)
    sample = SceneSample(frame, noisy, segments, labels, used, pixels={i: int(counts[i]) for i in ids})
    if with_crop:
        z = depth_to_metres(noisy)
        sample.crop = crop_object(frame.intensity, z, segments, ids, frame.intrinsics)
    return sample


# --------------------------------------------------------------------------- room scenes


def room_scene(
    settings: Settings, split: str, index: int, instances: Sequence, distractors: Sequence, cache
) -> RoomSample:
    """Room scene ``index`` of ``split``: its instances come from the sub-pool of its block of
    ``ROOM_BLOCK`` scenes (``ROOM_POOL`` per class and per kind, drawn from the split's instances)."""
    block = index // ROOM_BLOCK
    rng = np.random.default_rng([settings.seed, _SPLIT_CODE[split], block, 23])
    pools: dict[str, list] = {}
    for name, specs in [(c, [s for s in instances if s.class_name == c]) for c in settings.classes] + [
        (k, [s for s in distractors if s.kind == k]) for k in settings.kinds
    ]:
        if not specs:
            raise ValueError(f"no {split} instances of {name}")
        pools[name] = [specs[i] for i in sorted(rng.choice(len(specs), min(ROOM_POOL, len(specs)), replace=False))]

    def pick(r: np.random.Generator, name: str):
        return pools[name][int(r.integers(len(pools[name])))]

    return make_room_scene(
        scene_seed(settings.seed, split, index),
        pick,
        pick,
        cache.get,
        settings.room,
        settings.scene,
        settings.noise,
        settings.segmenter,
        settings.classes,
        settings.kinds,
        appearance=settings.appearance,
    )


def write_room_frame(directory: Path, name: str, sample: RoomSample) -> None:
    """Write a room scene in the plain layout: ``NAME.rgb.png``, ``.depth.png``, ``.segments.png``, ``.json``
    (request options with ``objects``: the segment ids of each segmented object), ``.truth.json`` (``parts``
    and ``objects``) and the per-pixel truth ``NAME.instances.png`` (uint16 object id, 0 = floor, walls,
    background) and ``NAME.parts.png`` (uint8 full-part index + 1, 29 = unknown part, 0 = none)."""
    directory.mkdir(parents=True, exist_ok=True)
    frame = sample.frame
    intr = frame.intrinsics
    cv2.imwrite(str(directory / f"{name}.rgb.png"), cv2.cvtColor(frame.intensity, cv2.COLOR_GRAY2BGR))
    cv2.imwrite(str(directory / f"{name}.depth.png"), sample.noisy_depth)
    cv2.imwrite(str(directory / f"{name}.segments.png"), sample.segments)
    cv2.imwrite(str(directory / f"{name}.instances.png"), frame.instance.astype(np.uint16))
    cv2.imwrite(str(directory / f"{name}.parts.png"), frame.part_index.astype(np.uint8))
    groups = [sorted(o.labels) for o in sample.objects if o.labels]
    options = {"fx": intr.fx, "fy": intr.fy, "cx": intr.cx, "cy": intr.cy, "depth_scale": 1000, "objects": groups}
    (directory / f"{name}.json").write_text(json.dumps(options))
    parts = {k: v for o in sample.objects for k, v in o.labels.items()}
    truth = {
        "parts": {str(k): part_name(v) for k, v in sorted(parts.items())},
        "objects": [o.truth() for o in sample.objects],
    }
    (directory / f"{name}.truth.json").write_text(json.dumps(truth, indent=1))


def room_shard_arrays(samples: Sequence[RoomSample]) -> dict[str, np.ndarray]:
    """Shard arrays of room scenes: one row per segmented object (the ``scene_*`` arrays, so a trainer
    reads them as single-object shards) plus the ``object_*`` and ``part_class`` arrays (docs/conventions.md)."""
    rows = [(i, s, o) for i, s in enumerate(samples) for o in s.objects if o.crop is not None]
    unknown_class = len(CLASSES)
    part_masks, part_scene, part_label, part_class, part_segment, part_pixels = [], [], [], [], [], []
    for row, (_, _, o) in enumerate(rows):
        for j, sid in enumerate(o.crop.segment_ids):
            part_masks.append(o.crop.part_masks[j])
            part_scene.append(row)
            part_label.append(o.labels[int(sid)])
            part_class.append(CLASS_INDEX.get(o.class_name, unknown_class))
            part_segment.append(int(sid))
            part_pixels.append(o.pixels[int(sid)])
    empty = np.zeros((0, CROP_SIZE, CROP_SIZE), bool)
    return {
        "dense": np.stack([o.crop.dense for _, _, o in rows]).astype(np.float16),
        "object_mask": np.stack([o.crop.object_mask for _, _, o in rows]),
        "part_masks": np.stack(part_masks) if part_masks else empty,
        "part_scene": np.asarray(part_scene, dtype=np.int32),
        "part_label": np.asarray(part_label, dtype=np.int16),
        "part_class": np.asarray(part_class, dtype=np.int16),
        "part_segment_id": np.asarray(part_segment, dtype=np.int32),
        "part_pixels": np.asarray(part_pixels, dtype=np.int32),
        "scene_class": np.asarray([CLASS_INDEX.get(o.class_name, unknown_class) for _, _, o in rows], dtype=np.int16),
        "scene_rotation": np.asarray([o.rotation_deg for _, _, o in rows], dtype=np.float32),
        "scene_instance": np.asarray([o.instance_id for _, _, o in rows], dtype=str),
        "scene_seed": np.asarray([s.seed for _, s, _ in rows], dtype=np.int64),
        "object_scene": np.asarray([i for i, _, _ in rows], dtype=np.int32),
        "object_id": np.asarray([o.object_id for _, _, o in rows], dtype=np.int16),
        "object_visible_fraction": np.asarray([o.visible_fraction for _, _, o in rows], dtype=np.float32),
        "object_cut": np.asarray([o.cut for _, _, o in rows], dtype=bool),
        "object_kind": np.asarray([o.kind for _, _, o in rows], dtype=str),
        "object_pose": np.asarray([o.pose for _, _, o in rows], dtype=str),
    }


# --------------------------------------------------------------------------- frames


def write_frame(directory: Path, name: str, sample: SceneSample) -> None:
    """Write ``sample`` as ``NAME.rgb.png`` (3-channel grey), ``.depth.png`` (noisy uint16 mm),
    ``.segments.png`` (uint16), ``.json`` (request options) and ``.truth.json`` into ``directory``, with the
    per-pixel truth of the render as room frames have it: ``NAME.instances.png`` (uint16, 1 = the object, 0 =
    ground and background, whether or not the sensor read depth there) and ``NAME.parts.png`` (uint8 full-part
    index + 1, 0 = none)."""
    directory.mkdir(parents=True, exist_ok=True)
    frame = sample.frame
    intr = frame.intrinsics
    cv2.imwrite(str(directory / f"{name}.rgb.png"), cv2.cvtColor(frame.intensity, cv2.COLOR_GRAY2BGR))
    cv2.imwrite(str(directory / f"{name}.depth.png"), sample.noisy_depth)
    cv2.imwrite(str(directory / f"{name}.segments.png"), sample.segments)
    cv2.imwrite(str(directory / f"{name}.instances.png"), (frame.part_index > 0).astype(np.uint16))
    cv2.imwrite(str(directory / f"{name}.parts.png"), frame.part_index.astype(np.uint8))
    options = {"fx": intr.fx, "fy": intr.fy, "cx": intr.cx, "cy": intr.cy, "depth_scale": 1000}
    (directory / f"{name}.json").write_text(json.dumps(options))
    truth = {
        "class": frame.class_name,
        "parts": {str(k): FULL_PARTS[v] for k, v in sorted(sample.labels.items())},
        "rotation": round(frame.rotation_deg, 4),
        "instance": frame.instance_id,
    }
    (directory / f"{name}.truth.json").write_text(json.dumps(truth, indent=1))


# --------------------------------------------------------------------------- shards


def _write_npz(path: Path, arrays: dict[str, np.ndarray]) -> None:
    """Deterministic compressed .npz (fixed zip timestamps), written to a temp file then renamed."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_DEFLATED, compresslevel=1) as zf:
        for key, value in arrays.items():
            buf = io.BytesIO()
            np.lib.format.write_array(buf, np.ascontiguousarray(value), allow_pickle=False)
            info = zipfile.ZipInfo(f"{key}.npy", date_time=_ZIP_DATE)
            info.compress_type = zipfile.ZIP_DEFLATED
            zf.writestr(info, buf.getvalue(), compresslevel=1)
    os.replace(tmp, path)


def shard_path(out: Path, split: str, k: int) -> Path:
    return out / "shards" / f"{split}-{k:05d}.npz"


def n_shards(settings: Settings, split: str) -> int:
    return -(-settings.counts[split] // settings.shard_size)


def shard_arrays(samples: Sequence[SceneSample]) -> dict[str, np.ndarray]:
    """The shard arrays of ``samples`` (with crops)."""
    dense = np.stack([s.crop.dense for s in samples]).astype(np.float16)
    object_mask = np.stack([s.crop.object_mask for s in samples])
    part_masks, part_scene, part_label, part_segment, part_pixels = [], [], [], [], []
    for i, s in enumerate(samples):
        for j, sid in enumerate(s.crop.segment_ids):
            part_masks.append(s.crop.part_masks[j])
            part_scene.append(i)
            part_label.append(s.labels[int(sid)])
            part_segment.append(int(sid))
            part_pixels.append(s.pixels[int(sid)])
    return {
        "dense": dense,
        "object_mask": object_mask,
        "part_masks": np.stack(part_masks) if part_masks else np.zeros((0, CROP_SIZE, CROP_SIZE), bool),
        "part_scene": np.asarray(part_scene, dtype=np.int32),
        "part_label": np.asarray(part_label, dtype=np.int16),
        "part_segment_id": np.asarray(part_segment, dtype=np.int32),
        "part_pixels": np.asarray(part_pixels, dtype=np.int32),
        "scene_class": np.asarray([CLASS_INDEX[s.frame.class_name] for s in samples], dtype=np.int16),
        "scene_rotation": np.asarray([s.frame.rotation_deg for s in samples], dtype=np.float32),
        "scene_instance": np.asarray([s.frame.instance_id for s in samples], dtype=str),
        "scene_seed": np.asarray([s.seed for s in samples], dtype=np.int64),
    }


_WORKER_CACHE: TargetCache | None = None


def _worker_init() -> None:
    """Set up a generating process: one thread for OpenCV and for BLAS (the workers are the parallelism; a
    BLAS pool's idle threads spin on the cores the other workers need: with them, 1.8x the CPU time for the
    same scenes) and the worker's mesh cache."""
    global _WORKER_CACHE
    cv2.setNumThreads(1)
    threadpool_limits(1)
    _WORKER_CACHE = TargetCache(size=256)


def generate_shard(out: Path, settings: Settings, split: str, k: int, specs: Sequence, frames: bool) -> int:
    """Generate and write shard ``k`` of ``split`` (``specs``: that shard's scene instances). Returns its scenes."""
    cache = _WORKER_CACHE or TargetCache()
    start = k * settings.shard_size
    if settings.scenes_kind == "room":
        instances, distractors = specs
        count = min(settings.shard_size, settings.counts[split] - start)
        rooms = []
        for index in range(start, start + count):
            sample = room_scene(settings, split, index, instances, distractors, cache)
            if frames:
                write_room_frame(out / "frames", f"{split}-{index:06d}", sample)
            rooms.append(sample)
        arrays = room_shard_arrays(rooms)
        if settings.segmenter_masks is not None:
            add_segmenter_rows(arrays, rooms, settings.segmenter_masks)
        _write_npz(shard_path(out, split, k), arrays)
        return len(rooms)
    samples = []
    for offset, spec in enumerate(specs):
        index = start + offset
        sample = make_scene(
            cache.get(spec),
            scene_seed(settings.seed, split, index),
            settings.scene,
            settings.noise,
            settings.segmenter,
            appearance=settings.appearance,
        )
        if frames:
            write_frame(out / "frames", f"{split}-{index:06d}", sample)
        samples.append(sample)
    arrays = shard_arrays(samples)
    if settings.segmenter_masks is not None:
        add_segmenter_rows(arrays, samples, settings.segmenter_masks)
    _write_npz(shard_path(out, split, k), arrays)
    return len(samples)


def _run_task(task: tuple) -> int:
    return generate_shard(*task)


def _check_settings(out: Path, settings: Settings) -> None:
    path = out / "settings.json"
    wanted = settings.to_json()
    if path.is_file():
        existing = json.loads(path.read_text())
        if existing != json.loads(json.dumps(wanted)):
            raise ValueError(f"{out} holds a dataset generated with other settings (see {path})")
    else:
        out.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".settings.{os.getpid()}.tmp")
        tmp.write_text(json.dumps(wanted, indent=1))
        os.replace(tmp, path)


def all_shards(settings: Settings) -> list[tuple[str, int]]:
    return [(split, k) for split in SPLITS for k in range(n_shards(settings, split))]


def generate(
    out: str | Path,
    settings: Settings = Settings(),
    workers: int = 1,
    frames: bool = False,
    shard: tuple[int, int] = (0, 1),
    progress: bool = True,
) -> dict | None:
    """Generate the dataset at ``out`` (resumable: complete shards are skipped).

    ``shard = (i, n)`` writes only the shards whose global number is ``i`` mod ``n``. Once every
    shard exists the manifest is written and returned (else None).
    """
    out = Path(out)
    i, n = shard
    if not (n >= 1 and 0 <= i < n):
        raise ValueError(f"shard must be i/N with 0 <= i < N, got {i}/{n}")
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    _check_settings(out, settings)
    (out / "shards").mkdir(parents=True, exist_ok=True)
    instances = split_instances(settings)
    room = settings.scenes_kind == "room"
    if room:
        distractors = split_distractors(settings)
    else:
        specs = {split: scene_instances(settings, split, instances[split]) for split in SPLITS}
    tasks, total = [], 0
    for number, (split, k) in enumerate(all_shards(settings)):
        if number % n != i or shard_path(out, split, k).is_file():
            continue
        if room:
            chunk = (instances[split], distractors[split])
            total += min(settings.shard_size, settings.counts[split] - k * settings.shard_size)
        else:
            chunk = specs[split][k * settings.shard_size : (k + 1) * settings.shard_size]
            total += len(chunk)
        tasks.append((out, settings, split, k, chunk, frames))
    bar = _progress(total, progress)
    if workers == 1 or len(tasks) <= 1:
        _worker_init()
        for task in tasks:
            bar.update(_run_task(task))
    else:
        ctx = multiprocessing.get_context("spawn")
        with ctx.Pool(min(workers, len(tasks)), initializer=_worker_init) as pool:
            for done in pool.imap_unordered(_run_task, tasks):
                bar.update(done)
    bar.close()
    if all(shard_path(out, s, k).is_file() for s, k in all_shards(settings)):
        return finalize(out)
    return None


def _progress(total: int, enabled: bool):
    from tqdm import tqdm

    return tqdm(total=total, unit="scene", disable=not enabled, smoothing=0.05, dynamic_ncols=True)


def hash_shards(out: Path, settings: Settings) -> str:
    """sha256 over the bytes of every shard file, in split then shard order."""
    digest = hashlib.sha256()
    for split, k in all_shards(settings):
        with open(shard_path(out, split, k), "rb") as fh:
            for block in iter(lambda: fh.read(1 << 20), b""):
                digest.update(block)
    return digest.hexdigest()


def finalize(out: str | Path) -> dict:
    """Write ``DIR/manifest.json`` once every shard of ``DIR/settings.json`` exists; return it."""
    out = Path(out)
    settings = Settings.from_json(json.loads((out / "settings.json").read_text()))
    missing = [f"{s}-{k:05d}" for s, k in all_shards(settings) if not shard_path(out, s, k).is_file()]
    if missing:
        raise FileNotFoundError(f"{len(missing)} shard(s) missing, e.g. {missing[:3]}")
    instances = split_instances(settings)
    if settings.scenes_kind == "room":
        instances = {s: instances[s] + split_distractors(settings)[s] for s in SPLITS}
    manifest = {
        "version": FORMAT_VERSION,
        "seed": settings.seed,
        "counts": settings.counts,
        "instances": {s: [spec.instance_id for spec in instances[s]] for s in SPLITS},
        "settings": settings.to_json(),
        "shards": {s: [shard_path(out, s, k).name for k in range(n_shards(settings, s))] for s in SPLITS},
        "data_hash": hash_shards(out, settings),
    }
    tmp = out / f".manifest.{os.getpid()}.tmp"
    tmp.write_text(json.dumps(manifest, indent=1))
    os.replace(tmp, out / "manifest.json")
    return manifest


# --------------------------------------------------------------------------- loading


def iter_shards(out: str | Path, split: str) -> Iterator[dict[str, np.ndarray]]:
    """The arrays of each shard of ``split`` in order (``part_scene`` local to the shard)."""
    paths = sorted((Path(out) / "shards").glob(f"{split}-*.npz"))
    for path in paths:
        with np.load(path, allow_pickle=False) as data:
            yield {key: data[key] for key in data.files}


def load_split(out: str | Path, split: str) -> dict[str, np.ndarray]:
    """All shards of ``split`` concatenated, ``part_scene`` re-indexed to the split's scenes."""
    if split not in SPLITS:
        raise ValueError(f"unknown split {split!r}; choose from {SPLITS}")
    shards = list(iter_shards(out, split))
    if not shards:
        raise FileNotFoundError(f"no {split} shards in {Path(out) / 'shards'}")
    offset = 0
    for arrays in shards:
        arrays["part_scene"] = arrays["part_scene"].astype(np.int64) + offset
        offset += len(arrays["scene_class"])
    return {key: np.concatenate([a[key] for a in shards]) for key in shards[0]}


# --------------------------------------------------------------------------- COSEG frames


def render_coseg_frames(
    coseg_dir: str | Path,
    out: str | Path,
    class_name: str = "chair",
    scenes: int = 10,
    seed: int = 0,
    scene_config: SceneConfig = SceneConfig(),
    noise: KinectNoise = KinectNoise(),
    segmenter: SegmenterConfig | None = None,
) -> list[Path]:
    """Frames of real COSEG shapes (``coseg_dir/shapes/N.off`` + ``coseg_dir/gt/N.seg``, y up) through
    the same pipeline, in the plain layout under ``out``; scenes cycle through the shapes in name order.

    ``segmenter``: segment corruption (default: clean, one segment per visible part).
    Returns the frame name stems written (``out/coseg-N-KKK``).
    """
    from training.coseg import load_coseg

    coseg_dir, out = Path(coseg_dir), Path(out)
    shapes = sorted((coseg_dir / "shapes").glob("*.off"), key=lambda p: (len(p.stem), p.stem))
    if not shapes:
        raise FileNotFoundError(f"no shapes/*.off in {coseg_dir}")
    segmenter = segmenter or SegmenterConfig.clean(mask_invalid_depth=True)
    targets = {}
    written = []
    for k in range(scenes):
        off = shapes[k % len(shapes)]
        if off.stem not in targets:
            seg = coseg_dir / "gt" / f"{off.stem}.seg"
            targets[off.stem] = prepare(load_coseg(off, seg, class_name), f"coseg/{off.stem}")
        sample = make_scene(
            targets[off.stem], scene_seed(seed, "test", k), scene_config, noise, segmenter, with_crop=False
        )
        name = f"coseg-{off.stem}-{k:03d}"
        write_frame(out, name, sample)
        written.append(out / name)
    return written
