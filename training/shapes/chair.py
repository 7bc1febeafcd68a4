"""Chairs: parts ``leg``, ``seat``, ``back``. Built in metres, z up, seat centred on the origin,
the back on +x (the chair faces -x).

Styles:
- ``four_legs``: four straight or tapered legs (square or round), optional stretchers, a solid back
  (plain or with a gap and two posts), tilted back 0-16 degrees.
- ``slatted``: four legs; the rear legs continue up as back posts with a top rail and vertical or
  horizontal slats (posts, rails and slats are all ``back``).
- ``pedestal_star``: office chair; a gas column on a 4-6 armed star base with casters (all ``leg``),
  a cushioned seat and a back on a support bar.
- ``sled``: cantilever / sled chair; two bent tube runners on the floor carry the seat, with a solid or
  slatted back.
- ``stool``: no back; round or square seat, 3 or 4 splayed legs, bar stools with a foot ring.
- ``lounge``: a low, reclined lounge chair; seat and back one continuous curved shell (bent plywood or a
  cushion) on two bent tube runners, as a sled or as a cantilever that carries the seat from the front.
"""

from __future__ import annotations

import numpy as np
import trimesh

from .primitives import arc, box, cone, cylinder, ellipsoid, extrude, loft, rot_y, rotated, tube

STYLES: tuple[str, ...] = ("four_legs", "slatted", "pedestal_star", "sled", "stool", "lounge")


def _rounded_rect(depth: float, width: float, radius: float, n: int = 4) -> np.ndarray:
    """Closed (4n, 2) outline of a depth x width rectangle with rounded corners, centred at the origin."""
    r = min(radius, depth / 2 * 0.95, width / 2 * 0.95)
    corners = [(depth / 2 - r, width / 2 - r, 0.0), (-depth / 2 + r, width / 2 - r, np.pi / 2),
               (-depth / 2 + r, -width / 2 + r, np.pi), (depth / 2 - r, -width / 2 + r, 1.5 * np.pi)]  # fmt: skip
    pts = [np.column_stack([cx + r * np.cos(a0 + np.linspace(0, np.pi / 2, n)),
                            cy + r * np.sin(a0 + np.linspace(0, np.pi / 2, n))]) for cx, cy, a0 in corners]  # fmt: skip
    return np.concatenate(pts)


def _seat(rng: np.random.Generator, depth: float, width: float, top: float, thick: float) -> trimesh.Trimesh:
    radius = rng.uniform(0.005, 0.08)
    return extrude(_rounded_rect(depth, width, radius), top - thick, top)


def _leg(p_top: np.ndarray, p_bottom: np.ndarray, thick: float, square: bool, taper: float) -> trimesh.Trimesh:
    if square:
        length = np.linalg.norm(p_top - p_bottom)
        leg = box([thick, thick, length], (0, 0, 0))
        leg.vertices[leg.vertices[:, 2] < 0, :2] *= taper
        direction = (p_top - p_bottom) / length
        transform = trimesh.geometry.align_vectors([0, 0, 1], direction)
        transform[:3, 3] = (p_top + p_bottom) / 2
        return leg.apply_transform(transform)
    return cone(p_bottom, p_top, thick / 2 * taper, thick / 2, sections=10)


def _four_legs(rng, depth, width, seat_bottom, square=None) -> list[tuple[str, trimesh.Trimesh]]:
    thick = rng.uniform(0.025, 0.05)
    square = bool(rng.random() < 0.5) if square is None else square
    taper = rng.uniform(0.55, 1.0)
    splay = rng.uniform(0.0, 0.05)
    inset = rng.uniform(0.0, 0.04) + thick / 2
    parts = []
    for sx in (-1, 1):
        for sy in (-1, 1):
            top = np.array([sx * (depth / 2 - inset), sy * (width / 2 - inset), seat_bottom])
            bottom = top * [1 + splay, 1 + splay, 0]
            parts.append(("leg", _leg(top, bottom, thick, square, taper)))
    if rng.random() < 0.5:  # stretchers between the legs
        z = rng.uniform(0.1, 0.25) * seat_bottom / 0.45
        r = thick * 0.3
        xs, ys = depth / 2 - inset, width / 2 - inset
        for sy in (-1, 1):
            parts.append(("leg", cylinder((-xs, sy * ys, z), (xs, sy * ys, z), r, 8)))
        parts.append(("leg", cylinder((0.0, -ys, z), (0.0, ys, z), r, 8)))
    return parts


