"""Small mesh-building helpers shared by the per-class shape generators.

All lengths are metres, all meshes are in the object's world frame (z up, ground at z = 0),
angles are radians unless a name says ``deg``. Helpers build light meshes (a few hundred faces
at most each) because every generated object is ray-cast thousands of times.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from functools import cache

import numpy as np
import trimesh

#: Faces around a revolved or cylindrical surface; low enough to keep objects light.
SECTIONS = 16


def _mesh(vertices: np.ndarray, faces: np.ndarray) -> trimesh.Trimesh:
    return trimesh.Trimesh(np.asarray(vertices, dtype=np.float64), np.asarray(faces, dtype=np.int64), process=False)


def box(size: Sequence[float], center: Sequence[float]) -> trimesh.Trimesh:
    """Axis-aligned box of extents ``size`` (x, y, z) centred at ``center``."""
    corners = np.array([[x, y, z] for x in (-0.5, 0.5) for y in (-0.5, 0.5) for z in (-0.5, 0.5)])
    faces = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                      [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])  # fmt: skip
    return _mesh(corners * np.asarray(size, dtype=float) + np.asarray(center, dtype=float), faces)


def _axis_rotation(direction: np.ndarray) -> np.ndarray:
    """3x3 rotation taking +z onto the unit vector ``direction`` (Rodrigues; exact for +-z)."""
    z = np.array([0.0, 0.0, 1.0])
    c = float(direction @ z)
    if c > 1 - 1e-12:
        return np.eye(3)
    if c < -1 + 1e-12:
        return np.diag([1.0, -1.0, -1.0])
    v = np.cross(z, direction)
    k = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + k + k @ k / (1 + c)


def _along(vertices: np.ndarray, faces: np.ndarray, p0, p1) -> trimesh.Trimesh:
    """Place geometry built along +z (centred at the origin) on the segment p0 -> p1."""
    a, b = np.asarray(p0, dtype=float), np.asarray(p1, dtype=float)
    direction = b - a
    length = np.linalg.norm(direction)
    if length <= 0:
        raise ValueError("segment end points coincide")
    return _mesh(vertices @ _axis_rotation(direction / length).T + (a + b) / 2, faces)


def _revolve_arrays(profile: np.ndarray, sections: int) -> tuple[np.ndarray, np.ndarray]:
    """Vertices and faces of the surface sweeping the (radius, height) polyline about +z; points on the
    axis become single vertices. Faces point outwards for a profile running bottom -> out -> up."""
    n = len(profile)
    angles = np.linspace(0.0, 2 * np.pi, sections, endpoint=False)
    vertices = np.stack(
        [np.outer(profile[:, 0], np.cos(angles)), np.outer(profile[:, 0], np.sin(angles)),
         np.repeat(profile[:, 1:2], sections, axis=1)], axis=-1,
    ).reshape(-1, 3)  # fmt: skip
    index = np.arange(n * sections).reshape(n, sections)
    on_axis = profile[:, 0] <= 1e-12
    index[on_axis] = index[on_axis, :1]
    j = np.arange(sections)
    k = (j + 1) % sections
    a, b, c, d = index[:-1, j], index[:-1, k], index[1:, k], index[1:, j]
    faces = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    faces = faces[(faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 0] != faces[:, 2])]
    used, faces = np.unique(faces, return_inverse=True)
    return vertices[used], faces.reshape(-1, 3)


def revolve(profile_rz: np.ndarray, sections: int = SECTIONS, center: Sequence[float] = (0, 0, 0)) -> trimesh.Trimesh:
    """Surface of revolution about the vertical axis through ``center``.

    ``profile_rz`` is an (N, 2) polyline of (radius, height) points running bottom -> out -> up; start
    and end it at radius 0 for a closed solid, or let it turn back on itself (outer wall up, inner wall
    down) for a shell.
    """
    profile = np.asarray(profile_rz, dtype=float)
    if profile.ndim != 2 or profile.shape[1] != 2 or len(profile) < 2:
        raise ValueError("profile_rz must be an (N, 2) array of (radius, height) with N >= 2")
    if np.any(profile[:, 0] < 0):
        raise ValueError("profile radii must be >= 0")
    vertices, faces = _revolve_arrays(profile, sections)
    return _mesh(vertices + np.asarray(center, dtype=float), faces)


def cylinder(p0: Sequence[float], p1: Sequence[float], radius: float, sections: int = 12) -> trimesh.Trimesh:
    """Closed cylinder of ``radius`` with its axis from point ``p0`` to point ``p1``."""
    return cone(p0, p1, radius, radius, sections)


def cone(p0: Sequence[float], p1: Sequence[float], r0: float, r1: float, sections: int = 12) -> trimesh.Trimesh:
    """Closed truncated cone from ``p0`` (radius ``r0``) to ``p1`` (radius ``r1``); a radius may be 0."""
    h = float(np.linalg.norm(np.asarray(p1, dtype=float) - np.asarray(p0, dtype=float))) / 2
    profile = np.array([[0.0, -h], [r0, -h], [r1, h], [0.0, h]])
    return _along(*_revolve_arrays(profile, sections), p0, p1)


def capsule(p0: Sequence[float], p1: Sequence[float], radius: float, sections: int = 10) -> trimesh.Trimesh:
    """Capsule (cylinder with hemispherical ends) of ``radius`` between points ``p0`` and ``p1``."""
    h = float(np.linalg.norm(np.asarray(p1, dtype=float) - np.asarray(p0, dtype=float))) / 2
    t = np.linspace(-np.pi / 2, 0.0, 4)
    bottom = np.column_stack([radius * np.cos(t), -h + radius * np.sin(t)])
    top = np.column_stack([radius * np.cos(t[::-1]), h - radius * np.sin(t[::-1])])
    return _along(*_revolve_arrays(np.vstack([bottom, top]), sections), p0, p1)


@cache
def _unit_sphere(subdivisions: int) -> tuple[np.ndarray, np.ndarray]:
    sphere = trimesh.creation.icosphere(subdivisions=subdivisions)
    return np.array(sphere.vertices), np.array(sphere.faces)


def ellipsoid(radii: Sequence[float], center: Sequence[float], rotation: np.ndarray | None = None) -> trimesh.Trimesh:
    """Ellipsoid with semi-axes ``radii`` (x, y, z), optionally rotated by the 3x3 ``rotation``, at ``center``.
    Small ones (largest semi-axis under 4 cm) get a coarser sphere (80 instead of 320 faces)."""
    vertices, faces = _unit_sphere(1 if max(radii) < 0.04 else 2)
    vertices = vertices * np.asarray(radii, dtype=float)
    if rotation is not None:
        vertices = vertices @ np.asarray(rotation).T
    return _mesh(vertices + np.asarray(center, dtype=float), faces)


def tube(points: np.ndarray, radius: float, sections: int = 8) -> trimesh.Trimesh:
    """A bent rod of ``radius`` swept along the polyline ``points`` (N, 3), capped at both ends; the
    cross-section frame is carried along the path (so it does not twist). For handles, arms, tails."""
    pts = np.asarray(points, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) < 2:
        raise ValueError("tube needs an (N >= 2, 3) polyline")
    segments = np.diff(pts, axis=0)
    segments /= np.linalg.norm(segments, axis=1, keepdims=True)
    tangents = np.vstack([segments[:1], segments[:-1] + segments[1:], segments[-1:]])
    tangents /= np.linalg.norm(tangents, axis=1, keepdims=True)
    seed = np.eye(3)[np.argmin(np.abs(tangents[0]))]
    normal = np.cross(tangents[0], seed)
    angles = np.linspace(0.0, 2 * np.pi, sections, endpoint=False)
    loops = []
    previous = tangents[0]
    for point, tangent in zip(pts, tangents, strict=True):
        projected = normal - normal.dot(tangent) * tangent
        length = np.linalg.norm(projected)
        # Where the path turned onto the carried normal (a corner of a flat ring), the frame turns with the tangent.
        normal = projected / length if length > 1e-6 else _turn(normal, previous, tangent)
        previous = tangent
        binormal = np.cross(tangent, normal)
        loops.append(point + radius * (np.outer(np.cos(angles), normal) + np.outer(np.sin(angles), binormal)))
    return loft(loops)


def _turn(vector: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``vector`` turned by the smallest rotation that takes unit ``a`` to unit ``b`` (Rodrigues); unchanged when
    they are (anti)parallel."""
    axis, c = np.cross(a, b), float(a.dot(b))
    if np.linalg.norm(axis) < 1e-12:
        return vector
    return vector * c + np.cross(axis, vector) + axis * axis.dot(vector) / (1.0 + c)


