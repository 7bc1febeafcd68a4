"""Contact sheet: a PNG grid of rendered examples, one row per class (single-object scenes) or per room scene.

Single-object scenes (``contact_sheet``): each example shows four tiles cropped around the object (with a
wide margin so shadows and ground show): intensity, noisy depth, ground-truth parts (one colour per full
part) and the corrupted segments (one random colour per segment). A header row names the tiles; every
depth tile shares one colour scale (turbo over the objects' depths of the whole sheet, black = no
reading), drawn as a bar in metres at the bottom.

Room scenes (``room_sheet``): each row is one room scene of ``part-train generate --scenes-kind room``
(training scene ``k * ROOM_BLOCK`` of the seed, so every row draws from another instance pool), the
whole 640 x 480 frame in five tiles of ``ROOM_TILE`` pixels: intensity, noisy depth (one colour scale over
all the frames' depths, floor and walls included), instances coloured by their class (``unknown``, i.e.
distractors and tables, in grey) with a label per object (its class, or its kind for an unknown one, and
its visible fraction), full parts (truth; a distractor's unknown part grey) and segments. A legend of the
class colours and the depth bar close the sheet.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np
from matplotlib import colormaps

from service.crops import crop_box
from service.labels import CLASSES, FULL_PARTS, UNKNOWN
from service.visualize import label_anchor, put_label
from training.data_engine import (
    ROOM_BLOCK,
    Settings,
    TargetCache,
    make_scene,
    room_scene,
    scene_seed,
    split_distractors,
    split_instances,
)
from training.render import prepare

TILE = 160
TILE_NAMES = ("intensity", "depth", "parts (truth)", "segments")
_FONT = cv2.FONT_HERSHEY_SIMPLEX
_PART_COLOURS = (np.asarray(colormaps["tab20"].colors + colormaps["Set2"].colors)[: len(FULL_PARTS)] * 255).astype(
    np.uint8
)
#: Room tiles: the 640 x 480 frame scaled by 0.8, so five tiles make the default sheet's 2560 pixels.
ROOM_TILE = (512, 384)
ROOM_TILE_NAMES = ("intensity", "depth", "instances: class, visible fraction", "parts (truth)", "segments")
GREY = np.array([128, 128, 128], dtype=np.uint8)
#: RGB per class (tab10 without its grey, which is ``unknown``'s).
CLASS_COLOURS = {
    c: (np.asarray(colour) * 255).astype(np.uint8)
    for c, colour in zip(CLASSES, [x for i, x in enumerate(colormaps["tab10"].colors) if i != 7], strict=False)
}


def _window(image: np.ndarray, box: tuple[int, int, int]) -> np.ndarray:
    u0, v0, side = box
    pad = side
    padded = cv2.copyMakeBorder(image, pad, pad, pad, pad, cv2.BORDER_CONSTANT, value=0)
    tile = padded[v0 + pad : v0 + pad + side, u0 + pad : u0 + pad + side]
    return cv2.resize(tile, (TILE, TILE), interpolation=cv2.INTER_NEAREST)


def _depth_colours(depth_mm: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """Turbo colours from ``lo`` to ``hi`` millimetres (beyond them saturated), black = no reading."""
    valid = depth_mm > 0
    out = np.zeros(depth_mm.shape + (3,), dtype=np.uint8)
    scaled = np.clip((depth_mm[valid].astype(np.float32) - lo) / max(hi - lo, 1.0), 0, 1)
    out[valid] = (colormaps["turbo"](scaled)[:, :3] * 255).astype(np.uint8)
    return out


def depth_range(samples: Sequence, objects_only: bool = True) -> tuple[float, float]:
    """The shared depth scale (millimetres): the 1st to 99th percentile of the objects' depths of all samples
    (with ``objects_only=False``, of all their valid depths: floor, walls and objects)."""
    depths = np.concatenate(
        [s.noisy_depth[((s.frame.part_index > 0) | (not objects_only)) & (s.noisy_depth > 0)] for s in samples]
    )
    if depths.size == 0:
        return 0.0, 1.0
    lo, hi = np.percentile(depths, [1, 99])
    return float(lo), float(hi)


def _header(names: Sequence[str], tile_width: int, repeat: int = 1) -> np.ndarray:
    """The column headers: the tile ``names`` centred over their tiles, ``repeat`` times (once per example)."""
    header = np.zeros((22, tile_width * len(names) * repeat, 3), dtype=np.uint8)
    for k in range(repeat * len(names)):
        name = names[k % len(names)]
        (w, _), _ = cv2.getTextSize(name, _FONT, 0.45, 1)
        x = k * tile_width + (tile_width - w) // 2
        cv2.putText(header, name, (x, 16), _FONT, 0.45, (255, 255, 255), 1, cv2.LINE_AA)
    return header


def _row_label(width: int, text: str) -> np.ndarray:
    label = np.zeros((22, width, 3), dtype=np.uint8)
    cv2.putText(label, text, (4, 16), _FONT, 0.55, (255, 255, 255), 1, cv2.LINE_AA)
    return label


def _colour_bar(width: int, lo: float, hi: float) -> np.ndarray:
    """The depth colour bar (turbo from ``lo`` to ``hi`` millimetres) with ticks labelled in metres."""
    bar = np.zeros((46, width, 3), dtype=np.uint8)
    x0, x1 = 90, min(width - 30, 90 + 4 * TILE)
    cv2.putText(bar, "depth (m)", (4, 20), _FONT, 0.45, (255, 255, 255), 1, cv2.LINE_AA)
    bar[8:22, x0:x1] = (colormaps["turbo"](np.linspace(0, 1, x1 - x0))[:, :3] * 255).astype(np.uint8)[None]
    for t in np.linspace(0, 1, 5):
        x = int(round(x0 + t * (x1 - x0 - 1)))
        cv2.line(bar, (x, 22), (x, 27), (255, 255, 255), 1)
        text = f"{(lo + t * (hi - lo)) / 1000:.2f}"
        (w, _), _ = cv2.getTextSize(text, _FONT, 0.4, 1)
        cv2.putText(bar, text, (x - w // 2, 40), _FONT, 0.4, (255, 255, 255), 1, cv2.LINE_AA)
    return bar


def _segment_colours(segments: np.ndarray) -> np.ndarray:
    ids = np.unique(segments)
    rng = np.random.default_rng(0)
    hsv = np.stack([rng.integers(0, 180, len(ids)), np.full(len(ids), 220), rng.integers(150, 256, len(ids))], 1)
    palette = cv2.cvtColor(hsv.astype(np.uint8)[None], cv2.COLOR_HSV2RGB)[0]
    palette[ids == 0] = 0
    return palette[np.searchsorted(ids, segments)]


def example_tiles(sample, depth_mm_range: tuple[float, float]) -> np.ndarray:
    """(TILE, 4 TILE, 3) RGB tiles of one scene sample: intensity, depth (coloured over ``depth_mm_range``),
    parts, segments."""
    frame = sample.frame
    u0, v0, side = crop_box(frame.part_index > 0, margin=0.3)
    box = (u0, v0, side)
    parts = np.zeros(frame.part_index.shape + (3,), dtype=np.uint8)
    obj = frame.part_index > 0
    parts[obj] = _PART_COLOURS[frame.part_index[obj] - 1]
    tiles = [
        _window(cv2.cvtColor(frame.intensity, cv2.COLOR_GRAY2RGB), box),
        _window(_depth_colours(sample.noisy_depth, *depth_mm_range), box),
        _window(parts, box),
        _window(_segment_colours(sample.segments), box),
    ]
    text = f"{frame.rotation_deg:.0f}deg {frame.scene.distance_m:.1f}m"
    cv2.putText(tiles[0], text, (3, TILE - 5), _FONT, 0.38, (255, 255, 0), 1, cv2.LINE_AA)
    return np.hstack(tiles)


def contact_sheet(per_class: int = 4, seed: int = 0, classes: Sequence[str] | None = None) -> np.ndarray:
    """The sheet as an RGB uint8 image: one row per class, ``per_class`` examples of different instances."""
    from training.shapes import build, catalogue

    if per_class < 1:
        raise ValueError(f"per_class must be >= 1, got {per_class}")
    classes = tuple(classes or CLASSES)
    samples = []
    for c, class_name in enumerate(classes):
        specs = catalogue(class_name, max(per_class, 8))
        for k in range(per_class):
            spec = specs[(k * 3 + seed) % len(specs)]
            target = prepare(build(spec), spec.instance_id)
            samples.append(make_scene(target, scene_seed(seed, "train", c * 1000 + k), with_crop=False))
    lo, hi = depth_range(samples)
    width = per_class * len(TILE_NAMES) * TILE
    rows = [_header(TILE_NAMES, TILE, per_class)]
    for c, class_name in enumerate(classes):
        row = np.hstack([example_tiles(s, (lo, hi)) for s in samples[c * per_class : (c + 1) * per_class]])
        rows.append(np.vstack([_row_label(width, class_name), row]))
    rows.append(_colour_bar(width, lo, hi))
    return np.vstack(rows)


# --------------------------------------------------------------------------- room scenes


def instance_colours(instance: np.ndarray, objects: Sequence) -> np.ndarray:
    """(H, W, 3) RGB: each object's pixels in its class colour (``unknown`` grey), black elsewhere."""
    palette = np.zeros((max([int(instance.max())] + [o.object_id for o in objects]) + 1, 3), dtype=np.uint8)
    for o in objects:
        palette[o.object_id] = GREY if o.class_name == UNKNOWN else CLASS_COLOURS[o.class_name]
    return palette[instance]


