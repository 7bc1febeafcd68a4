"""Room scenes: what a robot's camera sees, several objects, tables and clutter on a floor before walls.

One room scene (all randomness from its scene seed):

- a robot camera at the world origin in x/y, ``camera_height_m`` above the floor z = 0, heading a random
  azimuth, looking down ``camera_pitch_deg`` (0 = horizontal);
- zero to two walls (``training.render.Wall``): a back wall at ``wall_distance_m`` from the camera, its
  normal within 35 degrees of the heading, and a side wall at right angles to it (a corner);
- zero to two tables (``training.shapes.distractors``, kind ``table``): support surfaces and objects of
  class ``unknown``;
- 1-4 objects of the 8 classes, placed as in rooms: chairs at a table (back away from it, seat towards
  it) or free on the floor; floor lamps (over 1 m) and four-legged animals on the floor; goblets, vases,
  irons, candelabra and table lamps on a table top (``p_on_table``) or the floor; guitars lying on the
  floor (their canonical pose), standing upright tilted back 5-15 degrees (on a stand, which is not
  modelled) or leaning 15-25 degrees against a wall;
- 0-4 distractors of the other kinds, the small ones on table tops or the floor, the large ones (buckets,
  side tables, shelves) on the floor.

No two objects intersect: each one's bounding box (in its yaw frame) is tested against the others'
(footprint rectangles by separating axes, plus the height ranges) and kept inside the walls. Objects are
0.6-4 m from the camera (bounding-box centre) with their centre near the image (within 15% beyond
the border), so they may be cut by the image border and hide each other.

Rotation of an object (docs/conventions.md): ``(yaw - (az + 90)) mod 360`` with ``yaw`` the turn about
the world z axis of its pose and ``az`` the camera's azimuth seen from the object's centre. A standing or
leaning guitar is its canonical pose first turned head-up about its y axis (strings towards -x), then
turned by ``yaw``. Distractors and tables have the yaw of the pose they were built in.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from service.camera import Intrinsics
from service.labels import CLASSES, FULL_PARTS, UNKNOWN
from training.render import IMAGE_HEIGHT, IMAGE_WIDTH, Placed, RenderTarget, RoomView, SceneConfig, Wall
from training.shapes.distractors import FLOOR_KINDS, DistractorSpec
from training.shapes.primitives import rot_y, rot_z

#: Classes that stand on the floor only; lamps taller than ``FLOOR_LAMP_M`` too.
FLOOR_CLASSES = frozenset({"chair", "four_legged"})
FLOOR_LAMP_M = 1.0
#: Half the horizontal field of view of the default camera (640 px, fx 525), degrees.
_HALF_FOV_DEG = math.degrees(math.atan(320 / 525))
_GAP_M = 0.01


@dataclass(frozen=True)
class RoomConfig:
    """Ranges room scenes are drawn from (metres, degrees, counts as inclusive ranges)."""

    camera_height_m: tuple[float, float] = (0.4, 1.8)
    camera_pitch_deg: tuple[float, float] = (0.0, 60.0)
    object_distance_m: tuple[float, float] = (0.6, 4.0)
    class_objects: tuple[int, int] = (1, 4)
    distractors: tuple[int, int] = (0, 4)
    tables: tuple[int, int] = (0, 2)
    walls: tuple[int, int] = (0, 2)
    wall_distance_m: tuple[float, float] = (1.5, 4.0)
    wall_albedo: tuple[float, float] = (0.3, 0.85)
    #: Chance that an object that may stand on a table does (when the scene has one with room).
    p_on_table: float = 0.6
    #: Chance that a chair stands at a table (when the scene has one).
    p_chair_at_table: float = 0.7
    #: Tables stand this far from the camera (horizontally) or further, so they leave room for the rest.
    table_nearest_m: float = 1.2
    #: Tries to place each object before it is left out.
    attempts: int = 30


#: Room scenes with cluttered tables, as real tabletop frames show them (the mOSD scenes): small distractors
#: crowded side by side on one or two tables near the camera, one or two objects of the 8 classes.
CLUTTERED = RoomConfig(class_objects=(1, 2), distractors=(4, 10), tables=(1, 2), p_on_table=0.95, table_nearest_m=0.8)
#: The presets ``part-train generate --room-preset`` chooses from.
PRESETS = {"default": RoomConfig(), "clutter": CLUTTERED}


@dataclass
class Layout:
    """A drawn room: its view (camera, light, walls) and its posed objects with their truth."""

    view: RoomView
    placed: list[Placed]
    #: Per placed object (same order): spec, pose name ("floor", "table", "lying", "standing", "leaning")
    #: and the rotation label in degrees.
    specs: list = field(default_factory=list)
    poses: list[str] = field(default_factory=list)
    rotations: list[float] = field(default_factory=list)


@dataclass
class _Box:
    """A placed object's bounding box: footprint rectangle (centre, unit axes, half sizes) and heights."""

    centre: np.ndarray
    axes: np.ndarray  # (2, 2): rows are the rectangle's x and y axes
    half: np.ndarray
    z0: float
    z1: float
    top: tuple | None = None  # a table's top: (shape, height, half_x, half_y)

    def corners(self) -> np.ndarray:
        signs = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], dtype=float)
        return self.centre + (signs * self.half) @ self.axes

    def overlaps(self, other: _Box) -> bool:
        if self.z1 <= other.z0 + 1e-4 or other.z1 <= self.z0 + 1e-4:
            return False
        for axis in np.vstack([self.axes, other.axes]):
            a, b = self.corners() @ axis, other.corners() @ axis
            if a.max() + _GAP_M <= b.min() or b.max() + _GAP_M <= a.min():
                return False
        return True


