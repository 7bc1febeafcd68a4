"""Four-legged animals standing on all fours: parts ``body`` (torso and neck), ``head`` (skull, muzzle,
horns), ``ears``, ``leg`` (four two-segment legs with paws or hooves) and ``tail``. Metres, z up, facing +x.

Styles (sizes are scaled-down real animals so that they fit a table-top / room camera):
- ``dog``: medium body and legs, upright pointed or floppy hanging ears, a raised, curled or hanging tail.
- ``dachshund``: long low body, short legs, long muzzle, big floppy ears.
- ``cat``: small slim body, round head, upright triangular ears, a long thin tail curving up.
- ``horse``: long legs with hooves, a long raised neck, an elongated head pointing down, small pointed
  ears, a thick hanging tail.
- ``cow``: a heavy barrel body on short thick legs, a boxy head with sideways ears and horns, a thin
  hanging tail.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import trimesh

from .primitives import capsule, cone, ellipsoid, rot_y, rot_z, tube

STYLES: tuple[str, ...] = ("dog", "dachshund", "cat", "horse", "cow")

# Per style: body length, body radius (as a fraction of length), leg length / body length,
# neck length / body length, head length / body length; each (low, high).
_PROPORTIONS = {
    "dog": ((0.45, 0.75), (0.17, 0.22), (0.6, 0.85), (0.2, 0.3), (0.3, 0.38)),
    "dachshund": ((0.4, 0.55), (0.14, 0.17), (0.28, 0.38), (0.15, 0.22), (0.3, 0.38)),
    "cat": ((0.3, 0.42), (0.16, 0.2), (0.6, 0.8), (0.1, 0.18), (0.26, 0.32)),
    "horse": ((0.8, 1.1), (0.16, 0.2), (0.85, 1.05), (0.45, 0.6), (0.42, 0.5)),
    "cow": ((0.9, 1.2), (0.22, 0.27), (0.45, 0.6), (0.2, 0.3), (0.35, 0.42)),
}


def _leg(rng, hip: np.ndarray, length: float, radius: float, hoof: bool, stride: float) -> list[trimesh.Trimesh]:
    """Two-segment leg from ``hip`` down to the ground; ``stride`` (radians) swings it along x."""
    foot = hip + length * np.array([np.sin(stride), 0.0, -np.cos(stride)])
    foot[2] = radius * 0.8
    knee = (hip + foot) / 2 + [rng.uniform(-0.2, 0.2) * radius, 0.0, 0.0]
    pieces = [capsule(hip, knee, radius), capsule(knee, foot, radius * rng.uniform(0.6, 0.8))]
    if hoof:
        pieces.append(cone(foot * [1, 1, 0], foot * [1, 1, 0] + [0, 0, radius * 1.6], radius * 0.85, radius * 0.7, 10))
    else:
        pieces.append(
            ellipsoid([radius * 1.3, radius * 0.9, radius * 0.6], foot * [1, 1, 0] + [radius * 0.5, 0, radius * 0.6])
        )
    return pieces


class _Head(NamedTuple):
    """Where the head sits: skull centre (metres), its turn (3x3), the yaw (radians) and the skull radius."""

    centre: np.ndarray
    turn: np.ndarray
    yaw: float
    skull_r: float


def generate(style: str, rng: np.random.Generator) -> list[tuple[str, trimesh.Trimesh]]:
    """Parts of one animal of ``style`` with parameters drawn from ``rng`` (metres, z up, facing +x).

    The sections draw from ``rng`` in a fixed order (torso, legs, neck, head, ears, tail): the same seed
    gives the same vertices.
    """
    if style not in _PROPORTIONS:
        raise ValueError(f"unknown four_legged style {style!r}; expected one of {STYLES}")
    length_r, radius_r, leg_r, neck_r, head_r = _PROPORTIONS[style]
    body_len = rng.uniform(*length_r)
    radius = body_len * rng.uniform(*radius_r)
    leg_len = body_len * rng.uniform(*leg_r)
    body_z = leg_len + radius * 0.6
    parts = [("body", m) for m in _torso(rng, body_len, radius, body_z)]
    parts += [("leg", m) for m in _legs(rng, style, body_len, radius, body_z)]
    neck_top, neck = _neck(rng, style, body_len * rng.uniform(*neck_r), body_len, radius, body_z)
    parts.append(("body", neck))
    head, head_meshes = _head(rng, style, body_len * rng.uniform(*head_r), neck_top)
    parts += [("head", m) for m in head_meshes]
    parts += [("ears", m) for m in _ears(rng, style, head)]
    parts += [("tail", m) for m in _tail(rng, style, body_len, radius, body_z)]
    return parts


def _torso(rng, body_len: float, radius: float, body_z: float) -> list[trimesh.Trimesh]:
    """The torso: a body ellipsoid and a chest ellipsoid in front of it."""
    chest = rng.uniform(0.95, 1.15)  # chest vs hip radius
    torso = [ellipsoid([body_len / 2, radius * rng.uniform(0.85, 1.0), radius], (0, 0, body_z))]
    torso.append(
        ellipsoid(
            [body_len * 0.25, radius * chest * 0.95, radius * chest], (body_len * 0.22, 0, body_z + radius * 0.05)
        )
    )
    return torso


def _legs(rng, style: str, body_len: float, radius: float, body_z: float) -> list[trimesh.Trimesh]:
    """Four legs in a walking pose (front and hind legs swing in opposite phases)."""
    hoof = style in ("horse", "cow")
    leg_radius = radius * (0.22 if hoof or style == "dachshund" else 0.2) * rng.uniform(0.85, 1.15)
    if style == "cow":
        leg_radius *= 1.3
    gait = rng.uniform(0.0, 0.25)  # walking pose: legs swing in opposite phases
    legs = []
    for sx, phase in ((1, 1.0), (-1, -1.0)):
        for sy in (1, -1):
            hip = np.array([sx * body_len * 0.33, sy * radius * 0.55, body_z - radius * 0.3])
            stride = gait * phase * sy * rng.uniform(0.6, 1.0)
            legs += _leg(rng, hip, body_z - radius * 0.3, leg_radius, hoof, stride)
    return legs


def _neck(
    rng, style: str, neck_len: float, body_len: float, radius: float, body_z: float
) -> tuple[np.ndarray, trimesh.Trimesh]:
    """The neck (part of the body) up and forward from the chest: (its top, where the head sits; its mesh)."""
    neck_angle = np.radians({"horse": rng.uniform(45, 65), "cow": rng.uniform(0, 20)}.get(style, rng.uniform(25, 55)))
    neck_base = np.array([body_len * 0.38, 0, body_z + radius * 0.3])
    neck_top = neck_base + neck_len * np.array([np.cos(neck_angle), 0, np.sin(neck_angle)])
    neck_radius = radius * (0.45 if style != "cow" else 0.6)
    return neck_top, capsule(neck_base, neck_top, neck_radius)


def _head(rng, style: str, head_len: float, neck_top: np.ndarray) -> tuple[_Head, list[trimesh.Trimesh]]:
    """The head at the neck's end: skull, muzzle and (cows) horns."""
    pitch = np.radians({"horse": rng.uniform(45, 70), "cow": rng.uniform(20, 45)}.get(style, rng.uniform(-10, 25)))
    yaw = np.radians(rng.uniform(-25, 25))
    turn = rot_z(yaw) @ rot_y(pitch)
    skull_r = head_len * (0.32 if style in ("cat",) else 0.27)
    head_centre = neck_top + turn @ [head_len * 0.2, 0, 0]
    head = [ellipsoid([skull_r * 1.1, skull_r * 0.95, skull_r], head_centre, turn)]
    muzzle_len = head_len * {"cat": 0.25, "dachshund": 0.6, "horse": 0.7}.get(style, 0.45)
    muzzle_r = skull_r * {"horse": 0.6, "cow": 0.8, "cat": 0.55}.get(style, 0.55)
    muzzle_centre = head_centre + turn @ [skull_r * 0.6 + muzzle_len / 2, 0, -skull_r * 0.25]
    head.append(ellipsoid([muzzle_len / 2 + muzzle_r * 0.3, muzzle_r, muzzle_r * 0.85], muzzle_centre, turn))
    if style == "cow":  # horns
        for sy in (1, -1):
            base = head_centre + turn @ [-skull_r * 0.3, sy * skull_r * 0.6, skull_r * 0.7]
            tip = base + rot_z(yaw) @ [0.0, sy * skull_r * 0.9, skull_r * 0.6]
            head.append(cone(base, tip, skull_r * 0.16, 0.0, 8))
    return _Head(head_centre, turn, yaw, skull_r), head


