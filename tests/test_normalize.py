"""Tests of canonicalisation: pose recovery from arbitrary yaw, up axes, characteristic part, size."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from training.normalize import CLASS_SIZES, canonicalize, up_rotation
from training.shapes import PartMesh, assemble, build, catalogue
from training.shapes.primitives import box, rot_z


def _moved(pm: PartMesh, rotation: np.ndarray, shift, scale: float = 1.0) -> PartMesh:
    vertices = (pm.mesh.vertices @ rotation.T) * scale + shift
    return PartMesh(trimesh.Trimesh(vertices, pm.mesh.faces, process=False), pm.face_parts, pm.class_name)


def _toy_chair(back_x: float) -> PartMesh:
    """A seat box with a back slab at x = back_x, floating above z = 0."""
    return assemble(
        "chair",
        [("seat", box([0.45, 0.5, 0.05], (0, 0, 1.45))), ("back", box([0.04, 0.5, 0.4], (back_x, 0, 1.7))),
         ("leg", box([0.04, 0.04, 0.45], (0.2, 0.2, 1.2)))],
    )  # fmt: skip


@pytest.mark.parametrize("class_name", ["chair", "guitar", "four_legged", "iron", "lamp"])
@pytest.mark.parametrize("yaw", [17.0, 133.0, 250.0])
def test_recovers_canonical_pose_after_yaw_and_shift(class_name, yaw):
    spec = next(s for s in catalogue(class_name) if s.style not in ("stool", "floor", "table_shade"))
    pm = build(spec)
    moved = _moved(pm, rot_z(np.radians(yaw)), [0.3, -1.2, 0.7], scale=2.5)
    back = canonicalize(moved, keep_scale=True)
    assert np.allclose(back.mesh.vertices, pm.mesh.vertices * 2.5, atol=1e-6)
    assert np.array_equal(back.face_parts, pm.face_parts)
    assert np.array_equal(back.mesh.faces, pm.mesh.faces)


@pytest.mark.parametrize("up", ["x", "y", "z", "-x", "-y", "-z", "+y"])
def test_up_rotation_is_proper_and_maps_up_to_z(up):
    r = up_rotation(up)
    axis = {"x": 0, "y": 1, "z": 2}[up[-1]]
    v = np.zeros(3)
    v[axis] = -1.0 if up.startswith("-") else 1.0
    assert np.allclose(r @ v, [0, 0, 1]) and np.allclose(r @ r.T, np.eye(3)) and np.isclose(np.linalg.det(r), 1)


def test_up_axis_other_than_z():
    pm = build(catalogue("chair")[0])
    y_up = _moved(pm, up_rotation("y").T, [0, 0, 0])  # z up -> y up
    assert np.allclose(canonicalize(y_up, up="y", keep_scale=True).mesh.vertices, pm.mesh.vertices, atol=1e-9)


def test_characteristic_part_turned_to_plus_x_and_grounded():
    for back_x in (-0.2, 0.2):
        pm = canonicalize(_toy_chair(back_x), keep_scale=True)
        v = pm.mesh.vertices
        back = v[np.unique(pm.mesh.faces[pm.part_mask("back")])]
        assert back[:, 0].mean() > 0.15
        assert np.isclose(v[:, 2].min(), 0.0) and np.allclose(v[:, :2].min(0), -v[:, :2].max(0))


def test_scales_to_class_size_or_given_size():
    pm = _toy_chair(0.2)
    assert np.isclose(np.ptp(canonicalize(pm).mesh.vertices[:, 2]), CLASS_SIZES["chair"])
    assert np.isclose(np.ptp(canonicalize(pm, size=1.3).mesh.vertices[:, 2]), 1.3)
    guitar = build(catalogue("guitar")[0])
    assert np.isclose(np.ptp(canonicalize(guitar, size=0.5).mesh.vertices[:, :2], axis=0).max(), 0.5)


def test_long_side_on_x_without_characteristic_part():
    pm = assemble(
        "chair", [("seat", box([0.3, 0.8, 0.05], (0, 0, 0.5))), ("leg", box([0.05, 0.05, 0.5], (0, 0, 0.25)))]
    )
    extent = np.ptp(canonicalize(pm, keep_scale=True).mesh.vertices, axis=0)
    assert extent[0] > extent[1]


def test_rejects_bad_arguments():
    pm = _toy_chair(0.2)
    with pytest.raises(ValueError, match="up must be"):
        canonicalize(pm, up="w")
    with pytest.raises(ValueError, match="size must be"):
        canonicalize(pm, size=0.0)
    with pytest.raises(ValueError, match="not both"):
        canonicalize(pm, size=1.0, keep_scale=True)


def _round_vase(handle_angles_deg: list[float]) -> PartMesh:
    """A round body with a box handle at each angle: its minimum rectangle says nothing about the handles."""
    body = trimesh.creation.cylinder(radius=0.1, height=0.3, sections=48)
    body.apply_translation((0, 0, 0.15))
    parts = [("container", body)]
    for a in handle_angles_deg:
        handle = box([0.06, 0.015, 0.12], (0.12, 0, 0.18))
        handle.apply_transform(trimesh.transformations.rotation_matrix(np.radians(a), [0, 0, 1]))
        parts.append(("handle", handle))
    return assemble("vase", parts)


def _handle_angles(pm: PartMesh) -> np.ndarray:
    """Direction (degrees) of the centroid of the handle faces on each side of x = 0."""
    centres = pm.mesh.vertices[pm.mesh.faces[pm.part_mask("handle")]].mean(axis=1)
    sides = [centres[centres[:, 0] > 0], centres[centres[:, 0] < 0]]
    return np.array([np.degrees(np.arctan2(*c[:, :2].mean(axis=0)[::-1])) for c in sides if len(c)])


@pytest.mark.parametrize("yaw", [0.0, 30.0, 97.0, 211.0])
def test_round_body_turns_its_one_handle_onto_plus_x(yaw):
    pm = canonicalize(_round_vase([yaw]), keep_scale=True)
    angles = _handle_angles(pm)
    assert len(angles) == 1 and abs(angles[0]) < 0.5


@pytest.mark.parametrize("yaw", [20.0, 65.0, 140.0])
def test_two_opposite_handles_lie_on_the_x_axis(yaw):
    pm = canonicalize(_round_vase([yaw, yaw + 180.0]), keep_scale=True)
    off_axis = np.abs((_handle_angles(pm) + 90.0) % 180.0 - 90.0)  # angle to the x axis, either side
    assert len(off_axis) == 2 and off_axis.max() < 0.5
