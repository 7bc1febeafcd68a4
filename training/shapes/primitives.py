"""Small mesh-building helpers shared by the per-class shape generators.

All lengths are metres, all meshes are in the object's world frame (z up, ground at z = 0),
angles are radians unless a name says ``deg``. Helpers build light meshes (a few hundred faces
at most each) because every generated object is ray-cast thousands of times.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import numpy as np
import trimesh

#: Faces around a revolved or cylindrical surface; low enough to keep objects light.
SECTIONS = 16


def _mesh(vertices: np.ndarray, faces: np.ndarray) -> trimesh.Trimesh:
    return trimesh.Trimesh(np.asarray(vertices, dtype=np.float64), np.asarray(faces, dtype=np.int64), process=False)


def box(size: Sequence[float], center: Sequence[float], yaw: float = 0.0) -> trimesh.Trimesh:
    """Axis-aligned box of extents ``size`` (x, y, z) centred at ``center``, optionally turned by ``yaw``
    about the vertical axis through its centre."""
    mesh = trimesh.creation.box(extents=size)
    if yaw:
        mesh.apply_transform(trimesh.transformations.rotation_matrix(yaw, (0, 0, 1)))
    mesh.apply_translation(center)
    return mesh


def _frame_to(p0: np.ndarray, p1: np.ndarray) -> np.ndarray:
    """Homogeneous transform taking the local +z axis to the direction p0 -> p1, origin at the midpoint."""
    direction = p1 - p0
    transform = trimesh.geometry.align_vectors([0.0, 0.0, 1.0], direction / np.linalg.norm(direction))
    transform[:3, 3] = (p0 + p1) / 2.0
    return transform


def cylinder(p0: Sequence[float], p1: Sequence[float], radius: float, sections: int = 12) -> trimesh.Trimesh:
    """Closed cylinder of ``radius`` with its axis from point ``p0`` to point ``p1``."""
    a, b = np.asarray(p0, dtype=float), np.asarray(p1, dtype=float)
    return trimesh.creation.cylinder(radius=radius, segment=np.stack([a, b]), sections=sections)


def cone(p0: Sequence[float], p1: Sequence[float], r0: float, r1: float, sections: int = 12) -> trimesh.Trimesh:
    """Closed truncated cone from ``p0`` (radius ``r0``) to ``p1`` (radius ``r1``); a radius may be 0."""
    a, b = np.asarray(p0, dtype=float), np.asarray(p1, dtype=float)
    length = float(np.linalg.norm(b - a))
    profile = np.array([[0.0, -length / 2], [r0, -length / 2], [r1, length / 2], [0.0, length / 2]])
    mesh = revolve(profile, sections=sections)
    mesh.apply_transform(_frame_to(a, b))
    return mesh


def capsule(p0: Sequence[float], p1: Sequence[float], radius: float) -> trimesh.Trimesh:
    """Capsule (cylinder with hemispherical ends) of ``radius`` between points ``p0`` and ``p1``."""
    a, b = np.asarray(p0, dtype=float), np.asarray(p1, dtype=float)
    mesh = trimesh.creation.capsule(height=float(np.linalg.norm(b - a)), radius=radius, count=[10, 6])
    mesh.apply_transform(_frame_to(a, b))
    return mesh


def ellipsoid(radii: Sequence[float], center: Sequence[float], rotation: np.ndarray | None = None) -> trimesh.Trimesh:
    """Ellipsoid with semi-axes ``radii`` (x, y, z), optionally rotated by the 3x3 ``rotation``, at ``center``."""
    mesh = trimesh.creation.icosphere(subdivisions=2)
    vertices = mesh.vertices * np.asarray(radii, dtype=float)
    if rotation is not None:
        vertices = vertices @ np.asarray(rotation).T
    return _mesh(vertices + np.asarray(center, dtype=float), mesh.faces)


def revolve(profile_rz: np.ndarray, sections: int = SECTIONS, center: Sequence[float] = (0, 0, 0)) -> trimesh.Trimesh:
    """Surface of revolution about the vertical axis.

    ``profile_rz`` is an (N, 2) polyline of (radius, height) points; start and end it at radius 0
    for a closed solid, or let it turn back on itself (outer wall up, inner wall down) for a shell.
    """
    profile = np.asarray(profile_rz, dtype=float)
    if profile.ndim != 2 or profile.shape[1] != 2 or len(profile) < 2:
        raise ValueError("profile_rz must be an (N, 2) array of (radius, height) with N >= 2")
    if np.any(profile[:, 0] < 0):
        raise ValueError("profile radii must be >= 0")
    mesh = trimesh.creation.revolve(profile, sections=sections)
    mesh.apply_translation(center)
    return mesh


def tube(points: np.ndarray, radius: float, sections: int = 8) -> trimesh.Trimesh:
    """A bent rod: cylinders of ``radius`` along the polyline ``points`` (N, 3), with small spheres hiding
    the joints. Used for handles, arms, tails and frames."""
    pts = np.asarray(points, dtype=float)
    pieces = [cylinder(a, b, radius, sections) for a, b in zip(pts[:-1], pts[1:], strict=True)]
    joint = trimesh.creation.icosphere(subdivisions=1, radius=radius)
    pieces += [_mesh(joint.vertices + p, joint.faces) for p in pts[1:-1]]
    return trimesh.util.concatenate(pieces)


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
    mesh = _mesh(vertices, np.concatenate(faces))
    if mesh.volume < 0:
        mesh.invert()
    return mesh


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
    return items[0] if len(items) == 1 else trimesh.util.concatenate(items)
