"""Overlay pictures of the service's answer for a person to look at.

Each segment is tinted with the colour of its predicted full part (the same colour for the same label in every
picture), outlined, and labelled at its centroid (or at the segment pixel nearest the centroid when the centroid
falls outside a non-convex segment) with its label and probability. Unclassified segments are grey and labelled
with their status. Labels never overlap: the larger segments' go first, each where it covers no label already
drawn (its centroid, else the inmost pixel of a quarter of its box), and a label with no such place is left out
(its segment keeps its colour, which the legend names). Each object's box carries its number and class on a dark
tag in a corner (another corner where it would cover an earlier object's); a banner under the picture names the
object class and rotation of each object.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import cv2
import numpy as np

from service.labels import FULL_PARTS
from service.results import PerceptionResponse

_FONT = cv2.FONT_HERSHEY_SIMPLEX
_UNCLASSIFIED_BGR = (128, 128, 128)
_ALPHA = 0.45
_GOLDEN = 0.6180339887
_RIGHT_BGR = (60, 180, 40)
_WRONG_BGR = (40, 40, 220)
_ARROW_BGR = (0, 212, 255)
_LEGEND_WIDTH = 220  # pixels at scale 1 (a 480-pixel-high frame)


def label_colour(label: str | None) -> tuple[int, int, int]:
    """A stable, saturated BGR colour for a full-part label (grey for None)."""
    if label is None:
        return _UNCLASSIFIED_BGR
    index = FULL_PARTS.index(label) if label in FULL_PARTS else sum(label.encode()) % len(FULL_PARTS)
    hue = int(index * _GOLDEN * 180) % 180  # golden-ratio steps: the parts of one class get far-apart hues
    hsv = np.array([[[hue, 210, 255 if index % 2 == 0 else 200]]], np.uint8)
    b, g, r = cv2.cvtColor(hsv, cv2.COLOR_HSV2BGR)[0, 0]
    return int(b), int(g), int(r)


def label_anchor(mask: np.ndarray) -> tuple[int, int]:
    """(u, v) pixel where a segment's label goes: its centroid when that lies in the segment, else the segment
    pixel farthest from the segment's border (for non-convex or split segments, e.g. four chair legs)."""
    vs, us = np.nonzero(mask)
    u, v = int(round(us.mean())), int(round(vs.mean()))
    if mask[v, u]:
        return u, v
    inside = cv2.distanceTransform(mask.astype(np.uint8), cv2.DIST_L2, 3)
    v, u = np.unravel_index(int(np.argmax(inside)), inside.shape)
    return int(u), int(v)


def label_anchors(mask: np.ndarray) -> list[tuple[int, int]]:
    """(u, v) pixels where a segment's label may go, the best first: :func:`label_anchor`, then in each quarter of
    the segment's bounding box that holds some of it its pixel farthest from the segment's border (the places tried
    when a label at the first would cover another)."""
    anchors = [label_anchor(mask)]
    vs, us = np.nonzero(mask)
    inside = cv2.distanceTransform(mask.astype(np.uint8), cv2.DIST_L2, 3)
    u_mid, v_mid = (int(us.min()) + int(us.max()) + 1) // 2, (int(vs.min()) + int(vs.max()) + 1) // 2
    for rows in (slice(0, v_mid), slice(v_mid, None)):
        for cols in (slice(0, u_mid), slice(u_mid, None)):
            quarter = inside[rows, cols]
            if quarter.size and quarter.max() > 0:
                dv, du = np.unravel_index(int(np.argmax(quarter)), quarter.shape)
                anchors.append((int(du) + (cols.start or 0), int(dv) + (rows.start or 0)))
    return anchors


def _text_origin(
    shape: tuple[int, ...], text: str, u: int, v: int, scale: float, centred: bool
) -> tuple[int, int, int, int, int]:
    """(x, y, width, height, baseline) of ``text``: the origin ``cv2.putText`` draws it at, centred on (u, v) if
    ``centred`` else starting there, kept in an image of ``shape``, and its size (pixels)."""
    (w, h), base = cv2.getTextSize(text, _FONT, scale, 1)
    x = u - w // 2 if centred else u
    y = v + h // 2 if centred else v
    x = int(np.clip(x, 2, max(2, shape[1] - w - 2)))
    y = int(np.clip(y, h + 2, max(h + 2, shape[0] - base - 2)))
    return x, y, w, h, base


