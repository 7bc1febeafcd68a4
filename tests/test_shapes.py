"""Tests of the procedural shape library: catalogue, labels, geometry of the labels, pose, determinism."""

from __future__ import annotations

from functools import cache

import numpy as np
import pytest

from service.labels import CLASS_PARTS, CLASSES, FULL_PART_INDEX, FULL_PARTS
from training.normalize import CHARACTERISTIC_PART, SIZE_MEASURE
from training.shapes import InstanceSpec, PartMesh, assemble, build, catalogue, styles
from training.shapes.primitives import box

#: Instances built per class (covers every style at least three times).
N_BUILT = 20

#: Plausible metric range of each class's size measure (height or length), metres.
SIZE_RANGE = {
    "chair": (0.4, 1.2),
    "lamp": (0.2, 2.0),
    "candelabra": (0.1, 0.7),
    "guitar": (0.8, 1.5),
    "goblet": (0.08, 0.3),
    "vase": (0.15, 0.6),
    "iron": (0.12, 0.35),
    "four_legged": (0.3, 2.2),
}


@cache
def _built(class_name: str) -> tuple[tuple[InstanceSpec, PartMesh], ...]:
    return tuple((spec, build(spec)) for spec in catalogue(class_name)[:N_BUILT])


def _centroid(part_mesh: PartMesh, part: str) -> np.ndarray | None:
    """Area-weighted centroid of the part's faces (None if the instance lacks the part)."""
    mask = part_mesh.part_mask(part)
    if not mask.any():
        return None
    area = part_mesh.mesh.area_faces[mask]
    return (part_mesh.mesh.triangles_center[mask] * area[:, None]).sum(0) / area.sum()


def _bounds(part_mesh: PartMesh, part: str) -> tuple[np.ndarray, np.ndarray]:
    """(min, max) corner of the part's vertices."""
    v = part_mesh.mesh.vertices[np.unique(part_mesh.mesh.faces[part_mesh.part_mask(part)])]
    return v.min(0), v.max(0)


@pytest.mark.parametrize("class_name", CLASSES)
def test_catalogue_is_fixed_and_interleaves_styles(class_name):
    specs = catalogue(class_name)
    assert len(specs) == 120 and specs == catalogue(class_name)
    assert [s.index for s in specs] == list(range(120))
    assert len({s.seed for s in specs}) == 120
    assert specs[17].instance_id == f"{class_name}/017"
    names = set(styles(class_name))
    assert len(names) >= 3 and {s.style for s in specs} == names
    for start in range(0, 120 - 24 + 1, 6):  # every contiguous 20% slice holds every style
        assert {s.style for s in specs[start : start + 24]} == names
    for k in range(5):  # strided 20% subsets mix several styles too
        assert len({s.style for s in specs[k::5]}) >= 3
    assert catalogue(class_name, 150)[:120] == specs


def test_catalogue_rejects_bad_input():
    with pytest.raises(ValueError, match="unknown class"):
        catalogue("table")
    with pytest.raises(ValueError, match="n must be"):
        catalogue("chair", -1)
    assert catalogue("chair", 0) == []


@pytest.mark.parametrize("class_name", CLASSES)
def test_builds_labelled_light_meshes(class_name):
    allowed = {FULL_PART_INDEX[f"{class_name}.{p}"] for p in CLASS_PARTS[class_name]}
    for spec, pm in _built(class_name):
        assert pm.class_name == class_name
        assert pm.face_parts.dtype == np.int64 and pm.face_parts.shape == (len(pm.mesh.faces),)
        assert set(np.unique(pm.face_parts).tolist()) <= allowed, spec
        assert np.isfinite(pm.mesh.vertices).all()
        assert 50 < len(pm.mesh.faces) <= 5000, (spec, len(pm.mesh.faces))


@pytest.mark.parametrize("class_name", CLASSES)
def test_every_part_appears_in_most_instances(class_name):
    built = _built(class_name)
    for part in CLASS_PARTS[class_name]:
        present = [pm.part_mask(part).any() for _, pm in built]
        assert np.mean(present) >= 0.5, (part, np.mean(present))
    seen = {FULL_PARTS[i] for _, pm in built for i in np.unique(pm.face_parts)}
    assert seen == {f"{class_name}.{p}" for p in CLASS_PARTS[class_name]}


