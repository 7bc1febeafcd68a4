"""Goblets: parts ``stand`` (foot and stem), ``container`` (the bowl, a thin open shell) and ``handle``.
Metres, z up, the (first) handle on +x.

Styles:
- ``wine``: tall stem, tulip or round bowl, no handle.
- ``chalice``: short turned stem with a knob, wide bowl, two ear handles on the bowl.
- ``trophy``: a stepped plinth, short stem, deep cup with two large loop handles.
- ``tankard``: low foot and stem, a tall straight-ish cup, one handle.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import trimesh

from .primitives import revolve, smooth_profile, tube

STYLES: tuple[str, ...] = ("wine", "chalice", "trophy", "tankard")


def _bowl(
    rng, z0: float, height: float, r_base: float, r_belly: float, r_rim: float
) -> tuple[trimesh.Trimesh, Callable[[float], float]]:
    """An open bowl shell from z0 (closed bottom) to the rim at z0 + height; also returns r(z) of its outside."""
    xs = [0.0, 0.15, 0.55, 1.0]
    ys = [r_base, r_base + (r_belly - r_base) * 0.7, r_belly, r_rim]
    t, r = smooth_profile(xs, ys, 10)
    thick = rng.uniform(0.002, 0.004)
    outer = np.column_stack([r, z0 + t * height])
    inner = np.column_stack([np.maximum(r[::-1] - thick, 0.0), z0 + thick + t[::-1] * (height - thick)])
    profile = np.vstack([[0, z0], outer, inner, [0, z0 + thick]])

    def radius_at(z: float) -> float:
        return float(np.interp((z - z0) / height, t, r))

    return revolve(profile, sections=20), radius_at


def _foot_and_stem(rng, foot_r: float, stem_h: float, stem_r: float, knob: bool) -> trimesh.Trimesh:
    foot_h = rng.uniform(0.004, 0.012)
    profile = [[0, 0], [foot_r, 0], [foot_r * 0.95, foot_h], [stem_r * 1.8, foot_h + stem_h * 0.12]]
    if knob:
        k = rng.uniform(0.35, 0.7)
        profile += [[stem_r, foot_h + stem_h * (k - 0.12)], [stem_r * 2.2, foot_h + stem_h * k],
                    [stem_r, foot_h + stem_h * (k + 0.12)]]  # fmt: skip
    profile += [[stem_r, foot_h + stem_h * 0.9], [stem_r * 1.6, foot_h + stem_h], [0, foot_h + stem_h]]
    return revolve(np.array(profile), sections=18)


def _handle(rng, top: np.ndarray, bottom: np.ndarray, reach: float, side: int) -> trimesh.Trimesh:
    """A loop handle in the x-z plane from ``top`` to ``bottom`` bulging ``reach`` beyond them to ``side``."""
    t = np.linspace(0, 1, 9)[:, None]
    chord = top + (bottom - top) * t
    bulge = np.sin(np.pi * t) ** 0.8 * reach * np.array([side, 0, 0])
    return tube(chord + bulge, rng.uniform(0.003, 0.006))


def generate(style: str, rng: np.random.Generator) -> list[tuple[str, trimesh.Trimesh]]:
    """Parts of one goblet of ``style`` with parameters drawn from ``rng`` (metres, z up, handle on +x)."""
    if style not in STYLES:
        raise ValueError(f"unknown goblet style {style!r}; expected one of {STYLES}")
    parts: list[tuple[str, trimesh.Trimesh]] = []
    if style == "wine":
        stem_h, bowl_h = rng.uniform(0.06, 0.12), rng.uniform(0.07, 0.11)
        belly = rng.uniform(0.035, 0.05)
        radii = (rng.uniform(0.004, 0.01), belly, belly * rng.uniform(0.65, 1.05))
        foot_r, stem_r, knob = rng.uniform(0.03, 0.045), rng.uniform(0.003, 0.006), rng.random() < 0.3
    elif style == "chalice":
        stem_h, bowl_h = rng.uniform(0.04, 0.08), rng.uniform(0.05, 0.09)
        belly = rng.uniform(0.045, 0.065)
        radii = (rng.uniform(0.01, 0.02), belly, belly * rng.uniform(1.0, 1.15))
        foot_r, stem_r, knob = rng.uniform(0.035, 0.05), rng.uniform(0.005, 0.01), True
    elif style == "trophy":
        stem_h, bowl_h = rng.uniform(0.03, 0.06), rng.uniform(0.08, 0.14)
        belly = rng.uniform(0.045, 0.07)
        radii = (rng.uniform(0.01, 0.02), belly, belly * rng.uniform(1.0, 1.25))
        foot_r, stem_r, knob = rng.uniform(0.035, 0.055), rng.uniform(0.006, 0.012), rng.random() < 0.6
    else:  # tankard
        stem_h, bowl_h = rng.uniform(0.015, 0.04), rng.uniform(0.1, 0.15)
        belly = rng.uniform(0.035, 0.05)
        radii = (belly * rng.uniform(0.6, 0.85), belly, belly * rng.uniform(0.9, 1.1))
        foot_r, stem_r, knob = belly * rng.uniform(0.9, 1.2), belly * rng.uniform(0.4, 0.6), False
    base_z = 0.0
    if style == "trophy":  # stepped plinth
        steps = int(rng.integers(1, 3))
        plinth = []
        for k in range(steps):
            r = foot_r * (1.4 - 0.3 * k)
            plinth += [[r, base_z], [r, base_z + 0.015]]
            base_z += 0.015
        parts.append(("stand", revolve(np.array([[0, 0], *plinth, [0, base_z]]), sections=4)))
    stand = _foot_and_stem(rng, foot_r, stem_h, stem_r, knob).apply_translation((0, 0, base_z))
    parts.append(("stand", stand))
    z0 = float(stand.vertices[:, 2].max()) - 0.002
    bowl, radius_at = _bowl(rng, z0, bowl_h, *radii)
    parts.append(("container", bowl))
    if style == "wine":
        return parts
    sides = [1] if style == "tankard" else [1, -1]
    for side in sides:
        if style == "chalice":  # small ear handles
            zt, zb, reach = z0 + bowl_h * 0.8, z0 + bowl_h * 0.35, rng.uniform(0.015, 0.03)
        elif style == "trophy":  # big loops from the rim
            zt, zb, reach = z0 + bowl_h * 0.95, z0 + bowl_h * 0.2, rng.uniform(0.03, 0.06)
        else:
            zt, zb, reach = z0 + bowl_h * 0.85, z0 + bowl_h * 0.15, rng.uniform(0.025, 0.045)
        top = np.array([side * radius_at(zt), 0, zt])
        bottom = np.array([side * radius_at(zb), 0, zb])
        parts.append(("handle", _handle(rng, top, bottom, reach, side)))
    return parts