def label_box(
    shape: tuple[int, ...], text: str, u: int, v: int, scale: float, centred: bool = True
) -> tuple[int, int, int, int]:
    """(x0, y0, x1, y1) pixels a :func:`put_label` text covers in an image of ``shape``, its outline included
    (x1, y1 exclusive): centred on (u, v) if ``centred`` else starting there, kept in the image."""
    x, y, w, h, base = _text_origin(shape, text, u, v, scale, centred)
    return x - 1, y - h - 1, x + w + 1, y + base + 1


def put_label(image: np.ndarray, text: str, u: int, v: int, scale: float, centred: bool = True) -> None:
    """White text outlined in black, centred on (u, v) if ``centred`` else starting there, kept in the image.

    The outline is the dilated glyph mask: drawing a thicker black text instead would shift it, since OpenCV
    advances each glyph by the stroke thickness."""
    x, y, _, _, _ = _text_origin(image.shape, text, u, v, scale, centred)
    glyphs = np.zeros(image.shape[:2], np.uint8)
    cv2.putText(glyphs, text, (x, y), _FONT, scale, 255, 1, cv2.LINE_AA)
    outline = cv2.dilate(glyphs, np.ones((3, 3), np.uint8), iterations=1)
    image[outline > 0] = (image[outline > 0] * (1 - outline[outline > 0, None] / 255.0)).astype(np.uint8)
    alpha = glyphs[:, :, None] / 255.0
    np.copyto(image, (image * (1 - alpha) + 255 * alpha).astype(np.uint8), where=glyphs[:, :, None] > 0)


def place_labels(
    candidates: list[list[tuple[int, int, int, int]]], taken: list[tuple[int, int, int, int]] | None = None
) -> list[int | None]:
    """For each label (in order of priority) the index of the first of its candidate boxes (x0, y0, x1, y1; x1 and
    y1 exclusive) that overlaps no box kept before it nor one of ``taken``, or None when every candidate does."""
    chosen: list[int | None] = []
    placed = list(taken or [])
    for boxes in candidates:
        for k, (x0, y0, x1, y1) in enumerate(boxes):
            if all(x1 <= a0 or a1 <= x0 or y1 <= b0 or b1 <= y0 for a0, b0, a1, b1 in placed):
                chosen.append(k)
                placed.append((x0, y0, x1, y1))
                break
        else:
            chosen.append(None)
    return chosen


def _object_tag(
    image: np.ndarray, text: str, bbox: tuple[int, int, int, int], scale: float, taken: list
) -> tuple[int, int, int, int]:
    """``text`` in white on a dark tag inside a corner of an object's box ``bbox`` (u0, v0, u1, v1): the top-left
    one, else the bottom-left or the top-right where the top-left would cover a tag in ``taken`` (kept in the
    image); returns the tag's box (x0, y0, x1, y1), x1 and y1 exclusive."""
    (w, h), base = cv2.getTextSize(text, _FONT, scale, 1)
    tw, th = w + 4, h + base + 4
    u0, v0, u1, v1 = bbox
    corners = [(u0 + 1, v0 + 1), (u0 + 1, v1 - 1 - th), (u1 - 1 - tw, v0 + 1)]
    boxes = []
    for x, y in corners:
        x = int(np.clip(x, 0, max(image.shape[1] - tw, 0)))
        y = int(np.clip(y, 0, max(image.shape[0] - th, 0)))
        boxes.append((x, y, x + tw, y + th))
    choice = place_labels([boxes], taken)[0]
    x0, y0, x1, y1 = boxes[choice or 0]
    cv2.rectangle(image, (x0, y0), (x1 - 1, y1 - 1), (30, 30, 30), -1)
    cv2.putText(image, text, (x0 + 2, y0 + h + 2), _FONT, scale, (255, 255, 255), 1, cv2.LINE_AA)
    return x0, y0, x1, y1


