"""Candelabra: parts ``candle`` (wax), ``flame``, ``stand`` (foot, stem, arms, drip cups) and ``handle``
(a carrying loop). Metres, z up, the handle sticks out on +x.

Styles:
- ``single``: a chamberstick; a dish foot, short stem, one cup and candle, a finger loop on the dish rim.
- ``row``: a stem with 2-7 candles on arms in one vertical plane (menorah-like, straight or curved arms).
- ``radial``: 3-6 candles on curved arms round the stem, optionally one more on top of it (up to 7).
- ``pillar``: 1-3 thick pillar candles on a tray or a tiered plate stand, with a side handle.
"""

from __future__ import annotations

import numpy as np
import trimesh

from .primitives import arc, cylinder, revolve, smooth_profile, tube

STYLES: tuple[str, ...] = ("single", "row", "radial", "pillar")


def _flame(base: np.ndarray, radius: float, height: float) -> trimesh.Trimesh:
    t = np.linspace(0.0, 1.0, 7)
    profile = np.column_stack([radius * np.sin(np.pi * t) * (1 - t) ** 0.3 * 1.6, t * height])
    profile[0, 0] = profile[-1, 0] = 0.0
    return revolve(profile, sections=10, center=base)


def _candle(rng, top_of_cup: np.ndarray, radius: float, height: float) -> list[tuple[str, trimesh.Trimesh]]:
    top = top_of_cup + [0, 0, height]
    flame_h = rng.uniform(0.02, 0.04) * (1 + radius / 0.03)
    return [
        ("candle", cylinder(top_of_cup, top, radius, 12)),
        ("flame", _flame(top + [0, 0, 0.003], min(radius * 0.6, 0.012), flame_h)),
    ]


def _cup(centre: np.ndarray, radius: float) -> trimesh.Trimesh:
    """A drip cup (stand) whose top rim is at ``centre``."""
    profile = np.array([[0, -0.02], [radius * 0.5, -0.02], [radius * 1.3, -0.004], [radius * 1.6, 0.0], [0, 0.0]])
    return revolve(profile, sections=14, center=centre)


def _turned_stem(rng, z0: float, z1: float, r: float) -> trimesh.Trimesh:
    """A turned (revolved) stem from z0 to z1 of typical radius r with a few knobs."""
    knobs = int(rng.integers(1, 4))
    xs = np.linspace(0, 1, 2 * knobs + 3)
    ys = np.full(len(xs), r)
    ys[1:-1:2] *= rng.uniform(1.4, 2.2, size=len(ys[1:-1:2]))
    z, radius = smooth_profile(xs, ys, 4 * knobs + 8)
    return revolve(np.vstack([[0, z0], np.column_stack([radius, z0 + z * (z1 - z0)]), [0, z1]]), sections=14)


def _foot(rng, radius: float) -> tuple[trimesh.Trimesh, float]:
    h = rng.uniform(0.015, 0.04)
    profile = np.array([[0, 0], [radius, 0], [radius, h * 0.3], [radius * 0.6, h * 0.6], [radius * 0.25, h], [0, h]])
    return revolve(profile, sections=20), h


def _side_handle(rng, attach: np.ndarray, reach: float, thumb_rest: bool = False) -> trimesh.Trimesh:
    """A C-shaped loop handle in the x-z plane from ``attach`` out towards +x and back up to
    ``attach + (0, 0, reach)``; with ``thumb_rest`` its upper end turns back inwards over the attachment."""
    r = reach / 2
    loop = arc(attach + [0, 0, r], r, -np.pi / 2, np.pi / 2, 9, "xz")
    loop[:, 0] = attach[0] + (loop[:, 0] - attach[0]) * rng.uniform(1.0, 1.5)
    if thumb_rest:
        loop = np.vstack([loop, loop[-1] - [r * rng.uniform(0.6, 1.2), 0, 0]])
    return tube(loop, rng.uniform(0.004, 0.008))


def _single(rng) -> list[tuple[str, trimesh.Trimesh]]:
    dish_r = rng.uniform(0.06, 0.1)
    dish_h = rng.uniform(0.012, 0.025)
    dish = revolve(np.array([[0, 0], [dish_r * 0.8, 0], [dish_r, dish_h], [dish_r * 0.95, dish_h], [0, dish_h * 0.4]]))
    stem_h = rng.uniform(0.02, 0.12)
    cand_r = rng.uniform(0.008, 0.016)
    parts = [("stand", dish), ("stand", _turned_stem(rng, dish_h * 0.4, stem_h + dish_h, cand_r * 0.9))]
    cup_top = np.array([0, 0, stem_h + dish_h + 0.01])
    parts.append(("stand", _cup(cup_top, cand_r)))
    parts += _candle(rng, cup_top, cand_r, rng.uniform(0.06, 0.2))
    attach = np.array([dish_r * 0.95, 0, dish_h])
    parts.append(("handle", _side_handle(rng, attach, rng.uniform(0.025, 0.045), thumb_rest=True)))
    return parts


def _stem_with_foot(rng, height: float) -> list[tuple[str, trimesh.Trimesh]]:
    foot, foot_h = _foot(rng, rng.uniform(0.05, 0.1))
    return [("stand", foot), ("stand", _turned_stem(rng, foot_h * 0.9, height, rng.uniform(0.007, 0.014)))]


def _maybe_handle(rng, parts, stem_z: float) -> None:
    if rng.random() < 0.75:
        z = stem_z * rng.uniform(0.3, 0.6)
        parts.append(("handle", _side_handle(rng, np.array([0.008, 0, z]), rng.uniform(0.04, 0.07))))


