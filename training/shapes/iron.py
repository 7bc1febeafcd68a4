"""Clothes irons standing on their sole plate: parts ``iron`` (the sole plate), ``body`` (the shell on
it) and ``handle`` (grip and its posts). Metres, z up; the pointed tip is on -x and the heel, where the
handle's rear post stands, on +x (the handle leans to the heel, which canonicalisation uses).

Styles:
- ``steam``: a thin plate, a tall lofted shell sloping up to the heel with a water tank bulge and a
  dial, a closed-loop handle from the heel to the front of the shell.
- ``travel``: small and low, a straight grip on two posts.
- ``vintage``: a heavy cast plate (sad iron), a low hood, an arched grip on two posts.
"""

from __future__ import annotations

import numpy as np
import trimesh

from .primitives import box, cylinder, ellipsoid, extrude, loft, smooth_profile, tube

STYLES: tuple[str, ...] = ("steam", "travel", "vintage")


def _plate_outline(length: float, width: float, bluntness: float, n: int = 14) -> np.ndarray:
    """Closed outline of a sole plate: pointed tip at x = -length/2, flat heel of half width
    ``width / 2`` at x = +length/2."""
    u = np.linspace(0.0, 1.0, n)
    half = width / 2 * np.sin(np.pi / 2 * u) ** bluntness
    half[-1] = half[-2] * 0.97
    x = -length / 2 + u * length
    top = np.column_stack([x, half])
    return np.vstack([top, top[::-1] * [1, -1]])


def _shell(outline_xy: np.ndarray, z0: float, z1: float, scales, shifts) -> trimesh.Trimesh:
    """Loft of the plate outline shrunk by ``scales`` and moved along +x by ``shifts`` at heights
    from z0 to z1 (one height per scale)."""
    heights = np.linspace(z0, z1, len(scales))
    centre = outline_xy.mean(0)
    loops = [np.column_stack([(outline_xy - centre) * s + centre + [dx, 0], np.full(len(outline_xy), h)])
             for s, dx, h in zip(scales, shifts, heights, strict=True)]  # fmt: skip
    return loft(loops)


def generate(style: str, rng: np.random.Generator) -> list[tuple[str, trimesh.Trimesh]]:
    """Parts of one iron of ``style`` with parameters drawn from ``rng`` (metres, z up, heel on +x)."""
    if style not in STYLES:
        raise ValueError(f"unknown iron style {style!r}; expected one of {STYLES}")
    if style == "steam":
        length, width = rng.uniform(0.24, 0.3), rng.uniform(0.1, 0.125)
        plate_t, body_h = rng.uniform(0.006, 0.012), rng.uniform(0.05, 0.08)
    elif style == "travel":
        length, width = rng.uniform(0.15, 0.2), rng.uniform(0.07, 0.09)
        plate_t, body_h = rng.uniform(0.005, 0.009), rng.uniform(0.03, 0.045)
    else:
        length, width = rng.uniform(0.15, 0.21), rng.uniform(0.075, 0.1)
        plate_t, body_h = rng.uniform(0.018, 0.03), rng.uniform(0.012, 0.025)
    plate = _plate_outline(length, width, rng.uniform(0.45, 0.8))
    parts = [("iron", extrude(plate, 0.0, plate_t))]
    top = plate_t + body_h
    if style == "steam":
        _, scale = smooth_profile([0, 0.5, 1], [1.0, rng.uniform(0.8, 0.9), rng.uniform(0.45, 0.6)], 5)
        shifts = np.linspace(0, length * rng.uniform(0.12, 0.22), 5)
        parts.append(("body", _shell(plate, plate_t, top, scale, shifts)))
        parts.append(("body", ellipsoid([length * 0.2, width * 0.3, body_h * 0.35], (-length * 0.05, 0, top * 0.95))))
        parts.append(("body", cylinder((length * 0.05, 0, top), (length * 0.05, 0, top + 0.01), width * 0.12, 14)))
        heel = length * rng.uniform(0.35, 0.42)
        grip_z = top + rng.uniform(0.045, 0.065)
        front = -length * rng.uniform(0.2, 0.3)
        path = np.array(
            [[heel, 0, plate_t + body_h * 0.5], [heel + 0.01, 0, grip_z - 0.01], [heel - 0.02, 0, grip_z],
             [front * 0.2, 0, grip_z + 0.005], [front * 0.8, 0, grip_z - 0.012], [front, 0, top * 0.8]]
        )  # fmt: skip
        parts.append(("handle", tube(path, rng.uniform(0.012, 0.017))))
    elif style == "travel":
        scales = np.linspace(1.0, rng.uniform(0.6, 0.8), 3)
        parts.append(("body", _shell(plate, plate_t, top, scales, np.linspace(0, length * 0.06, 3))))
        rear, front = length * rng.uniform(0.25, 0.35), -length * rng.uniform(0.0, 0.1)
        grip_z = top + rng.uniform(0.03, 0.05)
        r = rng.uniform(0.01, 0.014)
        parts.append(("handle", cylinder((rear, 0, top - 0.005), (rear, 0, grip_z), r * 0.9, 10)))
        parts.append(("handle", cylinder((front, 0, top - 0.005), (front, 0, grip_z), r * 0.7, 10)))
        parts.append(("handle", cylinder((rear + r, 0, grip_z), (front - r, 0, grip_z), r, 12)))
    else:
        parts.append(("body", _shell(plate, plate_t, top, [0.9, 0.7], [0.0, length * 0.03])))
        rear, front = length * rng.uniform(0.25, 0.35), -length * rng.uniform(0.05, 0.15)
        arch = rng.uniform(0.05, 0.08)
        t = np.linspace(0, np.pi, 9)
        bar = np.column_stack([rear + (front - rear) * (1 - np.cos(t)) / 2, np.zeros(9), top + arch * np.sin(t) ** 0.5])
        parts.append(("handle", tube(bar, rng.uniform(0.005, 0.008))))
        grip_len = abs(rear - front) * rng.uniform(0.5, 0.7)
        mid = (rear + front) / 2
        parts.append(
            ("handle", cylinder((mid + grip_len / 2, 0, top + arch), (mid - grip_len / 2, 0, top + arch), 0.014, 12))
        )
        parts.append(("body", box([0.02, width * 0.3, 0.01], (rear, 0, top))))
    return parts
