"""Tests of the COSEG reader on the five real sample chairs and on small hand-written files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from service.labels import FULL_PART_INDEX
from training.coseg import COSEG_LABEL_MAPS, load_coseg, read_off, read_seg
from training.normalize import CLASS_SIZES

_ROOT = Path(__file__).resolve().parents[1]
_CANDIDATES = [_ROOT / "shared/data/coseg-sample", _ROOT.parent / "shared/data/coseg-sample"]
SAMPLE = next((p for p in _CANDIDATES if p.is_dir()), None)
needs_sample = pytest.mark.skipif(SAMPLE is None, reason="shared/data/coseg-sample not found")
SHAPES = ["1", "2", "4", "9", "12"]


def _centroid(pm, part):
    mask = pm.part_mask(part)
    area = pm.mesh.area_faces[mask]
    return (pm.mesh.triangles_center[mask] * area[:, None]).sum(0) / area.sum()


@needs_sample
@pytest.mark.parametrize("name", SHAPES)
def test_reads_sample_files(name):
    mesh = read_off(SAMPLE / f"shapes/{name}.off")
    header = (SAMPLE / f"shapes/{name}.off").read_text().split("\n")[1].split()
    assert len(mesh.vertices) == int(header[0]) and len(mesh.faces) == int(header[1])
    labels = read_seg(SAMPLE / f"gt/{name}.seg")
    assert len(labels) == len(mesh.faces) and set(np.unique(labels)) <= {1, 2, 3}


@needs_sample
@pytest.mark.parametrize("name", SHAPES)
def test_sample_chairs_canonicalised_with_matching_labels(name):
    pm = load_coseg(SAMPLE / f"shapes/{name}.off", SAMPLE / f"gt/{name}.seg", "chair")
    assert len(pm.face_parts) == len(read_seg(SAMPLE / f"gt/{name}.seg"))
    leg, seat, back = (_centroid(pm, p) for p in ("leg", "seat", "back"))
    assert back[2] > seat[2] > leg[2]
    assert back[0] > 0  # characteristic part on +x
    v = pm.mesh.vertices
    assert np.isclose(v[:, 2].min(), 0.0) and np.isclose(np.ptp(v[:, 2]), CLASS_SIZES["chair"])
    assert np.allclose(v[:, :2].min(0), -v[:, :2].max(0))
    assert 0.2 < np.ptp(v[:, :2], axis=0).max() < 1.0  # realistic footprint for a 0.88 m chair


def _write(tmp_path, off: str, seg: str):
    (tmp_path / "a.off").write_text(off)
    (tmp_path / "a.seg").write_text(seg)
    return tmp_path / "a.off", tmp_path / "a.seg"


# A unit box split into a floor quad (label 3), a seat quad at y = 0.5 (label 2) and a back quad at
# x = 1 rising to y = 1 (label 1); y up, header on one line, comments, a polygon with 4 corners.
TOY_OFF = """OFF 10 4 0
# comment
0 0 0
1 0 0
1 0 1
0 0 1
0 0.5 0
1 0.5 0
1 0.5 1
0 0.5 1
1 1 0
1 1 1
4 0 1 2 3
4 4 5 6 7
3 5 8 9
3 5 9 6
"""


def test_polygons_are_fanned_and_labels_expanded(tmp_path):
    off, seg = _write(tmp_path, TOY_OFF, "3\n2\n1\n1\n")
    mesh = read_off(off)
    assert len(mesh.faces) == 6 and mesh.metadata["face_index"].tolist() == [0, 0, 1, 1, 2, 3]
    pm = load_coseg(off, seg, "chair")
    expected = [FULL_PART_INDEX[COSEG_LABEL_MAPS["chair"][k]] for k in (3, 3, 2, 2, 1, 1)]
    assert pm.face_parts.tolist() == expected
    assert _centroid(pm, "back")[0] > 0 and _centroid(pm, "back")[2] > _centroid(pm, "seat")[2]


def test_rejects_bad_files(tmp_path):
    off, seg = _write(tmp_path, TOY_OFF, "3\n2\n1\n")
    with pytest.raises(ValueError, match="3 labels for 4 faces"):
        load_coseg(off, seg, "chair")
    off, seg = _write(tmp_path, TOY_OFF, "3\n2\n1\n7\n")
    with pytest.raises(ValueError, match=r"labels \[7\]"):
        load_coseg(off, seg, "chair")
    with pytest.raises(ValueError, match="no COSEG label map"):
        load_coseg(off, seg, "lamp")
    with pytest.raises(ValueError, match="not a part"):
        load_coseg(off, seg, "lamp", label_map={1: "chair.back"})
    off, _ = _write(tmp_path, "PLY\n1 0 0\n", "1\n")
    with pytest.raises(ValueError, match="not an OFF file"):
        read_off(off)
    off, _ = _write(tmp_path, "OFF\n3 1 0\n0 0 0\n1 0 0\n", "1\n")
    with pytest.raises(ValueError, match="shorter"):
        read_off(off)
