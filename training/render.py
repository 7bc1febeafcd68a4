"""RGB-D scene rendering by CPU ray casting (trimesh + embreex).

A scene is one object instance standing on the ground plane z = 0, seen by a Kinect-like pinhole
camera (640x480, ``service.camera.Intrinsics``) under one directional light plus ambient light.

Frames: the world frame is z up with the ground at z = 0 (metres); the object's canonical pose
stands on z = 0 centred on the z axis and is turned by ``yaw`` about z. Rendering happens in the
object's own (canonical) frame, so one BVH per mesh serves every scene of that instance: the camera
and the light are turned by ``-yaw`` instead of the mesh. The camera frame is OpenCV (x right,
y down, z forward). Rotation label: ``(yaw - (azimuth + 90)) mod 360`` degrees (docs/conventions.md).

Room scenes (``render_room``): several posed objects (one BVH of all their meshes per scene), the floor
and up to a few walls (analytic planes), truth per pixel (full part, object id) and each object's visible
fraction; see ``training.rooms``.

Speed: the ground plane is intersected analytically, mesh rays are cast only inside the projected
bounding box of the mesh, shadow rays only where a shadow can fall.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

import cv2
import numpy as np
import trimesh
from embreex import rtcore_scene
from embreex.mesh_construction import TriangleMesh

from service.camera import Intrinsics
from service.labels import FULL_PARTS
from training.kinect import standard_normal

IMAGE_WIDTH = 640
IMAGE_HEIGHT = 480
#: Clean depth beyond this many metres (ground towards the horizon) is stored as 0 (no reading).
MAX_CLEAN_DEPTH_M = 60.0
#: Offset in metres of shadow-ray origins along the surface normal, to step off the surface.
_SHADOW_EPS = 2e-4


class PartMeshLike(Protocol):
    """What the renderer needs of ``training.shapes.PartMesh``."""

    mesh: trimesh.Trimesh
    face_parts: np.ndarray
    class_name: str


@dataclass(frozen=True)
class SceneConfig:
    """Ranges scenes are sampled from (degrees, metres, pixels, albedo/intensity fractions)."""

    elevation_deg: tuple[float, float] = (10.0, 60.0)
    distance_m: tuple[float, float] = (0.6, 2.5)
    #: Projected diameter of the object's bounding sphere, pixels; the camera distance follows from it.
    object_span_px: tuple[float, float] = (170.0, 380.0)
    #: Standard deviation of the look-at jitter as a fraction of the bounding-sphere radius.
    look_at_jitter: float = 0.06
    light_elevation_deg: tuple[float, float] = (25.0, 85.0)
    light_strength: tuple[float, float] = (0.55, 1.0)
    ambient: tuple[float, float] = (0.15, 0.4)
    part_albedo: tuple[float, float] = (0.35, 0.95)
    ground_albedo: tuple[float, float] = (0.2, 0.7)
    background_intensity: tuple[float, float] = (0.05, 0.3)
    #: Standard deviation of the intensity sensor noise, grey levels (of 255).
    intensity_noise: tuple[float, float] = (0.5, 3.0)


@dataclass(frozen=True)
class Scene:
    """One scene's parameters. Angles in degrees, lengths in metres, world frame (z up)."""

    seed: int
    yaw_deg: float
    azimuth_deg: float
    elevation_deg: float
    distance_m: float
    look_at: tuple[float, float, float]
    #: Unit vector towards the light, world frame.
    light_direction: tuple[float, float, float]
    light_strength: float
    ambient: float
    #: Albedo of each full part (index into ``FULL_PARTS``), in [0, 1].
    part_albedo: tuple[float, ...]
    ground_albedo: float
    background_intensity: float
    intensity_noise: float
    intrinsics: Intrinsics = field(default_factory=Intrinsics)
    width: int = IMAGE_WIDTH
    height: int = IMAGE_HEIGHT

    def camera_position(self) -> np.ndarray:
        """Camera centre in the world frame, metres."""
        az, el = math.radians(self.azimuth_deg), math.radians(self.elevation_deg)
        offset = self.distance_m * np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
        return np.asarray(self.look_at, dtype=np.float64) + offset

    def camera_pose(self) -> np.ndarray:
        """4x4 world-from-camera transform (OpenCV camera axes: x right, y down, z forward)."""
        position = self.camera_position()
        forward = np.asarray(self.look_at, dtype=np.float64) - position
        forward /= np.linalg.norm(forward)
        right = np.cross(forward, [0.0, 0.0, 1.0])
        right /= np.linalg.norm(right)
        down = np.cross(forward, right)
        pose = np.eye(4)
        pose[:3, 0], pose[:3, 1], pose[:3, 2], pose[:3, 3] = right, down, forward, position
        return pose

    @property
    def rotation_deg(self) -> float:
        """The rotation label in [0, 360): ``(yaw - (az + 90)) mod 360``, ``az`` = camera azimuth about the object."""
        position = self.camera_position()
        az = math.degrees(math.atan2(position[1], position[0]))
        return float((self.yaw_deg - (az + 90.0)) % 360.0)


