"""A tiny ONNX model with the real metadata layout, built with onnx.helper (no torch, no mock).

Each head is softmax(Gemm(GlobalAveragePool(input))) with fixed random weights, so outputs depend on
the inputs and are valid probabilities; the rotation head can be binned or regression.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

from service.crops import CHANNELS, CROP_SIZE
from service.model import INPUT_NAME, ModelMetadata


def build_tiny_model(
    path: Path,
    channels=CHANNELS,
    heads=("object_class", "full_part", "reduced_part", "rotation"),
    rotation_mode: str = "binned",
    bins: int = 36,
    seed: int = 0,
    metadata_overrides: dict[str, str] | None = None,
) -> Path:
    """Write a tiny self-describing part-perception ONNX model to ``path`` and return it."""
    rng = np.random.default_rng(seed)
    c = len(channels)
    meta = ModelMetadata(
        name="tiny-fixture",
        version="0.0.1",
        channels=list(channels),
        mean=[0.0] * c,
        scale=[1.0] * c,
        heads=list(heads),
        rotation={"mode": rotation_mode, "bins": bins, "bin_width_degrees": 360 / bins}
        if rotation_mode == "binned"
        else {"mode": "regression"},
        data_hash="fixture",
    )
    widths = {h: meta.output_width(h) for h in heads}
    nodes = [
        helper.make_node("GlobalAveragePool", [INPUT_NAME], ["pooled"]),
        helper.make_node("Flatten", ["pooled"], ["features"]),
    ]
    inits, outputs = [], []
    for head, k in widths.items():
        inits += [
            numpy_helper.from_array(rng.normal(size=(c, k)).astype(np.float32) * 3, f"{head}_w"),
            numpy_helper.from_array(rng.normal(size=(k,)).astype(np.float32), f"{head}_b"),
        ]
        last = f"{head}_logits" if not (head == "rotation" and rotation_mode == "regression") else head
        nodes.append(helper.make_node("Gemm", ["features", f"{head}_w", f"{head}_b"], [last]))
        if last != head:
            nodes.append(helper.make_node("Softmax", [last], [head], axis=1))
        outputs.append(helper.make_tensor_value_info(head, TensorProto.FLOAT, ["N", k]))
    graph = helper.make_graph(
        nodes,
        "tiny",
        [helper.make_tensor_value_info(INPUT_NAME, TensorProto.FLOAT, ["N", c, CROP_SIZE, CROP_SIZE])],
        outputs,
        inits,
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    props = meta.to_properties()
    props.update(metadata_overrides or {})
    helper.set_model_props(model, props)
    onnx.checker.check_model(model)
    onnx.save(model, str(path))
    return path