def _solid_back(rng, depth, width, seat_top) -> list[tuple[str, trimesh.Trimesh]]:
    height = rng.uniform(0.28, 0.55)
    thick = rng.uniform(0.02, 0.06)
    back_width = width * rng.uniform(0.8, 1.0)
    tilt = np.radians(rng.uniform(0, 16))
    x = depth / 2 - thick / 2
    gap = rng.uniform(0.05, 0.15) if rng.random() < 0.4 else 0.0
    pivot = (x, 0.0, seat_top)
    parts = []
    outline = _rounded_rect(height, back_width, rng.uniform(0.01, 0.12))  # in (z, y), swapped below
    panel = extrude(outline, -thick / 2, thick / 2)
    panel.vertices[:] = panel.vertices[:, [2, 1, 0]] + [x, 0.0, seat_top + gap + height / 2]
    if rng.random() < 0.3:  # curved panel: bend the back around the sitter
        panel.vertices[:, 0] -= 0.5 * rng.uniform(0.5, 2.0) * panel.vertices[:, 1] ** 2
    parts.append(("back", rotated(panel, rot_y(tilt), pivot)))
    if gap:
        for sy in (-1, 1):
            post = box([thick * 0.8, 0.03, gap + 0.04], (x, sy * back_width * 0.35, seat_top + gap / 2))
            parts.append(("back", rotated(post, rot_y(tilt), pivot)))
    return parts


def _slatted_back(rng, depth, width, seat_top, post_thick) -> list[tuple[str, trimesh.Trimesh]]:
    height = rng.uniform(0.32, 0.58)
    tilt = np.radians(rng.uniform(0, 14))
    x = depth / 2 - post_thick / 2
    y = width / 2 - post_thick / 2
    pivot = (x, 0.0, seat_top)
    pieces = [box([post_thick, post_thick, height], (x, sy * y, seat_top + height / 2)) for sy in (-1, 1)]
    rail_h = rng.uniform(0.04, 0.12)
    pieces.append(box([post_thick * 0.8, 2 * y, rail_h], (x, 0.0, seat_top + height - rail_h / 2)))
    if rng.random() < 0.6:  # vertical slats
        count = int(rng.integers(2, 7))
        slat_w = rng.uniform(0.015, 0.05)
        for yy in np.linspace(-y, y, count + 2)[1:-1]:
            pieces.append(box([post_thick * 0.5, slat_w, height - rail_h], (x, yy, seat_top + (height - rail_h) / 2)))
    else:  # horizontal rails (ladder back)
        count = int(rng.integers(1, 4))
        for zz in np.linspace(seat_top, seat_top + height - rail_h, count + 2)[1:-1]:
            pieces.append(box([post_thick * 0.6, 2 * y, rng.uniform(0.02, 0.05)], (x, 0.0, zz)))
    return [("back", rotated(p, rot_y(tilt), pivot)) for p in pieces]


def _pedestal(rng, seat_bottom) -> list[tuple[str, trimesh.Trimesh]]:
    arms = int(rng.integers(4, 7))
    reach = rng.uniform(0.24, 0.34)
    caster_r = rng.uniform(0.02, 0.03) if rng.random() < 0.8 else 0.0
    hub_z = 2 * caster_r + rng.uniform(0.03, 0.06)
    parts = [("leg", cylinder((0, 0, hub_z), (0, 0, seat_bottom), rng.uniform(0.02, 0.035), 12))]
    parts.append(("leg", cone((0, 0, hub_z - 0.03), (0, 0, hub_z + 0.1), 0.05, 0.03, 12)))
    phase = rng.uniform(0, 2 * np.pi)
    for k in range(arms):
        a = phase + 2 * np.pi * k / arms
        end = np.array([reach * np.cos(a), reach * np.sin(a), 2 * caster_r + 0.01])
        parts.append(("leg", cylinder((0, 0, hub_z), end, rng.uniform(0.012, 0.02), 8)))
        if caster_r:
            parts.append(("leg", ellipsoid([caster_r, caster_r * 0.6, caster_r], end * [1, 1, 0] + [0, 0, caster_r])))
    return parts