def _first_hits(bvh: rtcore_scene.EmbreeScene, offset: np.ndarray, origin: np.ndarray, directions: np.ndarray):
    """(N,) int64 first face hit by each ray from ``origin`` (-1 = none); ``offset``: the BVH's vertex shift."""
    origins = np.broadcast_to((origin - offset).astype(np.float32), directions.shape)
    return np.asarray(bvh.run(np.ascontiguousarray(origins), directions.astype(np.float32)), np.int64)


def _occluded(bvh: rtcore_scene.EmbreeScene, offset: np.ndarray, origins: np.ndarray, direction: np.ndarray):
    """(N,) bool: whether rays from ``origins`` towards ``direction`` hit the BVH's mesh."""
    if len(origins) == 0:
        return np.zeros(0, dtype=bool)
    dirs = np.ascontiguousarray(np.broadcast_to(direction.astype(np.float32), origins.shape))
    hit = bvh.run((origins - offset).astype(np.float32), dirs, query="OCCLUDED")
    return np.asarray(hit) != -1


def _shade_hits(
    cam: np.ndarray,
    vv: np.ndarray,
    uu: np.ndarray,
    d: np.ndarray,
    f: np.ndarray,
    face_normals: np.ndarray,
    face_origins: np.ndarray,
    t_behind: np.ndarray,
    light: np.ndarray,
    occluded: Callable[[np.ndarray, np.ndarray], np.ndarray],
) -> tuple[np.ndarray, ...]:
    """The hits of rays ``d`` (pixels ``vv``, ``uu``) on faces ``f`` that lie in front of the camera and of the
    background distance ``t_behind`` (per pixel, ray units), with their shading: returns ``(vv, uu, f, t_hit,
    cos_inc, n_dot_l)``, the incidence cosine to the ray and the unshadowed light cosine (0 where
    ``occluded(points, light)``: a ray from the surface towards the light is blocked)."""
    n = face_normals[f]
    n_dot_d = np.einsum("ij,ij->i", n, d)
    t_hit = np.einsum("ij,ij->i", n, face_origins[f] - cam) / n_dot_d
    keep = (t_hit > 0) & ~(t_hit > t_behind[vv, uu])
    vv, uu, f, d, n, n_dot_d, t_hit = (a[keep] for a in (vv, uu, f, d, n, n_dot_d, t_hit))
    n = np.where((n_dot_d > 0)[:, None], -n, n)  # shading normals face the camera
    cos_inc = np.abs(n_dot_d) / np.linalg.norm(d, axis=1)
    n_dot_l = np.clip(n @ light, 0.0, None)
    lit = n_dot_l > 0
    points = cam + d[lit] * t_hit[lit, None] + n[lit] * _SHADOW_EPS
    n_dot_l[np.flatnonzero(lit)[occluded(points, light)]] = 0.0
    return vv, uu, f, t_hit, cos_inc, n_dot_l


@dataclass
class RenderTarget:
    """A mesh prepared for rendering: its BVH and per-face data, built once per instance."""

    part_mesh: PartMeshLike
    instance_id: str
    #: Embree BVH of the mesh, its vertices shifted by ``offset`` (float32 precision near the origin).
    scene: rtcore_scene.EmbreeScene
    offset: np.ndarray
    #: (F, 3) unit face normals, canonical object frame.
    face_normals: np.ndarray
    #: (F, 3) first vertex of each face, canonical object frame, metres.
    face_origins: np.ndarray
    #: (8, 3) corners of the axis-aligned bounding box, canonical object frame, metres.
    box_corners: np.ndarray
    #: Centre (0, 0, h/2) and radius of the bounding sphere about it, metres.
    centre: np.ndarray
    radius: float

    def first_hits(self, origin: np.ndarray, directions: np.ndarray) -> np.ndarray:
        """(N,) int64 index of the first face each ray from ``origin`` hits, -1 = none (object frame)."""
        return _first_hits(self.scene, self.offset, origin, directions)

    def occluded(self, origins: np.ndarray, direction: np.ndarray) -> np.ndarray:
        """(N,) bool: whether rays from ``origins`` towards ``direction`` hit the mesh (object frame)."""
        return _occluded(self.scene, self.offset, origins, direction)

    @property
    def class_name(self) -> str:
        return self.part_mesh.class_name