def camera_pose(height: float, heading_deg: float, pitch_deg: float) -> np.ndarray:
    """4x4 world-from-camera (OpenCV axes) of a camera at (0, 0, height) heading ``heading_deg`` about z
    (from +x) and looking down ``pitch_deg`` below the horizon."""
    psi, theta = math.radians(heading_deg), math.radians(pitch_deg)
    forward = np.array([math.cos(theta) * math.cos(psi), math.cos(theta) * math.sin(psi), -math.sin(theta)])
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    pose = np.eye(4)
    pose[:3, 0], pose[:3, 1], pose[:3, 2], pose[:3, 3] = right, down, forward, (0.0, 0.0, height)
    return pose


def rotation_label(yaw_deg: float, centre: np.ndarray, camera: np.ndarray) -> float:
    """``(yaw - (az + 90)) mod 360``, ``az`` the camera's azimuth about z seen from ``centre`` (degrees)."""
    az = math.degrees(math.atan2(camera[1] - centre[1], camera[0] - centre[0]))
    return float((yaw_deg - (az + 90.0)) % 360.0)


class _Room:
    """The layout being drawn: camera, walls and the boxes taken so far."""

    def __init__(self, rng: np.random.Generator, config: RoomConfig, pose: np.ndarray, walls: list[Wall]):
        self.rng, self.config, self.pose, self.walls = rng, config, pose, walls
        self.heading = math.atan2(pose[1, 2], pose[0, 2])
        self.boxes: list[_Box] = []
        self.tables: list[_Box] = []

    def in_view(self, centre3: np.ndarray) -> bool:
        cam = self.pose[:3, 3]
        distance = float(np.linalg.norm(centre3 - cam))
        if not (self.config.object_distance_m[0] <= distance <= self.config.object_distance_m[1]):
            return False
        p = (centre3 - cam) @ self.pose[:3, :3]
        if p[2] < 0.3:
            return False
        intr, w, h = Intrinsics(), IMAGE_WIDTH, IMAGE_HEIGHT
        u, v = intr.fx * p[0] / p[2] + intr.cx, intr.fy * p[1] / p[2] + intr.cy
        return -0.15 * w <= u <= 1.15 * w and -0.15 * h <= v <= 1.15 * h

    def inside(self, box: _Box, margin: float = _GAP_M) -> bool:
        corners = box.corners()
        return all((corners @ np.asarray(w.normal[:2])).max() <= w.offset - margin for w in self.walls)

    def floor_point(self, nearest: float = 0.4) -> np.ndarray:
        """A floor point (x, y) in the camera's horizontal field of view, ``nearest`` metres away or more."""
        bearing = self.heading + math.radians(self.rng.uniform(-_HALF_FOV_DEG - 5, _HALF_FOV_DEG + 5))
        r = self.rng.uniform(nearest, self.config.object_distance_m[1])
        return r * np.array([math.cos(bearing), math.sin(bearing)])

    def fits(self, box: _Box, centre3: np.ndarray, wall_margin: float = _GAP_M) -> bool:
        return self.in_view(centre3) and self.inside(box, wall_margin) and not any(box.overlaps(b) for b in self.boxes)


