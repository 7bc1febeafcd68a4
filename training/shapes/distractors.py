"""Distractors and tables: procedural meshes of things that are none of the 8 classes (answer ``unknown``).

Kinds (:data:`KINDS`), several styles each, metres, z up, standing on z = 0, centred on the z axis in
x/y (no canonical heading: their rotation label is that of the pose they are built in):

- ``box`` (cube, flat parcel, tall carton, lidded), ``book`` (closed, stack, standing), ``can`` (soda,
  tin, tall), ``cylinder`` (jar with lid, tube, roll lying on its side), ``bottle`` (wine, water,
  square-shouldered), ``bowl`` (round, flared, footed), ``cup`` (tumbler, tapered, teacup with a handle),
  ``mug`` (straight, barrel, tapered; with a handle, or a travel mug without), ``ball`` (sphere,
  ellipsoid), ``bucket`` (plain, with a bail handle), ``side_table`` (square, round, tripod),
  ``shelf`` (bookcase, cube shelf with a back), and
- ``table``: rectangular and round tops on legs, pedestal tables; heights 0.4-0.9 m. Tables are support
  surfaces (``training.rooms`` puts things on their tops) and objects in their own right.

Cups, mugs and bowls with and without handles are the near-twins of goblets and vases. Every face
carries one part label, :data:`UNKNOWN_PART` (= ``len(FULL_PARTS)``, one past the 28 full parts): a
distractor's parts are all ``unknown`` (tables too: top and legs are not told apart).

``catalogue(kind, n)`` lists a fixed set of instances (style + seed, styles dealt in shuffled rounds as
for the 8 classes); ``build(spec)`` makes the mesh. Instance ids read ``unknown/<kind>/<index>``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import trimesh

from service.labels import FULL_PARTS, UNKNOWN

from .primitives import arc, box, cylinder, ellipsoid, merge, revolve, rot_y, rotated, tube

#: Full-part index of every distractor face (one past ``FULL_PARTS``); part image value ``UNKNOWN_PART + 1``.
UNKNOWN_PART = len(FULL_PARTS)

STYLES: dict[str, tuple[str, ...]] = {
    "box": ("cube", "parcel", "carton", "lidded"),
    "book": ("closed", "stack", "standing"),
    "can": ("soda", "tin", "tall"),
    "cylinder": ("jar", "tube", "roll"),
    "bottle": ("wine", "water", "square"),
    "bowl": ("round", "flared", "footed"),
    "cup": ("tumbler", "tapered", "teacup"),
    "mug": ("straight", "barrel", "tapered", "travel"),
    "ball": ("sphere", "ellipsoid"),
    "bucket": ("plain", "bail"),
    "side_table": ("square", "round", "tripod"),
    "shelf": ("bookcase", "cube"),
    "table": ("rect_legs", "round_legs", "pedestal"),
}
KINDS: tuple[str, ...] = tuple(STYLES)
#: Kinds that stand on the floor only (too big for a table top).
FLOOR_KINDS = frozenset({"bucket", "side_table", "shelf", "table"})


@dataclass(frozen=True)
class DistractorSpec:
    """One catalogue entry of a distractor kind."""

    kind: str
    index: int
    style: str
    seed: int
    class_name: str = UNKNOWN

    @property
    def instance_id(self) -> str:
        return f"{UNKNOWN}/{self.kind}/{self.index:03d}"


@dataclass
class DistractorMesh:
    """A distractor's mesh (metres, z up, on z = 0, centred in x/y), every face labelled :data:`UNKNOWN_PART`.

    ``top``: for tables, the support surface: ``("rect", height, half_x, half_y)`` or
    ``("round", height, radius, radius)`` in metres; None for other kinds.
    """

    mesh: trimesh.Trimesh
    face_parts: np.ndarray
    kind: str
    class_name: str = UNKNOWN
    top: tuple[str, float, float, float] | None = None


# --------------------------------------------------------------------------- shells and small helpers


def _shell(r_bottom: float, r_top: float, height: float, wall: float, belly: float = 0.0, n: int = 6) -> np.ndarray:
    """(radius, height) profile of an open container: outer wall up, lip, inner wall down (revolve it)."""
    z = np.linspace(0.0, height, n)
    r = r_bottom + (r_top - r_bottom) * z / height + belly * np.sin(np.pi * z / height)
    outer = np.column_stack([r, z])
    inner = np.column_stack([np.maximum(r - wall, 1e-3), np.maximum(z, wall)])[::-1]
    return np.vstack([[0.0, 0.0], outer, inner, [0.0, wall]])


def _side_handle(radius: float, z0: float, z1: float, thickness: float, reach: float) -> trimesh.Trimesh:
    """A C-shaped handle on the +x side of a body of ``radius``, from height z0 to z1."""
    centre = (radius - 0.3 * thickness, 0.0, (z0 + z1) / 2)
    points = arc(centre, (z1 - z0) / 2, -np.pi / 2, np.pi / 2, 9, plane="xz")
    points[:, 0] = centre[0] + (points[:, 0] - centre[0]) * reach / ((z1 - z0) / 2)
    return tube(points, thickness / 2, sections=6)


def _box(rng, style: str) -> list[trimesh.Trimesh]:
    if style == "cube":
        s = rng.uniform(0.08, 0.35)
        size = s * rng.uniform(0.85, 1.15, 3)
    elif style == "parcel":
        size = np.array([rng.uniform(0.2, 0.5), rng.uniform(0.15, 0.35), rng.uniform(0.05, 0.15)])
    elif style == "carton":
        size = np.array([rng.uniform(0.12, 0.3), rng.uniform(0.05, 0.1), rng.uniform(0.2, 0.38)])
    else:  # lidded: a box with a slightly larger lid slab
        size = np.array([rng.uniform(0.15, 0.4), rng.uniform(0.12, 0.3), rng.uniform(0.08, 0.25)])
        lid = rng.uniform(0.02, 0.05)
        return [box(size, (0, 0, size[2] / 2)), box([size[0] * 1.04, size[1] * 1.04, lid], (0, 0, size[2] + lid / 2))]
    return [box(size, (0, 0, size[2] / 2))]


def _book(rng, style: str) -> list[trimesh.Trimesh]:
    def one(z: float, shift: tuple[float, float], turn: float) -> tuple[trimesh.Trimesh, float]:
        w, d, t = rng.uniform(0.13, 0.3), rng.uniform(0.1, 0.22), rng.uniform(0.012, 0.06)
        cover = box([w, d, t], (0, 0, t / 2))
        pages = box([w * 0.97, d * 0.94, t * 0.8], (0.01 * w, 0, t / 2))
        mesh = rotated(merge([cover, pages]), _rz(turn))
        return trimesh.Trimesh(mesh.vertices + [shift[0], shift[1], z], mesh.faces, process=False), t

    if style == "standing":
        mesh, _ = one(0.0, (0.0, 0.0), 0.0)
        upright = rotated(mesh, rot_y(np.pi / 2))
        v = upright.vertices - [0, 0, upright.vertices[:, 2].min()]
        return [trimesh.Trimesh(v, upright.faces, process=False)]
    count = 1 if style == "closed" else int(rng.integers(2, 5))
    meshes, z = [], 0.0
    for _ in range(count):
        mesh, t = one(z, tuple(rng.uniform(-0.02, 0.02, 2)), rng.uniform(-0.3, 0.3) if count > 1 else 0.0)
        meshes.append(mesh)
        z += t
    return meshes


def _rz(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _can(rng, style: str) -> list[trimesh.Trimesh]:
    r, h = {"soda": ((0.03, 0.035), (0.1, 0.13)), "tin": ((0.04, 0.06), (0.05, 0.1)), "tall": ((0.025, 0.035),
            (0.14, 0.2))}[style]  # fmt: skip
    r, h = rng.uniform(*r), rng.uniform(*h)
    rim = 0.004
    profile = [[0, 0], [r * 0.9, 0], [r, rim * 2], [r, h - rim * 2], [r * 0.92, h], [0, h]]
    return [revolve(np.asarray(profile))]


def _cylinder(rng, style: str) -> list[trimesh.Trimesh]:
    if style == "jar":
        r, h = rng.uniform(0.03, 0.08), rng.uniform(0.08, 0.2)
        lid = rng.uniform(0.015, 0.03)
        return [cylinder((0, 0, 0), (0, 0, h), r), cylinder((0, 0, h), (0, 0, h + lid), r * 1.05)]
    if style == "tube":
        r, h = rng.uniform(0.02, 0.1), rng.uniform(0.1, 0.4)
        return [cylinder((0, 0, 0), (0, 0, h), r, sections=16)]
    r, length = rng.uniform(0.04, 0.08), rng.uniform(0.12, 0.3)  # a roll lying on its side
    return [cylinder((-length / 2, 0, r), (length / 2, 0, r), r, sections=16)]


def _bottle(rng, style: str) -> list[trimesh.Trimesh]:
    r, h = rng.uniform(0.03, 0.05), rng.uniform(0.18, 0.34)
    neck_r = r * rng.uniform(0.28, 0.4)
    if style == "wine":
        shoulder, neck = 0.6, 0.78
    elif style == "water":
        shoulder, neck = 0.72, 0.85
    else:
        shoulder, neck = 0.8, 0.86
    profile = [[0, 0], [r, 0.0], [r, shoulder * h], [neck_r, neck * h], [neck_r, h], [0, h]]
    sections = 4 if style == "square" else 16
    return [revolve(np.asarray(profile), sections=sections)]


def _bowl(rng, style: str) -> list[trimesh.Trimesh]:
    r, h = rng.uniform(0.06, 0.15), rng.uniform(0.04, 0.1)
    wall = 0.006
    if style == "round":
        t = np.linspace(0.0, np.pi / 2, 6)
        outer = np.column_stack([r * 0.4 + r * 0.6 * np.sin(t), h * (1 - np.cos(t))])
        inner = np.column_stack([np.maximum(outer[:, 0] - wall, 1e-3), np.maximum(outer[:, 1], wall)])[::-1]
        return [revolve(np.vstack([[0, 0], outer, inner, [0, wall]]))]
    if style == "flared":
        return [revolve(_shell(r * 0.45, r, h, wall))]
    foot = rng.uniform(0.01, 0.025)
    body = revolve(_shell(r * 0.5, r, h, wall) + [0.0, foot])
    return [cylinder((0, 0, 0), (0, 0, foot), r * 0.35, sections=16), body]


def _cup(rng, style: str) -> list[trimesh.Trimesh]:
    r, h = rng.uniform(0.03, 0.05), rng.uniform(0.06, 0.12)
    if style == "tumbler":
        return [revolve(_shell(r * 0.9, r, h, 0.004))]
    if style == "tapered":
        return [revolve(_shell(r * 0.65, r, h, 0.004))]
    h = min(h, r * 1.6)  # teacup: low, wide, handle
    body = revolve(_shell(r * 0.6, r * 1.1, h, 0.004, belly=0.15 * r))
    return [body, _side_handle(r * 1.05, h * 0.25, h * 0.85, 0.008, r * 0.5)]


def _mug(rng, style: str) -> list[trimesh.Trimesh]:
    r, h = rng.uniform(0.035, 0.05), rng.uniform(0.08, 0.12)
    if style == "travel":
        h = rng.uniform(0.15, 0.2)
        return [revolve(_shell(r * 0.8, r, h, 0.005)), cylinder((0, 0, h), (0, 0, h + 0.02), r * 1.02, sections=16)]
    taper, belly = {"straight": (1.0, 0.0), "barrel": (1.0, 0.12 * r), "tapered": (0.82, 0.0)}[style]
    body = revolve(_shell(r * taper, r, h, 0.005, belly=belly))
    return [body, _side_handle(r, h * 0.15, h * 0.85, rng.uniform(0.008, 0.014), r * rng.uniform(0.55, 0.8))]


def _ball(rng, style: str) -> list[trimesh.Trimesh]:
    r = rng.uniform(0.03, 0.15)
    radii = (r, r, r) if style == "sphere" else (r * 1.5, r, r)
    return [ellipsoid(radii, (0, 0, radii[2]))]


def _bucket(rng, style: str) -> list[trimesh.Trimesh]:
    r, h = rng.uniform(0.1, 0.17), rng.uniform(0.2, 0.34)
    body = revolve(_shell(r * 0.78, r, h, 0.008), sections=20)
    if style == "plain":
        return [body]
    bail = arc((0, 0, h), r * 0.98, 0.0, np.pi, 12, plane="xz")
    bail[:, 2] = h + (bail[:, 2] - h) * rng.uniform(0.5, 0.9)
    return [body, tube(bail, 0.004, sections=6)]


def _legs(corners: list[tuple[float, float]], height: float, radius: float, square: bool) -> list[trimesh.Trimesh]:
    if square:
        return [box([2 * radius, 2 * radius, height], (x, y, height / 2)) for x, y in corners]
    return [cylinder((x, y, 0), (x, y, height), radius, sections=8) for x, y in corners]


def _side_table(rng, style: str) -> list[trimesh.Trimesh]:
    h, t = rng.uniform(0.4, 0.6), rng.uniform(0.02, 0.04)
    leg = rng.uniform(0.015, 0.025)
    if style == "square":
        s = rng.uniform(0.3, 0.5)
        top = box([s, s, t], (0, 0, h - t / 2))
        c = s / 2 - leg * 1.5
        shelf = box([s * 0.9, s * 0.9, t * 0.7], (0, 0, h * rng.uniform(0.2, 0.4)))
        return [top, shelf, *_legs([(x, y) for x in (-c, c) for y in (-c, c)], h - t, leg, True)]
    r = rng.uniform(0.18, 0.28)
    top = cylinder((0, 0, h - t), (0, 0, h), r, sections=20)
    n = 3 if style == "tripod" else 4
    angles = np.arange(n) * 2 * np.pi / n + rng.uniform(0, np.pi)
    spread = 1.15 if style == "tripod" else 0.75
    legs = [
        cylinder((r * spread * np.cos(a), r * spread * np.sin(a), 0), (r * 0.6 * np.cos(a), r * 0.6 * np.sin(a), h - t),
                 leg, sections=8) for a in angles
    ]  # fmt: skip
    return [top, *legs]


def _shelf(rng, style: str) -> list[trimesh.Trimesh]:
    w, d, h = rng.uniform(0.4, 1.0), rng.uniform(0.25, 0.4), rng.uniform(0.6, 1.8)
    t = rng.uniform(0.015, 0.03)
    parts = [box([t, d, h], (x, 0, h / 2)) for x in (-w / 2 + t / 2, w / 2 - t / 2)]
    n = int(rng.integers(2, 6))
    for z in np.linspace(t / 2, h - t / 2, n + 1):
        parts.append(box([w - 2 * t, d, t], (0, 0, z)))
    if style == "cube":
        parts.append(box([w, t, h], (0, d / 2 - t / 2, h / 2)))
        parts.append(box([t, d, h - 2 * t], (0, 0, h / 2)))
    return parts


def _table(rng, style: str) -> tuple[list[trimesh.Trimesh], tuple[str, float, float, float]]:
    h, t = rng.uniform(0.4, 0.9), rng.uniform(0.02, 0.05)
    leg = rng.uniform(0.02, 0.04)
    if style == "rect_legs":
        hx, hy = rng.uniform(0.3, 0.8), rng.uniform(0.25, 0.45)
        parts = [box([2 * hx, 2 * hy, t], (0, 0, h - t / 2))]
        inset = rng.uniform(0.03, 0.1)
        corners = [(sx * (hx - inset), sy * (hy - inset)) for sx in (-1, 1) for sy in (-1, 1)]
        parts += _legs(corners, h - t, leg, bool(rng.random() < 0.5))
        if rng.random() < 0.5:  # apron under the top
            parts.append(box([2 * (hx - inset), 2 * (hy - inset), 0.06], (0, 0, h - t - 0.03)))
        return parts, ("rect", h, hx, hy)
    r = rng.uniform(0.3, 0.6)
    top = cylinder((0, 0, h - t), (0, 0, h), r, sections=24)
    if style == "round_legs":
        n = int(rng.integers(3, 5))
        angles = np.arange(n) * 2 * np.pi / n
        c = r * rng.uniform(0.55, 0.8)
        return [top, *_legs([(c * np.cos(a), c * np.sin(a)) for a in angles], h - t, leg, False)], ("round", h, r, r)
    column = cylinder((0, 0, 0.03), (0, 0, h - t), rng.uniform(0.03, 0.07), sections=12)
    base = cylinder((0, 0, 0), (0, 0, 0.03), r * rng.uniform(0.45, 0.65), sections=20)
    return [top, column, base], ("round", h, r, r)


_GENERATORS: dict[str, Callable] = {
    "box": _box,
    "book": _book,
    "can": _can,
    "cylinder": _cylinder,
    "bottle": _bottle,
    "bowl": _bowl,
    "cup": _cup,
    "mug": _mug,
    "ball": _ball,
    "bucket": _bucket,
    "side_table": _side_table,
    "shelf": _shelf,
}
assert set(_GENERATORS) | {"table"} == set(KINDS)


def _instance_seed(kind: str, index: int) -> int:
    return int(np.random.SeedSequence([100 + KINDS.index(kind), index, 20170227]).generate_state(1)[0])


def catalogue(kind: str, n: int = 60) -> list[DistractorSpec]:
    """The first ``n`` instances of ``kind``: fixed, styles dealt in rounds shuffled per round."""
    if kind not in STYLES:
        raise ValueError(f"unknown distractor kind {kind!r}; expected one of {KINDS}")
    if n < 0:
        raise ValueError(f"n must be >= 0, got {n}")
    names = STYLES[kind]
    rng = np.random.default_rng([100 + KINDS.index(kind), 7])
    order: list[str] = []
    while len(order) < n:
        order += [names[i] for i in rng.permutation(len(names))]
    return [DistractorSpec(kind, i, order[i], _instance_seed(kind, i)) for i in range(n)]


def build(spec: DistractorSpec) -> DistractorMesh:
    """The mesh of ``spec``: standing on z = 0, centred in x/y, every face :data:`UNKNOWN_PART`."""
    if spec.kind not in STYLES or spec.style not in STYLES[spec.kind]:
        raise ValueError(f"unknown distractor {spec.kind!r} style {spec.style!r}")
    rng = np.random.default_rng(spec.seed)
    top = None
    if spec.kind == "table":
        parts, top = _table(rng, spec.style)
    else:
        parts = _GENERATORS[spec.kind](rng, spec.style)
    mesh = merge(parts)
    lo, hi = mesh.bounds
    shift = np.array([-(lo[0] + hi[0]) / 2, -(lo[1] + hi[1]) / 2, -lo[2]])
    mesh = trimesh.Trimesh(np.asarray(mesh.vertices) + shift, mesh.faces, process=False)
    faces = np.full(len(mesh.faces), UNKNOWN_PART, dtype=np.int64)
    return DistractorMesh(mesh=mesh, face_parts=faces, kind=spec.kind, top=top)
