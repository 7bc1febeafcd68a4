"""Reader for the COSEG shape co-segmentation dataset (Wang et al., SIGGRAPH Asia 2012).

A COSEG shape is ``shapes/N.off`` (a polygon mesh, y axis up, arbitrary scale) with ``gt/N.seg`` (one
integer label per face, in face order). :func:`load_coseg` reads both, maps the labels to full part
names and returns a :class:`~training.shapes.PartMesh` in the canonical pose at a realistic size
(``training.normalize``).
"""

from __future__ import annotations

from os import PathLike

import numpy as np
import trimesh

from service.labels import CLASS_PARTS, FULL_PART_INDEX
from training.normalize import canonicalize
from training.shapes import PartMesh

#: Per class, COSEG label -> full part name. Only label sets checked against real files are listed
#: (chairs: the five sample shapes in shared/data/coseg-sample). For another COSEG set, pass its
#: ``label_map`` to :func:`load_coseg`.
COSEG_LABEL_MAPS: dict[str, dict[int, str]] = {
    "chair": {1: "chair.back", 2: "chair.seat", 3: "chair.leg"},
}


def _data_lines(path: str | PathLike[str]) -> list[str]:
    with open(path, encoding="ascii", errors="replace") as handle:
        lines = (line.split("#", 1)[0].strip() for line in handle)
        return [line for line in lines if line]


def read_off(path: str | PathLike[str]) -> trimesh.Trimesh:
    """Read an OFF file into a mesh with the file's vertex order and face order kept.

    Polygons with more than three corners are split into triangle fans; ``mesh.metadata["face_index"]``
    holds, for every triangle, the index of the OFF face it came from (to expand per-face labels).
    """
    lines = _data_lines(path)
    header = lines[0].split() if lines else []
    if not header or not header[0].upper().endswith("OFF"):
        raise ValueError(f"{path}: not an OFF file (no OFF header)")
    counts, body = (header[1:], lines[1:]) if len(header) > 1 else (lines[1].split(), lines[2:])
    try:
        n_vertices, n_faces = int(counts[0]), int(counts[1])
    except (IndexError, ValueError) as error:
        raise ValueError(f"{path}: bad OFF counts line {counts!r}") from error
    if len(body) < n_vertices + n_faces:
        raise ValueError(f"{path}: expected {n_vertices} vertices and {n_faces} faces, file is shorter")
    vertices = np.array([line.split()[:3] for line in body[:n_vertices]], dtype=np.float64)
    triangles, origin = [], []
    for index, line in enumerate(body[n_vertices : n_vertices + n_faces]):
        values = line.split()
        corners = int(values[0])
        ids = [int(v) for v in values[1 : 1 + corners]]
        if corners < 3 or len(ids) != corners:
            raise ValueError(f"{path}: face {index} is malformed: {line!r}")
        triangles += [(ids[0], ids[k], ids[k + 1]) for k in range(1, corners - 1)]
        origin += [index] * (corners - 2)
    faces = np.array(triangles, dtype=np.int64)
    if faces.size and (faces.min() < 0 or faces.max() >= n_vertices):
        raise ValueError(f"{path}: face vertex index out of range")
    mesh = trimesh.Trimesh(vertices, faces, process=False)
    mesh.metadata["face_index"] = np.array(origin, dtype=np.int64)
    return mesh


def read_seg(path: str | PathLike[str]) -> np.ndarray:
    """Read a COSEG ``.seg`` file: one integer label per face, in face order -> (F,) int64."""
    values = np.array([float(v) for line in _data_lines(path) for v in line.split()])
    if values.size == 0:
        raise ValueError(f"{path}: no labels")
    if not np.all(values == np.round(values)):
        raise ValueError(f"{path}: labels must be integers")
    return values.astype(np.int64)


def load_coseg(
    off_path: str | PathLike[str],
    seg_path: str | PathLike[str],
    class_name: str,
    label_map: dict[int, str] | None = None,
    up: str = "y",
) -> PartMesh:
    """Load one COSEG shape as a canonicalised :class:`PartMesh` of ``class_name``.

    ``label_map`` maps COSEG labels to full part names (default ``COSEG_LABEL_MAPS[class_name]``);
    ``up`` is the file's up axis (COSEG is y up). Every face must carry a mapped label.
    """
    if class_name not in CLASS_PARTS:
        raise ValueError(f"unknown class {class_name!r}")
    if label_map is None:
        if class_name not in COSEG_LABEL_MAPS:
            raise ValueError(f"no COSEG label map known for {class_name!r}; pass label_map")
        label_map = COSEG_LABEL_MAPS[class_name]
    for label, part in label_map.items():
        if part not in FULL_PART_INDEX or not part.startswith(f"{class_name}."):
            raise ValueError(f"label {label} maps to {part!r}, which is not a part of {class_name!r}")
    mesh = read_off(off_path)
    labels = read_seg(seg_path)
    origin = mesh.metadata["face_index"]
    n_polygons = int(origin.max()) + 1 if origin.size else 0
    if len(labels) != n_polygons:
        raise ValueError(f"{seg_path}: {len(labels)} labels for {n_polygons} faces in {off_path}")
    unknown = sorted(set(np.unique(labels).tolist()) - set(label_map))
    if unknown:
        raise ValueError(f"{seg_path}: labels {unknown} are not in the label map {label_map}")
    lookup = {label: FULL_PART_INDEX[part] for label, part in label_map.items()}
    face_parts = np.array([lookup[label] for label in labels[origin]], dtype=np.int64)
    return canonicalize(PartMesh(mesh=mesh, face_parts=face_parts, class_name=class_name), up=up)