def _row(rng) -> list[tuple[str, trimesh.Trimesh]]:
    count = int(rng.integers(2, 8))
    spacing = rng.uniform(0.045, 0.08)
    arm_z = rng.uniform(0.12, 0.25)
    parts = _stem_with_foot(rng, arm_z + 0.02)
    cand_r = rng.uniform(0.006, 0.012)
    ys = (np.arange(count) - (count - 1) / 2) * spacing
    curved = rng.random() < 0.5
    half = ys.max() if count > 1 else spacing
    lift = rng.uniform(0.0, 0.08)
    for y in ys:
        top_z = arm_z + (lift * (1 - (abs(y) / half) ** 2) if curved else lift * 0.3) + 0.03
        if abs(y) > 1e-9:
            if curved:  # arms rising from the stem as arcs (menorah-like)
                t = np.linspace(0, 1, 6)
                path = np.column_stack(
                    [
                        np.zeros(6),
                        y * t,
                        arm_z - (1 - np.sin(np.pi / 2 * t)) * abs(y) * 0.6 + (top_z - 0.03 - arm_z) * t,
                    ]
                )
            else:
                path = np.array([[0, 0, arm_z], [0, y, arm_z], [0, y, top_z - 0.03]])
            parts.append(("stand", tube(path, rng.uniform(0.003, 0.006))))
        cup_top = np.array([0, y, top_z])
        parts.append(("stand", cylinder(cup_top - [0, 0, 0.03], cup_top - [0, 0, 0.012], 0.004, 8)))
        parts.append(("stand", _cup(cup_top, cand_r)))
        parts += _candle(rng, cup_top, cand_r, rng.uniform(0.08, 0.22))
    _maybe_handle(rng, parts, arm_z)
    return parts


def _radial(rng) -> list[tuple[str, trimesh.Trimesh]]:
    count = int(rng.integers(3, 7))
    arm_z = rng.uniform(0.12, 0.28)
    centre = rng.random() < 0.6
    stem_top = arm_z + (rng.uniform(0.04, 0.12) if centre else 0.02)
    parts = _stem_with_foot(rng, stem_top)
    reach = rng.uniform(0.06, 0.14)
    cand_r = rng.uniform(0.006, 0.012)
    rise = rng.uniform(0.02, 0.08)
    phase = rng.uniform(0, 2 * np.pi)
    for k in range(count):
        a = phase + 2 * np.pi * k / count
        d = np.array([np.cos(a), np.sin(a), 0.0])
        t = np.linspace(0, 1, 6)[:, None]
        path = d * reach * t + np.column_stack([0 * t, 0 * t, arm_z - np.sin(np.pi * t) * 0.03 + rise * t**2])
        parts.append(("stand", tube(path, rng.uniform(0.003, 0.006))))
        cup_top = path[-1] + [0, 0, 0.015]
        parts.append(("stand", _cup(cup_top, cand_r)))
        parts += _candle(rng, cup_top, cand_r, rng.uniform(0.08, 0.2))
    if centre:
        cup_top = np.array([0, 0, stem_top + 0.01])
        parts.append(("stand", _cup(cup_top, cand_r)))
        parts += _candle(rng, cup_top, cand_r, rng.uniform(0.08, 0.22))
    _maybe_handle(rng, parts, arm_z)
    return parts


def _pillar(rng) -> list[tuple[str, trimesh.Trimesh]]:
    count = int(rng.integers(1, 4))
    cand_r = rng.uniform(0.02, 0.04)
    plate_r = cand_r * (1.6 if count == 1 else 2.8) + rng.uniform(0.0, 0.03)
    if rng.random() < 0.5:  # tray on three short feet
        z = rng.uniform(0.01, 0.03)
        parts = [("stand", cylinder((0, 0, z), (0, 0, z + 0.008), plate_r, 20))]
        for k in range(3):
            a = 2 * np.pi * k / 3
            parts.append(
                (
                    "stand",
                    cylinder(
                        (plate_r * 0.7 * np.cos(a), plate_r * 0.7 * np.sin(a), 0),
                        (plate_r * 0.7 * np.cos(a), plate_r * 0.7 * np.sin(a), z),
                        0.006,
                        8,
                    ),
                )
            )
        top = z + 0.008
    else:  # plate on a turned pedestal
        foot, foot_h = _foot(rng, plate_r * 0.7)
        top = rng.uniform(0.05, 0.15)
        parts = [("stand", foot), ("stand", _turned_stem(rng, foot_h * 0.9, top - 0.008, rng.uniform(0.01, 0.02))),
                 ("stand", cylinder((0, 0, top - 0.008), (0, 0, top), plate_r, 20))]  # fmt: skip
    offsets = [np.zeros(3)] if count == 1 else [
        plate_r * 0.55 * np.array([np.cos(a), np.sin(a), 0]) for a in np.pi / 2 + 2 * np.pi * np.arange(count) / count
    ]  # fmt: skip
    for off in offsets:
        parts += _candle(rng, off + [0, 0, top], cand_r * rng.uniform(0.85, 1.0), rng.uniform(0.06, 0.2))
    attach = np.array([plate_r * 0.97, 0, top - 0.004])
    parts.append(("handle", _side_handle(rng, attach, rng.uniform(0.025, 0.045), thumb_rest=True)))
    return parts


def generate(style: str, rng: np.random.Generator) -> list[tuple[str, trimesh.Trimesh]]:
    """Parts of one candelabrum of ``style`` with parameters drawn from ``rng`` (metres, z up, handle +x)."""
    builders = {"single": _single, "row": _row, "radial": _radial, "pillar": _pillar}
    if style not in builders:
        raise ValueError(f"unknown candelabra style {style!r}; expected one of {STYLES}")
    return builders[style](rng)
