"""Renderer: geometry, rotation-label convention, shading and shadows, determinism."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import trimesh

from service.camera import Intrinsics
from service.labels import FULL_PART_INDEX
from training.render import prepare, render, sample_scene

LEG, SEAT, BACK = (FULL_PART_INDEX[f"chair.{p}"] + 1 for p in ("leg", "seat", "back"))


@dataclasses.dataclass
class _PartMesh:
    mesh: trimesh.Trimesh
    face_parts: np.ndarray
    class_name: str


def _box(extents, centre) -> trimesh.Trimesh:
    box = trimesh.creation.box(extents=extents)
    box.apply_translation(centre)
    return box


def box_chair() -> _PartMesh:
    """A box chair in the canonical pose: legs, seat at 0.45-0.5 m, back on the +x side."""
    parts = [(_box((0.04, 0.04, 0.45), (x, y, 0.225)), "chair.leg") for x in (-0.2, 0.2) for y in (-0.2, 0.2)]
    parts += [(_box((0.46, 0.46, 0.05), (0, 0, 0.475)), "chair.seat")]
    parts += [(_box((0.04, 0.46, 0.5), (0.21, 0, 0.75)), "chair.back")]
    labels = np.concatenate([np.full(len(m.faces), FULL_PART_INDEX[p]) for m, p in parts])
    return _PartMesh(trimesh.util.concatenate([m for m, _ in parts]), labels, "chair")


@pytest.fixture(scope="module")
def chair():
    return prepare(box_chair(), "chair/box")


def _scene(target, yaw, azimuth, elevation=20.0, **kw):
    base = sample_scene(target, 0)
    fields = dict(yaw_deg=yaw, azimuth_deg=azimuth, elevation_deg=elevation, distance_m=2.0)
    fields.update(look_at=tuple(target.centre), intensity_noise=0.0)
    fields.update(kw)
    return dataclasses.replace(base, **fields)


def _mean_uv(frame, part):
    v, u = np.nonzero(frame.part_index == part)
    assert len(u) > 0, f"part {part} not visible"
    return u.mean(), v.mean()


@pytest.mark.parametrize(
    ("yaw", "azimuth", "rotation"), [(0.0, -90.0, 0.0), (90.0, 0.0, 0.0), (180.0, -90.0, 180.0), (30.0, 60.0, 240.0)]
)
def test_rotation_label_follows_the_convention(chair, yaw, azimuth, rotation):
    frame = render(chair, _scene(chair, yaw, azimuth))
    assert frame.rotation_deg == pytest.approx(rotation, abs=1e-6)
    assert frame.scene.rotation_deg == frame.rotation_deg


@pytest.mark.parametrize(("yaw", "azimuth"), [(0.0, -90.0), (90.0, 0.0), (-45.0, -135.0)])
def test_characteristic_part_is_on_the_image_right_at_rotation_zero(chair, yaw, azimuth):
    frame = render(chair, _scene(chair, yaw, azimuth))
    assert frame.rotation_deg % 360 == pytest.approx(0.0, abs=1e-6)
    assert _mean_uv(frame, BACK)[0] > _mean_uv(frame, SEAT)[0] + 20


def test_rotation_ninety_turns_the_part_away_from_the_camera(chair):
    turned = render(chair, _scene(chair, 90.0, -90.0, elevation=10.0))
    back, seat = turned.part_index == BACK, turned.part_index == SEAT
    assert np.median(turned.depth[back]) > np.median(turned.depth[seat]) + 100  # mm
    flipped = render(chair, _scene(chair, 180.0, -90.0))
    assert _mean_uv(flipped, BACK)[0] < _mean_uv(flipped, SEAT)[0] - 20


def test_seat_above_legs_and_back_above_seat_at_low_elevation(chair):
    frame = render(chair, _scene(chair, 0.0, -90.0, elevation=12.0))
    assert _mean_uv(frame, SEAT)[1] < _mean_uv(frame, LEG)[1] - 20
    assert _mean_uv(frame, BACK)[1] < _mean_uv(frame, SEAT)[1] - 20


def test_depth_back_projects_onto_the_mesh_and_the_ground(chair):
    scene = _scene(chair, 37.0, 120.0, elevation=35.0)
    frame = render(chair, scene)
    intr: Intrinsics = frame.intrinsics
    v, u = np.nonzero(frame.depth > 0)
    z = frame.depth[v, u] / 1000.0
    cam_pts = np.stack([(u - intr.cx) / intr.fx * z, (v - intr.cy) / intr.fy * z, z], axis=1)
    world = cam_pts @ frame.camera_pose[:3, :3].T + frame.camera_pose[:3, 3]
    on_object = frame.part_index[v, u] > 0
    assert np.abs(world[~on_object, 2]).max() < 0.01  # ground at z = 0, within mm rounding
    c, s = np.cos(np.radians(-37.0)), np.sin(np.radians(-37.0))
    local = world[on_object] @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]).T  # back to canonical
    lo, hi = chair.box_corners.min(axis=0) - 0.01, chair.box_corners.max(axis=0) + 0.01
    assert np.all((local >= lo) & (local <= hi))


def test_ground_is_background_and_visible(chair):
    frame = render(chair, _scene(chair, 0.0, -90.0))
    ground = (frame.part_index == 0) & (frame.depth > 0)
    assert ground.mean() > 0.5
    assert frame.part_index.dtype == np.int16 and frame.depth.dtype == np.uint16
    assert frame.intensity.dtype == np.uint8 and frame.intensity.shape == (480, 640)


def test_cast_shadow_darkens_the_ground(chair):
    light = (np.cos(np.radians(40.0)), 0.0, np.sin(np.radians(40.0)))  # low light from +x
    scene = _scene(chair, 0.0, -90.0, elevation=40.0, light_direction=light, ambient=0.2, light_strength=0.8)
    frame = render(chair, scene)
    ground = frame.part_index == 0
    shadow_level = round(255 * scene.ground_albedo * scene.ambient)
    lit_level = round(255 * scene.ground_albedo * (scene.ambient + scene.light_strength * light[2]))
    shadowed = ground & (np.abs(frame.intensity.astype(int) - shadow_level) <= 1)
    assert shadowed.sum() > 500
    # The shadow falls on the -x side of the chair, i.e. left of it in the image at rotation 0.
    assert np.nonzero(shadowed)[1].mean() < _mean_uv(frame, SEAT)[0]
    assert np.median(frame.intensity[ground]) == pytest.approx(lit_level, abs=1)


def test_sampled_scenes_show_the_object_large_enough(chair):
    for seed in range(6):
        scene = sample_scene(chair, seed)
        assert 10.0 <= scene.elevation_deg <= 60.0 and 0.6 <= scene.distance_m <= 2.5
        frame = render(chair, scene)
        v, u = np.nonzero(frame.part_index)
        assert max(np.ptp(u), np.ptp(v)) >= 80
        assert 0 <= frame.rotation_deg < 360


def test_render_is_deterministic(chair):
    a, b = render(chair, sample_scene(chair, 7)), render(chair, sample_scene(chair, 7))
    for name in ("intensity", "depth", "part_index", "cos_incidence"):
        assert np.array_equal(getattr(a, name), getattr(b, name))
    c = render(chair, sample_scene(chair, 8))
    assert not np.array_equal(a.intensity, c.intensity)


def test_prepare_rejects_bad_labels():
    chair = box_chair()
    with pytest.raises(ValueError, match="face_parts"):
        prepare(_PartMesh(chair.mesh, chair.face_parts[:-1], "chair"))
    with pytest.raises(ValueError, match="FULL_PARTS"):
        prepare(_PartMesh(chair.mesh, chair.face_parts + 100, "chair"))
