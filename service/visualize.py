"""Overlay pictures of the service's answer for a person to look at.

Each segment is tinted with the colour of its predicted full part (the same colour for the same label in every
picture), outlined, and labelled at its centroid (or at the segment pixel nearest the centroid when the centroid
falls outside a non-convex segment) with its label and probability. Unclassified segments are grey and labelled
with their status. A banner at the top names the object class and rotation of each object.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from service.labels import FULL_PARTS
from service.results import PerceptionResponse

_FONT = cv2.FONT_HERSHEY_SIMPLEX
_UNCLASSIFIED_BGR = (128, 128, 128)
_ALPHA = 0.45
_GOLDEN = 0.6180339887


def label_colour(label: str | None) -> tuple[int, int, int]:
    """A stable, saturated BGR colour for a full-part label (grey for None)."""
    if label is None:
        return _UNCLASSIFIED_BGR
    index = FULL_PARTS.index(label) if label in FULL_PARTS else sum(label.encode()) % len(FULL_PARTS)
    hue = int(index * _GOLDEN * 180) % 180  # golden-ratio steps: the parts of one class get far-apart hues
    hsv = np.array([[[hue, 210, 255 if index % 2 == 0 else 200]]], np.uint8)
    b, g, r = cv2.cvtColor(hsv, cv2.COLOR_HSV2BGR)[0, 0]
    return int(b), int(g), int(r)


def _anchor(mask: np.ndarray) -> tuple[int, int]:
    """(u, v) pixel where a segment's label goes: its centroid when that lies in the segment, else the segment
    pixel farthest from the segment's border (for non-convex or split segments, e.g. four chair legs)."""
    vs, us = np.nonzero(mask)
    u, v = int(round(us.mean())), int(round(vs.mean()))
    if mask[v, u]:
        return u, v
    inside = cv2.distanceTransform(mask.astype(np.uint8), cv2.DIST_L2, 3)
    v, u = np.unravel_index(int(np.argmax(inside)), inside.shape)
    return int(u), int(v)


def _put_text(image: np.ndarray, text: str, u: int, v: int, scale: float, centred: bool = True) -> None:
    """White text outlined in black, centred on (u, v) if ``centred`` else starting there, kept in the image.

    The outline is the dilated glyph mask: drawing a thicker black text instead would shift it, since OpenCV
    advances each glyph by the stroke thickness."""
    (w, h), base = cv2.getTextSize(text, _FONT, scale, 1)
    x = u - w // 2 if centred else u
    y = v + h // 2 if centred else v
    x = int(np.clip(x, 2, max(2, image.shape[1] - w - 2)))
    y = int(np.clip(y, h + 2, max(h + 2, image.shape[0] - base - 2)))
    glyphs = np.zeros(image.shape[:2], np.uint8)
    cv2.putText(glyphs, text, (x, y), _FONT, scale, 255, 1, cv2.LINE_AA)
    outline = cv2.dilate(glyphs, np.ones((3, 3), np.uint8), iterations=1)
    image[outline > 0] = (image[outline > 0] * (1 - outline[outline > 0, None] / 255.0)).astype(np.uint8)
    alpha = glyphs[:, :, None] / 255.0
    np.copyto(image, (image * (1 - alpha) + 255 * alpha).astype(np.uint8), where=glyphs[:, :, None] > 0)


def render_overlay(intensity: np.ndarray, segments: np.ndarray, response: PerceptionResponse) -> np.ndarray:
    """The overlay (H, W, 3) uint8 BGR of ``response`` on the grey ``intensity`` (H, W) uint8 image, with
    ``segments`` (H, W) the request's segment ids."""
    if intensity.shape != segments.shape:
        raise ValueError(f"intensity {intensity.shape} and segments {segments.shape} differ in size")
    base = cv2.cvtColor(intensity.astype(np.uint8), cv2.COLOR_GRAY2BGR)
    tint = base.copy()
    scale = max(0.4, min(intensity.shape) / 960)
    labels = []
    for obj in response.objects:
        for part in obj.parts:
            mask = segments == part.segment_id
            if not mask.any():
                continue
            colour = label_colour(part.label)
            tint[mask] = colour
            text = f"{part.label} {part.probability:.2f}" if part.label else part.status
            labels.append((mask, text))
    image = cv2.addWeighted(tint, _ALPHA, base, 1 - _ALPHA, 0)
    for mask, _ in labels:  # white borders keep neighbouring segments apart even when their labels agree
        contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        cv2.drawContours(image, contours, -1, (255, 255, 255), 1, cv2.LINE_AA)
    for mask, text in labels:
        _put_text(image, text, *_anchor(mask), scale)
    for k, obj in enumerate(response.objects):
        cls = f"{obj.object_class.label} {obj.object_class.probability:.2f}" if obj.object_class else "unclassified"
        rot = f", rotation {obj.rotation.degrees:.0f} deg" if obj.rotation else ""
        _put_text(image, f"object {k + 1}: {cls}{rot}", 6, int((k + 1) * 26 * scale / 0.5), scale * 1.1, False)
    return image


def write_overlay(path: str | Path, intensity: np.ndarray, segments: np.ndarray, response: PerceptionResponse) -> Path:
    """Render :func:`render_overlay` and write it as PNG to ``path`` (folders created); returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), render_overlay(intensity, segments, response)):
        raise OSError(f"cannot write overlay {path}")
    return path