def arc(center: Sequence[float], radius: float, start: float, stop: float, n: int, plane: str = "xz") -> np.ndarray:
    """(n, 3) points on a circular arc about ``center`` from angle ``start`` to ``stop`` in ``plane``
    ("xz", "yz" or "xy"; angle measured from the plane's first axis towards its second)."""
    t = np.linspace(start, stop, n)
    axes = {"xz": (0, 2), "yz": (1, 2), "xy": (0, 1)}[plane]
    points = np.tile(np.asarray(center, dtype=float), (n, 1))
    points[:, axes[0]] += radius * np.cos(t)
    points[:, axes[1]] += radius * np.sin(t)
    return points


def loft(loops: Sequence[np.ndarray]) -> trimesh.Trimesh:
    """Closed solid through a stack of closed loops (each (N, 3), same N, same winding), capped at both
    ends with fans from each end loop's centroid (so the end loops must be star-shaped about it)."""
    rings = np.asarray(loops, dtype=float)
    if rings.ndim != 3 or rings.shape[0] < 2 or rings.shape[2] != 3 or rings.shape[1] < 3:
        raise ValueError("loft needs at least two loops of shape (N >= 3, 3)")
    m, n = rings.shape[:2]
    vertices = np.concatenate([rings.reshape(-1, 3), rings[0].mean(0, keepdims=True), rings[-1].mean(0, keepdims=True)])
    i = np.arange(n)
    j = (i + 1) % n
    faces = []
    for k in range(m - 1):
        a, b = k * n + i, k * n + j
        c, d = (k + 1) * n + j, (k + 1) * n + i
        faces += [np.stack([a, b, c], 1), np.stack([a, c, d], 1)]
    bottom, top = m * n, m * n + 1
    faces.append(np.stack([np.full(n, bottom), j, i], 1))
    faces.append(np.stack([np.full(n, top), (m - 1) * n + i, (m - 1) * n + j], 1))
    faces = np.concatenate(faces)
    tri = vertices[faces]
    if np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum() < 0:  # signed volume: inside out
        faces = faces[:, ::-1]
    return _mesh(vertices, faces)


