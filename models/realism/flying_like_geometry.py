"""Flying pixels on like geometry (issue #17): real mOSD object/table edges against synthetic edges of simple
distractors (boxes, books, cans, cylinders, bottles, bowls, cups, mugs) on the floor or a table, in bins of near-side
depth and jump size, so that the thin and slanted parts of the 8 classes do not weigh in.

Edges are those of :func:`training.realism.flying_counts` (readings ``EDGE_STEP_PX`` either side differing by more
than max(4 cm, 4% z), flat two steps further out), without its 1.5 m cut (the bins replace it); an edge counts as
"like" when its near reading lies on such an object (mOSD: truth id >= 2; room frames: ``NAME.instances.png`` with
the kinds of ``NAME.truth.json``) and its far reading on the support (mOSD: the table, id 1; rooms: floor or a
table); "all" keeps every edge. A reading between the two sides is flying when more than 15% of the jump away from
both (as in ``training.realism``). Each pixel is counted once per bin.

    python models/realism/flying_like_geometry.py frames room|single ANGLE OUT   # frames with the structured-light
        # model + appearance and the grazing cut-off at ANGLE degrees (80: the same bytes as the CLI's): room: 60 test
        # scenes, seed 7; single: the Sim-to-real table's 40 scenes, seed 3 (for `part-train realism`)
    python models/realism/flying_like_geometry.py measure OUT.json NAME=FRAMES_DIR ...
    python models/realism/flying_like_geometry.py table OUT.json ...  # markdown table of the "like" bins

Run from the repository root (imports ``training``).
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import sys
from pathlib import Path

import cv2
import numpy as np

from training.realism import EDGE_STEP_PX, load_frame

#: Distractor kinds whose outlines are like mOSD's objects (closed, convex-ish, no thin parts).
KINDS = {"box", "book", "can", "cylinder", "bottle", "bowl", "cup", "mug"}
#: Near-side depth bins (metres) and jump bins (metres).
Z_BINS = (0.4, 0.7, 1.0, 1.5, 2.0, 3.0)
GAP_BINS = (0.04, 0.10, 0.30, 10.0)


def frames(kind: str, angle: float, out: str) -> None:
    """Frames as ``part-train generate --frames --structured-light --appearance`` with the grazing cut-off set to
    ``angle`` degrees (80: the same bytes): ``room``: ``--scenes-kind room --scenes 0 --test-scenes 60 --seed 7``;
    ``single``: ``--scenes 40 --seed 3`` (the Sim-to-real table's)."""
    from training import data_engine, kinect
    from training.appearance import AppearanceConfig

    counts = data_engine.default_counts(0 if kind == "room" else 40)
    if kind == "room":
        counts["test"] = 60
    noise = dataclasses.replace(kinect.structured_light(), grazing_angle_deg=angle)
    settings = data_engine.Settings(
        seed=7 if kind == "room" else 3,
        counts=counts,
        scenes_kind=kind,
        noise=noise,
        appearance=AppearanceConfig(enabled=True),
    )
    print(data_engine.generate(out, settings, 1, True, (0, 1), False)["data_hash"])


def _labels(folder: Path, name: str) -> tuple[np.ndarray, np.ndarray]:
    """(near side allowed, far side allowed) per pixel."""
    objects_png = folder / f"{name}.objects.png"
    if objects_png.is_file():
        truth = cv2.imread(str(objects_png), cv2.IMREAD_UNCHANGED).astype(np.int64)
        return truth >= 2, truth == 1
    instances = cv2.imread(str(folder / f"{name}.instances.png"), cv2.IMREAD_UNCHANGED).astype(np.int64)
    objects = json.loads((folder / f"{name}.truth.json").read_text())["objects"]
    simple = [o["id"] for o in objects if o["kind"] in KINDS]
    tables = [o["id"] for o in objects if o["kind"] == "table"]
    return np.isin(instances, simple), (instances == 0) | np.isin(instances, tables)


def _count_frame(frame, near_ok: np.ndarray, far_ok: np.ndarray, counts: dict) -> None:
    s = EDGE_STEP_PX
    masks: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    for transpose in (False, True):
        z, roi, nk, fk = (m.T if transpose else m for m in (frame.z, frame.roi, near_ok, far_ok))
        w = z.shape[1]
        a, b = z[:, 2 * s : w - 4 * s], z[:, 4 * s : w - 2 * s]
        near, far = np.fmin(a, b), np.fmax(a, b)
        gap = far - near
        a_near = a < b
        side_a, side_b = slice(2 * s, w - 4 * s), slice(4 * s, w - 2 * s)
        like = np.where(a_near, nk[:, side_a], nk[:, side_b]) & np.where(a_near, fk[:, side_b], fk[:, side_a])
        with np.errstate(invalid="ignore"):
            slope = np.fmax(np.abs(a - z[:, : w - 6 * s]), np.abs(b - z[:, 6 * s :]))
            edge = (gap > np.maximum(0.04, 0.04 * near)) & ~(slope * 3 > gap) & roi[:, 3 * s : w - 3 * s]
            for (z0, z1), (g0, g1) in itertools.product(itertools.pairwise(Z_BINS), itertools.pairwise(GAP_BINS)):
                in_bin = edge & (near >= z0) & (near < z1) & (gap >= g0) & (gap < g1)
                for selection, sel in (("like", in_bin & like), ("all", in_bin)):
                    key = f"{selection}|{z0}|{z1}|{g0}|{g1}"
                    zone, fly = masks.setdefault(key, (np.zeros(frame.z.shape, bool), np.zeros(frame.z.shape, bool)))
                    zone, fly = (zone.T, fly.T) if transpose else (zone, fly)
                    for k in range(-s + 1, s):
                        m = z[:, 3 * s + k : w - 3 * s + k]
                        ok = sel & np.isfinite(m)
                        zone[:, 3 * s + k : w - 3 * s + k] |= ok
                        fly[:, 3 * s + k : w - 3 * s + k] |= ok & (m > near + 0.15 * gap) & (m < far - 0.15 * gap)
    for key, (zone, fly) in masks.items():
        c = counts.setdefault(key, [0, 0])
        c[0] += int(np.count_nonzero(fly))
        c[1] += int(np.count_nonzero(zone))


def measure(folder: str | Path) -> dict:
    """{"frames": n, "counts": {"like|z0|z1|g0|g1": [flying, readings at edges], ...}} over the frames of ``folder``
    that have mOSD truth or room instances."""
    folder = Path(folder)
    names = sorted(p.name[: -len(".depth.png")] for p in folder.glob("*.depth.png"))
    names = [n for n in names if (folder / f"{n}.objects.png").is_file() or (folder / f"{n}.instances.png").is_file()]
    counts: dict = {}
    for name in names:
        _count_frame(load_frame(folder, name), *_labels(folder, name), counts)
    return {"frames": len(names), "counts": counts}


def table(results: dict) -> str:
    """Markdown: flying share (readings at edges) per "like" bin, one column per measured folder."""
    names = list(results)
    lines = ["| like edges: near z, jump | " + " | ".join(names) + " |", "|---|" + "---:|" * len(names)]
    for (z0, z1), (g0, g1) in itertools.product(itertools.pairwise(Z_BINS[:4]), itertools.pairwise(GAP_BINS)):
        cells = []
        for n in names:
            fly, total = results[n]["counts"].get(f"like|{z0}|{z1}|{g0}|{g1}", [0, 0])
            cells.append(f"{100 * fly / total:.2f}% ({total:,})" if total >= 100 else f"- ({total})")
        jump = f"> {100 * g0:.0f} cm" if g1 > 1 else f"{100 * g0:.0f}-{100 * g1:.0f} cm"
        lines.append(f"| {z0}-{z1} m, {jump} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv: list[str]) -> None:
    if argv[:1] == ["frames"] and len(argv) == 4 and argv[1] in ("room", "single"):
        frames(argv[1], float(argv[2]), argv[3])
    elif argv[:1] == ["measure"] and len(argv) >= 3:
        results = {}
        for arg in argv[2:]:
            name, folder = arg.split("=", 1)
            results[name] = measure(folder)
        Path(argv[1]).write_text(json.dumps(results, indent=1))
        print(table(results))
    elif argv[:1] == ["table"] and len(argv) >= 2:
        results = {}
        for path in argv[1:]:
            results.update(json.loads(Path(path).read_text()))
        print(table(results))
    else:
        sys.exit(__doc__)


if __name__ == "__main__":
    main(sys.argv[1:])