@pytest.mark.parametrize("class_name", CLASSES)
def test_canonical_pose_and_size(class_name):
    low, high = SIZE_RANGE[class_name]
    for spec, pm in _built(class_name):
        v = pm.mesh.vertices
        size = np.ptp(v, axis=0)
        scale = size.max()
        assert abs(v[:, 2].min()) < 1e-9, spec
        assert np.allclose((v[:, :2].min(0) + v[:, :2].max(0)) / 2, 0.0, atol=1e-9 * scale), spec
        measure = size[2] if SIZE_MEASURE[class_name] == "height" else size[:2].max()
        assert low <= measure <= high, (spec, measure)
        c = _centroid(pm, CHARACTERISTIC_PART[class_name])
        if c is not None:
            assert c[0] >= -1e-3 * scale, (spec, c)


@pytest.mark.parametrize("class_name", CLASSES)
def test_build_is_deterministic(class_name):
    spec = catalogue(class_name)[3]
    a, b = build(spec), build(spec)
    assert np.array_equal(a.mesh.vertices, b.mesh.vertices)
    assert np.array_equal(a.mesh.faces, b.mesh.faces) and np.array_equal(a.face_parts, b.face_parts)
    other = build(catalogue(class_name)[3 + len(styles(class_name))])  # same style, other seed
    assert other.mesh.vertices.shape != a.mesh.vertices.shape or not np.allclose(other.mesh.vertices, a.mesh.vertices)


def test_chair_labels_match_geometry():
    backs = 0
    for spec, pm in _built("chair"):
        seat, leg, back = (_centroid(pm, p) for p in ("seat", "leg", "back"))
        assert seat[2] > leg[2], spec
        assert _bounds(pm, "leg")[0][2] < 0.02, spec  # legs reach the floor
        if back is not None:
            backs += 1
            assert back[2] > seat[2] and back[0] > seat[0], spec
        else:
            assert spec.style == "stool"
    assert backs >= N_BUILT // 2


def test_lounge_chair_is_one_reclined_shell_on_runners():
    """A lounge chair's seat and back are one shell (they share the cross-section where they meet), the back
    leans back by at least 12 degrees, the seat is low, and two runners (``leg``) stand on the floor under it."""
    lounges = [spec for spec in catalogue("chair") if spec.style == "lounge"]
    assert len(lounges) == 20
    for spec in lounges[:6]:
        pm = build(spec)
        vertices = {p: pm.mesh.vertices[np.unique(pm.mesh.faces[pm.part_mask(p)])] for p in ("seat", "back", "leg")}
        seat, back = vertices["seat"], vertices["back"]
        gap = np.sqrt(((seat[:, None] - back[None]) ** 2).sum(-1)).min()
        assert gap < 1e-9, spec
        xz = back[:, [0, 2]] - back[:, [0, 2]].mean(0)
        axis = np.linalg.svd(xz, full_matrices=False)[2][0]  # the back's long direction in the x-z plane
        lean = np.degrees(np.arctan2(abs(axis[0]), abs(axis[1])))
        assert lean > 12 and np.sign(axis[0]) == np.sign(axis[1]), spec  # leaning back: up goes to +x
        assert seat[:, 2].max() < 0.56, spec
        assert vertices["leg"][:, 2].min() < 0.02 and vertices["leg"][:, 2].max() < seat[:, 2].max(), spec


def test_lamp_labels_match_geometry():
    for spec, pm in _built("lamp"):
        stand_low, stand_high = _bounds(pm, "stand")
        assert stand_low[2] < 1e-6, spec  # the stand is on the ground
        assert _centroid(pm, "lamp")[2] > stand_high[2], spec
        assert _centroid(pm, "holder")[2] > _centroid(pm, "stand")[2], spec


def test_candelabra_labels_match_geometry():
    for spec, pm in _built("candelabra"):
        assert _centroid(pm, "flame")[2] > _centroid(pm, "candle")[2] > _centroid(pm, "stand")[2], spec
        assert _bounds(pm, "stand")[0][2] < 1e-6, spec
    flames = [int(pm.part_mask("flame").sum()) for _, pm in _built("candelabra")]
    assert len(set(flames)) > 3  # candle counts vary


