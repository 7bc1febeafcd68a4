"""Lamps: parts ``stand`` (the base on the ground), ``holder`` (pole, arm, neck or harp carrying the
light) and ``lamp`` (shade and bulb). Metres, z up, an overhanging head on +x.

Styles:
- ``desk_arm``: a disc or block base, an arm of 2-3 jointed segments reaching up and forward, a conical or
  dome head pointing down.
- ``floor``: a disc or tripod base, a tall pole, a drum / cone shade on top or an angled reading head.
- ``table_shade``: a turned (revolved) body, a short neck, a large drum or cone shade.
- ``arc_floor``: a heavy block or disc base, a pole arcing over towards +x, a hanging dome shade.
"""

from __future__ import annotations

import numpy as np
import trimesh

from .primitives import box, cone, cylinder, ellipsoid, revolve, smooth_profile, tube

STYLES: tuple[str, ...] = ("desk_arm", "floor", "table_shade", "arc_floor")


def _shade(r_top: float, r_bottom: float, height: float, thick: float, dome: bool) -> trimesh.Trimesh:
    """A thin shade shell open at the bottom, built with its bottom rim at z = 0 and top at z = height."""
    if dome:
        t = np.linspace(0.0, np.pi / 2, 7)
        outer = np.column_stack([r_bottom * np.sin(t), height * np.cos(t)])
        inner = np.column_stack([(r_bottom - thick) * np.sin(t[::-1]), (height - thick) * np.cos(t[::-1])])
        profile = np.vstack([outer, inner])
    else:
        profile = np.array(
            [[r_top, height], [r_bottom, 0.0], [r_bottom - thick, 0.0], [r_top - thick, height], [r_top, height]]
        )
    return revolve(profile, sections=20)


def _pointed(mesh: trimesh.Trimesh, tip: np.ndarray, direction: np.ndarray) -> trimesh.Trimesh:
    """Move a mesh built along +z (from z = 0 up) so that its z = 0 end is at ``tip`` and +z points
    along ``-direction`` (the light shines along ``direction``)."""
    transform = trimesh.geometry.align_vectors([0, 0, 1], -direction / np.linalg.norm(direction))
    transform[:3, 3] = tip
    return mesh.copy().apply_transform(transform)


def _disc_base(rng, radius_range=(0.07, 0.13)) -> tuple[list[tuple[str, trimesh.Trimesh]], float]:
    r = rng.uniform(*radius_range)
    h = rng.uniform(0.015, 0.05)
    if rng.random() < 0.5:
        return [("stand", cone((0, 0, 0), (0, 0, h), r, r * rng.uniform(0.6, 1.0), 20))], h
    return [("stand", box([2 * r, 2 * r * rng.uniform(0.7, 1.0), h], (0, 0, h / 2)))], h


def _desk_arm(rng) -> list[tuple[str, trimesh.Trimesh]]:
    parts, base_h = _disc_base(rng)
    r = rng.uniform(0.007, 0.013)
    segments = int(rng.integers(2, 4))
    point = np.array([rng.uniform(-0.06, 0.0), 0.0, base_h])
    path = [point]
    angles = [rng.uniform(60, 85)] + [rng.uniform(-10, 50) for _ in range(segments - 1)]
    for k, angle in enumerate(angles):
        length = rng.uniform(0.15, 0.3) if k < 2 else rng.uniform(0.08, 0.15)
        a = np.radians(angle)
        point = point + length * np.array([np.cos(a) * (1 if k else 0.4), 0.0, np.sin(a)])
        path.append(point)
    parts.append(("holder", tube(np.array(path), r)))
    parts += [("holder", ellipsoid([r * 1.8] * 3, p)) for p in path[1:-1]]
    direction = np.array([rng.uniform(0.2, 0.9), 0.0, -1.0])
    dome = rng.random() < 0.5
    rb = rng.uniform(0.05, 0.09)
    sh = rng.uniform(0.06, 0.13)
    tip = path[-1] + direction / np.linalg.norm(direction) * sh
    parts.append(("lamp", _pointed(_shade(rb * rng.uniform(0.2, 0.5), rb, sh, 0.004, dome), tip, direction)))
    parts.append(("lamp", ellipsoid([rb * 0.4] * 3, tip - direction / np.linalg.norm(direction) * sh * 0.4)))
    return parts