def outline(length: float, half_width: np.ndarray, x0: float = 0.0, n: int | None = None) -> np.ndarray:
    """Closed (2n, 2) outline of a shape symmetric about the x axis, from ``x0`` to ``x0 + length``,
    with half widths ``half_width`` sampled at n evenly spaced x (the ends should be ~0)."""
    w = np.asarray(half_width, dtype=float)
    x = x0 + np.linspace(0.0, length, len(w) if n is None else n)
    return np.concatenate([np.column_stack([x, w]), np.column_stack([x[::-1], -w[::-1]])])


def extrude(outline_xy: np.ndarray, z0: float, z1: float) -> trimesh.Trimesh:
    """Prism of the closed star-shaped ``outline_xy`` (N, 2) between heights z0 and z1."""
    xy = np.asarray(outline_xy, dtype=float)
    loops = [np.column_stack([xy, np.full(len(xy), z)]) for z in (z0, z1)]
    return loft(loops)


def smooth_profile(xs: Sequence[float], ys: Sequence[float], n: int) -> tuple[np.ndarray, np.ndarray]:
    """n points of a smooth (monotone cubic) curve through the control points (xs, ys), xs increasing."""
    from scipy.interpolate import PchipInterpolator

    x = np.linspace(xs[0], xs[-1], n)
    return x, PchipInterpolator(np.asarray(xs, dtype=float), np.asarray(ys, dtype=float))(x)


def rot_z(angle: float) -> np.ndarray:
    """3x3 rotation by ``angle`` radians about +z."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rot_y(angle: float) -> np.ndarray:
    """3x3 rotation by ``angle`` radians about +y."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rotated(mesh: trimesh.Trimesh, rotation: np.ndarray, about: Sequence[float] = (0, 0, 0)) -> trimesh.Trimesh:
    """Copy of ``mesh`` rotated by the 3x3 ``rotation`` about the point ``about``."""
    pivot = np.asarray(about, dtype=float)
    return _mesh((mesh.vertices - pivot) @ np.asarray(rotation).T + pivot, mesh.faces)


def merge(meshes: Iterable[trimesh.Trimesh]) -> trimesh.Trimesh:
    """Concatenate meshes into one (no welding: parts may overlap, which ray casting does not mind)."""
    items = list(meshes)
    if not items:
        raise ValueError("merge needs at least one mesh")
    offsets = np.cumsum([0] + [len(m.vertices) for m in items[:-1]])
    vertices = np.concatenate([np.asarray(m.vertices) for m in items])
    faces = np.concatenate([np.asarray(m.faces) + o for m, o in zip(items, offsets, strict=True)])
    return _mesh(vertices, faces)