def room_tiles(sample, depth_mm_range: tuple[float, float]) -> np.ndarray:
    """(ROOM_TILE height, 5 ROOM_TILE width, 3) RGB tiles of one room scene (``training.rooms.RoomSample``):
    intensity, depth (coloured over ``depth_mm_range``), instances by class with a label per object, parts,
    segments. Object boundaries are drawn dark in the instance tile so touching objects of one class part."""
    frame = sample.frame
    parts = np.zeros(frame.part_index.shape + (3,), dtype=np.uint8)
    known = (frame.part_index > 0) & (frame.part_index <= len(FULL_PARTS))
    parts[known] = _PART_COLOURS[frame.part_index[known] - 1]
    parts[frame.part_index > len(FULL_PARTS)] = GREY

    def scaled(image: np.ndarray) -> np.ndarray:
        return cv2.resize(image, ROOM_TILE, interpolation=cv2.INTER_NEAREST)

    instance = cv2.resize(frame.instance, ROOM_TILE, interpolation=cv2.INTER_NEAREST)
    instances = instance_colours(instance, sample.objects)
    edges = cv2.morphologyEx(instance.astype(np.uint16), cv2.MORPH_GRADIENT, np.ones((3, 3), np.uint8)) > 0
    instances[edges & (instance > 0)] //= 3
    for o in sample.objects:
        name = o.kind if o.class_name == UNKNOWN else o.class_name
        mine = instance == o.object_id
        if mine.any():  # an object of a few pixels may vanish in the scaled tile
            put_label(instances, f"{name} {o.visible_fraction:.2f}{' cut' if o.cut else ''}", *label_anchor(mine), 0.4)
    tiles = [
        scaled(cv2.cvtColor(frame.intensity, cv2.COLOR_GRAY2RGB)),
        scaled(_depth_colours(sample.noisy_depth, *depth_mm_range)),
        instances,
        scaled(parts),
        scaled(_segment_colours(sample.segments)),
    ]
    return np.hstack(tiles)


