"""Room scenes: layouts without intersections, per-pixel truth, segments per object, visible fraction,
the instance split of distractors, determinism, and the single-object data left byte-identical."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from scipy.spatial import ConvexHull, Delaunay

from service.labels import CLASS_INDEX, CLASSES, FULL_PART_INDEX, UNKNOWN
from training import data_engine
from training.render import render_room
from training.rooms import RoomConfig, make_room_scene, sample_layout
from training.shapes import distractors

ROOM = data_engine.Settings(
    seed=2, counts={"train": 2, "val": 1, "test": 1}, shard_size=2, scenes_kind="room", instances_per_kind=10
)
#: Busy rooms: always tables, several objects and distractors.
BUSY = RoomConfig(class_objects=(3, 4), distractors=(3, 4), tables=(1, 2))


class _Pools:
    """Instances of the train split of ``ROOM`` and a target cache, as ``data_engine.room_scene`` uses them."""

    def __init__(self) -> None:
        self.classes = data_engine.split_instances(ROOM)["train"]
        self.kinds = data_engine.split_distractors(ROOM)["train"]
        self.cache = data_engine.TargetCache(size=512)

    def class_pool(self, rng, name):
        specs = [s for s in self.classes if s.class_name == name]
        return specs[int(rng.integers(len(specs)))]

    def kind_pool(self, rng, kind):
        specs = [s for s in self.kinds if s.kind == kind]
        return specs[int(rng.integers(len(specs)))]

    def scene(self, seed, config=BUSY):
        return make_room_scene(seed, self.class_pool, self.kind_pool, self.cache.get, config, kinds=distractors.KINDS)

    def layout(self, seed, config=BUSY):
        return sample_layout(seed, self.class_pool, self.kind_pool, self.cache.get, config, kinds=distractors.KINDS)


@pytest.fixture(scope="module")
def pools() -> _Pools:
    return _Pools()


@pytest.fixture(scope="module")
def scenes(pools):
    return [pools.scene(seed) for seed in range(2)]


def _world_vertices(placed) -> np.ndarray:
    return np.asarray(placed.target.part_mesh.mesh.vertices) @ placed.rotation.T + placed.translation


def test_objects_do_not_intersect_and_stand_on_something(pools):
    for seed in range(3):
        layout = pools.layout(seed)
        assert 1 <= sum(not isinstance(s, distractors.DistractorSpec) for s in layout.specs) <= 4
        meshes = [_world_vertices(p) for p in layout.placed]
        for i, a in enumerate(meshes):
            assert a[:, 2].min() >= -1e-6  # nothing sinks into the floor
            hull = Delaunay(a[ConvexHull(a).vertices])
            for j, b in enumerate(meshes):
                if i != j:
                    assert not (hull.find_simplex(b) >= 0).any(), f"seed {seed}: objects {i + 1} and {j + 1} intersect"
        for placed, pose in zip(layout.placed, layout.poses, strict=True):
            bottom = _world_vertices(placed)[:, 2].min()
            assert (bottom < 1e-6) if pose != "table" else (0.39 < bottom < 0.91)
            for wall in layout.view.walls:  # inside the room
                assert (_world_vertices(placed) @ np.asarray(wall.normal)).max() <= wall.offset + 1e-6


def test_camera_and_distances_are_a_robots(pools):
    config = RoomConfig()
    for seed in range(12):
        layout = pools.layout(seed, config)
        pose = layout.view.camera_pose
        assert 0.4 <= pose[2, 3] <= 1.8
        pitch = np.degrees(np.arcsin(-pose[2, 2]))
        assert -1e-9 <= pitch <= 60.0 + 1e-9
        assert len(layout.view.walls) <= 2 and all(1.5 <= w.offset <= 4.0 for w in layout.view.walls)
        for placed in layout.placed:
            centre = placed.world_corners().mean(axis=0)
            assert 0.6 <= np.linalg.norm(centre - pose[:3, 3]) <= 4.0


def test_truth_per_pixel_is_consistent(scenes):
    unknown_part = distractors.UNKNOWN_PART + 1
    for sample in scenes:
        frame = sample.frame
        assert np.array_equal(frame.part_index > 0, frame.instance > 0)  # every labelled pixel has an object
        assert (frame.depth[frame.instance > 0] > 0).all()
        by_id = {o.object_id: o for o in sample.objects}
        assert set(np.unique(frame.instance[frame.instance > 0]).tolist()) == set(by_id)
        for k, obj in by_id.items():
            parts = set(np.unique(frame.part_index[frame.instance == k]).tolist())
            if obj.class_name == UNKNOWN:
                assert parts == {unknown_part}
            else:
                assert obj.class_name in CLASSES
                assert all(
                    1 <= p <= len(FULL_PART_INDEX) and CLASSES[_class_of(p - 1)] == obj.class_name for p in parts
                )
        assert any(o.class_name == UNKNOWN for o in sample.objects)  # busy rooms hold distractors or tables


def _class_of(full_part: int) -> int:
    from service.labels import FULL_TO_CLASS

    return FULL_TO_CLASS[full_part]


def test_segments_are_partitioned_by_objects_and_lie_on_them(scenes):
    for sample in scenes:
        ids = [i for o in sample.objects for i in o.labels]
        assert len(ids) == len(set(ids))
        assert set(ids) == set(np.unique(sample.segments[sample.segments > 0]).tolist())
        for obj in sample.objects:
            for sid, part in obj.labels.items():
                on = sample.segments == sid
                assert (sample.frame.instance[on] == obj.object_id).all()
                expected = distractors.UNKNOWN_PART if obj.class_name == UNKNOWN else None
                assert part == expected or (expected is None and 0 <= part < distractors.UNKNOWN_PART)
        # Support surfaces (floor, walls) are never segmented.
        assert (sample.segments[sample.frame.instance == 0] == 0).all()


def test_visible_fraction_counts_occlusion_and_border_cuts(pools, scenes):
    seen_partial = False
    for sample in scenes:
        for obj in sample.objects:
            assert 0.0 < obj.visible_fraction <= 1.0
            seen_partial |= obj.visible_fraction < 0.95
    assert seen_partial
    # An uncut object's unoccluded pixels are exactly what it shows rendered alone.
    layout = pools.layout(1)
    frame = render_room(layout.placed, layout.view)
    for placed in layout.placed:
        k = placed.object_id
        alone = render_room([placed], layout.view)
        assert alone.visible_px[k] >= frame.visible_px[k]
        if not frame.cut[k]:
            assert frame.unoccluded_px[k] == alone.visible_px[k]
            assert alone.visible_fraction(k) == 1.0
        else:
            assert frame.unoccluded_px[k] > alone.visible_px[k]


def test_distractors_are_split_by_instance():
    split = data_engine.split_distractors(data_engine.Settings(seed=1, scenes_kind="room"))
    ids = {s: {spec.instance_id for spec in specs} for s, specs in split.items()}
    assert not (ids["train"] & ids["test"]) and not (ids["train"] & ids["val"]) and not (ids["val"] & ids["test"])
    for kind in distractors.KINDS:
        per = {s: sum(spec.kind == kind for spec in specs) for s, specs in split.items()}
        assert per == {"train": 46, "val": 2, "test": 12}
        styles = {spec.style for spec in split["test"] if spec.kind == kind}
        assert styles == set(distractors.STYLES[kind])  # unseen instances of every style


def test_distractor_meshes_are_labelled_unknown_and_sized():
    for kind in distractors.KINDS:
        for spec in distractors.catalogue(kind, len(distractors.STYLES[kind])):
            mesh = distractors.build(spec)
            assert (mesh.face_parts == distractors.UNKNOWN_PART).all() and mesh.class_name == UNKNOWN
            lo, hi = mesh.mesh.bounds
            assert abs(lo[2]) < 1e-9 and 0.01 < hi[2] < 2.0 and np.allclose((lo + hi)[:2], 0, atol=1e-9)
            if kind == "table":
                assert mesh.top is not None and 0.4 <= mesh.top[1] <= 0.9 and abs(mesh.top[1] - hi[2]) < 1e-9


@pytest.fixture(scope="module")
def room_dataset(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("rooms") / "ds"
    assert data_engine.generate(out, ROOM, workers=1, frames=True, progress=False) is not None
    return out


def test_room_frames_and_shards(room_dataset):
    manifest = json.loads((room_dataset / "manifest.json").read_text())
    train = data_engine.load_split(room_dataset, "train")
    frames = room_dataset / "frames"
    rows = 0
    for index in range(ROOM.counts["train"]):
        name = f"train-{index:06d}"
        truth = json.loads((frames / f"{name}.truth.json").read_text())
        options = json.loads((frames / f"{name}.json").read_text())
        segments = cv2.imread(str(frames / f"{name}.segments.png"), cv2.IMREAD_UNCHANGED)
        instances = cv2.imread(str(frames / f"{name}.instances.png"), cv2.IMREAD_UNCHANGED)
        assert options["objects"] == [o["segment_ids"] for o in truth["objects"] if o["segment_ids"]]
        assert {int(k) for k in truth["parts"]} == set(np.unique(segments[segments > 0]).tolist())
        for obj in truth["objects"]:
            assert set(obj) >= {"id", "class", "segment_ids", "rotation", "visible_fraction"}
            assert obj["instance"] in manifest["instances"]["train"]
            assert (instances[np.isin(segments, obj["segment_ids"])] == obj["id"]).all()
            if obj["class"] == UNKNOWN:
                assert all(truth["parts"][str(i)] == UNKNOWN for i in obj["segment_ids"])
        mine = train["object_scene"][rows:] == index % ROOM.shard_size
        listed = [o for o in truth["objects"] if o["segment_ids"]]
        got = train["object_id"][rows:][mine][: len(listed)]
        assert got.tolist() == [o["id"] for o in listed]
        rows += len(listed)
    assert rows == len(train["scene_class"])
    unknown = len(CLASSES)
    assert np.array_equal(train["part_class"], train["scene_class"][train["part_scene"]])
    is_unknown = train["part_class"] == unknown
    assert is_unknown.any() and (train["part_label"][is_unknown] == distractors.UNKNOWN_PART).all()
    assert (train["part_label"][~is_unknown] < distractors.UNKNOWN_PART).all()
    assert set(train["scene_class"].tolist()) - {unknown} <= {CLASS_INDEX[c] for c in CLASSES}
    assert ((train["object_visible_fraction"] > 0) & (train["object_visible_fraction"] <= 1)).all()
    assert train["dense"].shape[0] == len(train["object_kind"]) == len(train["object_cut"])


def test_room_scenes_are_deterministic(pools, scenes, room_dataset, tmp_path):
    again = pools.scene(0)
    for name in ("intensity", "depth", "part_index", "instance"):
        assert np.array_equal(getattr(again.frame, name), getattr(scenes[0].frame, name))
    assert np.array_equal(again.segments, scenes[0].segments)
    assert [o.truth() for o in again.objects] == [o.truth() for o in scenes[0].objects]
    other = tmp_path / "sharded"
    assert data_engine.generate(other, ROOM, workers=1, shard=(1, 2), progress=False) is None
    manifest = data_engine.generate(other, ROOM, workers=1, shard=(0, 2), progress=False)
    assert manifest["data_hash"] == json.loads((room_dataset / "manifest.json").read_text())["data_hash"]


#: The paper's single-object protocol, small.
SINGLE = data_engine.Settings(seed=3, counts={"train": 4, "val": 1, "test": 1}, classes=("chair", "vase"), shard_size=3)
#: The single-object data of ``SINGLE``, byte for byte (any change to the code that makes single-object data changes
#: it). Until 2026-12-21 the same code and packages gave e4b05de0... on one host and 4d9b2cc8... on another; the one
#: place found where rounding decided the bytes: a tube round a flat ring (a stool's foot ring) took its cross-section
#: frame at a corner from a vector of rounding noise. The frame now turns with the path there
#: (training.shapes.primitives.tube), which gave 8b5d5f57... On 2026-12-22 the chair style ``lounge`` was added: a
#: new style deals the chair catalogue anew (training.shapes.catalogue), so chairs, and these bytes, changed.
SINGLE_HASHES = {"22a25bd8db509bd3aec4d8b8e41a65548e538a10bb0eafbf0ba51b9b49e8bb81"}


def test_single_object_data_is_unchanged(tmp_path):
    manifest = data_engine.generate(tmp_path / "single", SINGLE, workers=1, progress=False)
    assert manifest["data_hash"] in SINGLE_HASHES
    assert "scenes_kind" not in json.loads((tmp_path / "single" / "settings.json").read_text())


def test_the_clutter_preset_crowds_small_distractors_on_tables(pools):
    from training.rooms import CLUTTERED, PRESETS

    assert PRESETS["clutter"] is CLUTTERED and PRESETS["default"] == RoomConfig()
    on_tables = [pools.layout(seed, CLUTTERED).poses.count("table") for seed in range(4)]
    default = [pools.layout(seed, RoomConfig()).poses.count("table") for seed in range(4)]
    assert sum(on_tables) >= 2 * max(sum(default), 1), (on_tables, default)


def test_generate_refuses_an_unknown_room_preset_and_one_for_single_scenes(tmp_path):
    from typer.testing import CliRunner

    from training.cli import app

    args = ["generate", "--out", str(tmp_path / "ds"), "--scenes", "0", "--test-scenes", "1"]
    unknown = CliRunner().invoke(app, [*args, "--scenes-kind", "room", "--room-preset", "attic"])
    assert unknown.exit_code == 2 and "--room-preset must be one of default, clutter" in unknown.output
    single = CliRunner().invoke(app, [*args, "--room-preset", "clutter"])
    assert single.exit_code == 2 and "--room-preset is for --scenes-kind room" in single.output
