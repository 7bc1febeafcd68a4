"""Rotational symmetry of labelled meshes about the vertical axis, for symmetry-aware rotation scores.

A rotation about z is only defined up to an object's own symmetry: a handle-less vase looks the same
at every angle, a two-handled amphora every 180 degrees, a five-armed candelabrum every 72. The order
of an instance is measured on its mesh, the way it is rendered (canonical frame, metres, z up, the
vertical axis through the origin): points sampled on the surface, rotated by ``360 / n`` degrees,
must land on the surface of the *same part*: for every part, the mean distance to it may exceed that
of unrotated samples (the sampling's own spacing) by at most ``tolerance`` times the object's
horizontal radius. Order 1 = no symmetry, n = n-fold, :data:`CONTINUOUS` = invariant under every
angle tested (a body of revolution, up to its facets).

Symmetry-aware rotation error: ``e_n(a, b) = min_k e(a, b + k * 360 / n)``, ``e`` the paper's error;
instances of continuous symmetry have no rotation to score and are left out.
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from pathlib import Path

import numpy as np
import trimesh
from scipy.spatial import cKDTree

from service.fusion import angular_error
from training.shapes.primitives import rot_z

#: Order of an instance that looks the same at every angle about z.
CONTINUOUS = 0
#: n-fold orders tested, largest first (an n-fold object is also n/k-fold).
ORDERS = tuple(range(12, 1, -1))
#: Angles (degrees) that no n-fold object with n <= 12 is invariant under: all pass = continuous.
_IRRATIONAL_ANGLES = (13.0, 47.0, 101.0)
SYMMETRY_FILE = "symmetry.json"


class SymmetryProbe:
    """Surface samples of one labelled mesh, to test rotations about z against.

    ``mesh``: trimesh in the canonical frame (metres); ``face_parts``: (F,) part label per face.
    """

    def __init__(self, mesh: trimesh.Trimesh, face_parts: np.ndarray, samples: int = 3000, seed: int = 0):
        face_parts = np.asarray(face_parts)
        reference, ref_faces = trimesh.sample.sample_surface(mesh, samples * 8, seed=seed)
        self.points, faces = trimesh.sample.sample_surface(mesh, samples, seed=seed + 1)
        self.labels = face_parts[faces]
        ref_labels = face_parts[ref_faces]
        self.trees = {int(p): cKDTree(reference[ref_labels == p]) for p in np.unique(ref_labels)}
        self.radius = float(np.linalg.norm(reference[:, :2], axis=1).max())
        self.baseline = self.distance(0.0)

    def distance(self, degrees: float) -> float:
        """Largest over parts of the mean distance (metres) from the rotated samples of a part to that part."""
        rotated = self.points @ rot_z(np.deg2rad(degrees)).T
        worst = 0.0
        for part in np.unique(self.labels):
            tree = self.trees.get(int(part))
            if tree is None:
                return float("inf")
            d, _ = tree.query(rotated[self.labels == part])
            worst = max(worst, float(d.mean()))
        return worst

    def symmetric(self, degrees: float, tolerance: float) -> bool:
        return self.distance(degrees) <= self.baseline + tolerance * self.radius


def rotational_order(mesh: trimesh.Trimesh, face_parts: np.ndarray, tolerance: float = 0.03, seed: int = 0) -> int:
    """Symmetry order of a labelled mesh about z: 1 none, n n-fold, :data:`CONTINUOUS` every angle."""
    probe = SymmetryProbe(mesh, face_parts, seed=seed)
    if all(probe.symmetric(a, tolerance) for a in _IRRATIONAL_ANGLES):
        return CONTINUOUS
    for n in ORDERS:
        if probe.symmetric(360.0 / n, tolerance):
            return n
    return 1


def instance_orders(instance_ids: Iterable[str], instances_per_class: int) -> dict[str, int]:
    """Symmetry order of each catalogue instance id (``"vase/007"``), its mesh built as it is rendered."""
    from training.shapes import build, catalogue

    orders = {}
    for instance_id in sorted(set(instance_ids)):
        class_name, index = instance_id.split("/")
        part_mesh = build(catalogue(class_name, instances_per_class)[int(index)])
        orders[instance_id] = rotational_order(part_mesh.mesh, part_mesh.face_parts)
    return orders


def dataset_orders(data_dir: str | Path, instance_ids: Iterable[str]) -> dict[str, int]:
    """Orders of ``instance_ids`` of the dataset at ``data_dir``, cached in ``DIR/symmetry.json``."""
    path = Path(data_dir) / SYMMETRY_FILE
    cached = json.loads(path.read_text()) if path.is_file() else {}
    wanted = set(instance_ids)
    missing = wanted - set(cached)
    if missing:
        settings = json.loads((Path(data_dir) / "settings.json").read_text())
        cached |= instance_orders(missing, int(settings["instances_per_class"]))
        path.write_text(json.dumps(dict(sorted(cached.items())), indent=1))
    return {i: cached[i] for i in wanted}


def symmetric_error(predicted: np.ndarray, truth: np.ndarray, orders: np.ndarray) -> np.ndarray:
    """``min_k e(predicted, truth + k * 360 / n)`` degrees per sample; ``orders`` (N,) >= 1 (1 = the plain e)."""
    predicted, truth = np.asarray(predicted, np.float64), np.asarray(truth, np.float64)
    orders = np.asarray(orders, np.int64)
    if (orders < 1).any():
        raise ValueError("orders must be >= 1 (leave continuous symmetry out)")
    period = 360.0 / orders
    # The error to the nearest copy of the truth: reduce the difference modulo the period, then fold.
    d = np.mod(predicted - truth, period)
    return angular_error(np.minimum(d, period - d), 0.0)
