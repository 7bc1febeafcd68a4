"""Training curves: loss and accuracy per epoch, train and validation, as one PNG (matplotlib, no display).

Every training run redraws ``OUT/curves.png`` after each epoch from its history (the records of
``OUT/log.jsonl``: ``train_loss``, ``val_loss``, ``train_<head>``/``val_<head>`` accuracies, and for a
rotation head ``train_rotation_error``/``val_rotation_error`` in degrees); ``part-train curves --run OUT``
redraws it from a run folder.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

import torch
from matplotlib.figure import Figure

#: The curves' file name in a run folder.
CURVES = "curves.png"
#: Classification heads whose accuracy is drawn, in this order.
_ACCURACY_HEADS = ("object_class", "full_part", "reduced_part")


def plot_training_curves(history: Sequence[dict], path: str | Path, title: str = "") -> Path:
    """Draw the loss, the accuracy of each classification head and (with a rotation head) the mean rotation
    error per epoch, train dashed and validation solid, into the PNG ``path``."""
    if not history:
        raise ValueError("no epochs in the history: nothing to draw")
    epochs = [h["epoch"] for h in history]
    rotation = any("val_rotation_error" in h for h in history)
    fig = Figure(figsize=(15 if rotation else 10, 4.2))
    axes = fig.subplots(1, 3 if rotation else 2)

    def draw(ax, key: str, label: str, colour: str) -> None:
        for split, style in (("train", "--"), ("val", "-")):
            values = [h.get(f"{split}_{key}") for h in history]
            if any(v is not None for v in values):
                ax.plot(epochs, values, style, color=colour, marker=".", label=f"{label} ({split})")

    draw(axes[0], "loss", "loss", "black")
    axes[0].set_ylabel("loss (sum over the heads)")
    axes[0].set_title("Loss")
    for head, colour in zip(_ACCURACY_HEADS, ("tab:blue", "tab:orange", "tab:green"), strict=True):
        draw(axes[1], head, head.replace("_", " "), colour)
    axes[1].set_ylabel("accuracy")
    axes[1].set_ylim(0, 1)
    axes[1].set_title("Accuracy")
    if rotation:
        draw(axes[2], "rotation_error", "rotation", "tab:red")
        axes[2].set_ylabel("mean rotation error (degrees)")
        axes[2].set_ylim(bottom=0)
        axes[2].set_title("Rotation error")
    for ax in axes:
        ax.set_xlabel("epoch")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=100)
    return path


def run_history(run: str | Path) -> list[dict]:
    """A run folder's epoch records: from its ``ckpt.pt`` (the run as it stands) or else its ``log.jsonl``."""
    run = Path(run)
    if (run / "ckpt.pt").is_file():
        return list(torch.load(run / "ckpt.pt", weights_only=True, map_location="cpu")["history"])
    if (run / "log.jsonl").is_file():
        return [json.loads(line) for line in (run / "log.jsonl").read_text().splitlines() if line.strip()]
    raise FileNotFoundError(f"{run}: no ckpt.pt or log.jsonl (not a training run folder)")