def _posed_box(target: RenderTarget, tilt: np.ndarray, yaw: float, anchor: np.ndarray, base_z: float):
    """Rotation, translation and :class:`_Box` of ``target`` tilted by ``tilt`` (3x3), turned by ``yaw``
    (radians) with its footprint centre at ``anchor`` (x, y) and its lowest point at ``base_z``."""
    local = np.asarray(target.part_mesh.mesh.vertices) @ tilt.T
    lo, hi = local.min(axis=0), local.max(axis=0)
    yaw_m = rot_z(yaw)
    centre_local = (lo + hi) / 2
    translation = np.array([*(anchor - yaw_m[:2, :2] @ centre_local[:2]), base_z - lo[2]])
    axes = yaw_m[:2, :2].T  # rows: the yaw frame's x and y axes in the world
    box = _Box(np.asarray(anchor, dtype=float), axes, (hi - lo)[:2] / 2, base_z, base_z + hi[2] - lo[2])
    return yaw_m @ tilt, translation, box


def _half_extent(target: RenderTarget) -> np.ndarray:
    v = np.asarray(target.part_mesh.mesh.vertices)
    return np.ptp(v, axis=0) / 2


def sample_layout(
    seed: int,
    class_pool: Callable[[np.random.Generator, str], object],
    distractor_pool: Callable[[np.random.Generator, str], object],
    target_of: Callable[[object], RenderTarget],
    config: RoomConfig = RoomConfig(),
    looks: SceneConfig = SceneConfig(),
    classes: Sequence[str] = CLASSES,
    kinds: Sequence[str] = (),
) -> Layout:
    """Draw one room from ``seed``. ``class_pool(rng, class)`` / ``distractor_pool(rng, kind)`` pick an
    instance spec, ``target_of(spec)`` gives its prepared target; ``looks``: light, albedo and sensor ranges
    as in single-object scenes; ``kinds``: the distractor kinds besides ``table``."""
    rng = np.random.default_rng([int(seed), 5])
    height = rng.uniform(*config.camera_height_m)
    heading = rng.uniform(-180.0, 180.0)
    pose = camera_pose(height, heading, rng.uniform(*config.camera_pitch_deg))
    walls = []
    n_walls = int(rng.integers(config.walls[0], config.walls[1] + 1))
    wall_angle = math.radians(heading + rng.uniform(-35.0, 35.0))
    for i in range(n_walls):
        angle = wall_angle + (0.0 if i == 0 else math.pi / 2 * rng.choice([-1.0, 1.0]))
        normal = (math.cos(angle), math.sin(angle), 0.0)
        walls.append(Wall(normal, float(rng.uniform(*config.wall_distance_m)), float(rng.uniform(*config.wall_albedo))))
    room = _Room(rng, config, pose, walls)
    layout_items: list[tuple] = []  # (spec, target, rotation, translation, yaw_deg, pose name, centre3)

    def add(spec, target, rotation, translation, yaw, pose_name, box) -> None:
        room.boxes.append(box)
        centre3 = np.array([*box.centre, (box.z0 + box.z1) / 2])
        layout_items.append((spec, target, rotation, translation, math.degrees(yaw), pose_name, centre3))

    def try_floor(spec, target, tilt=np.eye(3), pose_name="floor", nearest=0.4) -> bool:
        for _ in range(config.attempts):
            turn = rng.uniform(0, 2 * math.pi)
            rotation, translation, box = _posed_box(target, tilt, turn, room.floor_point(nearest), 0.0)
            if room.fits(box, np.array([*box.centre, (box.z0 + box.z1) / 2])):
                add(spec, target, rotation, translation, turn, pose_name, box)
                return True
        return False

    def try_table(spec, target) -> bool:
        if not room.tables:
            return False
        for _ in range(config.attempts):
            table = room.tables[int(rng.integers(len(room.tables)))]
            shape, top_z, hx, hy = table.top
            turn = rng.uniform(0, 2 * math.pi)
            half = _half_extent(target)[:2]
            reach = float(np.hypot(*half))
            if shape == "round":
                r = (hx - reach) * math.sqrt(rng.uniform())
                if r < 0:
                    return False
                a = rng.uniform(0, 2 * math.pi)
                local = np.array([r * math.cos(a), r * math.sin(a)])
            else:
                if hx < reach or hy < reach:
                    return False
                local = rng.uniform(-1, 1, 2) * (np.array([hx, hy]) - reach)
            anchor = table.centre + local @ table.axes
            rotation, translation, box = _posed_box(target, np.eye(3), turn, anchor, top_z + 5e-4)
            if room.fits(box, np.array([*box.centre, (box.z0 + box.z1) / 2])):
                add(spec, target, rotation, translation, turn, "table", box)
                return True
        return False

    def try_chair_at_table(spec, target) -> bool:
        if not room.tables:
            return False
        half = _half_extent(target)
        for _ in range(config.attempts):
            table = room.tables[int(rng.integers(len(room.tables)))]
            _, _, hx, hy = table.top
            phi = rng.uniform(0, 2 * math.pi)
            c, s = math.cos(phi), math.sin(phi)
            border = min(hx / max(abs(c), 1e-6), hy / max(abs(s), 1e-6)) if table.top[0] == "rect" else hx
            out = table.axes.T @ np.array([c, s])  # world direction from the table's centre
            anchor = table.centre + out * (border + half[0] + rng.uniform(0.02, 0.2))
            turn = math.atan2(out[1], out[0]) + math.radians(rng.uniform(-25, 25))  # back (+x) away from the table
            rotation, translation, box = _posed_box(target, np.eye(3), turn, anchor, 0.0)
            if room.fits(box, np.array([*box.centre, (box.z0 + box.z1) / 2])):
                add(spec, target, rotation, translation, turn, "floor", box)
                return True
        return False

    def try_guitar(spec, target) -> bool:
        choice = rng.uniform()
        if walls and choice < 0.4:
            wall = walls[int(rng.integers(len(walls)))]
            tilt = rot_y(-math.radians(90 - rng.uniform(15, 25)))
            n = np.asarray(wall.normal[:2])
            turn = math.atan2(n[1], n[0])  # the tilted guitar's back (+x) towards the wall
            half_x = (np.asarray(target.part_mesh.mesh.vertices) @ tilt.T)[:, 0]
            half_x = (half_x.max() - half_x.min()) / 2
            for _ in range(config.attempts):
                along = rng.uniform(-3.0, 3.0) * np.array([-n[1], n[0]])
                anchor = n * (wall.offset - half_x - 0.004) + along
                rotation, translation, box = _posed_box(target, tilt, turn, anchor, 0.0)
                if room.fits(box, np.array([*box.centre, (box.z0 + box.z1) / 2]), wall_margin=0.0):
                    add(spec, target, rotation, translation, turn, "leaning", box)
                    return True
        if choice < 0.7:
            return try_floor(spec, target, rot_y(-math.radians(90 - rng.uniform(5, 15))), "standing")
        return try_floor(spec, target, np.eye(3), "lying")

    n_tables = int(rng.integers(config.tables[0], config.tables[1] + 1)) if "table" in kinds else 0
    for _ in range(n_tables):
        spec = distractor_pool(rng, "table")
        target = target_of(spec)
        if try_floor(spec, target, nearest=config.table_nearest_m):
            room.boxes[-1].top = target.part_mesh.top
            room.tables.append(room.boxes[-1])
    n_class = int(rng.integers(config.class_objects[0], config.class_objects[1] + 1))
    for _ in range(n_class):
        class_name = classes[int(rng.integers(len(classes)))]
        spec = class_pool(rng, class_name)
        target = target_of(spec)
        if class_name == "guitar":
            try_guitar(spec, target)
        elif class_name == "chair":
            (rng.uniform() < config.p_chair_at_table and try_chair_at_table(spec, target)) or try_floor(spec, target)
        elif class_name in FLOOR_CLASSES or (class_name == "lamp" and 2 * _half_extent(target)[2] > FLOOR_LAMP_M):
            try_floor(spec, target)
        else:
            (rng.uniform() < config.p_on_table and try_table(spec, target)) or try_floor(spec, target)
    small = [k for k in kinds if k not in FLOOR_KINDS]
    large = [k for k in kinds if k in FLOOR_KINDS and k != "table"]
    every = small + large
    if every:
        for _ in range(int(rng.integers(config.distractors[0], config.distractors[1] + 1))):
            kind = every[int(rng.integers(len(every)))]
            spec = distractor_pool(rng, kind)
            target = target_of(spec)
            if kind in small and rng.uniform() < config.p_on_table and try_table(spec, target):
                continue
            try_floor(spec, target)

    light_az = rng.uniform(0.0, 2.0 * math.pi)
    light_el = math.radians(rng.uniform(*looks.light_elevation_deg))
    light = (math.cos(light_el) * math.cos(light_az), math.cos(light_el) * math.sin(light_az), math.sin(light_el))
    view = RoomView(
        seed=int(seed),
        camera_pose=pose,
        light_direction=light,
        light_strength=float(rng.uniform(*looks.light_strength)),
        ambient=float(rng.uniform(*looks.ambient)),
        ground_albedo=float(rng.uniform(*looks.ground_albedo)),
        background_intensity=float(rng.uniform(*looks.background_intensity)),
        intensity_noise=float(rng.uniform(*looks.intensity_noise)),
        walls=tuple(walls),
    )
    layout = Layout(view=view, placed=[])
    for k, (spec, target, rotation, translation, yaw, pose_name, centre3) in enumerate(layout_items, start=1):
        albedo = rng.uniform(*looks.part_albedo, size=len(FULL_PARTS) + 1)
        layout.placed.append(Placed(target, rotation, translation, k, albedo))
        layout.specs.append(spec)
        layout.poses.append(pose_name)
        layout.rotations.append(rotation_label(yaw, centre3, pose[:3, 3]))
    return layout


