"""Vases: parts ``stand`` (foot or pedestal), ``container`` (the belly), ``head`` (neck and lip, an open
shell) and ``handle``. One smooth revolved profile is cut at the foot and neck heights into the parts.
Metres, z up, the (first) handle on +x.

Styles:
- ``amphora``: a narrow foot, an egg-shaped belly, a long neck, two handles from neck to shoulder.
- ``jug``: a round belly, a short flared neck, one handle; a foot ring in 60% of instances.
- ``plain``: no foot, no handles; cylinders, bottles, bulbs and flared tulips.
- ``footed``: a distinct foot or pedestal, no handles.
- ``urn``: a tall pedestal stand, a wide belly, a wide neck, two ear or loop handles.
"""

from __future__ import annotations

import numpy as np
import trimesh

from .primitives import revolve, smooth_profile, tube

STYLES: tuple[str, ...] = ("amphora", "jug", "plain", "footed", "urn")


def _profile(rng, style: str, height: float) -> tuple[np.ndarray, np.ndarray, float, float]:
    """Outer radius r(z) sampled on z (metres), and the foot and neck heights that cut it into parts."""
    belly = rng.uniform(0.06, 0.13)
    if style == "amphora":
        foot_h, neck_z = rng.uniform(0.05, 0.1), rng.uniform(0.62, 0.72)
        xs = [0, 0.03, foot_h * 0.8, foot_h, 0.4, neck_z - 0.05, neck_z, 0.9, 1.0]
        ys = [0.5, 0.45, 0.2, 0.3, 1.0, 0.55, 0.35, 0.3, 0.42]
    elif style == "jug":
        foot_h, neck_z = (rng.uniform(0.03, 0.06) if rng.random() < 0.6 else 0.0), rng.uniform(0.7, 0.82)
        xs = [0, max(foot_h, 0.01), 0.35, 0.6, neck_z, 0.92, 1.0]
        ys = [0.6, 0.65, 1.0, 0.9, 0.45, 0.45, 0.6]
    elif style == "plain":
        kind = int(rng.integers(0, 4))
        foot_h, neck_z = 0.0, rng.uniform(0.65, 0.88)
        xs = [0, 0.3, 0.6, neck_z, 1.0]
        ys = [[0.8, 0.85, 0.85, 0.8, 0.85], [0.7, 1.0, 0.6, 0.3, 0.3], [0.7, 1.0, 0.75, 0.4, 0.55],
              [0.4, 0.6, 0.8, 0.95, 1.1]][kind]  # fmt: skip
    elif style == "footed":
        foot_h, neck_z = rng.uniform(0.08, 0.25), rng.uniform(0.75, 0.88)
        xs = [0, 0.03, foot_h * 0.5, foot_h, (foot_h + neck_z) / 2, neck_z, 1.0]
        ys = [0.55, 0.5, 0.15, 0.35, 1.0, 0.6, 0.75]
    else:  # urn
        foot_h, neck_z = rng.uniform(0.18, 0.3), rng.uniform(0.72, 0.82)
        xs = [0, 0.04, foot_h * 0.4, foot_h, (foot_h + neck_z) / 2, neck_z, 0.93, 1.0]
        ys = [0.7, 0.6, 0.22, 0.5, 1.0, 0.65, 0.62, 0.8]
    ys = np.asarray(ys, dtype=float) * rng.uniform(0.85, 1.15, size=len(ys))
    z, r = smooth_profile(np.asarray(xs) * height, ys * belly, 24)
    return z, r, foot_h * height, neck_z * height


def _piece(z: np.ndarray, r: np.ndarray, z0: float, z1: float, thick: float | None) -> trimesh.Trimesh:
    """Revolve the part of the profile between heights z0 and z1: closed solid, or an open shell of
    wall ``thick`` (open at the top)."""
    zz = np.concatenate([[z0], z[(z > z0) & (z < z1)], [z1]])
    rr = np.interp(zz, z, r)
    outer = np.column_stack([rr, zz])
    if thick is None:
        return revolve(np.vstack([[0, z0], outer, [0, z1]]), sections=18)
    inner = np.column_stack([np.maximum(rr[::-1] - thick, 0.002), zz[::-1]])
    inner[-1, 1] = z0 + thick
    return revolve(np.vstack([[0, z0], outer, inner, [0, z0 + thick]]), sections=18)


def _handle(rng, z: np.ndarray, r: np.ndarray, z_top: float, z_bottom: float, side: int) -> trimesh.Trimesh:
    top = np.array([side * np.interp(z_top, z, r), 0, z_top])
    bottom = np.array([side * np.interp(z_bottom, z, r), 0, z_bottom])
    reach = max(abs(bottom[0]) - abs(top[0]), 0.0) + rng.uniform(0.015, 0.04)
    t = np.linspace(0, 1, 10)[:, None]
    # Out horizontally from the neck first, then down to the shoulder.
    path = top + (bottom - top) * t**1.5 + np.sin(np.pi * t) ** 0.7 * reach * np.array([side, 0, 0]) * (1 - t * 0.6)
    return tube(path, rng.uniform(0.005, 0.01))


def generate(style: str, rng: np.random.Generator) -> list[tuple[str, trimesh.Trimesh]]:
    """Parts of one vase of ``style`` with parameters drawn from ``rng`` (metres, z up, handle on +x)."""
    if style not in STYLES:
        raise ValueError(f"unknown vase style {style!r}; expected one of {STYLES}")
    height = rng.uniform(0.22, 0.5)
    z, r, foot_z, neck_z = _profile(rng, style, height)
    thick = rng.uniform(0.004, 0.008)
    parts: list[tuple[str, trimesh.Trimesh]] = []
    if foot_z > 0:
        parts.append(("stand", _piece(z, r, 0.0, foot_z, None)))
    parts.append(("container", _piece(z, r, foot_z, neck_z, None)))
    parts.append(("head", _piece(z, r, neck_z, height, thick)))
    sides = {"amphora": [1, -1], "urn": [1, -1], "jug": [1]}.get(style, [])
    for side in sides:
        z_top = neck_z + (height - neck_z) * rng.uniform(0.3, 0.75)
        z_bottom = neck_z - (neck_z - foot_z) * rng.uniform(0.15, 0.45)
        parts.append(("handle", _handle(rng, z, r, z_top, z_bottom, side)))
    return parts
