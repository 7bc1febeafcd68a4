"""One-at-a-time sweep of the segmenter's parameters: objects found and precision on frames with object truth.

Each setting is the shipped model's segmenter parameters (``--model``) with the changes of one ``--set JSON``
(the first row: none). Every frame is segmented (``service.segmentation.segment_frame``, the shipped merge trees)
and scored with the object matching of ``part-train evaluate --segmentation auto``
(``training.segmentation_eval.match_objects``: truth objects of at least 300 pixels, each found by the best free
prediction at IoU >= 0.5); recall = found / truth objects, precision = matched
predictions / predictions. Truth: ``NAME.instances.png`` (frames of ``part-train generate --frames``), else
``NAME.objects.png`` with ids >= 2 (mOSD; 1 = the table, support). Settings run on ``--workers`` processes.

Choose on validation frames (instances seen in training), never on the test split:

    python benchmarks/sweep_segmenter.py --frames room=data/room-val/frames \\
        --frames clutter=data/clutter-val/frames:300 --frames mosd=../shared/data/real \\
        --set '{"legs_join_m": 0.7}' --set '{"table_min_area_m2": 0.15}'
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from multiprocessing import Pool
from pathlib import Path

import cv2
import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from service.camera import depth_to_metres  # noqa: E402
from service.frame_folders import list_frames, load_options  # noqa: E402
from service.model import PartModel  # noqa: E402
from service.options import parse_options  # noqa: E402
from service.segmentation import SegmenterParams, segment_frame  # noqa: E402
from service.segmentation.scoring import iou_of_overlap, object_ids, overlap_by_id  # noqa: E402
from training.segmentation_eval import match_objects  # noqa: E402

_FRAMES: dict[str, list] = {}


def load_frames(folder: Path, limit: int | None) -> list[tuple[np.ndarray, object, np.ndarray]]:
    """(depth in metres, intrinsics, truth object ids) of the frames of ``folder`` that have object truth."""
    frames = []
    for files in list_frames(folder)[:limit]:
        instances = files.folder / f"{files.name}.instances.png"
        mosd = files.folder / f"{files.name}.objects.png"
        if instances.is_file():
            truth = cv2.imread(str(instances), cv2.IMREAD_UNCHANGED).astype(np.int64)
        elif mosd.is_file():
            truth = cv2.imread(str(mosd), cv2.IMREAD_UNCHANGED).astype(np.int64)
            truth[truth < 2] = 0
        else:
            continue
        options = parse_options({k: v for k, v in load_options(files).items() if k != "objects"})
        depth = depth_to_metres(cv2.imread(str(files.depth), cv2.IMREAD_UNCHANGED), options.depth_scale)
        frames.append((depth, options.intrinsics(), truth))
    return frames


def score(frames: list, params: SegmenterParams) -> tuple[float, float]:
    """(recall, precision) of the segmenter with ``params`` on ``frames``."""
    truth_n = found = predicted = 0
    for z, intrinsics, truth in frames:
        seg = segment_frame(z, intrinsics, params)
        overlap = overlap_by_id(object_ids(seg.segments, seg.objects), truth)
        matches = match_objects(iou_of_overlap(overlap), overlap.sum(axis=0), range(1, overlap.shape[1]))
        truth_n += len(matches)
        found += sum(1 for best in matches.values() if best)
        predicted += len(seg.objects)
    return found / max(truth_n, 1), found / max(predicted, 1)


def _load(sets: list[tuple[str, Path, int | None]]) -> None:
    cv2.setNumThreads(1)
    for name, folder, limit in sets:
        _FRAMES[name] = load_frames(folder, limit)


def _run(job: tuple[SegmenterParams, dict]) -> tuple[dict, dict[str, tuple[float, float]]]:
    base, change = job
    params = replace(base, **change)
    return change, {name: score(frames, params) for name, frames in _FRAMES.items()}


def _frame_set(text: str) -> tuple[str, Path, int | None]:
    name, _, rest = text.partition("=")
    folder, _, limit = rest.partition(":")
    if not name or not folder:
        raise argparse.ArgumentTypeError(f"expected NAME=FOLDER[:N], got {text!r}")
    return name, Path(folder), int(limit) if limit else None


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=_frame_set, action="append", required=True, help="NAME=FOLDER[:N]")
    parser.add_argument("--set", dest="changes", type=json.loads, action="append", default=[], help="JSON changes")
    parser.add_argument("--model", type=Path, default=REPO / "models" / "part-perception.onnx")
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()
    base = SegmenterParams.from_dict(PartModel(args.model).metadata.segmenter)
    for change in args.changes:
        replace(base, **change)  # unknown or invalid parameters fail here, before the frames load
    names = [name for name, _, _ in args.frames]
    print("setting".ljust(40) + "".join(f"{n + ' recall / precision':>30}" for n in names), flush=True)
    with Pool(args.workers, initializer=_load, initargs=(args.frames,)) as pool:
        for change, result in pool.imap(_run, [(base, {})] + [(base, c) for c in args.changes]):
            cells = "".join(f"{f'{r:.1%} / {p:.1%}':>30}" for r, p in (result[n] for n in names))
            print((json.dumps(change) if change else "(the model's parameters)").ljust(40) + cells, flush=True)


if __name__ == "__main__":
    main()
