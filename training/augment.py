"""Training-time augmentation of part inputs: crop jitter, mirror images and soft rotation targets.

Crop jitter imitates what a different crop window does to a sample: the served crop is the object's
bounding box plus a margin, so a segment that grows, shrinks or loses a sliver (a noisy segmentation)
moves and rescales the window. :func:`jitter_crops` resamples each raw (unnormalised) sample with a
random shift (crop pixels) and zoom about the crop centre, nearest-neighbour like the service's
sampling; pixels that fall outside the stored crop become 0, every channel's "nothing here" value
(background mask, no image, no depth, no normal).

An aspect jitter stretches one axis of a crop against the other (a taller or wider object of the same
kind: instances the catalogue does not hold). A mirror image (:func:`mirror_crops`) is the scene seen in a
mirror: columns reversed and the normals' camera x negated; the object's rotation becomes
:func:`mirror_rotation`, ``(180 - a) mod 360``, for objects that are mirror images of themselves across their
canonical x-z plane, as the catalogue's are (a chair's back on +x has its left and right alike). Measured with the
shipped 1.5.0 on mirrored test crops (models/experiments.md): rotation AUC 83.5% against ``180 - a``, 85.0%
unmirrored, 16.5% against ``-a``.

Soft rotation targets (:func:`soft_rotation_targets`) spread a bin's one-hot target over its neighbours
with a circular Gaussian of the angular error (as in viewpoint estimation's geometry-aware losses), so
a near miss costs less than an opposite guess.
"""

from __future__ import annotations

import numpy as np
import torch

from training.net import angular_error


def jitter_indices(size: int, shift: np.ndarray, zoom: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N, size) source index of each output pixel along one axis, and whether it lies inside [0, size).

    ``shift``, ``zoom``: (N,). Output pixel ``i`` samples the stored pixel nearest to
    ``c + (i - c) / zoom - shift`` with ``c = (size - 1) / 2``: content moves by ``shift`` pixels and
    grows by ``zoom`` about the centre.
    """
    c = (size - 1) / 2.0
    src = np.rint(c + (np.arange(size)[None, :] - c) / zoom[:, None] - shift[:, None]).astype(np.int64)
    inside = (src >= 0) & (src < size)
    return np.clip(src, 0, size - 1), inside


def jitter_crops(
    raw: np.ndarray, rng: np.random.Generator, max_shift: float, max_zoom: float, max_aspect: float = 0.0
) -> np.ndarray:
    """Each sample of ``raw`` (N, C, S, S) resampled with its own random jitter, in a new array.

    Shifts are uniform in ``[-max_shift, max_shift]`` crop pixels per axis (rows, columns), zoom
    log-uniform in ``[1 / (1 + max_zoom), 1 + max_zoom]`` (the same on both axes); with ``max_aspect`` > 0 the
    rows are zoomed by a further ``sqrt(a)`` and the columns by ``1 / sqrt(a)``, ``a`` log-uniform in
    ``[1 / (1 + max_aspect), 1 + max_aspect]`` (drawn after the others: without it the draws are as before).
    ``max_shift = max_zoom = max_aspect = 0`` is the identity.
    """
    n, _, s, _ = raw.shape
    shifts = rng.uniform(-max_shift, max_shift, size=(2, n))
    zooms = np.exp(rng.uniform(-np.log1p(max_zoom), np.log1p(max_zoom), size=n))
    row_zooms, col_zooms = zooms, zooms
    if max_aspect > 0:
        stretch = np.exp(0.5 * rng.uniform(-np.log1p(max_aspect), np.log1p(max_aspect), size=n))
        row_zooms, col_zooms = zooms * stretch, zooms / stretch
    rows, in_rows = jitter_indices(s, shifts[0], row_zooms)
    cols, in_cols = jitter_indices(s, shifts[1], col_zooms)
    out = np.empty_like(raw)
    for k in range(n):
        out[k] = raw[k][:, rows[k]][:, :, cols[k]]  # two 1-D gathers: twice as fast as one 2-D fancy index
        out[k][:, ~in_rows[k]] = 0
        out[k][:, :, ~in_cols[k]] = 0
    return out


def mirror_crops(raw: np.ndarray, mirrored: np.ndarray, normal_x: int | None) -> np.ndarray:
    """``raw`` (N, C, S, S) with the samples where ``mirrored`` (N,) is true mirrored, in place: columns reversed
    and, when the inputs have it, the raw camera-x normal channel (index ``normal_x``) negated."""
    if mirrored.any():
        flipped = raw[mirrored][:, :, :, ::-1]
        if normal_x is not None:
            flipped[:, normal_x] *= -1.0
        raw[mirrored] = flipped
    return raw


def mirror_rotation(degrees: np.ndarray) -> np.ndarray:
    """The rotation (degrees) of an object's mirror image across the camera's vertical plane, ``(180 - a) mod
    360`` (see the module docstring)."""
    return np.mod(180.0 - np.asarray(degrees, dtype=np.float32), 360.0).astype(np.float32)


def soft_rotation_targets(degrees: torch.Tensor, bins: int, sigma: float) -> torch.Tensor:
    """(N, bins) target distributions: ``exp(-e(centre_k, a)^2 / (2 sigma^2))``, normalised per row.

    ``degrees``: (N,) true rotations; ``e`` the symmetric angular error; bin ``k``'s centre is
    ``(k + 0.5) w`` with ``w = 360 / bins``; ``sigma`` in degrees (> 0).
    """
    width = 360.0 / bins
    centres = (torch.arange(bins, dtype=torch.float32) + 0.5) * width
    error = angular_error(centres[None, :], degrees[:, None].float())
    weights = torch.exp(-0.5 * (error / sigma) ** 2)
    return weights / weights.sum(dim=1, keepdim=True)