def _ears(rng, style: str, head: _Head) -> list[trimesh.Trimesh]:
    """Two ears: sideways (cow), hanging beside the head (floppy) or upright pointed."""
    skull_r, turn, yaw = head.skull_r, head.turn, head.yaw
    floppy = style == "dachshund" or (style == "dog" and rng.random() < 0.5)
    ear_size = skull_r * {"cat": 0.7, "horse": 0.55, "cow": 0.6, "dachshund": 1.3}.get(style, rng.uniform(0.6, 1.0))
    ears = []
    for sy in (1, -1):
        root = head.centre + turn @ [-skull_r * 0.35, sy * skull_r * 0.55, skull_r * 0.75]
        if style == "cow":  # sideways
            centre = root + rot_z(yaw) @ [0, sy * ear_size * 0.8, -skull_r * 0.4]
            ears.append(ellipsoid([ear_size * 0.3, ear_size, ear_size * 0.15], centre, rot_z(yaw)))
        elif floppy:  # hanging down beside the head
            hang = root + rot_z(yaw) @ [0, sy * skull_r * 0.3, -ear_size * 0.6]
            ears.append(ellipsoid([ear_size * 0.4, ear_size * 0.12, ear_size * 0.7], hang, rot_z(yaw)))
        else:  # upright pointed
            tip = root + rot_z(yaw) @ [-ear_size * 0.1, sy * ear_size * 0.25, ear_size]
            ears.append(cone(root, tip, ear_size * 0.4, 0.0, 8))
    return ears


