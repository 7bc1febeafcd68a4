"""Contact sheet: a PNG grid of rendered examples, one row per class.

Each example shows four tiles cropped around the object (with a wide margin so shadows and ground
show): intensity, noisy depth (colour-mapped over the tile's depth range, black = no reading), ground-
truth parts (one colour per full part) and the corrupted segments (one random colour per segment).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np
from matplotlib import colormaps

from service.crops import crop_box
from service.labels import CLASSES, FULL_PARTS
from training.data_engine import make_scene, scene_seed
from training.render import prepare

TILE = 160
_PART_COLOURS = (np.asarray(colormaps["tab20"].colors + colormaps["Set2"].colors)[: len(FULL_PARTS)] * 255).astype(
    np.uint8
)


def _window(image: np.ndarray, box: tuple[int, int, int]) -> np.ndarray:
    u0, v0, side = box
    pad = side
    padded = cv2.copyMakeBorder(image, pad, pad, pad, pad, cv2.BORDER_CONSTANT, value=0)
    tile = padded[v0 + pad : v0 + pad + side, u0 + pad : u0 + pad + side]
    return cv2.resize(tile, (TILE, TILE), interpolation=cv2.INTER_NEAREST)


def _depth_colours(depth_mm: np.ndarray, obj: np.ndarray) -> np.ndarray:
    """Turbo colours over the object's depth range (the ground saturates), black = no reading."""
    valid = depth_mm > 0
    out = np.zeros(depth_mm.shape + (3,), dtype=np.uint8)
    if (valid & obj).any():
        lo, hi = np.percentile(depth_mm[valid & obj], [1, 99])
        scaled = np.clip((depth_mm.astype(np.float32) - lo) / max(hi - lo, 1.0), 0, 1)
        out[valid] = (colormaps["turbo"](scaled[valid])[:, :3] * 255).astype(np.uint8)
    return out


def _segment_colours(segments: np.ndarray) -> np.ndarray:
    ids = np.unique(segments)
    rng = np.random.default_rng(0)
    hsv = np.stack([rng.integers(0, 180, len(ids)), np.full(len(ids), 220), rng.integers(150, 256, len(ids))], 1)
    palette = cv2.cvtColor(hsv.astype(np.uint8)[None], cv2.COLOR_HSV2RGB)[0]
    palette[ids == 0] = 0
    return palette[np.searchsorted(ids, segments)]


def example_tiles(sample) -> np.ndarray:
    """(TILE, 4 TILE, 3) RGB tiles of one scene sample: intensity, depth, parts, segments."""
    frame = sample.frame
    u0, v0, side = crop_box(frame.part_index > 0, margin=0.3)
    box = (u0, v0, side)
    parts = np.zeros(frame.part_index.shape + (3,), dtype=np.uint8)
    obj = frame.part_index > 0
    parts[obj] = _PART_COLOURS[frame.part_index[obj] - 1]
    tiles = [
        _window(cv2.cvtColor(frame.intensity, cv2.COLOR_GRAY2RGB), box),
        _window(_depth_colours(sample.noisy_depth, obj), box),
        _window(parts, box),
        _window(_segment_colours(sample.segments), box),
    ]
    text = f"{frame.rotation_deg:.0f}deg {frame.scene.distance_m:.1f}m"
    cv2.putText(tiles[0], text, (3, TILE - 5), cv2.FONT_HERSHEY_SIMPLEX, 0.38, (255, 255, 0), 1, cv2.LINE_AA)
    return np.hstack(tiles)


def contact_sheet(per_class: int = 4, seed: int = 0, classes: Sequence[str] | None = None) -> np.ndarray:
    """The sheet as an RGB uint8 image: one row per class, ``per_class`` examples of different instances."""
    from training.shapes import build, catalogue

    if per_class < 1:
        raise ValueError(f"per_class must be >= 1, got {per_class}")
    classes = tuple(classes or CLASSES)
    rows = []
    for c, class_name in enumerate(classes):
        specs = catalogue(class_name, max(per_class, 8))
        examples = []
        for k in range(per_class):
            spec = specs[(k * 3 + seed) % len(specs)]
            target = prepare(build(spec), spec.instance_id)
            examples.append(example_tiles(make_scene(target, scene_seed(seed, "train", c * 1000 + k), with_crop=False)))
        row = np.hstack(examples)
        label = np.zeros((22, row.shape[1], 3), dtype=np.uint8)
        cv2.putText(label, class_name, (4, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (255, 255, 255), 1, cv2.LINE_AA)
        rows.append(np.vstack([label, row]))
    return np.vstack(rows)


def write_contact_sheet(
    out: str | Path, per_class: int = 4, seed: int = 0, classes: Sequence[str] | None = None
) -> Path:
    """Render the contact sheet and write it as a PNG to ``out``."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    sheet = contact_sheet(per_class, seed, classes)
    if not cv2.imwrite(str(out), cv2.cvtColor(sheet, cv2.COLOR_RGB2BGR)):
        raise OSError(f"could not write {out}")
    return out