def object_class(spec) -> str:
    """The class answer of a placed spec: its class, ``unknown`` for distractors and tables."""
    return UNKNOWN if isinstance(spec, DistractorSpec) else spec.class_name


def object_kind(spec) -> str:
    """Finer name of what a spec is: its class, or the distractor kind (``table``, ``mug``, ...)."""
    return spec.kind if isinstance(spec, DistractorSpec) else spec.class_name


# --------------------------------------------------------------------------- one room scene: truth and segments


@dataclass
class RoomObject:
    """Truth of one object of a room frame (``object_id`` = its value in the instance image)."""

    object_id: int
    class_name: str
    kind: str
    instance_id: str
    pose: str
    rotation_deg: float
    visible_fraction: float
    cut: bool
    #: Its segments: {segment id: full-part index} (``len(FULL_PARTS)`` = unknown part).
    labels: dict[int, int]
    #: Pixels of each of its segments at full resolution.
    pixels: dict[int, int]
    crop: object | None = None

    def truth(self) -> dict:
        """The ``objects`` entry of ``NAME.truth.json``."""
        return {
            "id": self.object_id,
            "class": self.class_name,
            "segment_ids": sorted(self.labels),
            "rotation": round(self.rotation_deg, 4),
            "visible_fraction": round(self.visible_fraction, 4),
            "cut": self.cut,
            "kind": self.kind,
            "instance": self.instance_id,
            "pose": self.pose,
        }


