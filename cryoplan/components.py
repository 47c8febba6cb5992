"""3-D connected-component labelling of boolean volumes in plain NumPy (no scipy, no scikit-image).

Union-find over the foreground voxels: every pair of neighbouring foreground voxels is an edge;
roots are hooked onto the smaller root of each edge and paths are compressed by pointer jumping,
all vectorised, until no edge joins two different roots. Work is proportional to the number of
foreground voxels (times a few rounds), not to the size of the volume.
"""

from __future__ import annotations

import itertools

import numpy as np

CONNECTIVITY = (6, 18, 26)
"""Face (6), face+edge (18) or face+edge+corner (26) neighbours, as in scipy.ndimage/skimage conventions."""


def neighbour_offsets(connectivity: int) -> list[tuple[int, int, int]]:
    """Half of the neighbour offsets (each undirected pair once), for 6-, 18- or 26-connectivity."""
    if connectivity not in CONNECTIVITY:
        raise ValueError(f"connectivity must be one of {CONNECTIVITY}, got {connectivity}")
    out = []
    for d in itertools.product((-1, 0, 1), repeat=3):
        n = sum(abs(x) for x in d)
        if n == 0 or n > {6: 1, 18: 2, 26: 3}[connectivity]:
            continue
        if d > (0, 0, 0):  # lexicographically positive half
            out.append(d)
    return out


def _find_all(parent: np.ndarray) -> np.ndarray:
    """Pointer jumping until every node points at its root (parents only ever point to smaller indices)."""
    while True:
        grand = parent[parent]
        if np.array_equal(grand, parent):
            return parent
        parent = grand


def _edges(padded: np.ndarray, pos: np.ndarray, connectivity: int) -> tuple[np.ndarray, np.ndarray]:
    """Foreground-list indices (u, v) of every neighbouring foreground pair, each pair once.

    ``padded`` has a background border one voxel wide, so a neighbour's flat position never wraps
    round to another row; ``pos`` are the flat positions of its foreground voxels (ascending).
    """
    flat = padded.ravel()
    rank = np.cumsum(flat, dtype=np.int64) - 1  # position in ``pos`` of each foreground voxel
    strides = np.array([int(np.prod(padded.shape[i + 1:])) for i in range(3)], dtype=np.int64)
    us, vs = [], []
    for d in neighbour_offsets(connectivity):
        target = pos + int(np.dot(d, strides))
        hit = flat[target]
        us.append(np.flatnonzero(hit))
        vs.append(rank[target[hit]])
    return np.concatenate(us), np.concatenate(vs)


def label(mask: np.ndarray, connectivity: int = 6) -> tuple[np.ndarray, int]:
    """Label the connected components of a boolean 3-D volume.

    Returns ``(labels, n)``: ``labels`` (same shape, int32) is 0 on background and 1..n on the
    components, numbered in order of their first voxel in C (row-major) order, so the result is
    deterministic.
    """
    mask = np.asarray(mask, dtype=bool)
    if mask.ndim != 3:
        raise ValueError(f"expected a 3-D volume, got shape {mask.shape}")
    if connectivity not in CONNECTIVITY:
        raise ValueError(f"connectivity must be one of {CONNECTIVITY}, got {connectivity}")
    padded = np.pad(mask, 1)
    pos = np.flatnonzero(padded)
    labels = np.zeros(padded.shape, dtype=np.int32)
    if pos.size == 0:
        return labels[1:-1, 1:-1, 1:-1].copy(), 0
    u, v = _edges(padded, pos, connectivity)
    parent = np.arange(pos.size, dtype=np.int64)
    while u.size:
        pu, pv = parent[u], parent[v]
        differ = pu != pv
        if not differ.any():
            break
        u, v, pu, pv = u[differ], v[differ], pu[differ], pv[differ]
        np.minimum.at(parent, np.maximum(pu, pv), np.minimum(pu, pv))  # hook each root onto the smallest root it touches
        parent = _find_all(parent)
    # parent is fully compressed: each entry is its component's first foreground index, so numbering
    # the distinct roots in ascending order numbers components by their first voxel
    first = parent == np.arange(pos.size)
    labels.ravel()[pos] = np.cumsum(first, dtype=np.int32)[parent]
    return labels[1:-1, 1:-1, 1:-1].copy(), int(first.sum())


def component_sizes(labels: np.ndarray, n: int) -> np.ndarray:
    """(n,) voxel count of components 1..n."""
    return np.bincount(labels.ravel(), minlength=n + 1)[1:]
