"""The configurations of the part network and of a training run: plain dataclasses, no torch.

``part-train train`` derives its options from :class:`TrainConfig` (``training.cli.config_options``), so a
default is written once, here.
"""

from __future__ import annotations

import shlex
import sys
from dataclasses import asdict, dataclass, field
from pathlib import Path

from service.crops import CROP_SIZE, expand_channels
from service.labels import taxonomy
from service.model import HEADS, ROTATION_MODES

#: ``TrainConfig.taxonomy`` values: open when the data has unknown rows (auto), or always one of the two.
TAXONOMY_CHOICES = ("auto", "closed", "open")


@dataclass
class NetConfig:
    """Architecture of a :class:`PartNet`.

    ``heads``: selected heads in branch order (the first one's softmax feeds the others).
    ``conv_channels``/``conv_kernel``/``conv_stride``/``pool``: the two conv modules; each is
    Conv(kernel, stride, 'same'-style padding) -> ReLU -> MaxPool(pool).
    ``hidden``: width of the shared fully connected layer; ``branch``: width of each head's own layer.
    ``knows_unknown``: the classification heads are sized by the open taxonomy (``service.labels.OPEN``: 9
    classes, 29 full parts, 17 reduced parts, ``unknown`` last) instead of the closed one (8, 28, 16).
    """

    in_channels: int
    heads: tuple[str, ...] = ("full_part", "object_class", "reduced_part", "rotation")
    rotation_mode: str = "binned"
    rotation_bins: int = 36
    conv_channels: tuple[int, int] = (16, 32)
    conv_kernel: int = 5
    conv_stride: tuple[int, int] = (2, 1)
    pool: tuple[int, int] = (2, 2)
    dropout: float = 0.5
    hidden: int = 256
    branch: int = 128
    input_size: int = CROP_SIZE
    knows_unknown: bool = False

    def __post_init__(self) -> None:
        self.heads = tuple(self.heads)
        self.conv_channels = tuple(self.conv_channels)
        self.conv_stride = tuple(self.conv_stride)
        self.pool = tuple(self.pool)
        if not self.heads:
            raise ValueError("select at least one head")
        unknown = [h for h in self.heads if h not in HEADS]
        if unknown or len(set(self.heads)) != len(self.heads):
            raise ValueError(f"heads must be distinct names from {list(HEADS)}, got {list(self.heads)}")
        if self.rotation_mode not in ROTATION_MODES:
            raise ValueError(f"rotation_mode must be one of {list(ROTATION_MODES)}, got {self.rotation_mode!r}")
        if self.rotation_bins < 2 or 360 % self.rotation_bins:
            raise ValueError(f"rotation_bins must divide 360 and be >= 2, got {self.rotation_bins}")
        if self.in_channels < 1:
            raise ValueError("in_channels must be >= 1")

    @property
    def rotation_bin_width(self) -> float:
        """Degrees per rotation bin."""
        return 360.0 / self.rotation_bins

    def head_size(self, head: str) -> int:
        """Number of outputs of ``head``."""
        if head == "rotation":
            return self.rotation_bins if self.rotation_mode == "binned" else 1
        return taxonomy(self.knows_unknown).sizes()[head]

    def to_dict(self) -> dict:
        return asdict(self)


def _setting(default, help: str):
    """A :class:`TrainConfig` field with its ``part-train train`` help text (the CLI options derive from it)."""
    return field(default=default, metadata={"help": help})


