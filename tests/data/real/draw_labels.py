"""Redraw the hand labels of the two real chair frames from their polygons (``labels.json``).

Usage: ``python tests/data/real/draw_labels.py [--real ../shared/data/real]``: writes ``NAME.segments.png``
(uint8, one id per part), copies ``NAME.rgb.png``, ``NAME.depth.png`` and ``NAME.json`` from the real folder,
and writes ``NAME.truth.json`` next to this script.

A part's pixels are those inside its polygon (pixel coordinates (u, v), drawn by looking at the colour
image), refined by depth where the part's ``refine`` says so: ``above_floor`` keeps only pixels that lie
more than ``FLOOR_CLEARANCE_M`` above the floor plane (fitted to the frame's readings by
``training.realism.fit_plane``) or have no reading and are dark (grey < ``DARK_GREY``: the black chair base
the sensor does not see). Parts are drawn in the order listed; a later part does not overwrite an earlier one.
"""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path

import cv2
import numpy as np

from service.camera import Intrinsics, back_project, depth_to_metres
from service.imaging import decode_intensity
from training.realism import _plane_depth, fit_plane

HERE = Path(__file__).resolve().parent
FLOOR_CLEARANCE_M = 0.015
DARK_GREY = 80


def draw(real: Path, name: str, spec: dict) -> np.ndarray:
    options = json.loads((real / f"{name}.json").read_text())
    intr = Intrinsics(options["fx"], options["fy"], options["cx"], options["cy"])
    z = depth_to_metres(cv2.imread(str(real / f"{name}.depth.png"), cv2.IMREAD_UNCHANGED), options["depth_scale"])
    grey = decode_intensity((real / f"{name}.rgb.png").read_bytes(), 1 << 26)
    floor_box = np.zeros(z.shape, bool)
    u0, v0, u1, v1 = spec["floor_box"]
    floor_box[v0:v1, u0:u1] = True
    n, d = fit_plane(back_project(z, intr)[floor_box & np.isfinite(z)].astype(np.float64))
    with np.errstate(invalid="ignore"):
        # Height above the floor along the ray, metres: the floor's depth minus the reading, times cos.
        above = (_plane_depth(n, d, intr, z.shape) - z) > FLOOR_CLEARANCE_M
    no_reading_dark = ~np.isfinite(z) & (grey < DARK_GREY)
    segments = np.zeros(z.shape, np.uint8)
    for part in spec["parts"]:
        mask = np.zeros(z.shape, np.uint8)
        for polygon in part["polygons"]:
            cv2.fillPoly(mask, [np.asarray(polygon, np.int32)], 1)
        mask = mask.astype(bool) & (segments == 0)
        if part.get("refine") == "above_floor":
            mask &= above | no_reading_dark
        segments[mask] = part["id"]
    return segments


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--real", type=Path, default=HERE.parents[2] / ".." / "shared" / "data" / "real")
    args = parser.parse_args()
    labels = json.loads((HERE / "labels.json").read_text())
    for name, spec in labels.items():
        for suffix in (".rgb.png", ".depth.png", ".json"):
            shutil.copyfile(args.real / f"{name}{suffix}", HERE / f"{name}{suffix}")
        segments = draw(args.real, name, spec)
        cv2.imwrite(str(HERE / f"{name}.segments.png"), segments)
        parts = {str(p["id"]): p["label"] for p in spec["parts"]}
        (HERE / f"{name}.truth.json").write_text(json.dumps({"class": "chair", "parts": parts}, indent=1) + "\n")
        counts = {p["label"]: int((segments == p["id"]).sum()) for p in spec["parts"]}
        print(name, counts)


if __name__ == "__main__":
    main()