def _mark(image: np.ndarray, u: int, v: int, right: bool, scale: float) -> None:
    """A right (green tick) or wrong (red cross) mark centred on (u, v), on a white disc."""
    r = max(5, int(round(8 * scale)))
    u = int(np.clip(u, r, image.shape[1] - r - 1))
    v = int(np.clip(v, r, image.shape[0] - r - 1))
    cv2.circle(image, (u, v), r, (255, 255, 255), -1, cv2.LINE_AA)
    t = max(1, r // 3)
    if right:
        points = np.array([[u - r * 0.55, v], [u - r * 0.15, v + r * 0.45], [u + r * 0.6, v - r * 0.45]], np.int32)
        cv2.polylines(image, [points], False, _RIGHT_BGR, t, cv2.LINE_AA)
    else:
        d = int(r * 0.5)
        cv2.line(image, (u - d, v - d), (u + d, v + d), _WRONG_BGR, t, cv2.LINE_AA)
        cv2.line(image, (u - d, v + d), (u + d, v - d), _WRONG_BGR, t, cv2.LINE_AA)


def _rotation_arrow(image: np.ndarray, mask: np.ndarray, degrees: float, scale: float) -> None:
    """The rotation as an arrow from the centre of an ellipse on the floor under the object's box."""
    vs, us = np.nonzero(mask)
    u0, u1, v1 = int(us.min()), int(us.max()), int(vs.max())
    radius = max(18 * scale, (u1 - u0) * 0.35)
    centre = np.array([(u0 + u1) / 2, v1 - 4 * scale])
    a = np.deg2rad(degrees)
    tip = centre + radius * np.array([np.cos(a), -0.35 * np.sin(a)])  # up in the image = away from the camera
    c = tuple(int(round(x)) for x in centre)
    cv2.ellipse(image, c, (int(radius), int(radius * 0.35)), 0, 0, 360, (255, 255, 255), 1, cv2.LINE_AA)
    cv2.arrowedLine(
        image, c, tuple(int(round(x)) for x in tip), _ARROW_BGR, max(2, int(2 * scale)), cv2.LINE_AA, tipLength=0.3
    )


def _legend(height: int, entries: list[tuple[str, tuple[int, int, int]]], scale: float) -> np.ndarray:
    """The legend panel (height, width, 3): a swatch and the label of each part colour; at least
    ``_LEGEND_WIDTH`` (times ``scale``) wide, wider when a label needs it."""
    longest = max((cv2.getTextSize(text, _FONT, scale, 1)[0][0] for text, _ in entries), default=0)
    panel = np.full((height, max(int(_LEGEND_WIDTH * scale), int(30 * scale) + longest + 6), 3), 40, np.uint8)
    step = int(22 * scale)
    put_label(panel, "parts", int(8 * scale), step, scale, False)
    for k, (text, colour) in enumerate(entries):
        v = (k + 2) * step
        if v > height - 4:
            break
        cv2.rectangle(panel, (int(8 * scale), v - int(12 * scale)), (int(22 * scale), v + int(2 * scale)), colour, -1)
        put_label(panel, text, int(30 * scale), v, scale, False)
    return panel


def render_overlay(
    intensity: np.ndarray, segments: np.ndarray, response: PerceptionResponse, truth: dict[str, Any] | None = None
) -> np.ndarray:
    """The overlay (H + banner, W + legend, 3) uint8 BGR of ``response`` on the grey ``intensity`` (H, W) uint8
    image, with ``segments`` (H, W) the request's segment ids, the legend panel on the right and the banner of the
    objects under it; ``truth`` (the frame's ``NAME.truth.json``, optional) adds the right/wrong marks (for the
    part labels drawn)."""
    if intensity.shape != segments.shape:
        raise ValueError(f"intensity {intensity.shape} and segments {segments.shape} differ in size")
    base = cv2.cvtColor(intensity.astype(np.uint8), cv2.COLOR_GRAY2BGR)
    tint = base.copy()
    scale = max(0.4, min(intensity.shape) / 960)
    truth_parts = {int(k): v for k, v in (truth or {}).get("parts", {}).items()}
    labels, legend = [], {}
    for obj in response.objects:
        for part in obj.parts:
            mask = segments == part.segment_id
            if not mask.any():
                continue
            colour = label_colour(part.label)
            tint[mask] = colour
            legend[part.label or f"({part.status})"] = colour
            text = f"{part.label} {part.probability:.2f}" if part.label else part.status
            right = (
                part.label == truth_parts[part.segment_id] if part.label and part.segment_id in truth_parts else None
            )
            labels.append((mask, text, right))
    image = cv2.addWeighted(tint, _ALPHA, base, 1 - _ALPHA, 0)
    for mask, _, _ in labels:  # white borders keep neighbouring segments apart even when their labels agree
        contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        cv2.drawContours(image, contours, -1, (255, 255, 255), 1, cv2.LINE_AA)
    tags = []
    for k, obj in enumerate(response.objects):
        mask = np.isin(segments, obj.segment_ids)
        if obj.rotation is not None and mask.any():
            _rotation_arrow(image, mask, obj.rotation.degrees, scale)
        u0, v0, u1, v1 = obj.bbox  # the object's box, its number and class (the banner's lines give the rest)
        cv2.rectangle(image, (u0, v0), (u1 - 1, v1 - 1), (255, 255, 255), 1, cv2.LINE_AA)
        cls = f" {obj.object_class.label}" if obj.object_class else ""
        tags.append(_object_tag(image, f"{k + 1}{cls}", obj.bbox, scale, tags))
    mark = int(24 * scale)  # a truth mark goes right of its label
    order = sorted(range(len(labels)), key=lambda k: -int(labels[k][0].sum()))  # the largest segments first
    anchors = [label_anchors(labels[k][0]) for k in order]
    candidates = []
    for k, points in zip(order, anchors, strict=True):
        widen = mark if labels[k][2] is not None else 0
        boxes = [label_box(image.shape, labels[k][1], u, v, scale) for u, v in points]
        candidates.append([(x0, y0, x1 + widen, y1) for x0, y0, x1, y1 in boxes])
    for k, points, choice in zip(order, anchors, place_labels(candidates, tags), strict=True):
        if choice is None:
            continue
        _, text, right = labels[k]
        u, v = points[choice]
        put_label(image, text, u, v, scale)
        if right is not None:
            (w, _), _ = cv2.getTextSize(text, _FONT, scale, 1)
            _mark(image, u + w // 2 + int(12 * scale), v, right, scale)
    picture = np.hstack([image, _legend(image.shape[0], sorted(legend.items()), scale)])
    return np.vstack([picture, _banner(picture.shape[1], response, truth, scale)])


def _banner(width: int, response: PerceptionResponse, truth: dict[str, Any] | None, scale: float) -> np.ndarray:
    """The panel (h, ``width``, 3) under the picture: one line per object with its class and rotation, and with
    ``truth`` a right/wrong mark for the class."""
    step = int(26 * scale / 0.5 * 1.1)
    panel = np.full((step * max(len(response.objects), 1) + step // 3, width, 3), 40, np.uint8)
    if not response.objects:
        put_label(panel, "no objects", 6, step - step // 3, scale * 1.1, False)
    for k, obj in enumerate(response.objects):
        cls = f"{obj.object_class.label} {obj.object_class.probability:.2f}" if obj.object_class else "unclassified"
        rot = f", rotation {obj.rotation.degrees:.0f} deg" if obj.rotation else ""
        text, v = f"object {k + 1}: {cls}{rot}", (k + 1) * step - step // 3
        put_label(panel, text, 6, v, scale * 1.1, False)
        if truth is not None and obj.object_class is not None and "class" in truth:
            (w, h), _ = cv2.getTextSize(text, _FONT, scale * 1.1, 1)
            _mark(panel, 6 + w + int(14 * scale), v - h // 2, obj.object_class.label == truth["class"], scale)
    return panel


def write_overlay(
    path: str | Path,
    intensity: np.ndarray,
    segments: np.ndarray,
    response: PerceptionResponse,
    truth: dict[str, Any] | None = None,
) -> Path:
    """Render :func:`render_overlay` and write it as PNG to ``path`` (folders created); returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), render_overlay(intensity, segments, response, truth)):
        raise OSError(f"cannot write overlay {path}")
    return path