def _sled(rng, depth, width, seat_bottom) -> list[tuple[str, trimesh.Trimesh]]:
    r = rng.uniform(0.009, 0.015)
    y = width / 2 - rng.uniform(0.0, 0.04)
    over = rng.uniform(0.0, 0.08)
    parts = []
    bend = rng.uniform(0.02, 0.05)
    for sy in (-1, 1):
        corner_f = arc((-depth / 2 - over + bend, sy * y, r + bend), bend, np.pi, 1.5 * np.pi, 4, "xz")
        corner_b = arc((depth / 2 + over - bend, sy * y, r + bend), bend, 1.5 * np.pi, 2 * np.pi, 4, "xz")
        top_f = (-depth / 2 + 0.05, sy * y, seat_bottom)
        top_b = (depth / 2 - 0.05, sy * y, seat_bottom)
        path = np.vstack([top_f, corner_f, corner_b, top_b])
        parts.append(("leg", tube(path, r)))
    return parts


def _stool(rng) -> list[tuple[str, trimesh.Trimesh]]:
    height = rng.uniform(0.42, 0.78)
    thick = rng.uniform(0.025, 0.06)
    round_seat = rng.random() < 0.6
    size = rng.uniform(0.3, 0.42)
    if round_seat:
        seat = cylinder((0, 0, height - thick), (0, 0, height), size / 2, 20)
    else:
        seat = extrude(_rounded_rect(size, size, rng.uniform(0.01, 0.06)), height - thick, height)
    legs = int(rng.integers(3, 5))
    leg_thick = rng.uniform(0.022, 0.04)
    splay = rng.uniform(0.0, 0.12) * height
    rad = size / 2 - leg_thick
    phase = rng.uniform(0, np.pi)
    parts = [("seat", seat)]
    square = rng.random() < 0.4
    tops, bottoms = [], []
    for k in range(legs):
        a = phase + 2 * np.pi * k / legs
        direction = np.array([np.cos(a), np.sin(a), 0.0])
        top = direction * rad * 0.85 + [0, 0, height - thick]
        bottom = direction * (rad * 0.85 + splay)
        tops.append(top)
        bottoms.append(bottom)
        parts.append(("leg", _leg(top, bottom, leg_thick, square, rng.uniform(0.7, 1.0))))
    if height > 0.6 or rng.random() < 0.4:  # foot ring / rungs
        t = rng.uniform(0.25, 0.45)
        ring = [(1 - t) * b + t * tp for b, tp in zip(bottoms, tops, strict=True)]
        parts.append(("leg", tube(np.vstack([ring, ring[:1]]), leg_thick * 0.3)))
    return parts


def _slab(profile: np.ndarray, width: float, thick: float) -> trimesh.Trimesh:
    """A slab ``thick`` metres through, ``width`` across y, along the (N, 2) x-z polyline ``profile``."""
    tangent = np.gradient(profile, axis=0)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    normal = np.column_stack([-tangent[:, 1], tangent[:, 0]]) * (thick / 2)
    loops = []
    for (x, z), (nx, nz) in zip(profile, normal, strict=True):
        a, b = (x + nx, z + nz), (x - nx, z - nz)
        loops.append(
            [(a[0], -width / 2, a[1]), (a[0], width / 2, a[1]), (b[0], width / 2, b[1]), (b[0], -width / 2, b[1])]
        )
    return loft(np.asarray(loops))


