"""A torch Dataset of part samples over the dataset shards (``DIR/shards/{split}-{k:05d}.npz``).

Every sample is built through :func:`service.crops.part_inputs` from an :class:`ObjectCrop` made of
the stored arrays, so training sees exactly what serving computes. One sample = one part: its input
(C, 96, 96) and its targets (full part, reduced part, object class, rotation in degrees and as a bin).

Room shards (``training.rooms``) hold rows of the class ``unknown`` (index 8) whose parts are the full part
``unknown`` (index 28): they are targets of the open taxonomy (``service.labels.OPEN``), and their rotation
is not learnt (``rotation_weight`` 0). :func:`load_parts` joins several dataset folders (single-object and
room scenes) into one split.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import Dataset

from service.crops import CROP_SIZE, ObjectCrop, channel_statistics, part_inputs
from service.labels import CLASSES, FULL_TO_REDUCED_OPEN
from training.augment import jitter_crops, mirror_crops, mirror_rotation
from training.data_engine import load_split

_FULL_TO_REDUCED = np.asarray(FULL_TO_REDUCED_OPEN, dtype=np.int64)
#: Class index of ``unknown`` in the stored arrays (``len(CLASSES)``, docs/conventions.md).
UNKNOWN_CLASS = len(CLASSES)
#: Per-row arrays of room shards and their values for single-object rows (one whole object, not cut).
_ROOM_ROW_DEFAULTS = {"object_visible_fraction": 1.0, "object_cut": False}
#: The arrays :class:`PartsDataset` and the evaluation read, kept when folders are joined.
_ROW_KEYS = ("dense", "object_mask", "scene_class", "scene_rotation", "scene_instance", *_ROOM_ROW_DEFAULTS)
_PART_KEYS = ("part_masks", "part_scene", "part_label", "part_segment_id", "part_pixels")


def manifest_data_hash(data_dir: str | Path) -> str:
    """The dataset's ``data_hash`` from ``DIR/manifest.json`` ("" if there is no manifest)."""
    manifest = Path(data_dir) / "manifest.json"
    return str(json.loads(manifest.read_text()).get("data_hash", "")) if manifest.is_file() else ""


def data_hashes(data_dirs: Sequence[str | Path]) -> str:
    """The ``data_hash`` of one folder, or the folders' hashes joined by ``+`` in order (a joined data set)."""
    return "+".join(manifest_data_hash(d) for d in data_dirs)


def segmenter_settings(data_dirs: Sequence[str | Path]) -> dict:
    """The bottom-up segmenter's parameters (``SegmenterParams.to_dict()``) the folders' segmenter rows were
    made with (``part-train generate --segmenter-masks``), {} when none has such rows; folders made with
    different parameters are an error (a model must serve with the segmenter it was trained on)."""
    found = []
    for d in data_dirs:
        manifest = Path(d) / "manifest.json"
        settings = json.loads(manifest.read_text()).get("settings", {}) if manifest.is_file() else {}
        if settings.get("segmenter_masks"):
            found.append(settings["segmenter_masks"])
    if any(f != found[0] for f in found):
        raise ValueError(f"{list(data_dirs)}: segmenter rows made with different segmenter parameters")
    return found[0] if found else {}


def select_rows(arrays: dict[str, np.ndarray], keep: np.ndarray) -> dict[str, np.ndarray]:
    """The rows (objects) ``keep`` (bool, one per row) of a split's arrays with their parts, re-indexed
    (``part_*`` arrays are per part, every other array per row)."""
    keep = np.asarray(keep, dtype=bool)
    new_index = np.cumsum(keep) - 1
    part_keep = keep[arrays["part_scene"]]
    out = {k: v[keep] for k, v in arrays.items() if not k.startswith("part_")}
    out |= {k: v[part_keep] for k, v in arrays.items() if k.startswith("part_")}
    out["part_scene"] = new_index[arrays["part_scene"][part_keep]]
    return out