def _tail(rng, style: str, body_len: float, radius: float, body_z: float) -> list[trimesh.Trimesh]:
    """The tail from the rump: hanging (horse, cow, with a tuft) or raised and curled."""
    rump = np.array([-body_len * 0.48, 0, body_z + radius * 0.3])
    tail_range = {"cat": (0.7, 0.95), "horse": (0.45, 0.6), "cow": (0.5, 0.65), "dachshund": (0.35, 0.5)}
    tail_len = body_len * rng.uniform(*tail_range.get(style, (0.3, 0.6)))
    t = np.linspace(0, 1, 8)
    if style in ("horse", "cow"):  # hanging
        swing = rng.uniform(0.15, 0.4)
        pts = np.column_stack([-tail_len * swing * np.sin(t * 1.2), 0 * t, -tail_len * t * 0.95])
    else:
        curl = rng.uniform(-0.6, 1.6) if style != "cat" else rng.uniform(0.6, 1.8)
        angle = np.radians(rng.uniform(10, 50)) + curl * t
        step = tail_len / (len(t) - 1)
        pts = np.cumsum(np.column_stack([-np.cos(angle) * step, 0 * t, np.sin(angle) * step]), axis=0) - [
            -np.cos(angle[0]) * step,
            0,
            np.sin(angle[0]) * step,
        ]
    pts = pts @ rot_z(np.radians(rng.uniform(-20, 20))).T + rump
    pts[:, 2] = np.maximum(pts[:, 2], radius * 0.2)
    tail_r = radius * {"horse": 0.16, "cat": 0.09}.get(style, 0.08)
    tail = [tube(pts, tail_r)]
    if style in ("horse", "cow"):
        tail.append(ellipsoid([tail_r * 1.5, tail_r * 1.5, tail_len * 0.18], pts[-2] + [0, 0, tail_len * 0.05]))
    return tail