def test_guitar_labels_match_geometry():
    for spec, pm in _built("guitar"):
        body, neck, head = (_centroid(pm, p) for p in ("body", "neck", "head"))
        assert head[0] > neck[0] > body[0], spec
        assert np.ptp(pm.mesh.vertices[:, 2]) < 0.2, spec  # lying on its back


def test_goblet_labels_match_geometry():
    for spec, pm in _built("goblet"):
        assert _centroid(pm, "container")[2] > _centroid(pm, "stand")[2], spec
        assert _bounds(pm, "stand")[0][2] < 1e-6, spec
        if pm.part_mask("handle").any():  # handles stick out of the bowl
            radial = np.linalg.norm(pm.mesh.vertices[:, :2] - _centroid(pm, "container")[:2], axis=1)
            handle_r, bowl_r = (
                radial[np.unique(pm.mesh.faces[pm.part_mask(p)])].max() for p in ("handle", "container")
            )
            assert handle_r > bowl_r, spec


def test_vase_labels_match_geometry():
    for spec, pm in _built("vase"):
        container, head = _centroid(pm, "container"), _centroid(pm, "head")
        assert head[2] > container[2], spec
        stand = _centroid(pm, "stand")
        if stand is not None:
            assert container[2] > stand[2], spec
            assert _bounds(pm, "stand")[0][2] < 1e-6, spec


def test_iron_stands_on_its_sole_plate():
    for spec, pm in _built("iron"):
        plate_low, plate_high = _bounds(pm, "iron")
        assert plate_low[2] < 1e-6, spec
        assert _centroid(pm, "iron")[2] < _centroid(pm, "body")[2] < _centroid(pm, "handle")[2], spec
        # The tip (-x) is narrower than the heel (+x).
        v = pm.mesh.vertices[np.unique(pm.mesh.faces[pm.part_mask("iron")])]
        span = plate_high[0] - plate_low[0]
        near_tip = v[v[:, 0] < plate_low[0] + 0.15 * span]
        near_heel = v[v[:, 0] > plate_high[0] - 0.15 * span]
        assert np.ptp(near_tip[:, 1]) < np.ptp(near_heel[:, 1]), spec


def test_four_legged_labels_match_geometry():
    for spec, pm in _built("four_legged"):
        body, leg, head, tail = (_centroid(pm, p) for p in ("body", "leg", "head", "tail"))
        assert leg[2] < body[2], spec
        assert head[0] > body[0] > tail[0], spec
        ears = _centroid(pm, "ears")
        assert np.linalg.norm(ears - head) < np.linalg.norm(ears - body), spec
        assert ears[2] > leg[2], spec
        assert _bounds(pm, "leg")[0][2] < 1e-6, spec


def test_unknown_style_and_part_are_rejected():
    with pytest.raises(ValueError, match="style"):
        build(InstanceSpec("chair", 0, "beanbag", 1))
    with pytest.raises(ValueError, match="not a part"):
        assemble("chair", [("wheel", box([1, 1, 1], (0, 0, 0)))])
    with pytest.raises(ValueError, match="face_parts"):
        PartMesh(mesh=box([1, 1, 1], (0, 0, 0)), face_parts=np.zeros(3), class_name="chair")


def test_a_tube_round_a_flat_ring_stays_finite_at_its_corners():
    """A four-legged stool's foot ring: a closed square in a horizontal plane. The frame carried along the path
    meets the third corner with the carried normal along the tangent; the frame turns with the path instead of
    dividing by zero (a chair of the training split, seed 0, failed so)."""
    from training.shapes.primitives import tube

    corners = np.array([[np.cos(a), np.sin(a), 0.0] for a in np.radians([135.0, 225.0, 315.0, 45.0])]) * 0.13
    for turn in (0.0, 1e-3):  # exactly flat, and slightly tilted
        ring = corners + np.array([0.0, 0.0, 0.17]) + np.array([0.0, 0.0, turn]) * np.arange(4)[:, None]
        path = np.vstack([ring, ring[:1]])
        vertices = np.asarray(tube(path, 0.01, sections=8).vertices)
        assert np.isfinite(vertices).all()
        loops = vertices[: 5 * 8].reshape(5, 8, 3)  # one loop of 8 per path point, caps after
        assert np.allclose(np.linalg.norm(loops - path[:, None], axis=-1), 0.01)