def _class_legend(width: int) -> np.ndarray:
    """One line of class colour swatches with their names, ``unknown`` (grey) last."""
    legend = np.zeros((26, width, 3), dtype=np.uint8)
    cv2.putText(legend, "classes", (4, 18), _FONT, 0.45, (255, 255, 255), 1, cv2.LINE_AA)
    x = 90
    for name, colour in [*CLASS_COLOURS.items(), ("unknown (distractors, tables: labelled by kind)", GREY)]:
        legend[6:20, x : x + 14] = colour
        cv2.putText(legend, name, (x + 20, 18), _FONT, 0.45, (255, 255, 255), 1, cv2.LINE_AA)
        x += 20 + cv2.getTextSize(name, _FONT, 0.45, 1)[0][0] + 24
    return legend


def room_sheet(rows: int = 4, seed: int = 0, classes: Sequence[str] | None = None) -> np.ndarray:
    """The room sheet as an RGB uint8 image: ``rows`` room scenes as ``part-train generate --scenes-kind room
    --seed SEED`` makes them (training scenes 0, ``ROOM_BLOCK``, 2 ``ROOM_BLOCK``, ...), one per row."""
    if rows < 1:
        raise ValueError(f"rows must be >= 1, got {rows}")
    settings = Settings(seed=seed, classes=tuple(classes or CLASSES), scenes_kind="room")
    instances, distractors = split_instances(settings)["train"], split_distractors(settings)["train"]
    cache = TargetCache()
    indices = [k * ROOM_BLOCK for k in range(rows)]
    samples = [room_scene(settings, "train", i, instances, distractors, cache) for i in indices]
    lo, hi = depth_range(samples, objects_only=False)
    width = len(ROOM_TILE_NAMES) * ROOM_TILE[0]
    out = [_header(ROOM_TILE_NAMES, ROOM_TILE[0])]
    for index, sample in zip(indices, samples, strict=True):
        pose = sample.frame.camera_pose
        known = sum(o.class_name != UNKNOWN for o in sample.objects)
        text = (
            f"train-{index:06d}: camera {pose[2, 3]:.2f} m high, looking down {np.degrees(np.arcsin(-pose[2, 2])):.0f}"
            f" deg; {known} objects of the classes, {len(sample.objects) - known} unknown"
        )
        out.append(np.vstack([_row_label(width, text), room_tiles(sample, (lo, hi))]))
    out += [_class_legend(width), _colour_bar(width, lo, hi)]
    return np.vstack(out)


def write_contact_sheet(
    out: str | Path,
    per_class: int = 4,
    seed: int = 0,
    classes: Sequence[str] | None = None,
    scenes_kind: str = "single",
    rows: int = 4,
) -> Path:
    """Render the contact sheet of ``scenes_kind`` scenes (single: ``per_class`` per class; room: ``rows``
    room scenes) and write it as a PNG to ``out``."""
    if scenes_kind not in ("single", "room"):
        raise ValueError(f"scenes_kind must be single or room, got {scenes_kind!r}")
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    sheet = contact_sheet(per_class, seed, classes) if scenes_kind == "single" else room_sheet(rows, seed, classes)
    if not cv2.imwrite(str(out), cv2.cvtColor(sheet, cv2.COLOR_RGB2BGR)):
        raise OSError(f"could not write {out}")
    return out
