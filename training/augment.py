"""Training-time augmentation of part inputs: crop jitter and soft rotation targets.

Crop jitter imitates what a different crop window does to a sample: the served crop is the object's
bounding box plus a margin, so a segment that grows, shrinks or loses a sliver (a noisy segmentation)
moves and rescales the window. :func:`jitter_crops` resamples each raw (unnormalised) sample with a
random shift (crop pixels) and zoom about the crop centre, nearest-neighbour like the service's
sampling; pixels that fall outside the stored crop become 0, every channel's "nothing here" value
(background mask, no image, no depth, no normal).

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


def jitter_crops(raw: np.ndarray, rng: np.random.Generator, max_shift: float, max_zoom: float) -> np.ndarray:
    """Each sample of ``raw`` (N, C, S, S) resampled with its own random jitter, in a new array.

    Shifts are uniform in ``[-max_shift, max_shift]`` crop pixels per axis (rows, columns), zoom
    log-uniform in ``[1 / (1 + max_zoom), 1 + max_zoom]`` (the same on both axes). ``max_shift =
    max_zoom = 0`` is the identity.
    """
    n, _, s, _ = raw.shape
    shifts = rng.uniform(-max_shift, max_shift, size=(2, n))
    zooms = np.exp(rng.uniform(-np.log1p(max_zoom), np.log1p(max_zoom), size=n))
    rows, in_rows = jitter_indices(s, shifts[0], zooms)
    cols, in_cols = jitter_indices(s, shifts[1], zooms)
    out = np.empty_like(raw)
    for k in range(n):
        out[k] = raw[k][:, rows[k]][:, :, cols[k]]  # two 1-D gathers: twice as fast as one 2-D fancy index
        out[k][:, ~in_rows[k]] = 0
        out[k][:, :, ~in_cols[k]] = 0
    return out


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
