"""The taxonomy: the one place that names object classes, full parts and reduced parts.

Orders are stable: index ``i`` of a list is output ``i`` of the matching network head,
and the lists are recorded in every exported model's metadata.

Two taxonomies: the closed one (8 classes, 28 full parts, 16 reduced parts; models without the answer
``unknown``, e.g. 1.2.0) and the open one, the same lists with ``unknown`` appended to each (9, 29, 17), so
indices 0..7 / 0..27 / 0..15 keep their meaning in both. :class:`Taxonomy` holds either.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

#: Object classes and their parts, in the paper's order.
CLASS_PARTS: dict[str, tuple[str, ...]] = {
    "chair": ("leg", "seat", "back"),
    "lamp": ("holder", "stand", "lamp"),
    "candelabra": ("candle", "handle", "flame", "stand"),
    "guitar": ("neck", "head", "body"),
    "goblet": ("stand", "handle", "container"),
    "vase": ("handle", "stand", "head", "container"),
    "iron": ("handle", "body", "iron"),
    "four_legged": ("body", "ears", "head", "leg", "tail"),
}

#: The 8 object classes.
CLASSES: tuple[str, ...] = tuple(CLASS_PARTS)

#: The object answer for anything that is none of the 8 classes (distractors, tables). Not in
#: ``CLASSES``: the 8-class lists and their order stay as models without the answer (1.2.0) expect.
#: Data with unknown objects encodes it as class index ``len(CLASSES)`` and, for their parts, full-part
#: index ``len(FULL_PARTS)`` (docs/conventions.md).
UNKNOWN = "unknown"

#: The 28 full parts, named ``<class>.<part>``.
FULL_PARTS: tuple[str, ...] = tuple(f"{c}.{p}" for c, parts in CLASS_PARTS.items() for p in parts)

#: The 16 reduced parts: same-named parts merged across classes.
REDUCED_PARTS: tuple[str, ...] = (
    "leg", "seat", "back", "holder", "stand", "lamp", "candle", "handle",
    "flame", "neck", "head", "body", "container", "iron", "ears", "tail",
)  # fmt: skip

CLASS_INDEX: dict[str, int] = {c: i for i, c in enumerate(CLASSES)}
FULL_PART_INDEX: dict[str, int] = {p: i for i, p in enumerate(FULL_PARTS)}
REDUCED_PART_INDEX: dict[str, int] = {p: i for i, p in enumerate(REDUCED_PARTS)}


#: The open taxonomy: each list with ``unknown`` appended (the object answer, the part of an unknown
#: object, its reduced part).
CLASSES_OPEN: tuple[str, ...] = (*CLASSES, UNKNOWN)
FULL_PARTS_OPEN: tuple[str, ...] = (*FULL_PARTS, UNKNOWN)
REDUCED_PARTS_OPEN: tuple[str, ...] = (*REDUCED_PARTS, UNKNOWN)


def full_to_class(full_part: str) -> str:
    """``"chair.leg"`` -> ``"chair"``; ``"unknown"`` -> ``"unknown"``."""
    return UNKNOWN if full_part == UNKNOWN else full_part.split(".", 1)[0]


def full_to_reduced(full_part: str) -> str:
    """``"chair.leg"`` -> ``"leg"``; ``"unknown"`` -> ``"unknown"``."""
    return UNKNOWN if full_part == UNKNOWN else full_part.split(".", 1)[1]


def part_classes(classes: Sequence[str], full_parts: Sequence[str]) -> tuple[int, ...]:
    """Index into ``classes`` of each full part's class: the full part -> class map of a model's own lists."""
    index = {c: i for i, c in enumerate(classes)}
    try:
        return tuple(index[full_to_class(p)] for p in full_parts)
    except KeyError as exc:
        raise ValueError(f"full part of class {exc.args[0]!r} has no entry in the classes {list(classes)}") from None


def part_reduced(reduced_parts: Sequence[str], full_parts: Sequence[str]) -> tuple[int, ...]:
    """Index into ``reduced_parts`` of each full part's reduced part."""
    index = {r: i for i, r in enumerate(reduced_parts)}
    return tuple(index[full_to_reduced(p)] for p in full_parts)


@dataclass(frozen=True)
class Taxonomy:
    """One taxonomy's three lists (the heads' outputs in order) and its index maps."""

    classes: tuple[str, ...]
    full_parts: tuple[str, ...]
    reduced_parts: tuple[str, ...]

    @property
    def knows_unknown(self) -> bool:
        """Whether ``unknown`` is an answer (the open taxonomy)."""
        return UNKNOWN in self.classes

    @property
    def full_to_class(self) -> tuple[int, ...]:
        return part_classes(self.classes, self.full_parts)

    @property
    def full_to_reduced(self) -> tuple[int, ...]:
        return part_reduced(self.reduced_parts, self.full_parts)

    def sizes(self) -> dict[str, int]:
        """Outputs per classification head: ``{"object_class": 8 | 9, "full_part": 28 | 29, "reduced_part": ...}``."""
        return {
            "object_class": len(self.classes),
            "full_part": len(self.full_parts),
            "reduced_part": len(self.reduced_parts),
        }


CLOSED = Taxonomy(CLASSES, FULL_PARTS, REDUCED_PARTS)
OPEN = Taxonomy(CLASSES_OPEN, FULL_PARTS_OPEN, REDUCED_PARTS_OPEN)


def taxonomy(knows_unknown: bool) -> Taxonomy:
    """:data:`OPEN` or :data:`CLOSED`."""
    return OPEN if knows_unknown else CLOSED


#: Index maps as arrays' worth of ints: full part index -> class index / reduced index.
FULL_TO_CLASS: tuple[int, ...] = CLOSED.full_to_class
FULL_TO_REDUCED: tuple[int, ...] = CLOSED.full_to_reduced
#: The same over the open lists: the 29th full part ``unknown`` -> class 8 ``unknown``, reduced 16 ``unknown``.
FULL_TO_CLASS_OPEN: tuple[int, ...] = OPEN.full_to_class
FULL_TO_REDUCED_OPEN: tuple[int, ...] = OPEN.full_to_reduced

assert len(CLASSES) == 8 and len(FULL_PARTS) == 28 and len(REDUCED_PARTS) == 16
assert set(REDUCED_PARTS) == {full_to_reduced(p) for p in FULL_PARTS}
assert FULL_TO_CLASS_OPEN[:28] == FULL_TO_CLASS and FULL_TO_REDUCED_OPEN[:28] == FULL_TO_REDUCED
