"""Warm start: the weights of an exported ONNX model loaded into a :class:`training.net.PartNet`.

``part-train export`` writes every parameter as a graph initializer named ``net.<state-dict key>`` with the
parameter's own shape (``training.net.ProbabilityNet`` wraps the net as ``net``), so the state dict is read
back by name and checked by shape. The target net may have grown heads: a model of the closed taxonomy
(8 classes, 28 full parts, 16 reduced parts) loads into a net of the open one (``unknown`` appended to each
list). A grown output row starts small (weights ~ N(0, ``NEW_ROW_STD``), bias ``NEW_ROW_BIAS``: its softmax
share is ~e^-10 of the top class's), and a later head's new input column (the first head's ``unknown``
probability) starts at 0, so before training the grown net answers what the source model answers on the
closed classes; a short fine-tune then learns ``unknown`` from there.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import onnx
import torch
from onnx import numpy_helper

from service.model import ModelError, ModelMetadata
from training.net import PartNet

#: Start of a grown output row: weight standard deviation and bias (logit units).
NEW_ROW_STD = 1e-3
NEW_ROW_BIAS = -10.0
#: Initializer name prefix of the net's parameters in an exported graph.
_PREFIX = "net."


@dataclass
class OnnxWeights:
    """An exported model's parameters by state-dict key, and its metadata."""

    path: Path
    metadata: ModelMetadata
    tensors: dict[str, np.ndarray]


def read_onnx_weights(path: str | Path) -> OnnxWeights:
    """The parameters and metadata of an ONNX model written by ``part-train export``."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"model to warm-start from not found: {path}")
    model = onnx.load(str(path))
    try:
        meta = ModelMetadata.from_properties({p.key: p.value for p in model.metadata_props})
    except ModelError as exc:
        raise ValueError(f"{path}: {exc}") from None
    tensors = {
        init.name.removeprefix(_PREFIX): numpy_helper.to_array(init)
        for init in model.graph.initializer
        if init.name.startswith(_PREFIX)
    }
    return OnnxWeights(path, meta, tensors)


def warm_start(net: PartNet, source: OnnxWeights, seed: int = 0) -> list[str]:
    """Load ``source``'s weights into ``net`` (same architecture; heads equal or grown); returns the keys grown.

    Raises ``ValueError`` naming the first mismatch: heads or their order, a parameter missing from the
    graph, or one whose shape is not the net's or a part of it.
    """
    meta, cfg = source.metadata, net.config
    if tuple(meta.heads) != cfg.heads:
        raise ValueError(f"{source.path}: heads {meta.heads} differ from the run's {list(cfg.heads)} (order counts)")
    if len(meta.channels) != cfg.in_channels:
        raise ValueError(f"{source.path}: {len(meta.channels)} input channels, the run has {cfg.in_channels}")
    if "rotation" in cfg.heads and (meta.rotation.get("mode"), meta.rotation.get("bins", 1)) != (
        cfg.rotation_mode,
        cfg.head_size("rotation"),
    ):
        raise ValueError(f"{source.path}: rotation {meta.rotation} differs from the run's ({cfg.rotation_mode})")
    generator = torch.Generator().manual_seed(seed)
    state, grown = net.state_dict(), []
    for key, target in state.items():
        if key not in source.tensors:
            raise ValueError(f"{source.path}: no initializer {_PREFIX + key} (not the same architecture)")
        src = torch.from_numpy(source.tensors[key].copy())
        if src.ndim != target.ndim or any(s > t for s, t in zip(src.shape, target.shape, strict=True)):
            raise ValueError(f"{source.path}: {key} has shape {tuple(src.shape)}, the net {tuple(target.shape)}")
        if src.shape == target.shape:
            state[key] = src.to(target.dtype)
            continue
        new = torch.zeros_like(target)  # new input columns stay 0
        rows = src.shape[0]
        if target.shape[0] > rows:  # new output rows: small weights, a low bias
            if key.endswith("bias"):
                new[rows:] = NEW_ROW_BIAS
            else:
                new[rows:] = torch.randn(new[rows:].shape, generator=generator) * NEW_ROW_STD
        new[tuple(slice(0, n) for n in src.shape)] = src
        state[key] = new
        grown.append(key)
    net.load_state_dict(state)
    return grown