@dataclass
class TrainConfig:
    """One training run. Times in minutes; ``threads`` = 0 picks CPU cores / local processes.

    Every field but ``command`` is a ``part-train train`` option (``--field-name``, tuples comma-separated),
    with the field's default and its ``help`` metadata: the defaults are written here only.
    """

    data: str = field(metadata={"help": "Dataset directory (shards/, manifest.json)."})
    room_data: tuple[str, ...] = _setting(
        (), "More dataset directories (e.g. room scenes), comma-separated, trained on together with --data."
    )
    min_visible_fraction: float = _setting(0.0, "Leave out objects showing less than this share of themselves.")
    taxonomy: str = _setting("auto", "auto (open when the data has unknown objects) | closed | open.")
    init_from: str | None = _setting(None, "Warm start: an exported ONNX model of the same architecture.")
    out: str = _setting("runs/part-net", "Run directory: ckpt.pt, log.jsonl, curves.png, sweep.json.")
    inputs: tuple[str, ...] = _setting(("mask", "intensity", "depth", "normals"), "Input groups.")
    heads: tuple[str, ...] = _setting(
        ("full_part", "object_class", "reduced_part", "rotation"), "Heads; the first one feeds the others."
    )
    rotation_mode: str = _setting("binned", "binned | regression.")
    rotation_bins: int = _setting(36, "Rotation bins (36 = 10 degrees each).")
    optimizer: str = _setting("adam", "adam | sgd.")
    lr: float = _setting(1e-3, "Learning rate.")
    momentum: float = _setting(0.9, "SGD momentum (sgd only).")
    weight_decay: float = _setting(0.0, "L2 weight decay of the optimiser.")
    batch_size: int = _setting(128, "Batch size per process.")
    epochs: int = _setting(30, "Most epochs.")
    patience: int = _setting(5, "Early stopping: epochs without a better val loss.")
    plateau_patience: int = _setting(1, "Learning-rate drop: epochs without a better val loss before it.")
    plateau_factor: float = _setting(0.3, "Learning-rate drop: the factor the rate is multiplied by.")
    seed: int = _setting(0, "Seed of weights, order and dropout.")
    threads: int = _setting(0, "Torch threads per process (0 = cores / processes).")
    workers: int = _setting(0, "DataLoader worker processes.")
    time_limit_min: float | None = _setting(None, "Stop gracefully after this many minutes.")
    stat_samples: int = _setting(5000, "Training samples the normalisation statistics are measured on.")
    max_train_parts: int | None = _setting(None, "Train on a random subset of this many parts.")
    max_val_parts: int | None = _setting(None, "Validate on a random subset of this many parts.")
    jitter_shift: float = _setting(0.0, "Crop jitter: most shift, crop pixels.")
    jitter_zoom: float = _setting(0.0, "Crop jitter: most zoom (0.1 = +-10%).")
    jitter_aspect: float = _setting(0.0, "Crop jitter: most stretch of one axis against the other (0.15 = +-15%).")
    mirror: bool = _setting(False, "Mirror half the training crops (their rotation targets mirrored too).")
    rotation_sigma: float = _setting(0.0, "Soft binned-rotation targets: Gaussian sigma, degrees (0 = one-hot).")
    conv_channels: tuple[int, int] = _setting((16, 32), "Channels of the two conv modules.")
    hidden: int = _setting(256, "Width of the shared fully connected layer.")
    dropout: float = _setting(0.5, "Dropout before the fully connected layer.")
    command: str = field(default_factory=lambda: shlex.join([Path(sys.argv[0]).name, *sys.argv[1:]]))

    def __post_init__(self) -> None:
        self.inputs, self.heads = tuple(self.inputs), tuple(self.heads)
        self.conv_channels = tuple(self.conv_channels)
        if self.optimizer not in ("adam", "sgd"):
            raise ValueError(f"optimizer must be 'adam' or 'sgd', got {self.optimizer!r}")
        if self.lr <= 0 or self.batch_size < 1 or self.epochs < 1 or self.patience < 1:
            raise ValueError("lr, batch_size, epochs and patience must be positive")
        if min(self.jitter_shift, self.jitter_zoom, self.jitter_aspect, self.rotation_sigma) < 0:
            raise ValueError("jitter_shift, jitter_zoom, jitter_aspect and rotation_sigma must be >= 0")
        self.room_data = tuple(self.room_data)
        if self.taxonomy not in TAXONOMY_CHOICES:
            raise ValueError(f"taxonomy must be one of {list(TAXONOMY_CHOICES)}, got {self.taxonomy!r}")
        if not 0 <= self.min_visible_fraction < 1:
            raise ValueError("min_visible_fraction must be in [0, 1)")

    @property
    def data_dirs(self) -> tuple[str, ...]:
        """Every dataset folder of the run: ``data`` then ``room_data``."""
        return (self.data, *self.room_data)

    def net_config(self, knows_unknown: bool | None = None) -> NetConfig:
        """The net of this run; ``knows_unknown`` (what the data needs, for ``taxonomy`` auto) sizes its heads."""
        return NetConfig(
            knows_unknown=self.taxonomy == "open" or (self.taxonomy == "auto" and bool(knows_unknown)),
            in_channels=len(expand_channels(self.inputs)),
            heads=self.heads,
            rotation_mode=self.rotation_mode,
            rotation_bins=self.rotation_bins,
            conv_channels=self.conv_channels,
            hidden=self.hidden,
            dropout=self.dropout,
        )
