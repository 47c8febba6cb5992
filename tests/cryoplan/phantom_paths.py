"""Brute-force needle-path checks for phantom tests: every grid hole against tumour points, by FCL."""

from __future__ import annotations

import numpy as np


def _bvh(mesh):
    import fcl

    m = fcl.BVHModel()
    m.beginModel(len(mesh.vertices), len(mesh.faces))
    m.addSubModel(np.asarray(mesh.vertices, float), np.asarray(mesh.faces, np.int32))
    m.endModel()
    return fcl.CollisionObject(m, fcl.Transform())


def _capsule(a, b, radius):
    import fcl

    d = b - a
    length = float(np.linalg.norm(d))
    z = d / length
    x = np.cross(z, [1.0, 0.0, 0.0])
    if np.linalg.norm(x) < 1e-6:
        x = np.cross(z, [0.0, 1.0, 0.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    rot = np.stack([x, y, z], axis=1)
    return fcl.CollisionObject(fcl.Capsule(radius, length), fcl.Transform(rot, (a + b) / 2))


def admissible(anatomy, holes_m, points_m, needle_length_m, extra_radius_m=0.0):
    """(n_holes, n_points) bool: the straight segment hole -> point keeps every forbidden structure's
    clearance (a capsule of radius clearance + extra_radius around the axis touches no forbidden surface)
    and is no longer than the needle."""
    import fcl

    holes_m, points_m = np.asarray(holes_m), np.asarray(points_m)
    ok = np.linalg.norm(points_m[None] - holes_m[:, None], axis=-1) <= needle_length_m
    for s in anatomy.forbidden:
        obj = _bvh(s.mesh)
        r = s.clearance_m + extra_radius_m
        for i, h in enumerate(holes_m):
            for j, p in enumerate(points_m):
                if not ok[i, j]:
                    continue
                req, res = fcl.CollisionRequest(), fcl.CollisionResult()
                if fcl.collide(_capsule(h, p, r), obj, req, res) > 0:
                    ok[i, j] = False
    return ok


def tumor_points(mesh, n_surface=200, n_inside=60, seed=0):
    """Surface vertices (evenly strided) and interior grid points of a tumour mesh (metres)."""
    v = np.asarray(mesh.vertices)
    surf = v[np.linspace(0, len(v) - 1, min(n_surface, len(v))).astype(int)]
    lo, hi = mesh.bounds
    g = np.stack(np.meshgrid(*[np.linspace(lo[k], hi[k], 6) for k in range(3)], indexing="ij"), -1).reshape(-1, 3)
    inside = g[mesh.contains(g)][:n_inside]
    return np.vstack([surf, inside, mesh.centroid[None]])
