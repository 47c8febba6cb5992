"""Connected-component labelling against a brute-force breadth-first flood fill."""

from __future__ import annotations

from collections import deque

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from cryoplan.components import component_sizes, label, neighbour_offsets


def flood_fill(mask: np.ndarray, connectivity: int) -> tuple[np.ndarray, int]:
    """Reference: scan voxels in C order, flood each unlabelled one breadth-first."""
    reach = {6: 1, 18: 2, 26: 3}[connectivity]
    offsets = [(a, b, c) for a in (-1, 0, 1) for b in (-1, 0, 1) for c in (-1, 0, 1)
               if 0 < abs(a) + abs(b) + abs(c) <= reach]
    out = np.zeros(mask.shape, int)
    n = 0
    for start in zip(*np.nonzero(mask)):
        if out[start]:
            continue
        n += 1
        out[start] = n
        queue = deque([start])
        while queue:
            p = queue.popleft()
            for d in offsets:
                q = (p[0] + d[0], p[1] + d[1], p[2] + d[2])
                if all(0 <= q[i] < mask.shape[i] for i in range(3)) and mask[q] and not out[q]:
                    out[q] = n
                    queue.append(q)
    return out, n


@pytest.mark.parametrize("connectivity", [6, 18, 26])
@pytest.mark.parametrize("seed", range(6))
def test_matches_flood_fill_on_random_volumes(connectivity, seed):
    rng = np.random.default_rng(seed)
    mask = rng.random((9, 10, 11)) < rng.uniform(0.15, 0.55)
    got, n = label(mask, connectivity)
    want, m = flood_fill(mask, connectivity)
    assert n == m
    np.testing.assert_array_equal(got, want)  # same numbering too: by first voxel in C order


@settings(max_examples=40, deadline=None)
@given(arrays(bool, st.tuples(st.integers(1, 6), st.integers(1, 6), st.integers(1, 6))), st.sampled_from([6, 18, 26]))
def test_property_matches_flood_fill(mask, connectivity):
    got, n = label(mask, connectivity)
    want, m = flood_fill(mask, connectivity)
    assert n == m
    np.testing.assert_array_equal(got, want)


def test_neighbourhoods_by_contact_kind():
    face = np.zeros((3, 3, 3), bool)
    face[1, 1, 0] = face[1, 1, 1] = True
    edge = np.zeros((3, 3, 3), bool)
    edge[0, 0, 1] = edge[1, 1, 1] = True
    corner = np.zeros((3, 3, 3), bool)
    corner[0, 0, 0] = corner[1, 1, 1] = True
    counts = {c: (label(face, c)[1], label(edge, c)[1], label(corner, c)[1]) for c in (6, 18, 26)}
    assert counts == {6: (1, 2, 2), 18: (1, 1, 2), 26: (1, 1, 1)}
    assert [len(neighbour_offsets(c)) for c in (6, 18, 26)] == [3, 9, 13]


def test_empty_full_and_sizes():
    labels, n = label(np.zeros((4, 5, 6), bool))
    assert n == 0 and not labels.any()
    labels, n = label(np.ones((4, 5, 6), bool))
    assert n == 1 and (labels == 1).all()
    m = np.zeros((10, 10, 10), bool)
    m[0:2, 0:2, 0:2] = True  # 8 voxels, first in C order
    m[5:8, 5:8, 5:9] = True  # 36 voxels
    labels, n = label(m)
    assert n == 2
    assert component_sizes(labels, n).tolist() == [8, 36]
    assert labels[0, 0, 0] == 1 and labels[6, 6, 6] == 2


def test_long_snake_needs_many_hooking_rounds():
    """A one-voxel-wide serpentine path through a 20^3 box is a single component."""
    m = np.zeros((20, 20, 20), bool)
    for i in range(0, 20, 2):
        for j in range(0, 20, 2):
            m[i, j, :] = True
            if j + 2 < 20:
                m[i, j + 1, 19 if (j // 2) % 2 == 0 else 0] = True
        if i + 2 < 20:
            m[i + 1, 18, 0 if (i // 2) % 2 == 0 else 19] = True
    got, n = label(m)
    want, k = flood_fill(m, 6)
    assert n == k == 1
    np.testing.assert_array_equal(got, want)


def test_rejects_bad_arguments():
    with pytest.raises(ValueError):
        label(np.zeros((3, 3), bool))
    with pytest.raises(ValueError):
        label(np.zeros((3, 3, 3), bool), connectivity=8)
