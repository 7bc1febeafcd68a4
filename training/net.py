"""The part network: two Conv-ReLU-MaxPool modules, dropout, fully connected layers, selectable heads.

Following the paper's figure 2, the first selected head's softmax is concatenated into the features
that feed every later head (e.g. the full-part probabilities feed the rotation branch).

Heads (names are the ONNX output names of ``docs/conventions.md``):

- ``object_class`` (8 logits), ``full_part`` (28), ``reduced_part`` (16);
- ``rotation``: ``binned`` -> ``rotation_bins`` logits, bin ``k`` covering degrees ``[k w, (k + 1) w)``
  with ``w = 360 / rotation_bins``; ``regression`` -> one neuron in degrees, initialised to w = 0,
  b = 90 and trained on the symmetric angular error :func:`angular_error`.

:meth:`PartNet.forward` returns raw logits (degrees for regression); :class:`ProbabilityNet` wraps a
trained net for export so that outputs are probabilities (and regression degrees in ``[0, 360)``).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
from torch import nn

from service.crops import CROP_SIZE
from service.labels import CLASSES, FULL_PARTS, REDUCED_PARTS
from service.model import HEADS, ROTATION_MODES

_CLASS_COUNTS = {"object_class": len(CLASSES), "full_part": len(FULL_PARTS), "reduced_part": len(REDUCED_PARTS)}


@dataclass
class NetConfig:
    """Architecture of a :class:`PartNet`.

    ``heads``: selected heads in branch order (the first one's softmax feeds the others).
    ``conv_channels``/``conv_kernel``/``conv_stride``/``pool``: the two conv modules; each is
    Conv(kernel, stride, 'same'-style padding) -> ReLU -> MaxPool(pool).
    ``hidden``: width of the shared fully connected layer; ``branch``: width of each head's own layer.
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
        return _CLASS_COUNTS[head]

    def to_dict(self) -> dict:
        return asdict(self)


def _conv_module(c_in: int, c_out: int, kernel: int, stride: int, pool: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(c_in, c_out, kernel, stride=stride, padding=kernel // 2),
        nn.ReLU(inplace=True),
        nn.MaxPool2d(pool),
    )


class PartNet(nn.Module):
    """Part network; input (N, C, 96, 96) normalised, output dict head -> (N, head_size) logits."""

    def __init__(self, config: NetConfig) -> None:
        super().__init__()
        self.config = config
        c1, c2 = config.conv_channels
        self.features = nn.Sequential(
            _conv_module(config.in_channels, c1, config.conv_kernel, config.conv_stride[0], config.pool[0]),
            _conv_module(c1, c2, config.conv_kernel, config.conv_stride[1], config.pool[1]),
            nn.Flatten(),
        )
        with torch.no_grad():
            flat = self.features(torch.zeros(1, config.in_channels, config.input_size, config.input_size))
        self.flat_size = flat.shape[1]
        self.shared = nn.Sequential(
            nn.Dropout(config.dropout), nn.Linear(self.flat_size, config.hidden), nn.ReLU(inplace=True)
        )
        first = config.heads[0]
        self.heads = nn.ModuleDict()
        for head in config.heads:
            width = config.hidden + (0 if head == first else config.head_size(first))
            self.heads[head] = nn.Sequential(
                nn.Linear(width, config.branch),
                nn.ReLU(inplace=True),
                nn.Linear(config.branch, config.head_size(head)),
            )
        if "rotation" in config.heads and config.rotation_mode == "regression":
            out = self.heads["rotation"][-1]
            nn.init.zeros_(out.weight)
            nn.init.constant_(out.bias, 90.0)

    def forward(self, x: torch.Tensor) -> dict[str, torch.Tensor]:
        h = self.shared(self.features(x))
        first = self.config.heads[0]
        out = {first: self.heads[first](h)}
        if len(self.config.heads) > 1:
            merged = torch.cat([h, torch.softmax(out[first], dim=1)], dim=1)
            for head in self.config.heads[1:]:
                out[head] = self.heads[head](merged)
        return out


class ProbabilityNet(nn.Module):
    """Export wrapper: a tuple of outputs in ``config.heads`` order, softmax applied in the graph.

    A regression rotation output is wrapped into degrees ``[0, 360)``.
    """

    def __init__(self, net: PartNet) -> None:
        super().__init__()
        self.net = net
        self.heads = net.config.heads
        self.regression = net.config.rotation_mode == "regression"

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, ...]:
        logits = self.net(x)
        outs = []
        for head in self.heads:
            if head == "rotation" and self.regression:
                outs.append(torch.remainder(logits[head], 360.0))
            else:
                outs.append(torch.softmax(logits[head], dim=1))
        return tuple(outs)


def angular_error(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Symmetric angular error in degrees, ``min(|a - b|, 360 - |a - b|)`` with angles taken mod 360."""
    d = torch.remainder(a - b, 360.0)
    return torch.minimum(d, 360.0 - d)


def rotation_bin(degrees: torch.Tensor, bins: int) -> torch.Tensor:
    """Bin index of rotation ``degrees``: bin ``k`` covers ``[k w, (k + 1) w)``, ``w = 360 / bins``."""
    return (torch.floor(torch.remainder(degrees, 360.0) / (360.0 / bins)).long()) % bins