@dataclass
class RoomSample:
    """One generated room scene: clean render, noisy depth, segments of every object, per-object truth."""

    frame: object  # training.render.RoomFrame
    noisy_depth: np.ndarray
    segments: np.ndarray
    objects: list[RoomObject]
    seed: int


def part_name(index: int) -> str:
    """Full-part name of a part index, ``unknown`` for ``len(FULL_PARTS)``."""
    return UNKNOWN if index == len(FULL_PARTS) else FULL_PARTS[index]


def segment_objects(frame, noisy_depth: np.ndarray, seed: int, segmenter) -> tuple[np.ndarray, list[dict[int, int]]]:
    """Segment every visible object of ``frame`` on its own (``training.segmenter.segment``, each with its
    own seed) and give all segments scene-wide unique random ids. Returns the uint16 segment image
    (0 = floor, walls, background or dropped) and per object id (1..N, index id - 1) {segment id: part}."""
    from training.segmenter import segment

    n_objects = max(frame.visible_px, default=0)
    local: list[tuple[np.ndarray, dict[int, int]]] = []
    for k in range(1, n_objects + 1):
        if not frame.visible_px.get(k):
            local.append((None, {}))
            continue
        parts = np.where(frame.instance == k, frame.part_index, 0)
        object_seed = int(np.random.SeedSequence([int(seed), 17, k]).generate_state(1)[0])
        local.append(segment(parts, object_seed, segmenter, valid_depth=noisy_depth > 0))
    total = sum(len(labels) for _, labels in local)
    rng = np.random.default_rng([int(seed), 19])
    new_ids = iter(rng.choice(np.arange(1, 65536), size=total, replace=False).tolist())
    segments = np.zeros(frame.instance.shape, dtype=np.uint16)
    out: list[dict[int, int]] = []
    for seg, labels in local:
        mine: dict[int, int] = {}
        if labels:
            lookup = np.zeros(max(labels) + 1, dtype=np.uint16)
            for old in sorted(labels):
                lookup[old] = new = next(new_ids)
                mine[new] = labels[old]
            inside = seg > 0
            segments[inside] = lookup[seg[inside]]
        out.append(mine)
    return segments, out


