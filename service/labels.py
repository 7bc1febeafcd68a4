"""The taxonomy: the one place that names object classes, full parts and reduced parts.

Orders are stable: index ``i`` of a list is output ``i`` of the matching network head,
and the lists are recorded in every exported model's metadata.
"""

from __future__ import annotations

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


def full_to_class(full_part: str) -> str:
    """``"chair.leg"`` -> ``"chair"``."""
    return full_part.split(".", 1)[0]


def full_to_reduced(full_part: str) -> str:
    """``"chair.leg"`` -> ``"leg"``."""
    return full_part.split(".", 1)[1]


#: Index maps as arrays' worth of ints: full part index -> class index / reduced index.
FULL_TO_CLASS: tuple[int, ...] = tuple(CLASS_INDEX[full_to_class(p)] for p in FULL_PARTS)
FULL_TO_REDUCED: tuple[int, ...] = tuple(REDUCED_PART_INDEX[full_to_reduced(p)] for p in FULL_PARTS)

assert len(CLASSES) == 8 and len(FULL_PARTS) == 28 and len(REDUCED_PARTS) == 16
assert set(REDUCED_PARTS) == {full_to_reduced(p) for p in FULL_PARTS}
