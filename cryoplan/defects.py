"""Defect points of the force-field analogy (thesis ch. 4.3.1, phase 3), vectorised NumPy.

The tumour (dilated by the planning margin), a contour shell around it and the
surroundings are discretised into a regular point grid. Each point has a static
class (target interior, target surface, shell, external); which defect type it
is (T_I, T_S, I_I, T_C, T_E) then depends only on how many iceballs contain it,
so moving one iceball updates one row of a membership matrix.

Everything is plain arrays; inside tests use a scanline (ray parity) voxeliser
and distances an exact separable squared Euclidean distance transform, so no
SciPy is needed.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import trimesh

from cryoplan import constants

log = logging.getLogger(__name__)

GRID_PHASE = np.array([0.1234567, 0.3456789, 0.0])
"""Fraction of a spacing by which grid points are shifted off the mesh's own lattice: marching-cubes
surfaces have vertices on half-voxel positions, and a ray through a vertex or edge would be counted twice."""

EDT_CHUNK = 4_000_000
"""Largest broadcast block (elements) in the brute-force 1-D distance passes (about 16 MB of float32)."""

# static point classes
TARGET_INTERIOR, TARGET_SURFACE, SHELL, EXTERNAL = 0, 1, 2, 3
DEFECT_TYPES = ("T_E", "T_C", "I_I", "T_I", "T_S")


@dataclass(frozen=True)
class PointGrid:
    """A regular grid of points ``origin + spacing * (i, j, k)`` in RAS metres."""

    origin_m: tuple[float, float, float]
    spacing_m: float
    shape: tuple[int, int, int]

    def __post_init__(self):
        if not (self.spacing_m > 0 and all(n >= 1 for n in self.shape)):
            raise ValueError(f"invalid grid: spacing {self.spacing_m}, shape {self.shape}")

    @classmethod
    def covering(cls, lo_m, hi_m, spacing_m: float) -> "PointGrid":
        lo, hi = np.asarray(lo_m, float), np.asarray(hi_m, float)
        shape = tuple(int(n) for n in np.ceil((hi - lo) / spacing_m).astype(int) + 1)
        origin = lo + GRID_PHASE * spacing_m
        return cls(tuple(float(x) for x in origin), float(spacing_m), shape)

    def axes(self) -> list[np.ndarray]:
        return [self.origin_m[d] + self.spacing_m * np.arange(self.shape[d]) for d in range(3)]

    def points(self) -> np.ndarray:
        """(nx*ny*nz, 3) float: all grid points, C order."""
        x, y, z = np.meshgrid(*self.axes(), indexing="ij")
        return np.stack([x.ravel(), y.ravel(), z.ravel()], axis=1)


def inside_mesh_grid(mesh: trimesh.Trimesh, grid: PointGrid) -> np.ndarray:
    """(nx, ny, nz) bool: grid points inside a watertight mesh, by ray parity along +z per column.

    Each triangle is tested only against the columns in its xy bounding box, so the cost is
    linear in the number of triangles plus grid points.
    """
    tri = np.asarray(mesh.triangles, dtype=float)  # (T, 3, 3)
    ax, ay, az = grid.axes()
    s = grid.spacing_m
    nx, ny, nz = grid.shape
    xy = tri[:, :, :2]
    lo = np.floor((xy.min(axis=1) - [ax[0], ay[0]]) / s).astype(np.int64) + 1
    hi = np.floor((xy.max(axis=1) - [ax[0], ay[0]]) / s).astype(np.int64)
    lo = np.maximum(lo, 0)
    hi = np.minimum(hi, [nx - 1, ny - 1])
    cnt_i = np.maximum(hi[:, 0] - lo[:, 0] + 1, 0)
    cnt_j = np.maximum(hi[:, 1] - lo[:, 1] + 1, 0)
    cnt = cnt_i * cnt_j
    keep = cnt > 0
    tri_idx = np.repeat(np.flatnonzero(keep), cnt[keep])
    if tri_idx.size == 0:
        return np.zeros(grid.shape, bool)
    # enumerate the columns of each triangle's bounding box
    start = np.repeat(np.cumsum(cnt[keep]) - cnt[keep], cnt[keep])
    local = np.arange(tri_idx.size) - start
    ci = lo[tri_idx, 0] + local // cnt_j[tri_idx]
    cj = lo[tri_idx, 1] + local % cnt_j[tri_idx]
    px, py = ax[ci], ay[cj]
    t = tri[tri_idx]
    # barycentric coordinates in the xy projection
    x0, y0 = t[:, 0, 0], t[:, 0, 1]
    x1, y1 = t[:, 1, 0], t[:, 1, 1]
    x2, y2 = t[:, 2, 0], t[:, 2, 1]
    det = (y1 - y2) * (x0 - x2) + (x2 - x1) * (y0 - y2)
    ok = np.abs(det) > 0
    det = np.where(ok, det, 1.0)
    l0 = ((y1 - y2) * (px - x2) + (x2 - x1) * (py - y2)) / det
    l1 = ((y2 - y0) * (px - x2) + (x0 - x2) * (py - y2)) / det
    l2 = 1.0 - l0 - l1
    hit = ok & (l0 >= 0) & (l1 >= 0) & (l2 >= 0)
    zhit = (l0 * t[:, 0, 2] + l1 * t[:, 1, 2] + l2 * t[:, 2, 2])[hit]
    col = (ci * ny + cj)[hit]
    # parity of hits below each grid point, per column, fully vectorised through one sorted key
    zlo = min(az[0], zhit.min(initial=az[0])) - 1.0
    zspan = max(az[-1], zhit.max(initial=az[-1])) - zlo + 1.0
    frac = (zhit - zlo) / zspan  # in (0, 1): the column index stays the integer part of the key
    keys = np.sort(col + frac)
    cols = np.arange(nx * ny)
    col_start = np.searchsorted(keys, cols.astype(float))
    pfrac = (az - zlo) / zspan
    pkey = cols[:, None] + pfrac[None, :]
    below = np.searchsorted(keys, pkey.ravel()).reshape(nx * ny, nz) - col_start[:, None]
    return (below % 2 == 1).reshape(nx, ny, nz)


def _edt_pass(f: np.ndarray, axis: int, spacing: float) -> np.ndarray:
    """min_j f[j] + ((i - j) * spacing)^2 along one axis (exact, brute force, chunked)."""
    f = np.moveaxis(f, axis, 0)
    n = f.shape[0]
    rest = f.shape[1:]
    flat = f.reshape(n, -1)
    idx = np.arange(n, dtype=np.float32) * np.float32(spacing)
    d2 = (idx[:, None] - idx[None, :]) ** 2  # (i, j)
    out = np.empty_like(flat)
    step = max(1, EDT_CHUNK // max(n * n, 1))
    for s in range(0, flat.shape[1], step):
        blk = flat[:, s:s + step]
        out[:, s:s + step] = (blk[None, :, :] + d2[:, :, None]).min(axis=1)
    return np.moveaxis(out.reshape(n, *rest), 0, axis)


def distance_to_mask(mask: np.ndarray, spacing_m: float) -> np.ndarray:
    """(nx, ny, nz) float32: Euclidean distance (m) from each grid point to the nearest point of ``mask``."""
    big = np.float32(1e6)
    f = np.where(mask, np.float32(0.0), big).astype(np.float32)
    if not mask.any():
        return np.full(mask.shape, np.inf, np.float32)
    for axis in range(3):
        f = _edt_pass(f, axis, spacing_m)
    return np.sqrt(f)


def boundary_of(mask: np.ndarray) -> np.ndarray:
    """Voxels of ``mask`` with at least one 6-neighbour outside it (or on the grid border)."""
    p = np.pad(mask, 1, constant_values=False)
    interior = p[1:-1, 1:-1, 1:-1].copy()
    for d in range(3):
        for sgn in (1, -1):
            interior &= np.roll(p, sgn, axis=d)[1:-1, 1:-1, 1:-1]
    return mask & ~interior


def label_components(mask: np.ndarray) -> tuple[np.ndarray, int]:
    """6-connected components of a boolean volume: (labels with 0 = background, count).

    Label propagation by repeated neighbour minima over the (small) set of masked voxels.
    """
    idx = np.flatnonzero(mask.ravel())
    if idx.size == 0:
        return np.zeros(mask.shape, np.int64), 0
    shape = mask.shape
    lab = np.full(mask.size + 1, np.iinfo(np.int64).max, np.int64)  # last slot: sentinel
    lab[idx] = idx
    coords = np.stack(np.unravel_index(idx, shape), axis=1)
    strides = np.array([shape[1] * shape[2], shape[2], 1])
    neigh = []
    for d in range(3):
        for sgn in (1, -1):
            c = coords[:, d] + sgn
            valid = (c >= 0) & (c < shape[d])
            nb = idx + sgn * strides[d]
            nb = np.where(valid & mask.ravel()[np.clip(nb, 0, mask.size - 1)], nb, mask.size)
            neigh.append(nb)
    neigh = np.stack(neigh, axis=1)
    while True:
        cur = lab[idx]
        new = np.minimum(cur, lab[neigh].min(axis=1))
        new = lab[new]  # pointer jumping speeds up long chains
        if np.array_equal(new, cur):
            break
        lab[idx] = new
    roots, inv = np.unique(lab[idx], return_inverse=True)
    out = np.zeros(mask.size, np.int64)
    out[idx] = inv + 1
    return out.reshape(shape), len(roots)


def ellipsoid_inside(points: np.ndarray, center: np.ndarray, axis: np.ndarray, a: float, c: float) -> np.ndarray:
    """(P,) bool: points inside the ellipsoid of revolution (transverse semi-axis a, c along ``axis``)."""
    q = points - center
    t = q @ axis
    r2 = np.einsum("ij,ij->i", q, q) - t * t
    return r2 / (a * a) + t * t / (c * c) <= 1.0


def ellipsoid_level(points: np.ndarray, centers: np.ndarray, axes: np.ndarray, a: float, c: float) -> np.ndarray:
    """(n, P) float: sqrt of the ellipsoid quadratic form (1 on the surface), for nearest-iceball assignment."""
    q = points[None, :, :] - centers[:, None, :]
    t = np.einsum("npk,nk->np", q, axes)
    r2 = np.einsum("npk,npk->np", q, q) - t * t
    return np.sqrt(np.maximum(r2 / (a * a) + t * t / (c * c), 0.0))


@dataclass
class DefectField:
    """The static part of the defect discretisation, on a dense grid.

    ``points`` (P, 3) float RAS metres, all grid points in C order; ``cls`` (P,) int8 static class;
    ``flat_index`` maps each point to its grid cell (the identity for a dense field);
    ``center_m`` is the target's centre of mass.
    """

    points: np.ndarray
    cls: np.ndarray
    grid: PointGrid
    flat_index: np.ndarray
    center_m: np.ndarray
    target_volume_m3: float

    @property
    def is_target(self) -> np.ndarray:
        return self.cls <= TARGET_SURFACE


def surface_distance(mesh: trimesh.Trimesh, pts: np.ndarray) -> np.ndarray:
    """(P,) float: exact unsigned distance (m) from points to the mesh surface (open3d raycasting scene)."""
    if len(pts) == 0:
        return np.zeros(0)
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(np.asarray(mesh.vertices, np.float32)),
                        o3d.core.Tensor(np.asarray(mesh.faces, np.uint32)))
    return scene.compute_distance(o3d.core.Tensor(np.ascontiguousarray(pts, np.float32)),
                                  nthreads=constants.raycast_threads()).numpy().astype(float)


def grow_mask(mesh: trimesh.Trimesh, grid: PointGrid, inside: np.ndarray, grow_m: float) -> tuple[np.ndarray, np.ndarray]:
    """(target mask, approximate distance) for mesh + ``grow_m`` on ``grid``.

    The voxel distance transform gives the distance to the nearest inside voxel centre; the surface
    lies up to a voxel diagonal closer, so points in that uncertain layer get the exact surface
    distance instead. Points inside the mesh have distance 0.
    """
    s = grid.spacing_m
    dist = distance_to_mask(inside, s)
    layer = (~inside) & (dist <= grow_m + np.sqrt(3.0) * s)
    idx = np.flatnonzero(layer.ravel())
    exact = surface_distance(mesh, grid.points()[idx]) if idx.size else np.zeros(0)
    d = dist.ravel().astype(float)
    d[idx] = exact
    d[inside.ravel()] = 0.0
    d = d.reshape(grid.shape)
    return inside | (d <= grow_m), d


def build_defect_field(tumor: trimesh.Trimesh, *, grow_m: float, shell_m: float, reach_m: float,
                       spacing_m: float) -> DefectField:
    """Discretise tumour + ``grow_m`` (the planning target), the ``shell_m`` shell and the surroundings.

    ``reach_m`` is how far beyond the target an iceball can reach (its long semi-axis): points farther
    out can never be frozen by an iceball centred in the target and are left out.
    """
    lo, hi = tumor.bounds
    pad = grow_m + reach_m + 2 * spacing_m
    grid = PointGrid.covering(lo - pad, hi + pad, spacing_m)
    inside = inside_mesh_grid(tumor, grid)
    if not inside.any():
        # tumour thinner than the grid: keep the voxel nearest its centroid
        pts = grid.points()
        inside = np.zeros(grid.shape, bool)
        inside.ravel()[np.argmin(np.linalg.norm(pts - tumor.centroid, axis=1))] = True
    target, dist = grow_mask(tumor, grid, inside, grow_m)
    surface = boundary_of(target)
    cls = np.full(grid.shape, EXTERNAL, np.int8)
    cls[(dist <= shell_m) & ~target] = SHELL
    cls[target] = TARGET_INTERIOR
    cls[surface] = TARGET_SURFACE
    pts = grid.points()
    flat_index = np.arange(len(pts))
    ccls = cls.ravel()
    tgt = ccls <= TARGET_SURFACE
    center = pts[tgt].mean(axis=0)
    vol = float(tgt.sum()) * spacing_m ** 3
    log.debug("defect field: %d points (%d target) at %.2g mm", len(pts), int(tgt.sum()), spacing_m / constants.MM)
    return DefectField(pts, ccls, grid, flat_index, center, vol)


def target_fine_points(tumor: trimesh.Trimesh, grow_m: float, spacing_m: float) -> np.ndarray:
    """(P, 3) float: grid points of tumour + ``grow_m`` at ``spacing_m`` (the planner's own final check)."""
    lo, hi = tumor.bounds
    grid = PointGrid.covering(lo - grow_m - 2 * spacing_m, hi + grow_m + 2 * spacing_m, spacing_m)
    inside = inside_mesh_grid(tumor, grid)
    if grow_m > 0:
        inside, _ = grow_mask(tumor, grid, inside, grow_m)
    return grid.points()[inside.ravel()]
