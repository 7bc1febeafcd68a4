"""training.symmetry: orders of labelled meshes and the symmetry-aware rotation error."""

import numpy as np
import pytest
import trimesh

from training.symmetry import CONTINUOUS, rotational_order, symmetric_error


def _with_handles(angles_deg: list[float]) -> tuple[trimesh.Trimesh, np.ndarray]:
    """A cylinder (label 0) with a box handle (label 1) at each angle about z."""
    body = trimesh.creation.cylinder(radius=0.1, height=0.3, sections=64)
    parts, labels = [body], [np.zeros(len(body.faces), np.int64)]
    for a in angles_deg:
        handle = trimesh.creation.box((0.06, 0.02, 0.1))
        c, s = np.cos(np.deg2rad(a)), np.sin(np.deg2rad(a))
        handle.apply_translation((0.13 * c, 0.13 * s, 0.0))
        handle.apply_transform(
            trimesh.transformations.rotation_matrix(np.deg2rad(a), [0, 0, 1], (0.13 * c, 0.13 * s, 0))
        )
        parts.append(handle)
        labels.append(np.ones(len(handle.faces), np.int64))
    return trimesh.util.concatenate(parts), np.concatenate(labels)


@pytest.mark.parametrize(
    ("angles", "order"), [([], CONTINUOUS), ([0], 1), ([0, 180], 2), ([0, 120, 240], 3), ([0, 90, 180, 270], 4)]
)
def test_orders_of_handled_cylinders(angles, order):
    assert rotational_order(*_with_handles(angles)) == order


def test_labels_matter_not_just_shape():
    mesh, labels = _with_handles([0, 180])
    assert rotational_order(mesh, labels) == 2
    labels = labels.copy()
    labels[-12:] = 2  # the second box's 12 faces become another part: same shape, no symmetry
    assert rotational_order(mesh, labels) == 1


def test_symmetric_error():
    np.testing.assert_allclose(symmetric_error([190.0, 100.0, 10.0], [10.0, 0.0, 350.0], [2, 4, 1]), [0.0, 10.0, 20.0])
    np.testing.assert_allclose(symmetric_error([50.0], [0.0], [3]), [50.0])  # nearest copy is 0, not 120
    np.testing.assert_allclose(symmetric_error([70.0], [0.0], [3]), [50.0])  # nearest copy is 120
    with pytest.raises(ValueError):
        symmetric_error([0.0], [0.0], [CONTINUOUS])
