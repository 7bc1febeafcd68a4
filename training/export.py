"""Export a training checkpoint to the self-describing ONNX model file of ``docs/conventions.md``.

The graph has one input ``input`` (N, C, 96, 96) normalised float32 with a dynamic batch axis and one
output per head, softmax inside the graph. The metadata (labels, channels, normalisation statistics,
rotation bins, name, version, training data hash, the exact commands) is written through
:meth:`service.model.ModelMetadata.to_properties`, so its format lives in one place.
"""

from __future__ import annotations

import logging
import shlex
import sys
import tempfile
import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from datetime import UTC, datetime
from pathlib import Path

import onnx
import torch

from service.crops import CROP_SIZE
from service.labels import taxonomy
from service.model import INPUT_NAME, ModelMetadata
from training.net import NetConfig, PartNet, ProbabilityNet
from training.train import read_checkpoint

#: ONNX opset the exporter targets (recorded in the file's ``opset_import``).
OPSET = 18


def load_checkpoint(path: str | Path, weights: str = "best_model") -> tuple[PartNet, dict]:
    """The network of a ``ckpt.pt`` (``weights``: ``best_model`` or ``model`` = latest) in eval mode, and the state."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint not found: {path}")
    state = read_checkpoint(path)
    if weights not in ("best_model", "model"):
        raise ValueError(f"weights must be 'best_model' or 'model', got {weights!r}")
    net = PartNet(NetConfig(**state["net_config"]))
    net.load_state_dict(state[weights])
    return net.eval(), state


def checkpoint_metadata(state: dict, name: str, version: str, command: str) -> ModelMetadata:
    """The model metadata of a checkpoint's state: the labels of the net's taxonomy (open or closed)."""
    cfg = NetConfig(**state["net_config"])
    rotation = (
        {"mode": "binned", "bins": cfg.rotation_bins, "bin_width_degrees": cfg.rotation_bin_width}
        if cfg.rotation_mode == "binned"
        else {"mode": "regression"}
    )
    known = taxonomy(cfg.knows_unknown)
    return ModelMetadata(
        name=name,
        version=version,
        classes=list(known.classes),
        full_parts=list(known.full_parts),
        reduced_parts=list(known.reduced_parts),
        channels=list(state["channels"]),
        mean=[float(v) for v in state["mean"]],
        scale=[float(v) for v in state["scale"]],
        heads=list(cfg.heads),
        rotation=rotation,
        data_hash=state.get("data_hash", ""),
        segmenter=dict(state.get("segmenter", {})),
        created=datetime.now(UTC).isoformat(timespec="seconds"),
        command=command,
    )


class _DropTorchvisionNotice(logging.Filter):
    def filter(self, record: logging.LogRecord) -> bool:
        return not record.getMessage().startswith("torchvision is not installed")


@contextmanager
def _quiet_torch_export() -> Iterator[None]:
    """Silence two notices torch 2.13's ONNX exporter gives on every export, both from inside torch:

    - "torchvision is not installed. Skipping torchvision::nms" (and roi_align, roi_pool, deform_conv2d):
      the exporter's op registry logs it while listing the torchvision ops it could translate; our graph
      uses none of them and the project does not need torchvision;
    - ``FutureWarning: isinstance(treespec, LeafSpec) is deprecated``: torch.export deep-copies its own
      module call graph's tree specs in ``run_decompositions`` (torch's code, not a call of ours).

    Only these two messages are dropped; every other warning and log record still shows.
    """
    registry_log = logging.getLogger("torch.onnx._internal.exporter._registration")
    notice = _DropTorchvisionNotice()
    registry_log.addFilter(notice)
    try:
        with warnings.catch_warnings():
            warnings.filterwarnings(
                "ignore", message=r"`isinstance\(treespec, LeafSpec\)` is deprecated", category=FutureWarning
            )
            yield
    finally:
        registry_log.removeFilter(notice)


def export_onnx(
    checkpoint: str | Path,
    out: str | Path,
    name: str,
    version: str,
    export_command: str | None = None,
    weights: str = "best_model",
    opset: int = OPSET,
) -> ModelMetadata:
    """Write the ONNX model of ``checkpoint`` to ``out`` and return its metadata.

    The metadata's ``command`` is the training command stored in the checkpoint, ``&&``, the export
    command (``export_command``, default this process's command line).
    """
    net, state = load_checkpoint(checkpoint, weights)
    export_command = export_command or shlex.join([Path(sys.argv[0]).name, *sys.argv[1:]])
    meta = checkpoint_metadata(state, name, version, f"{state['config']['command']} && {export_command}")
    wrapper = ProbabilityNet(net).eval()
    example = torch.zeros(2, len(meta.channels), CROP_SIZE, CROP_SIZE)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        raw = Path(tmp) / "model.onnx"
        with _quiet_torch_export():
            program = torch.onnx.export(
                wrapper,
                (example,),
                input_names=[INPUT_NAME],
                output_names=list(meta.heads),
                dynamic_shapes=({0: torch.export.Dim("N")},),
                opset_version=opset,
                dynamo=True,
                external_data=False,
                verbose=False,
            )
        program.save(str(raw), external_data=False)
        model = onnx.load(str(raw))
    del model.metadata_props[:]
    onnx.helper.set_model_props(model, meta.to_properties())
    onnx.checker.check_model(model)
    onnx.save(model, str(out))
    return meta


def model_opset(path: str | Path) -> int:
    """The default-domain opset an ONNX file was exported with."""
    model = onnx.load(str(path), load_external_data=False)
    return next(o.version for o in model.opset_import if o.domain in ("", "ai.onnx"))
