"""Contact sheet: a PNG grid of rendered examples, one row per class.

Each example shows four tiles cropped around the object (with a wide margin so shadows and ground
show): intensity, noisy depth, ground-truth parts (one colour per full part) and the corrupted segments
(one random colour per segment). A header row names the tiles; every depth tile shares one colour scale
(turbo over the objects' depths of the whole sheet, black = no reading), drawn as a bar in metres at the
bottom.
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
TILE_NAMES = ("intensity", "depth", "parts (truth)", "segments")
_FONT = cv2.FONT_HERSHEY_SIMPLEX
_PART_COLOURS = (np.asarray(colormaps["tab20"].colors + colormaps["Set2"].colors)[: len(FULL_PARTS)] * 255).astype(
    np.uint8
)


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


def depth_range(samples: Sequence) -> tuple[float, float]:
    """The shared depth scale (millimetres): the 1st to 99th percentile of the objects' depths of all samples."""
    depths = np.concatenate([s.noisy_depth[(s.frame.part_index > 0) & (s.noisy_depth > 0)] for s in samples])
    if depths.size == 0:
        return 0.0, 1.0
    lo, hi = np.percentile(depths, [1, 99])
    return float(lo), float(hi)


def _header(width: int, per_class: int) -> np.ndarray:
    """The column headers: the four tile names over each example."""
    header = np.zeros((22, width, 3), dtype=np.uint8)
    for k in range(per_class * len(TILE_NAMES)):
        name = TILE_NAMES[k % len(TILE_NAMES)]
        (w, _), _ = cv2.getTextSize(name, _FONT, 0.45, 1)
        cv2.putText(header, name, (k * TILE + (TILE - w) // 2, 16), _FONT, 0.45, (255, 255, 255), 1, cv2.LINE_AA)
    return header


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
    rows = [_header(width, per_class)]
    for c, class_name in enumerate(classes):
        row = np.hstack([example_tiles(s, (lo, hi)) for s in samples[c * per_class : (c + 1) * per_class]])
        label = np.zeros((22, width, 3), dtype=np.uint8)
        cv2.putText(label, class_name, (4, 16), _FONT, 0.55, (255, 255, 255), 1, cv2.LINE_AA)
        rows.append(np.vstack([label, row]))
    rows.append(_colour_bar(width, lo, hi))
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