def prepare(part_mesh: PartMeshLike, instance_id: str = "") -> RenderTarget:
    """Build the BVH of ``part_mesh`` (metres, z up, standing on z = 0) for repeated rendering."""
    mesh = part_mesh.mesh
    face_parts = np.asarray(part_mesh.face_parts)
    if face_parts.shape != (len(mesh.faces),):
        raise ValueError(f"face_parts has shape {face_parts.shape}, expected ({len(mesh.faces)},)")
    if face_parts.min() < 0 or face_parts.max() > len(FULL_PARTS):  # len(FULL_PARTS): a distractor's unknown part
        raise ValueError("face_parts must index service.labels.FULL_PARTS (or be len(FULL_PARTS), unknown)")
    bounds = np.asarray(mesh.bounds, dtype=np.float64)
    corners = np.array([[x, y, z] for x in bounds[:, 0] for y in bounds[:, 1] for z in bounds[:, 2]])
    centre = np.array([0.0, 0.0, 0.5 * (bounds[0, 2] + bounds[1, 2])])
    radius = float(np.linalg.norm(np.asarray(mesh.vertices) - centre, axis=1).max())
    scene = rtcore_scene.EmbreeScene()
    TriangleMesh(
        scene=scene,
        vertices=(np.asarray(mesh.vertices) - centre).astype(np.float32),
        indices=np.asarray(mesh.faces).astype(np.int32),
    )
    return RenderTarget(
        part_mesh=part_mesh,
        instance_id=instance_id,
        scene=scene,
        offset=centre,
        face_normals=np.asarray(mesh.face_normals, dtype=np.float64),
        face_origins=np.asarray(mesh.vertices, dtype=np.float64)[np.asarray(mesh.faces)[:, 0]],
        box_corners=corners,
        centre=centre,
        radius=radius,
    )


def sample_scene(target: RenderTarget, seed: int, config: SceneConfig = SceneConfig()) -> Scene:
    """Scene parameters drawn deterministically from ``seed``; the distance makes the object fill
    ``config.object_span_px`` pixels (bounding-sphere diameter), within ``config.distance_m``."""
    rng = np.random.default_rng(seed)
    intr = Intrinsics()
    span = rng.uniform(*config.object_span_px)
    distance = float(np.clip(intr.fx * 2.0 * target.radius / span, *config.distance_m))
    jitter = rng.normal(0.0, config.look_at_jitter * target.radius, size=3)
    light_az = rng.uniform(0.0, 2.0 * math.pi)
    light_el = math.radians(rng.uniform(*config.light_elevation_deg))
    light = (
        math.cos(light_el) * math.cos(light_az),
        math.cos(light_el) * math.sin(light_az),
        math.sin(light_el),
    )
    return Scene(
        seed=int(seed),
        yaw_deg=float(rng.uniform(0.0, 360.0)),
        azimuth_deg=float(rng.uniform(-180.0, 180.0)),
        elevation_deg=float(rng.uniform(*config.elevation_deg)),
        distance_m=distance,
        look_at=tuple(float(c) for c in target.centre + jitter),
        light_direction=light,
        light_strength=float(rng.uniform(*config.light_strength)),
        ambient=float(rng.uniform(*config.ambient)),
        part_albedo=tuple(float(a) for a in rng.uniform(*config.part_albedo, size=len(FULL_PARTS))),
        ground_albedo=float(rng.uniform(*config.ground_albedo)),
        background_intensity=float(rng.uniform(*config.background_intensity)),
        intensity_noise=float(rng.uniform(*config.intensity_noise)),
        intrinsics=intr,
    )


