"""Guitars: parts ``body``, ``neck`` and ``head`` (headstock with tuners). Pose: lying on its back on the
ground (the stable natural pose without a stand), strings up, the body's bottom end at -x, the head on +x.
Metres, z up.

Styles:
- ``acoustic``: deep figure-of-eight body (dreadnought to parlour proportions), bridge, angled head with
  side tuners.
- ``classical``: like acoustic but a rounder, shallower body, wider neck, slotted head with rollers.
- ``electric_double``: thin solid body with two horns (double cutaway), pickups, inline tuners.
- ``electric_single``: thin solid body with one horn (single cutaway), thicker top, 3+3 tuners.
- ``bass``: electric bass; long neck, offset double-horn body, 4 large tuners.
"""

from __future__ import annotations

import numpy as np
import trimesh

from .primitives import box, cylinder, ellipsoid, extrude, outline, rot_y, rotated, smooth_profile

STYLES: tuple[str, ...] = ("acoustic", "classical", "electric_double", "electric_single", "bass")


def _body_outline(length: float, lower: float, waist: float, upper: float, n: int = 24) -> np.ndarray:
    """Closed outline (x from 0 to length) of a figure-of-eight body with half widths lower/waist/upper."""
    xs = [0.0, 0.015, 0.07, 0.27, 0.56, 0.78, 0.93, 0.985, 1.0]
    ys = [0.0, 0.45, 0.8, 1.0, waist / lower, upper / lower, 0.75 * upper / lower, 0.4 * upper / lower, 0.0]
    _, w = smooth_profile(xs, ys, n)
    return outline(length, w * lower)


def _horn(start: np.ndarray, length: float, width: float, angle: float, z0: float, z1: float) -> trimesh.Trimesh:
    t = np.linspace(0, 2 * np.pi, 16, endpoint=False)
    ellipse = np.column_stack([length / 2 * np.cos(t), width / 2 * np.sin(t)])
    c, s = np.cos(angle), np.sin(angle)
    ellipse = ellipse @ np.array([[c, -s], [s, c]]).T + start[:2] + length / 2 * np.array([c, s])
    return extrude(ellipse, z0, z1)


def generate(style: str, rng: np.random.Generator) -> list[tuple[str, trimesh.Trimesh]]:
    """Parts of one guitar of ``style`` with parameters drawn from ``rng`` (metres, lying, head on +x).

    The sections draw from ``rng`` in a fixed order (body, neck, head): the same seed gives the same vertices.
    """
    if style not in STYLES:
        raise ValueError(f"unknown guitar style {style!r}; expected one of {STYLES}")
    body, body_len, depth = _body(rng, style)
    neck, nut_w, neck_end = _neck(rng, style, body_len, depth)
    parts = [("body", m) for m in body] + [("neck", neck)]
    return parts + [("head", m) for m in _head(rng, style, nut_w, neck_end)]


def _body(rng, style: str) -> tuple[list[trimesh.Trimesh], float, float]:
    """The body (horns and pickups on electrics, a sound-hole plate on acoustics) and its bridge:
    (meshes, body length, body depth), the bottom end at x = 0, the top at z = depth."""
    acoustic = style in ("acoustic", "classical")
    if acoustic:
        body_len = rng.uniform(0.44, 0.52)
        lower = rng.uniform(0.17, 0.2)
        waist = lower * rng.uniform(0.58, 0.72) if style == "acoustic" else lower * rng.uniform(0.62, 0.75)
        upper = lower * rng.uniform(0.72, 0.86)
        depth = rng.uniform(0.09, 0.125) if style == "acoustic" else rng.uniform(0.085, 0.1)
    else:
        body_len = rng.uniform(0.38, 0.46) * (1.05 if style == "bass" else 1.0)
        lower = rng.uniform(0.15, 0.19)
        waist = lower * rng.uniform(0.7, 0.85)
        upper = lower * rng.uniform(0.7, 0.85)
        depth = rng.uniform(0.038, 0.05)
    body = [extrude(_body_outline(body_len, lower, waist, upper), 0.0, depth)]
    if not acoustic:
        horns = [1, -1] if style != "electric_single" else [1]
        for side in horns:
            angle = np.radians(rng.uniform(10, 35)) * side
            length = rng.uniform(0.12, 0.2) * (1.25 if side > 0 and style == "bass" else 1.0)
            start = np.array([body_len * 0.7, side * upper * 0.5])
            body.append(_horn(start, length, upper * rng.uniform(0.55, 0.8), angle, 0.0, depth))
        for k in range(int(rng.integers(1, 4))):  # pickups
            x = body_len * (0.3 + 0.13 * k)
            body.append(box([0.02, 0.075, 0.008], (x, 0.0, depth + 0.004)))
    else:
        body.append(box([0.025, 0.16, 0.008], (body_len * 0.22, 0.0, depth + 0.004)))
    # Bridge.
    body.append(box([0.018, 0.09 if acoustic else 0.07, 0.012], (body_len * 0.2, 0.0, depth + 0.006)))
    return body, body_len, depth


