"""Procedural part-labelled meshes for the 8 object classes: the data engine's shape library.

``catalogue(class_name)`` lists a fixed, deterministic set of instances (style + seed);
``build(spec)`` turns one into a :class:`PartMesh` in the canonical pose of docs/conventions.md
(metres, world frame z up, standing on z = 0, centred in x/y, characteristic part on +x; see
``training.normalize``). Each class module (``chair.py``, ``lamp.py``, ...) holds its styles:
structurally different designs whose continuous parameters are drawn from a numpy Generator seeded by
the spec, so the same spec always gives identical vertices.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from types import ModuleType

import numpy as np
import trimesh

from service.labels import CLASS_PARTS, CLASSES, FULL_PART_INDEX

from .primitives import merge


@dataclass(frozen=True)
class InstanceSpec:
    """One catalogue entry: which class, which position in the catalogue, which style, which seed."""

    class_name: str
    index: int
    style: str
    seed: int

    @property
    def instance_id(self) -> str:
        """Stable name such as ``"chair/017"`` (used in truth files)."""
        return f"{self.class_name}/{self.index:03d}"


@dataclass
class PartMesh:
    """A triangle mesh with one full-part label per face.

    ``mesh`` is in metres in the world frame (z up); ``face_parts`` is an (F,) int64 array of indices
    into ``service.labels.FULL_PARTS``, one per face of ``mesh``.
    """

    mesh: trimesh.Trimesh
    face_parts: np.ndarray
    class_name: str

    def __post_init__(self) -> None:
        if self.class_name not in CLASS_PARTS:
            raise ValueError(f"unknown class {self.class_name!r}; expected one of {CLASSES}")
        self.face_parts = np.asarray(self.face_parts, dtype=np.int64)
        if self.face_parts.shape != (len(self.mesh.faces),):
            raise ValueError(f"face_parts has shape {self.face_parts.shape}, mesh has {len(self.mesh.faces)} faces")

    def part_mask(self, part: str) -> np.ndarray:
        """Boolean face mask of the full part ``part`` (``"chair.seat"``) or short name (``"seat"``)."""
        full = part if "." in part else f"{self.class_name}.{part}"
        return self.face_parts == FULL_PART_INDEX[full]


def _class_modules() -> dict[str, ModuleType]:
    from . import candelabra, chair, four_legged, goblet, guitar, iron, lamp, vase

    modules = {
        "chair": chair,
        "lamp": lamp,
        "candelabra": candelabra,
        "guitar": guitar,
        "goblet": goblet,
        "vase": vase,
        "iron": iron,
        "four_legged": four_legged,
    }
    assert tuple(modules) == CLASSES
    return modules


def styles(class_name: str) -> tuple[str, ...]:
    """The style names of ``class_name`` in catalogue order."""
    return _module(class_name).STYLES


def _module(class_name: str) -> ModuleType:
    modules = _class_modules()
    if class_name not in modules:
        raise ValueError(f"unknown class {class_name!r}; expected one of {CLASSES}")
    return modules[class_name]


def assemble(class_name: str, parts: Sequence[tuple[str, trimesh.Trimesh]]) -> PartMesh:
    """Concatenate (short part name, mesh) pieces into one labelled :class:`PartMesh` (no pose change)."""
    if not parts:
        raise ValueError("assemble needs at least one part")
    labels = []
    for name, mesh in parts:
        full = f"{class_name}.{name}"
        if full not in FULL_PART_INDEX or name not in CLASS_PARTS[class_name]:
            raise ValueError(f"{name!r} is not a part of {class_name!r}: {CLASS_PARTS[class_name]}")
        labels.append(np.full(len(mesh.faces), FULL_PART_INDEX[full], dtype=np.int64))
    mesh = merge(m for _, m in parts)
    return PartMesh(mesh=mesh, face_parts=np.concatenate(labels), class_name=class_name)


def _instance_seed(class_name: str, index: int) -> int:
    return int(np.random.SeedSequence([CLASSES.index(class_name), index, 20170227]).generate_state(1)[0])


def catalogue(class_name: str, n: int = 120) -> list[InstanceSpec]:
    """The first ``n`` instances of ``class_name``: fixed and deterministic.

    Styles are dealt in rounds: each run of ``len(styles)`` consecutive indices holds every style once,
    in an order shuffled per round (fixed seed), so any contiguous slice of at least
    ``2 * len(styles) - 1`` entries (a 20% slice of 120) holds every style, and strided subsets
    (``index % k``) mix styles too.
    """
    names = _module(class_name).STYLES
    if n < 0:
        raise ValueError(f"n must be >= 0, got {n}")
    rng = np.random.default_rng([CLASSES.index(class_name), 7])
    order: list[str] = []
    while len(order) < n:
        order += [names[i] for i in rng.permutation(len(names))]
    return [InstanceSpec(class_name, i, order[i], _instance_seed(class_name, i)) for i in range(n)]


def build(spec: InstanceSpec) -> PartMesh:
    """Build the labelled mesh of ``spec`` in the canonical pose, at the metric size its generator drew."""
    from training.normalize import canonicalize

    module = _module(spec.class_name)
    if spec.style not in module.STYLES:
        raise ValueError(f"unknown {spec.class_name} style {spec.style!r}; expected one of {module.STYLES}")
    rng = np.random.default_rng(spec.seed)
    part_mesh = assemble(spec.class_name, module.generate(spec.style, rng))
    return canonicalize(part_mesh, keep_scale=True)


__all__ = ["InstanceSpec", "PartMesh", "assemble", "build", "catalogue", "styles"]