def load_parts(data_dirs: Sequence[str | Path], split: str, min_visible_fraction: float = 0.0) -> dict:
    """``split`` of one or several dataset folders as one array dict (rows and parts concatenated in order).

    Keeps the arrays :class:`PartsDataset` reads plus ``object_visible_fraction`` and ``object_cut`` (single-object
    rows: 1.0, False) and ``row_source`` (index of the folder). ``min_visible_fraction``: leave out objects that
    show less than this share of themselves (room rows; e.g. 0.15), with their parts.
    """
    joined: dict[str, list[np.ndarray]] = {k: [] for k in (*_ROW_KEYS, *_PART_KEYS, "row_source")}
    offset = 0
    for source, data_dir in enumerate(data_dirs):
        arrays = load_split(Path(data_dir), split)
        rows = len(arrays["scene_class"])
        for key, default in _ROOM_ROW_DEFAULTS.items():
            if key not in arrays:
                arrays[key] = np.full(rows, default)
        if "scene_instance" not in arrays:
            arrays["scene_instance"] = np.full(rows, "")
        arrays["row_source"] = np.full(rows, source, dtype=np.int16)
        arrays = {k: arrays[k] for k in joined}
        if min_visible_fraction > 0:
            arrays = select_rows(arrays, arrays["object_visible_fraction"] >= min_visible_fraction)
        arrays["part_scene"] = arrays["part_scene"].astype(np.int64) + offset
        offset += len(arrays["scene_class"])
        for key in joined:
            joined[key].append(arrays[key])
    # One folder: its arrays as they are (np.concatenate would copy every image once more).
    return {k: v[0] if len(v) == 1 else np.concatenate(v) for k, v in joined.items()}


def _rotation_bin(degrees: np.ndarray, bins: int) -> np.ndarray:
    """Bin index of rotations ``degrees`` in [0, 360): bin ``k`` covers ``[k w, (k + 1) w)``, ``w = 360 / bins``."""
    return (np.floor(degrees / (360.0 / bins)).astype(np.int64)) % bins


