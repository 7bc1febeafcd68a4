"""The model runner: loads a self-describing ONNX model and runs batched part inputs through it.

The model's metadata lives in the ONNX file's ``metadata_props`` (see ``docs/conventions.md``), so a
model file is all that has to travel. The runner refuses models whose metadata is missing or
inconsistent with the graph.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import onnxruntime as ort

from service import labels
from service.crops import CHANNELS, CROP_SIZE

#: The shipped model, relative to the working directory (the repository root): what ``part-serve`` serves and
#: ``part-batch --offline`` runs unless told otherwise.
SHIPPED_MODEL = Path("models/part-perception.onnx")
FORMAT_KEY = "part_perception.format"
FORMAT_VERSION = "1"
INPUT_NAME = "input"
HEADS = ("object_class", "full_part", "reduced_part", "rotation")
ROTATION_MODES = ("binned", "regression")
_JSON_FIELDS = (
    "channels",
    "mean",
    "scale",
    "classes",
    "full_parts",
    "reduced_parts",
    "heads",
    "rotation",
    "segmenter",
)
#: Metadata keys a model file may leave out (older models): provenance, and the segmenter's parameters.
_OPTIONAL_FIELDS = ("data_hash", "created", "command", "segmenter")


class ModelError(ValueError):
    """A model file that cannot be served: missing, unreadable, or with bad metadata."""


@dataclass
class ModelMetadata:
    """What a model file says about itself.

    ``channels``: input channel names (``service.crops.CHANNELS``), ``mean``/``scale``: per-channel
    normalisation statistics, ``heads``: output names present, ``classes``/``full_parts``/``reduced_parts``:
    the closed or the open taxonomy of ``service.labels`` (:attr:`knows_unknown`), ``rotation``:
    ``{"mode": "binned", "bins": 36, "bin_width_degrees": 10.0}`` or ``{"mode": "regression"}`` (degrees).
    """

    name: str
    version: str
    channels: list[str]
    mean: list[float]
    scale: list[float]
    heads: list[str]
    classes: list[str] = field(default_factory=lambda: list(labels.CLASSES))
    full_parts: list[str] = field(default_factory=lambda: list(labels.FULL_PARTS))
    reduced_parts: list[str] = field(default_factory=lambda: list(labels.REDUCED_PARTS))
    rotation: dict = field(default_factory=lambda: {"mode": "binned", "bins": 36, "bin_width_degrees": 10.0})
    data_hash: str = ""
    created: str = ""
    command: str = ""
    #: Parameters of the bottom-up segmenter the model was trained with (``SegmenterParams.to_dict()``); the
    #: service segments frames sent without a mask with them. Empty: the segmenter's defaults.
    segmenter: dict = field(default_factory=dict)

    def to_properties(self) -> dict[str, str]:
        """As ONNX metadata properties: every value a string, JSON where structured."""
        props = {FORMAT_KEY: FORMAT_VERSION}
        for key, value in asdict(self).items():
            props[key] = json.dumps(value) if key in _JSON_FIELDS else str(value)
        return props

    @classmethod
    def from_properties(cls, props: dict[str, str]) -> ModelMetadata:
        """Parse and validate metadata properties; raises :class:`ModelError` naming the bad key."""
        if props.get(FORMAT_KEY) != FORMAT_VERSION:
            raise ModelError(f"model metadata {FORMAT_KEY!r} must be {FORMAT_VERSION!r}, got {props.get(FORMAT_KEY)!r}")
        values = {}
        for key in cls.__dataclass_fields__:
            if key not in props:
                if key in _OPTIONAL_FIELDS:
                    continue
                raise ModelError(f"model metadata is missing {key!r}")
            try:
                values[key] = json.loads(props[key]) if key in _JSON_FIELDS else props[key]
            except json.JSONDecodeError as exc:
                raise ModelError(f"model metadata {key!r} is not valid JSON: {exc}") from None
        meta = cls(**values)
        meta.validate()
        return meta

    def validate(self) -> None:
        """Check internal consistency and agreement with the taxonomy."""
        if not self.channels or any(c not in CHANNELS for c in self.channels):
            raise ModelError(f"model metadata 'channels' must be a non-empty subset of {list(CHANNELS)}")
        if len(self.mean) != len(self.channels) or len(self.scale) != len(self.channels):
            raise ModelError("model metadata 'mean' and 'scale' need one value per channel")
        if any(not s > 0 for s in self.scale):
            raise ModelError("model metadata 'scale' values must be positive")
        if not self.heads or any(h not in HEADS for h in self.heads):
            raise ModelError(f"model metadata 'heads' must be a non-empty list of {list(HEADS)}")
        known = labels.taxonomy(labels.UNKNOWN in self.classes)
        for key in ("classes", "full_parts", "reduced_parts"):
            if tuple(getattr(self, key)) != getattr(known, key):
                raise ModelError(
                    f"model metadata {key!r} matches neither of this service's taxonomies "
                    f"(closed: 8 classes, 28 full parts, 16 reduced parts; open: each with 'unknown' appended)"
                )
        if "rotation" in self.heads:
            mode = self.rotation.get("mode")
            if mode not in ROTATION_MODES:
                raise ModelError(f"model metadata 'rotation.mode' must be one of {list(ROTATION_MODES)}")
            if mode == "binned":
                bins, width = self.rotation.get("bins"), self.rotation.get("bin_width_degrees")
                if not isinstance(bins, int) or bins < 2 or not width or abs(bins * width - 360) > 1e-6:
                    raise ModelError("model metadata 'rotation' needs integer 'bins' x 'bin_width_degrees' = 360")

    @property
    def knows_unknown(self) -> bool:
        """Whether the model answers ``unknown`` (the open taxonomy of ``service.labels``; 1.2.0 does not)."""
        return labels.UNKNOWN in self.classes

    @property
    def taxonomy(self) -> labels.Taxonomy:
        """The model's taxonomy (validated: ``labels.OPEN`` or ``labels.CLOSED``)."""
        return labels.taxonomy(self.knows_unknown)

    def output_width(self, head: str) -> int:
        """Number of columns the graph's output ``head`` must have."""
        if head == "rotation":
            return 1 if self.rotation["mode"] == "regression" else int(self.rotation["bins"])
        return len(
            {"object_class": self.classes, "full_part": self.full_parts, "reduced_part": self.reduced_parts}[head]
        )


