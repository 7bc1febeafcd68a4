"""Pose and size normalisation of part-labelled meshes into the canonical pose (docs/conventions.md).

Canonical pose: world frame z up (metres), the object standing on z = 0, centred in x/y (bounding-box
centre at the origin), its minimum bounding box aligned to the axes, the class's characteristic part on
the +x side, scaled so the class's size measure equals the requested size.

The up axis is not guessed: procedural meshes are built z up (``up="z"``, the default) and COSEG meshes
are y up (``up="y"``). With the up axis known, the minimum bounding box is found in the horizontal
plane: the minimum-area rectangle of the vertices projected on x/y (``trimesh.bounds.oriented_bounds_2D``),
whose sides become the x and y axes. Of the four turns by multiples of 90 degrees about z that keep the box
aligned, the one that puts the characteristic part's centroid furthest along +x is kept; this removes
the 180-degree (and the 90-degree) ambiguity. For a class whose characteristic part is missing or centred
(a stool without a back, a goblet without a handle) the turn that keeps the box's long side on x is kept.

Classes in :data:`HEADING_BY_PART` (chairs, lamps, candelabra, goblets, vases) have round or square
footprints, whose minimum rectangle does not fix a heading: a round vase with one handle gets a box at
an arbitrary angle to the handle (about 45 degrees for the generated ones). They are then turned by their
characteristic part, seen from the centroid of the rest of the object: a part well off the centre (one
handle, a chair's back, a lamp's overhanging shade) onto +x; a part near the centre with a long axis (two
opposite handles, a candelabrum's handle at its stem) with that axis on x, towards the part's side. A
part that gives neither (a shade right above its stand) leaves the box alignment.
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING

import numpy as np
import trimesh

from service.labels import CLASS_PARTS, FULL_PART_INDEX

if TYPE_CHECKING:
    from training.shapes import PartMesh

#: Typical metric size per class, in metres, of the class's size measure (:data:`SIZE_MEASURE`); the
#: default target for meshes of arbitrary scale (COSEG). The procedural generators build varied realistic
#: sizes around these values themselves (a floor lamp is taller than a desk lamp) and keep them.
CLASS_SIZES: dict[str, float] = {
    "chair": 0.88,
    "lamp": 0.55,
    "candelabra": 0.38,
    "guitar": 1.0,
    "goblet": 0.2,
    "vase": 0.36,
    "iron": 0.27,
    "four_legged": 0.8,
}

#: Which extent :data:`CLASS_SIZES` measures: "height" (z extent) or "length" (longest x/y extent).
SIZE_MEASURE: dict[str, str] = {
    "chair": "height",
    "lamp": "height",
    "candelabra": "height",
    "guitar": "length",
    "goblet": "height",
    "vase": "height",
    "iron": "length",
    "four_legged": "length",
}

#: The part that is turned onto +x in the canonical pose.
CHARACTERISTIC_PART: dict[str, str] = {
    "chair": "back",
    "lamp": "lamp",
    "candelabra": "handle",
    "guitar": "head",
    "goblet": "handle",
    "vase": "handle",
    "iron": "handle",
    "four_legged": "head",
}

#: Classes whose heading is the direction to the characteristic part rather than the bounding box's axis.
HEADING_BY_PART = frozenset({"chair", "lamp", "candelabra", "goblet", "vase"})
#: A characteristic part whose centroid lies this share of the horizontal extent or more from the rest's
#: centroid gives the heading by that offset; a part nearer the centre gives its long axis, when the
#: second moment along it is at least ``_ELONGATION`` times that across it.
_OFF_CENTRE = 0.25
_ELONGATION = 3.0

_AXES = {"x": (1.0, 0.0, 0.0), "y": (0.0, 1.0, 0.0), "z": (0.0, 0.0, 1.0)}

assert set(CLASS_SIZES) == set(SIZE_MEASURE) == set(CHARACTERISTIC_PART) == set(CLASS_PARTS)
assert all(CHARACTERISTIC_PART[c] in CLASS_PARTS[c] for c in CLASS_PARTS)


def up_rotation(up: str) -> np.ndarray:
    """3x3 rotation taking the mesh's up axis (``"x"``, ``"y"``, ``"z"``, optionally with a sign such as
    ``"-y"``) onto world +z."""
    sign, axis = (-1.0, up[1:]) if up.startswith("-") else (1.0, up.lstrip("+"))
    if axis not in _AXES:
        raise ValueError(f"up must be one of x, y, z (optionally signed), got {up!r}")
    if axis == "z":
        return np.eye(3) if sign > 0 else np.diag([1.0, -1.0, -1.0])
    # A proper rotation about the remaining horizontal axis: y -> z is a +90 degree turn about x.
    return trimesh.geometry.align_vectors(sign * np.asarray(_AXES[axis]), _AXES["z"])[:3, :3]


def _part_centroid_xy(vertices: np.ndarray, part_mesh: PartMesh, part: str) -> np.ndarray | None:
    mask = part_mesh.face_parts == FULL_PART_INDEX[f"{part_mesh.class_name}.{part}"]
    if not mask.any():
        return None
    tri = vertices[part_mesh.mesh.faces[mask]]
    area = np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    weights = area if area.sum() > 0 else np.ones(len(tri))
    return (tri.mean(axis=1)[:, :2] * weights[:, None]).sum(0) / weights.sum()


def canonicalize(
    part_mesh: PartMesh, *, up: str = "z", size: float | None = None, keep_scale: bool = False
) -> PartMesh:
    """Return a copy of ``part_mesh`` in the canonical pose (see the module docstring).

    ``up`` names the mesh's up axis; ``size`` (metres) is the wanted value of the class's size measure,
    by default ``CLASS_SIZES[class]``; ``keep_scale=True`` keeps the mesh's own metric size instead (the
    procedural generators already build realistic, varied sizes in metres). Face order and labels are kept.
    """
    name = part_mesh.class_name
    if keep_scale and size is not None:
        raise ValueError("give either size or keep_scale, not both")
    target = CLASS_SIZES[name] if size is None else float(size)
    if not target > 0:
        raise ValueError(f"size must be > 0, got {size}")
    vertices = np.asarray(part_mesh.mesh.vertices, dtype=np.float64) @ up_rotation(up).T
    if len(vertices) < 3:
        raise ValueError("mesh has fewer than 3 vertices")

    # Minimum-area rectangle in the horizontal plane: its sides become the x and y axes.
    to_box, extents = trimesh.bounds.oriented_bounds_2D(vertices[:, :2])
    xy = vertices[:, :2] @ to_box[:2, :2].T + to_box[:2, 2]
    if extents[1] > extents[0]:  # long side on x unless the characteristic part says otherwise
        xy = xy @ np.array([[0.0, -1.0], [1.0, 0.0]]).T
    vertices = np.column_stack([xy, vertices[:, 2]])

    centroid = _part_centroid_xy(vertices, part_mesh, CHARACTERISTIC_PART[name])
    if centroid is not None:
        extent = np.ptp(vertices[:, :2], axis=0).max()
        candidates = np.array([centroid[0], -centroid[1], -centroid[0], centroid[1]])  # x after k * 90 deg
        turns = int(np.argmax(candidates))
        if candidates[turns] > candidates[0] + 1e-3 * extent:
            angle = turns * np.pi / 2
            c, s = np.round(np.cos(angle)), np.round(np.sin(angle))
            vertices[:, :2] = vertices[:, :2] @ np.array([[c, -s], [s, c]]).T

    if name in HEADING_BY_PART:
        _turn_to_part(vertices, part_mesh, CHARACTERISTIC_PART[name])

    low, high = vertices.min(0), vertices.max(0)
    vertices -= np.array([(low[0] + high[0]) / 2, (low[1] + high[1]) / 2, low[2]])
    extent = np.ptp(vertices, axis=0)
    measure = extent[2] if SIZE_MEASURE[name] == "height" else extent[:2].max()
    if measure <= 0:
        raise ValueError(f"degenerate {name} mesh: its {SIZE_MEASURE[name]} is 0")
    if not keep_scale:
        vertices *= target / measure
    mesh = trimesh.Trimesh(vertices, np.asarray(part_mesh.mesh.faces), process=False)
    return dataclasses.replace(part_mesh, mesh=mesh, face_parts=part_mesh.face_parts.copy())


def _turn_to_part(vertices: np.ndarray, part_mesh: PartMesh, part: str) -> None:
    """Turn ``vertices`` (in place) about z onto the heading that ``part`` gives, seen from the centroid of
    the rest of the object (see the module docstring); leave them when it gives none."""
    mask = part_mesh.face_parts == FULL_PART_INDEX[f"{part_mesh.class_name}.{part}"]
    if not mask.any() or mask.all():
        return
    tri = vertices[part_mesh.mesh.faces]
    area = np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1) + 1e-12
    centres = tri.mean(axis=1)[:, :2]
    rest = np.average(centres[~mask], axis=0, weights=area[~mask])
    offsets, weights = centres[mask] - rest, area[mask]
    mean = np.average(offsets, axis=0, weights=weights)
    extent = np.ptp(vertices[:, :2], axis=0).max()
    if np.linalg.norm(mean) >= _OFF_CENTRE * extent:  # one part well off the centre: it is the heading
        heading = mean
    else:  # near the centre (two opposite handles, a handle at the stem): the part's long axis, if it has one
        moments = np.einsum("n,ni,nj->ij", weights, offsets, offsets) / weights.sum()
        values, vectors = np.linalg.eigh(moments)
        if values[1] < _ELONGATION * max(values[0], 0.0):
            return
        heading = vectors[:, 1]
    angle = -np.arctan2(heading[1], heading[0])
    c, s = np.cos(angle), np.sin(angle)
    vertices[:, :2] = vertices[:, :2] @ np.array([[c, -s], [s, c]]).T
    # The part on the +x side of the bounding-box centre (the axis alone leaves 180 degrees open).
    centre_x = (vertices[:, 0].min() + vertices[:, 0].max()) / 2
    if np.average(tri.mean(axis=1)[mask, :2] @ np.array([c, -s]), weights=weights) < centre_x:
        vertices[:, :2] *= -1.0