def _lounge(rng) -> list[tuple[str, trimesh.Trimesh]]:
    """Seat and back as one shell: the seat from the front edge back and down, a bend of ``radius``, the back
    reclined by ``recline`` from the vertical; two runners under it (``leg``)."""
    depth, width = rng.uniform(0.45, 0.65), rng.uniform(0.48, 0.66)
    front_z, sag = rng.uniform(0.32, 0.45), rng.uniform(0.0, 0.1)
    radius, recline = rng.uniform(0.06, 0.2), np.radians(rng.uniform(12, 40))
    back_length, thick = rng.uniform(0.4, 0.75), rng.uniform(0.02, 0.09)
    bend_start = np.array([depth / 2 - radius, front_z - sag])
    seat = np.linspace([-depth / 2, front_z], bend_start, 6)
    # the bend turns the seat's direction (down by the sag's slope) up into the back's
    start = np.arctan2(-sag, depth - radius) - np.pi / 2
    stop = -recline
    centre = bend_start - radius * np.array([np.cos(start), np.sin(start)])
    angles = np.linspace(start, stop, 7)
    bend = centre + radius * np.column_stack([np.cos(angles), np.sin(angles)])
    rise = np.array([np.sin(recline), np.cos(recline)])
    back = bend[-1] + np.outer(np.linspace(0, back_length, 6)[1:], rise)
    if rng.random() < 0.4:  # a front edge rolled down (waterfall)
        roll = arc((-depth / 2, 0.0, front_z - 0.03), 0.03, np.pi / 2, np.pi * 0.9, 4, "xz")[::-1][:-1, [0, 2]]
        seat = np.vstack([roll, seat])
    parts = [("seat", _slab(np.vstack([seat, bend[1:4]]), width, thick))]
    parts.append(("back", _slab(np.vstack([bend[3:], back]), width * rng.uniform(0.85, 1.0), thick)))
    seat_bottom = front_z - sag - thick / 2
    if rng.random() < 0.5:
        parts += _sled(rng, depth * 0.9, width, seat_bottom)
    else:  # cantilever: each runner goes from the floor at the back to the front, up, and back under the seat
        r, y = rng.uniform(0.01, 0.016), width / 2 - rng.uniform(0.0, 0.04)
        bend_r = rng.uniform(0.04, 0.09)
        for sy in (-1, 1):
            front = arc((-depth / 2 + bend_r, sy * y, r + bend_r), bend_r, np.pi * 1.5, np.pi, 5, "xz")
            up = arc((-depth / 2 + bend_r, sy * y, seat_bottom - bend_r), bend_r, np.pi, np.pi / 2, 5, "xz")
            path = np.vstack([(depth / 2, sy * y, r), front, up, (depth / 2 - radius, sy * y, seat_bottom)])
            parts.append(("leg", tube(path, r)))
    return parts


def generate(style: str, rng: np.random.Generator) -> list[tuple[str, trimesh.Trimesh]]:
    """Parts of one chair of ``style`` with parameters drawn from ``rng`` (metres, z up, back on +x)."""
    if style == "stool":
        return _stool(rng)
    if style == "lounge":
        return _lounge(rng)
    depth = rng.uniform(0.38, 0.52)
    width = rng.uniform(0.4, 0.56)
    seat_top = rng.uniform(0.42, 0.5)
    thick = rng.uniform(0.02, 0.07) if style != "pedestal_star" else rng.uniform(0.05, 0.1)
    parts = [("seat", _seat(rng, depth, width, seat_top, thick))]
    seat_bottom = seat_top - thick
    if style == "four_legs":
        parts += _four_legs(rng, depth, width, seat_bottom)
        parts += _solid_back(rng, depth, width, seat_top)
    elif style == "slatted":
        legs = _four_legs(rng, depth, width, seat_bottom, square=True)
        parts += legs
        post = float(np.ptp(legs[0][1].vertices[:, 0])) * 0.9
        parts += _slatted_back(rng, depth, width, seat_top, min(max(post, 0.022), 0.05))
    elif style == "pedestal_star":
        parts += _pedestal(rng, seat_bottom)
        back = _solid_back(rng, depth * 0.9, width * rng.uniform(0.8, 1.0), seat_top + rng.uniform(0.03, 0.1))
        bar_x = depth / 2 - 0.02
        parts.append(("back", box([0.02, 0.05, 0.2], (bar_x, 0, seat_top + 0.05))))
        parts += back
    elif style == "sled":
        parts += _sled(rng, depth, width, seat_bottom)
        if rng.random() < 0.5:
            parts += _solid_back(rng, depth, width, seat_top)
        else:
            parts += _slatted_back(rng, depth, width, seat_top, rng.uniform(0.02, 0.035))
    else:
        raise ValueError(f"unknown chair style {style!r}; expected one of {STYLES}")
    return parts