class PartsDataset(Dataset):
    """Part samples of one split.

    ``arrays``: the dict :func:`training.data_engine.load_split` returns. ``channels``: input channel names.
    ``mean``/``scale``: normalisation statistics (None = return raw inputs).
    ``rotation_bins``: bins of the ``rotation_bin`` target (bin ``k`` covers ``[k w, (k + 1) w)`` degrees).
    ``jitter``: (most shift in crop pixels, most zoom[, most aspect]) of :func:`training.augment.jitter_crops`,
    applied to every batch :meth:`inputs` builds; (0, 0) = none. ``mirror``: half the samples of each batch, at
    random, mirrored (:func:`training.augment.mirror_crops`; their rotation targets :func:`mirror_rotation`).
    The random draws depend on ``seed``, the epoch (:meth:`set_epoch`) and the batch's indices only, so a run is
    reproducible.
    """

    def __init__(
        self,
        arrays: dict[str, np.ndarray],
        channels: Sequence[str],
        mean: np.ndarray | None = None,
        scale: np.ndarray | None = None,
        rotation_bins: int = 36,
        jitter: tuple[float, ...] = (0.0, 0.0),
        seed: int = 0,
        mirror: bool = False,
    ) -> None:
        self.channels = tuple(channels)
        self.jitter = tuple(jitter)
        self.mirror = mirror
        self.rotation_bins = rotation_bins
        self.seed, self.epoch = seed, 0
        self.dense = arrays["dense"]
        self.object_mask = arrays["object_mask"]
        self.part_masks = arrays["part_masks"]
        self.scene = arrays["part_scene"].astype(np.int64)
        self.segment_id = arrays["part_segment_id"].astype(np.int64)
        self.pixels = arrays["part_pixels"].astype(np.int64)
        #: Catalogue instance id of each part's scene ("" where the split does not record it).
        self.instance = (
            arrays["scene_instance"][self.scene] if "scene_instance" in arrays else np.full(len(self.scene), "")
        )
        if self.scene.size and (self.scene.min() < 0 or self.scene.max() >= len(self.dense)):
            raise ValueError("part_scene indexes scenes outside the split (are the indices global?)")
        self.mean = None if mean is None else np.asarray(mean, dtype=np.float32)
        self.scale = None if scale is None else np.asarray(scale, dtype=np.float32)
        full = arrays["part_label"].astype(np.int64)
        rotation = arrays["scene_rotation"].astype(np.float32)[self.scene] % 360.0
        object_class = arrays["scene_class"].astype(np.int64)[self.scene]
        self.targets = {
            "full_part": full,
            "reduced_part": _FULL_TO_REDUCED[full],
            "object_class": object_class,
            "rotation": rotation,
            "rotation_bin": _rotation_bin(rotation, rotation_bins),
            "rotation_weight": (object_class != UNKNOWN_CLASS).astype(np.float32),
        }
        #: Whether the split holds parts of unknown objects (it needs the open taxonomy's heads).
        self.has_unknown = bool((object_class == UNKNOWN_CLASS).any())
        rows = len(self.dense)
        #: Per part: its object's visible fraction (1 for single-object rows) and whether the border cuts it.
        self.visible_fraction = arrays.get("object_visible_fraction", np.ones(rows, np.float32))[self.scene]
        self.cut = arrays.get("object_cut", np.zeros(rows, bool))[self.scene]

    @classmethod
    def from_dir(
        cls, data_dir: str | Path | Sequence[str | Path], split: str, channels: Sequence[str], **kwargs
    ) -> PartsDataset:
        """Load ``split`` of the dataset at ``data_dir`` (a folder, or several joined by :func:`load_parts`)."""
        dirs = [data_dir] if isinstance(data_dir, str | Path) else list(data_dir)
        arrays = load_split(Path(dirs[0]), split) if len(dirs) == 1 else load_parts(dirs, split)
        return cls(arrays, channels, **kwargs)

    def __len__(self) -> int:
        return len(self.scene)

    def raw(self, indices: Sequence[int] | np.ndarray) -> np.ndarray:
        """Raw (unnormalised) inputs (len(indices), C, 96, 96) float32 through ``part_inputs``."""
        indices = np.asarray(indices, dtype=np.int64)
        out = np.empty((len(indices), len(self.channels), CROP_SIZE, CROP_SIZE), dtype=np.float32)
        for k, i in enumerate(indices):
            s = self.scene[i]
            crop = ObjectCrop(  # float16 dense is cast by part_inputs' float32 output, no copy here
                dense=self.dense[s],
                object_mask=self.object_mask[s],
                part_masks=self.part_masks[i][None],
                segment_ids=self.segment_id[i : i + 1],
                box=(0, 0, CROP_SIZE),
            )
            out[k] = part_inputs(crop, self.channels)[0]
        return out

    def set_epoch(self, epoch: int) -> None:
        """Draw this epoch's crop jitter (as ``DistributedSampler.set_epoch`` draws its order)."""
        self.epoch = epoch

    def inputs(self, indices: Sequence[int] | np.ndarray) -> np.ndarray:
        """Network inputs: raw inputs, crop-jittered if the dataset has ``jitter``, normalised with the
        dataset's statistics (raw if it has none).

        Normalises in place, the same float32 ``(raw - mean) / scale`` as :func:`service.crops.normalise`
        (bit for bit, tested) without its temporaries: it was half the cost of a training batch's fetch.
        """
        return self._inputs(indices, self.mirrored(indices))

    def _inputs(self, indices: Sequence[int] | np.ndarray, mirrored: np.ndarray) -> np.ndarray:
        """:meth:`inputs` with the samples where ``mirrored`` is true mirrored."""
        raw = self.raw(indices)
        if any(self.jitter):
            first = int(indices[0]) if len(indices) else 0
            rng = np.random.default_rng([self.seed, self.epoch, first, len(indices)])
            raw = jitter_crops(raw, rng, *self.jitter)
        if mirrored.any():
            normal_x = self.channels.index("normal_x") if "normal_x" in self.channels else None
            raw = mirror_crops(raw, mirrored, normal_x)
        if self.mean is not None:
            raw -= self.mean[None, :, None, None]
            raw /= self.scale[None, :, None, None]
        return raw

    def mirrored(self, indices: Sequence[int] | np.ndarray) -> np.ndarray:
        """(len(indices),) whether each sample of this batch is mirrored (all false without ``mirror``): its own
        random stream, drawn like the jitter's from the seed, the epoch and the batch."""
        if not self.mirror:
            return np.zeros(len(indices), dtype=bool)
        first = int(indices[0]) if len(indices) else 0
        return np.random.default_rng([self.seed, self.epoch, first, len(indices), 1]).random(len(indices)) < 0.5

    def statistics(self, samples: int = 5000, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """``channel_statistics`` (mean, scale) over up to ``samples`` random parts."""
        if len(self) == 0:
            raise ValueError("cannot compute statistics of an empty split")
        rng = np.random.default_rng(seed)
        idx = np.sort(rng.choice(len(self), size=min(samples, len(self)), replace=False))
        return channel_statistics(self.raw(idx))

    def __getitem__(self, index: int | Sequence[int]) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """One sample ``(x (C, S, S), targets)`` for an int index, or a whole batch ``(x (B, C, S, S),
        targets (B,))`` for a list of indices (what a ``BatchSampler`` yields: one vectorised fetch)."""
        if isinstance(index, int | np.integer):
            x, targets = self[[int(index)]]
            return x[0], {name: t[0] for name, t in targets.items()}
        idx = np.asarray(index, dtype=np.int64)
        mirrored = self.mirrored(idx)
        x = torch.from_numpy(self._inputs(idx, mirrored))
        targets = {name: values[idx] for name, values in self.targets.items()}
        if mirrored.any():
            rotation = np.where(mirrored, mirror_rotation(targets["rotation"]), targets["rotation"])
            targets["rotation"] = rotation.astype(np.float32)
            targets["rotation_bin"] = _rotation_bin(rotation, self.rotation_bins)
        return x, {name: torch.from_numpy(values) for name, values in targets.items()}