class PartModel:
    """An ONNX part-classification model with its metadata, run through onnxruntime.

    ``intra_op_threads``/``inter_op_threads``: onnxruntime thread pools (0 = onnxruntime's default).
    ``spinning``: let idle pool threads busy-wait for the next call (onnxruntime's default). A server turns
    it off: spinning threads hold the cores for a while after every call, which halves the speed of the
    decoding and preprocessing that share them.
    """

    def __init__(self, path: str | Path, intra_op_threads: int = 0, inter_op_threads: int = 0, spinning: bool = True):
        self.path = Path(path)
        if not self.path.is_file():
            raise ModelError(f"model file not found: {self.path}")
        options = ort.SessionOptions()
        options.intra_op_num_threads = intra_op_threads
        options.inter_op_num_threads = inter_op_threads
        if not spinning:
            options.add_session_config_entry("session.intra_op.allow_spinning", "0")
            options.add_session_config_entry("session.inter_op.allow_spinning", "0")
        try:
            self.session = ort.InferenceSession(str(self.path), options, providers=["CPUExecutionProvider"])
        except Exception as exc:  # onnxruntime raises several unrelated types for unreadable files
            raise ModelError(f"cannot load ONNX model {self.path}: {exc}") from None
        self.metadata = ModelMetadata.from_properties(self.session.get_modelmeta().custom_metadata_map)
        self._check_graph()

    def _check_graph(self) -> None:
        meta = self.metadata
        inputs = self.session.get_inputs()
        if len(inputs) != 1 or inputs[0].name != INPUT_NAME:
            raise ModelError(f"model must have exactly one input named {INPUT_NAME!r}")
        shape = inputs[0].shape
        if len(shape) != 4 or shape[1:] != [len(meta.channels), CROP_SIZE, CROP_SIZE]:
            raise ModelError(
                f"model input shape {shape} does not match {len(meta.channels)} channels of {CROP_SIZE}x{CROP_SIZE}"
            )
        outputs = {o.name: o.shape for o in self.session.get_outputs()}
        for head in meta.heads:
            if head not in outputs:
                raise ModelError(f"model metadata lists head {head!r} but the graph has no such output")
            if outputs[head][-1] != meta.output_width(head):
                raise ModelError(
                    f"model output {head!r} has width {outputs[head][-1]}, expected {meta.output_width(head)}"
                )

    @property
    def channels(self) -> list[str]:
        return self.metadata.channels

    def predict(self, inputs: np.ndarray) -> dict[str, np.ndarray]:
        """Normalised inputs (N, C, 96, 96) float32 -> ``{head: (N, K) float32}`` in one batched call."""
        if inputs.shape[0] == 0:
            return {h: np.zeros((0, self.metadata.output_width(h)), np.float32) for h in self.metadata.heads}
        results = self.session.run(self.metadata.heads, {INPUT_NAME: np.ascontiguousarray(inputs, np.float32)})
        return dict(zip(self.metadata.heads, results, strict=True))
