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

import torch
from torch import nn

from training.config import NetConfig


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