def _neck(rng, style: str, body_len: float, depth: float) -> tuple[trimesh.Trimesh, float, np.ndarray]:
    """The neck from the body to the nut: (mesh, nut width, the nut's top centre where the head pivots)."""
    acoustic = style in ("acoustic", "classical")
    neck_len = {"acoustic": rng.uniform(0.36, 0.42), "classical": rng.uniform(0.3, 0.34)}.get(
        style, rng.uniform(0.6, 0.68) if style == "bass" else rng.uniform(0.38, 0.44)
    )
    nut_w = 0.052 if style == "classical" else (0.042 if style == "bass" else rng.uniform(0.042, 0.046))
    heel_w = nut_w + rng.uniform(0.008, 0.014)
    neck_t = rng.uniform(0.02, 0.026)
    x0 = body_len - (0.02 if acoustic else rng.uniform(0.05, 0.09))
    x1 = body_len + neck_len
    top = depth + (0.004 if acoustic else rng.uniform(0.008, 0.016))
    neck_outline = np.array([[x0, -heel_w / 2], [x1, -nut_w / 2], [x1, nut_w / 2], [x0, heel_w / 2]])
    return extrude(neck_outline, top - neck_t, top), nut_w, np.array([x1, 0.0, top])


def _head(rng, style: str, nut_w: float, pivot: np.ndarray) -> list[trimesh.Trimesh]:
    """The headstock with its tuners, tilted back about ``pivot`` (the nut) on acoustics and single cutaways."""
    head_len = rng.uniform(0.15, 0.21) * (1.15 if style == "bass" else 1.0)
    head_w = rng.uniform(0.065, 0.09)
    head_t = rng.uniform(0.013, 0.018)
    tilt = np.radians(rng.uniform(8, 15)) if style in ("acoustic", "classical", "electric_single") else 0.0
    if style == "electric_double":
        head_outline = np.array([[0, -nut_w / 2], [head_len, -head_w * 0.35], [head_len, head_w * 0.25],
                                 [head_len * 0.5, head_w * 0.55], [0, nut_w / 2]])  # fmt: skip
    else:
        head_outline = np.array([[0, -nut_w / 2], [head_len * 0.25, -head_w / 2], [head_len, -head_w * 0.45],
                                 [head_len * 1.04, 0], [head_len, head_w * 0.45], [head_len * 0.25, head_w / 2],
                                 [0, nut_w / 2]])  # fmt: skip
    head_parts = [extrude(head_outline, -head_t, 0.0)]
    tuners = {"bass": 4, "electric_double": 6}.get(style, 6)
    if style in ("electric_double", "bass"):  # inline tuners on one side
        for x in np.linspace(head_len * 0.15, head_len * 0.9, tuners):
            head_parts.append(cylinder((x, -head_w * 0.3, 0), (x, -head_w * 0.3, 0.012), 0.005, 8))
            head_parts.append(ellipsoid([0.007, 0.012, 0.004], (x, -head_w * 0.3 - 0.025, -head_t / 2)))
    else:  # 3 + 3 tuners with keys out of the sides
        for x in np.linspace(head_len * 0.25, head_len * 0.85, tuners // 2):
            for side in (-1, 1):
                y = side * head_w * 0.45
                head_parts.append(
                    cylinder((x, y, -head_t / 2), (x, side * (head_w * 0.45 + 0.02), -head_t / 2), 0.003, 6)
                )
                head_parts.append(ellipsoid([0.008, 0.004, 0.01], (x, side * (head_w * 0.45 + 0.028), -head_t / 2)))
    return [rotated(mesh.apply_translation(pivot), rot_y(tilt), pivot) for mesh in head_parts]