def make_room_scene(
    seed: int,
    class_pool: Callable,
    distractor_pool: Callable,
    target_of: Callable,
    config: RoomConfig = RoomConfig(),
    looks: SceneConfig = SceneConfig(),
    noise=None,
    segmenter=None,
    classes: Sequence[str] = CLASSES,
    kinds: Sequence[str] = (),
    with_crops: bool = True,
    max_attempts: int = 8,
    appearance=None,
) -> RoomSample:
    """Draw, render, corrupt and segment one room scene (and crop every segmented object).

    A scene in which no object of the 8 classes keeps a segment is drawn again from a seed derived from
    ``seed``; the returned ``seed`` is the one used. Objects that show no pixel are left out of ``objects``.
    """
    from service.camera import depth_to_metres
    from service.crops import crop_object
    from training.appearance import randomise_appearance
    from training.kinect import KinectNoise, apply_noise
    from training.render import render_room
    from training.segmenter import SegmenterConfig

    noise = noise or KinectNoise()
    segmenter = segmenter or SegmenterConfig()
    for attempt in range(max_attempts):
        used = seed if attempt == 0 else int(np.random.SeedSequence([seed, attempt]).generate_state(1)[0])
        layout = sample_layout(used, class_pool, distractor_pool, target_of, config, looks, classes, kinds)
        frame = render_room(layout.placed, layout.view)
        if appearance is not None and appearance.enabled:  # before the noise, as training.data_engine.make_scene
            regions = frame.instance.astype(np.int32) * (len(FULL_PARTS) + 2) + frame.part_index  # parts per object
            rng = np.random.default_rng([used, 4])
            grey, _ = randomise_appearance(frame.intensity, regions, rng, appearance, frame.depth)
            frame = replace(frame, intensity=grey)
        noisy = apply_noise(frame.depth, used, noise, frame.cos_incidence, frame.intensity)
        segments, labels = segment_objects(frame, noisy, used, segmenter)
        objects = []
        for placed, spec, pose, rotation, mine in zip(
            layout.placed, layout.specs, layout.poses, layout.rotations, labels, strict=True
        ):
            k = placed.object_id
            if not frame.visible_px.get(k):
                continue
            objects.append(
                RoomObject(k, object_class(spec), object_kind(spec), spec.instance_id, pose, rotation,
                           frame.visible_fraction(k), frame.cut[k], mine, {})
            )  # fmt: skip
        if any(o.labels and o.class_name != UNKNOWN for o in objects):
            break
    else:
        raise RuntimeError(f"no segmented object of the 8 classes in {max_attempts} room scenes from seed {seed}")
    counts = np.bincount(segments.ravel(), minlength=int(segments.max()) + 1)
    z = depth_to_metres(noisy) if with_crops else None
    for obj in objects:
        obj.pixels = {i: int(counts[i]) for i in sorted(obj.labels)}
        if with_crops and obj.labels:
            obj.crop = crop_object(frame.intensity, z, segments, sorted(obj.labels), frame.intrinsics)
    return RoomSample(frame, noisy, segments, objects, used)