@dataclass
class RenderedFrame:
    """A clean rendered frame.

    ``intensity``: (H, W) uint8 grey. ``depth``: (H, W) uint16 millimetres (camera z), 0 = nothing.
    ``part_index``: (H, W) int16, full-part index + 1, 0 = ground/background.
    ``cos_incidence``: (H, W) float32, |cos| of the angle between view ray and surface normal (0 = none).
    ``camera_pose``: 4x4 world-from-camera. ``rotation_deg``: the rotation label.
    """

    intensity: np.ndarray
    depth: np.ndarray
    part_index: np.ndarray
    cos_incidence: np.ndarray
    intrinsics: Intrinsics
    camera_pose: np.ndarray
    rotation_deg: float
    class_name: str
    instance_id: str
    scene: Scene


@functools.lru_cache(maxsize=4)
def _pixel_rays(intr: Intrinsics, w: int, h: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Normalised image coordinates u' (W,), v' (H,) and ray lengths |(u', v', 1)| (H, W), float32."""
    us = ((np.arange(w) - intr.cx) / intr.fx).astype(np.float32)
    vs = ((np.arange(h) - intr.cy) / intr.fy).astype(np.float32)
    ray_len = np.sqrt(us[None, :] ** 2 + vs[:, None] ** 2 + 1.0)
    for a in (us, vs, ray_len):
        a.flags.writeable = False
    return us, vs, ray_len


def _rot_z(deg: float) -> np.ndarray:
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _pixel_box(points_cam: np.ndarray, intr: Intrinsics, width: int, height: int, margin: int = 2):
    """Pixel box (u0, v0, u1, v1), exclusive ends, covering camera-frame points; whole image if any is behind."""
    if np.any(points_cam[:, 2] <= 1e-6):
        return 0, 0, width, height
    u = intr.fx * points_cam[:, 0] / points_cam[:, 2] + intr.cx
    v = intr.fy * points_cam[:, 1] / points_cam[:, 2] + intr.cy
    u0 = int(np.clip(np.floor(u.min()) - margin, 0, width))
    u1 = int(np.clip(np.ceil(u.max()) + margin + 1, 0, width))
    v0 = int(np.clip(np.floor(v.min()) - margin, 0, height))
    v1 = int(np.clip(np.ceil(v.max()) + margin + 1, 0, height))
    return u0, v0, u1, v1


def _ground_shadow(target, ground_box, corner, cam, R, us, vs, depth_m, light) -> np.ndarray:
    """Shadow mask of the ground pixels ``ground_box`` (a window of the image at ``corner`` = (u0, v0))
    cast by ``target``; exact up to shadow details thinner than two pixels (``_coarse_shadow``)."""
    u0, v0 = corner

    def cast(vv: np.ndarray, uu: np.ndarray) -> np.ndarray:
        d = np.stack([us[uu + u0], vs[vv + v0], np.ones(len(uu), np.float32)], axis=1).astype(np.float64) @ R.T
        points = cam + d * depth_m[vv + v0, uu + u0, None]
        points[:, 2] = _SHADOW_EPS
        return target.occluded(points, light)

    return _coarse_shadow(ground_box, cast)


def _coarse_shadow(surface: np.ndarray, cast) -> np.ndarray:
    """Shadow mask of the pixels ``surface`` (H, W bool) of a smooth background surface.

    ``cast(vv, uu)`` -> bool shadow of those pixels, one ray each. Rays go from every second pixel in
    both directions first; a pixel whose 3x3 neighbourhood of such samples is all surface and all alike
    takes their value, the others (shadow edges, outlines) get their own ray.
    """
    known = surface[::2, ::2]
    coarse = np.zeros(known.shape, dtype=np.uint8)
    cv_, cu_ = np.nonzero(known)
    coarse[cv_, cu_] = cast(2 * cv_, 2 * cu_)
    kernel = np.ones((3, 3), np.uint8)
    certain = (cv2.erode(known.astype(np.uint8), kernel) > 0) & (
        (cv2.erode(coarse, kernel) > 0) | (cv2.dilate(coarse, kernel) == 0)
    )
    h, w = surface.shape
    shadow = np.repeat(np.repeat(coarse > 0, 2, axis=0), 2, axis=1)[:h, :w]
    exact = surface & ~np.repeat(np.repeat(certain, 2, axis=0), 2, axis=1)[:h, :w]
    ev, eu = np.nonzero(exact)
    shadow[ev, eu] = cast(ev, eu)
    return shadow & surface


def render(target: RenderTarget | PartMeshLike, scene: Scene) -> RenderedFrame:
    """Ray-cast ``scene`` of ``target`` (a prepared target, or a part mesh prepared on the fly)."""
    if not isinstance(target, RenderTarget):
        target = prepare(target)
    intr, w, h = scene.intrinsics, scene.width, scene.height
    pose = scene.camera_pose()
    to_object = _rot_z(-scene.yaw_deg)  # world -> canonical object frame
    R = to_object @ pose[:3, :3]  # object-from-camera rotation
    cam = to_object @ pose[:3, 3]  # camera centre, object frame
    light = to_object @ np.asarray(scene.light_direction)

    # Camera-frame ray directions (u', v', 1), so a ray parameter t is the camera-frame depth;
    # object-frame directions are R @ (u', v', 1).
    us, vs, ray_len = _pixel_rays(intr, w, h)

    # Ground plane z = 0 (analytic): t = -cam_z / dir_z where the ray points down.
    dz = (R[2, 0] * us[None, :] + R[2, 1] * vs[:, None] + R[2, 2]).astype(np.float32)
    with np.errstate(divide="ignore", invalid="ignore"):
        t_ground = np.where(dz < 0, np.float32(-cam[2]) / dz, np.float32(np.inf))
    ground = t_ground <= MAX_CLEAN_DEPTH_M
    depth_m = np.where(ground, t_ground, np.float32(0.0))
    cos_inc = np.where(ground, np.abs(dz) / ray_len, np.float32(0.0))
    radiance = np.full((h, w), scene.background_intensity, dtype=np.float32)
    radiance[ground] = scene.ground_albedo * (scene.ambient + scene.light_strength * max(light[2], 0.0))

    # Mesh rays inside the projected bounding box (object pixels = mesh hits in front of the ground).
    u0, v0, u1, v1 = _pixel_box((target.box_corners - cam) @ R, intr, w, h)
    part_index = np.zeros((h, w), dtype=np.int16)
    if u1 > u0 and v1 > v0:
        grid = np.stack(np.broadcast_arrays(us[None, u0:u1], vs[v0:v1, None], np.float32(1.0)), axis=-1)
        box_dirs = grid.reshape(-1, 3).astype(np.float64) @ R.T
        prim = target.first_hits(cam, box_dirs).reshape(v1 - v0, u1 - u0)
        vv, uu = np.nonzero(prim >= 0)
        f = prim[vv, uu]
        d = box_dirs.reshape(v1 - v0, u1 - u0, 3)[vv, uu]
        vv, uu, f, t_hit, cos, n_dot_l = _shade_hits(
            cam, vv + v0, uu + u0, d, f, target.face_normals, target.face_origins, t_ground, light, target.occluded
        )
        ground[vv, uu] = False
        depth_m[vv, uu] = t_hit
        cos_inc[vv, uu] = cos
        part = np.asarray(target.part_mesh.face_parts, dtype=np.int64)[f]
        albedo = np.asarray(scene.part_albedo)[part]
        radiance[vv, uu] = albedo * (scene.ambient + scene.light_strength * n_dot_l)
        part_index[vv, uu] = part + 1

    # Cast shadows on the ground, only inside the image box of the shadow's possible footprint.
    if light[2] > 0:
        footprint = target.box_corners - np.outer(target.box_corners[:, 2] / light[2], light)
        su0, sv0, su1, sv1 = _pixel_box((np.vstack([target.box_corners, footprint]) - cam) @ R, intr, w, h)
        shadow = _ground_shadow(target, ground[sv0:sv1, su0:su1], (su0, sv0), cam, R, us, vs, depth_m, light)
        radiance[sv0:sv1, su0:su1][shadow] = scene.ground_albedo * scene.ambient

    rng = np.random.default_rng([scene.seed, 1])
    grey = radiance * np.float32(255.0) + standard_normal(rng, (h, w)) * np.float32(scene.intensity_noise)
    intensity = np.clip(np.rint(grey), 0, 255).astype(np.uint8)
    depth_mm = np.clip(np.rint(depth_m * 1000.0), 0, 65535).astype(np.uint16)
    return RenderedFrame(
        intensity=intensity,
        depth=depth_mm,
        part_index=part_index,
        cos_incidence=cos_inc.astype(np.float32, copy=False),
        intrinsics=intr,
        camera_pose=pose,
        rotation_deg=scene.rotation_deg,
        class_name=target.class_name,
        instance_id=target.instance_id,
        scene=scene,
    )


# --------------------------------------------------------------------------- room scenes (several objects)


@dataclass(frozen=True)
class Placed:
    """One object of a room scene: a prepared target posed in the world frame (metres, z up).

    World point = ``rotation @ object point + translation``. ``object_id`` >= 1 is its value in the
    instance image; ``albedo`` (len(FULL_PARTS) + 1,) in [0, 1] per full part (the last: unknown).
    """

    target: RenderTarget
    rotation: np.ndarray
    translation: np.ndarray
    object_id: int
    albedo: np.ndarray

    def world_corners(self) -> np.ndarray:
        """(8, 3) corners of the object's bounding box in the world frame, metres."""
        return self.target.box_corners @ self.rotation.T + self.translation


@dataclass(frozen=True)
class Wall:
    """A vertical wall plane ``normal . x = offset`` (world frame, metres); ``normal`` is horizontal and
    points out of the room (away from the camera and the objects)."""

    normal: tuple[float, float, float]
    offset: float
    albedo: float


@dataclass(frozen=True)
class RoomView:
    """Camera, light and background of a room scene. Camera pose: 4x4 world-from-camera (OpenCV axes)."""

    seed: int
    camera_pose: np.ndarray
    #: Unit vector towards the light, world frame.
    light_direction: tuple[float, float, float]
    light_strength: float
    ambient: float
    ground_albedo: float
    background_intensity: float
    intensity_noise: float
    walls: tuple[Wall, ...] = ()
    intrinsics: Intrinsics = field(default_factory=Intrinsics)
    width: int = IMAGE_WIDTH
    height: int = IMAGE_HEIGHT


@dataclass
class RoomFrame:
    """A clean rendered room frame.

    ``intensity`` (H, W) uint8, ``depth`` (H, W) uint16 mm (camera z, 0 = nothing), ``part_index`` (H, W)
    int16 full-part index + 1 (``len(FULL_PARTS) + 1`` = a distractor's unknown part, 0 = floor, walls,
    background), ``instance`` (H, W) int16 object id (0 = floor, walls, background), ``cos_incidence``
    (H, W) float32. Per object id: ``visible_px`` (pixels it shows), ``unoccluded_px`` (pixels it would
    show alone in an unbounded image: exact inside the image, the part beyond the border estimated on a
    grid of ``stride`` pixels) and ``cut`` (whether some of it lies beyond the image border).
    """

    intensity: np.ndarray
    depth: np.ndarray
    part_index: np.ndarray
    instance: np.ndarray
    cos_incidence: np.ndarray
    intrinsics: Intrinsics
    camera_pose: np.ndarray
    visible_px: dict[int, int]
    unoccluded_px: dict[int, float]
    cut: dict[int, bool]
    view: RoomView

    def visible_fraction(self, object_id: int) -> float:
        """Visible pixels / pixels unoccluded and uncut, in [0, 1]."""
        return float(self.visible_px[object_id] / self.unoccluded_px[object_id]) if self.visible_px[object_id] else 0.0


#: Rays beyond the image border used to estimate an object's cut-off pixels, at most this many per object.
_BEYOND_BORDER_RAYS = 20_000


def _unbounded_box(points_cam: np.ndarray, intr: Intrinsics, width: int, height: int) -> tuple[int, int, int, int]:
    """Pixel box (u0, v0, u1, v1) of camera-frame points, not clipped to the image but to three image sizes;
    points behind the camera give that whole range."""
    limits = (-width, -height, 2 * width, 2 * height)
    if np.any(points_cam[:, 2] <= 1e-6):
        return limits
    u = intr.fx * points_cam[:, 0] / points_cam[:, 2] + intr.cx
    v = intr.fy * points_cam[:, 1] / points_cam[:, 2] + intr.cy
    u0, u1 = (int(np.clip(x, limits[0], limits[2])) for x in (np.floor(u.min()) - 2, np.ceil(u.max()) + 3))
    v0, v1 = (int(np.clip(y, limits[1], limits[3])) for y in (np.floor(v.min()) - 2, np.ceil(v.max()) + 3))
    return u0, v0, u1, v1


def _directions(intr: Intrinsics, uu: np.ndarray, vv: np.ndarray, R: np.ndarray) -> np.ndarray:
    """(N, 3) float64 world directions (u', v', 1) rotated by ``R`` of pixels (uu, vv), any position."""
    d = np.stack([(uu - intr.cx) / intr.fx, (vv - intr.cy) / intr.fy, np.ones(len(uu))], axis=1)
    return d @ R.T


def render_room(objects: list[Placed], view: RoomView) -> RoomFrame:
    """Ray-cast a room: the floor z = 0 and ``view.walls`` (analytic planes) and ``objects`` (one BVH of all
    their posed meshes, built per scene), Lambert shading with cast shadows on every surface."""
    intr, w, h = view.intrinsics, view.width, view.height
    pose = np.asarray(view.camera_pose, dtype=np.float64)
    R, cam = pose[:3, :3], pose[:3, 3]
    light = np.asarray(view.light_direction, dtype=np.float64)
    us, vs, ray_len = _pixel_rays(intr, w, h)
    Rf = R.astype(np.float32)

    def world_component(v: np.ndarray) -> np.ndarray:
        """(H, W) float32 ``v . (R @ (u', v', 1))`` for every pixel (a world direction component)."""
        a = v @ Rf
        return a[0] * us[None, :] + a[1] * vs[:, None] + a[2]

    # Background: the nearest of the floor and the walls (the camera is inside the room). ``dn``: the
    # view ray's component along the hit surface's normal (for the incidence angle).
    surface = np.zeros((h, w), dtype=np.int8)  # 0 floor, i + 1 wall i
    dn_bg = world_component(np.array([0, 0, 1], np.float32))
    with np.errstate(divide="ignore", invalid="ignore"):
        t_bg = np.where(dn_bg < 0, np.float32(-cam[2]) / dn_bg, np.float32(np.inf))
        for i, wall in enumerate(view.walls):
            n = np.asarray(wall.normal, dtype=np.float32)
            dn = world_component(n)
            t_wall = np.where(dn > 0, np.float32(wall.offset - n @ cam) / dn, np.float32(np.inf))
            nearer = t_wall < t_bg
            surface[nearer] = i + 1
            t_bg = np.where(nearer, t_wall, t_bg)
            dn_bg = np.where(nearer, dn, dn_bg)
    background = t_bg <= MAX_CLEAN_DEPTH_M
    # Outward normals of the background surfaces facing the camera: floor +z, wall -normal.
    normals = np.array([[0.0, 0.0, 1.0]] + [[-c for c in wall.normal] for wall in view.walls])
    albedos = np.array([view.ground_albedo] + [wall.albedo for wall in view.walls], dtype=np.float32)
    depth_m = np.where(background, t_bg, np.float32(0.0))
    cos_inc = np.where(background, np.abs(dn_bg) / ray_len, np.float32(0.0))
    n_dot_l_bg = np.clip(normals @ light, 0.0, None).astype(np.float32)
    radiance = np.full((h, w), view.background_intensity, dtype=np.float32)
    lit_level = albedos * (view.ambient + view.light_strength * n_dot_l_bg)
    radiance[background] = lit_level[surface[background]]

    part_index = np.zeros((h, w), dtype=np.int16)
    instance = np.zeros((h, w), dtype=np.int16)
    visible, unoccluded, cut = {}, {}, {}
    if objects:
        vertices, faces, face_object, face_part, face_normal, offset = [], [], [], [], [], 0
        for obj in objects:
            mesh = obj.target.part_mesh.mesh
            v = np.asarray(mesh.vertices) @ obj.rotation.T + obj.translation
            vertices.append(v)
            faces.append(np.asarray(mesh.faces) + offset)
            offset += len(v)
            face_object.append(np.full(len(mesh.faces), obj.object_id, dtype=np.int16))
            face_part.append(np.asarray(obj.target.part_mesh.face_parts, dtype=np.int64))
            face_normal.append(obj.target.face_normals @ obj.rotation.T)
        world_v = np.concatenate(vertices)
        world_f = np.concatenate(faces)
        face_object = np.concatenate(face_object)
        face_part = np.concatenate(face_part)
        face_normal = np.concatenate(face_normal)
        face_origin = world_v[world_f[:, 0]]
        face_albedo = np.concatenate(
            [np.asarray(o.albedo, dtype=np.float64)[np.asarray(o.target.part_mesh.face_parts)] for o in objects]
        )
        bvh = rtcore_scene.EmbreeScene()
        TriangleMesh(scene=bvh, vertices=(world_v - cam).astype(np.float32), indices=world_f.astype(np.int32))

        boxes = {o.object_id: _pixel_box((o.world_corners() - cam) @ R, intr, w, h) for o in objects}
        wanted = np.zeros((h, w), dtype=bool)
        for u0, v0, u1, v1 in boxes.values():
            wanted[v0:v1, u0:u1] = True
        vv, uu = np.nonzero(wanted)
        d = np.stack([us[uu], vs[vv], np.ones(len(uu), np.float32)], axis=1).astype(np.float64) @ R.T
        prim = _first_hits(bvh, cam, cam, d)
        hit = prim >= 0
        vv, uu, f, t_hit, cos, n_dot_l = _shade_hits(
            cam, vv[hit], uu[hit], d[hit], prim[hit], face_normal, face_origin, t_bg, light,
            functools.partial(_occluded, bvh, cam),
        )  # fmt: skip
        background[vv, uu] = False
        depth_m[vv, uu] = t_hit
        cos_inc[vv, uu] = cos
        radiance[vv, uu] = face_albedo[f] * (view.ambient + view.light_strength * n_dot_l)
        part_index[vv, uu] = face_part[f] + 1
        instance[vv, uu] = face_object[f]

        # Cast shadows on the floor and the walls, inside the image boxes of the objects' shadow volumes
        # (box corners and their projections along the light onto the floor).
        if light[2] > 0:
            in_shadow_box = np.zeros((h, w), dtype=bool)
            for o in objects:
                corners = o.world_corners()
                footprint = corners - np.outer(corners[:, 2] / light[2], light)
                u0, v0, u1, v1 = _pixel_box((np.vstack([corners, footprint]) - cam) @ R, intr, w, h)
                in_shadow_box[v0:v1, u0:u1] = True
            lit_bg = background & in_shadow_box & (n_dot_l_bg[surface] > 0)
            for k in range(len(normals)):  # per surface, so the coarse samples never mix two planes
                mask = lit_bg & (surface == k)
                if not mask.any():
                    continue

                def cast(sv: np.ndarray, su: np.ndarray, k: int = k) -> np.ndarray:
                    dirs = np.stack([us[su], vs[sv], np.ones(len(su), np.float32)], axis=1).astype(np.float64) @ R.T
                    pts = cam + dirs * depth_m[sv, su, None] + normals[k] * _SHADOW_EPS
                    return _occluded(bvh, cam, pts, light)

                shadow = _coarse_shadow(mask, cast)
                radiance[shadow] = albedos[k] * view.ambient

        # Visible fraction: pixels each object would show alone. Inside the image only pixels where another
        # object is in front can hide it; beyond the border a grid of rays estimates the cut-off part.
        for o in objects:
            k = o.object_id
            target, rot = o.target, o.rotation
            origin = rot.T @ (cam - o.translation)
            u0, v0, u1, v1 = boxes[k]
            window = instance[v0:v1, u0:u1]
            hv, hu = np.nonzero((window > 0) & (window != k))
            hidden = 0
            if len(hv):
                dirs = _directions(intr, hu + u0, hv + v0, R) @ rot
                hidden = int((target.first_hits(origin, dirs) >= 0).sum())
            beyond = 0.0
            bu0, bv0, bu1, bv1 = _unbounded_box((o.world_corners() - cam) @ R, intr, w, h)
            outside_area = (bu1 - bu0) * (bv1 - bv0) - max(u1 - u0, 0) * max(v1 - v0, 0)
            if outside_area > 0:
                stride = max(2, math.ceil(math.sqrt(outside_area / _BEYOND_BORDER_RAYS)))
                gu, gv = np.meshgrid(np.arange(bu0, bu1, stride), np.arange(bv0, bv1, stride))
                outside = (gu < 0) | (gu >= w) | (gv < 0) | (gv >= h)
                gu, gv = gu[outside].astype(np.float64), gv[outside].astype(np.float64)
                if len(gu):
                    beyond = float((target.first_hits(origin, _directions(intr, gu, gv, R) @ rot) >= 0).sum())
                    beyond *= stride * stride
            shown = int((window == k).sum())
            visible[k], unoccluded[k], cut[k] = shown, shown + hidden + beyond, beyond > 0

    rng = np.random.default_rng([view.seed, 1])
    grey = radiance * np.float32(255.0) + standard_normal(rng, (h, w)) * np.float32(view.intensity_noise)
    intensity = np.clip(np.rint(grey), 0, 255).astype(np.uint8)
    depth_mm = np.clip(np.rint(depth_m * 1000.0), 0, 65535).astype(np.uint16)
    return RoomFrame(
        intensity=intensity,
        depth=depth_mm,
        part_index=part_index,
        instance=instance,
        cos_incidence=cos_inc,
        intrinsics=intr,
        camera_pose=pose,
        visible_px=visible,
        unoccluded_px=unoccluded,
        cut=cut,
        view=view,
    )