def _floor(rng) -> list[tuple[str, trimesh.Trimesh]]:
    height = rng.uniform(1.25, 1.7)
    if rng.random() < 0.65:
        parts, base_h = _disc_base(rng, (0.12, 0.2))
    else:  # tripod
        base_h = rng.uniform(0.25, 0.5)
        spread = rng.uniform(0.2, 0.32)
        parts = []
        for k in range(3):
            a = 2 * np.pi * k / 3 + np.pi / 2
            parts.append(("stand", cylinder((spread * np.cos(a), spread * np.sin(a), 0), (0, 0, base_h), 0.012, 8)))
    pole_r = rng.uniform(0.01, 0.018)
    if rng.random() < 0.6:  # drum / cone shade on top
        sh = rng.uniform(0.2, 0.35)
        rb = rng.uniform(0.15, 0.25)
        top = height - sh
        parts.append(("holder", cylinder((0, 0, base_h), (0, 0, top + sh * 0.5), pole_r, 10)))
        parts.append(("lamp", _shade(rb * rng.uniform(0.6, 1.0), rb, sh, 0.004, False).apply_translation((0, 0, top))))
        parts.append(("lamp", ellipsoid([0.04] * 3, (0, 0, top + sh * 0.4))))
    else:  # reading head on a bent neck
        top = height - 0.12
        neck = np.array([[0, 0, top - 0.1], [0.06, 0, top + 0.02], [0.16, 0, top + 0.05]])
        parts.append(("holder", tube(np.vstack([[0, 0, base_h], neck]), pole_r)))
        direction = np.array([rng.uniform(0.3, 1.0), 0.0, -1.0])
        rb = rng.uniform(0.06, 0.1)
        sh = rng.uniform(0.1, 0.16)
        tip = neck[-1] + direction / np.linalg.norm(direction) * sh
        parts.append(("lamp", _pointed(_shade(rb * 0.35, rb, sh, 0.004, rng.random() < 0.5), tip, direction)))
    return parts


def _table_shade(rng) -> list[tuple[str, trimesh.Trimesh]]:
    body_h = rng.uniform(0.18, 0.38)
    r = rng.uniform(0.05, 0.11)
    xs = [0.0, 0.1, 0.3, 0.6, 0.85, 1.0]
    ys = [r * rng.uniform(0.6, 1.0), r * rng.uniform(0.8, 1.1), r * rng.uniform(0.9, 1.3), r,
          r * rng.uniform(0.3, 0.7), r * rng.uniform(0.15, 0.3)]  # fmt: skip
    z, radius = smooth_profile(xs, ys, 12)
    profile = np.vstack([[0, 0], np.column_stack([radius, z * body_h]), [0, body_h]])
    parts = [("stand", revolve(profile, sections=18))]
    neck_h = rng.uniform(0.06, 0.16)
    parts.append(("holder", cylinder((0, 0, body_h), (0, 0, body_h + neck_h), rng.uniform(0.008, 0.015), 10)))
    sh = rng.uniform(0.16, 0.3)
    rb = rng.uniform(0.13, 0.22)
    shade_z = body_h + neck_h - sh * rng.uniform(0.1, 0.4)
    parts.append(("lamp", _shade(rb * rng.uniform(0.55, 1.0), rb, sh, 0.004, False).apply_translation((0, 0, shade_z))))
    parts.append(("lamp", ellipsoid([0.035] * 3, (0, 0, body_h + neck_h + 0.03))))
    return parts


def _arc_floor(rng) -> list[tuple[str, trimesh.Trimesh]]:
    base_h = rng.uniform(0.04, 0.12)
    if rng.random() < 0.5:
        side = rng.uniform(0.25, 0.36)
        parts = [("stand", box([side, side * rng.uniform(0.7, 1.0), base_h], (0, 0, base_h / 2)))]
    else:
        parts = [("stand", cylinder((0, 0, 0), (0, 0, base_h), rng.uniform(0.14, 0.2), 20))]
    height = rng.uniform(1.45, 1.85)
    reach = rng.uniform(0.6, 1.1)
    t = np.linspace(0, np.pi, 14)
    # A half-ellipse from the base up and over to the reach, ending pointing down.
    path = np.column_stack(
        [reach * (1 - np.cos(t)) / 2, np.zeros_like(t), base_h + (height - base_h) * np.sin(t) ** 0.7]
    )
    path = path[: int(len(path) * rng.uniform(0.7, 0.82))]
    parts.append(("holder", tube(path, rng.uniform(0.01, 0.016))))
    end = path[-1]
    rb = rng.uniform(0.14, 0.24)
    sh = rng.uniform(0.12, 0.22)
    drop = rng.uniform(0.05, 0.2)
    parts.append(("holder", cylinder(end, end - [0, 0, drop], 0.006, 6)))
    shade = _shade(rb * 0.3, rb, sh, 0.004, rng.random() < 0.6)
    parts.append(("lamp", shade.apply_translation(end - [0, 0, drop + sh])))
    parts.append(("lamp", ellipsoid([0.04] * 3, end - [0, 0, drop + sh * 0.5])))
    return parts


def generate(style: str, rng: np.random.Generator) -> list[tuple[str, trimesh.Trimesh]]:
    """Parts of one lamp of ``style`` with parameters drawn from ``rng`` (metres, z up, head towards +x)."""
    builders = {"desk_arm": _desk_arm, "floor": _floor, "table_shade": _table_shade, "arc_floor": _arc_floor}
    if style not in builders:
        raise ValueError(f"unknown lamp style {style!r}; expected one of {STYLES}")
    return builders[style](rng)
