"""The planning problem shared by the thesis and baseline planners: geometry, needles, defect counts.

A needle is determined by its iceball centre and its insertion-grid hole: the entry is the hole,
the direction runs from the hole through the iceball centre, and the tip lies
``center_offset_from_tip`` beyond the centre (thesis: the needle is the straight line through the
iceball centre and the tip). Before phase 4 an iceball has a free axis and no hole.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np

from cryoplan import constants
from cryoplan.collision import NeedleChecker
from cryoplan.defects import EXTERNAL, SHELL, TARGET_INTERIOR, TARGET_SURFACE, DefectField, ellipsoid_inside

log = logging.getLogger(__name__)

ANGLE_TOL_RAD = 1e-9
"""Slack on the inter-needle angle limit (float noise in arccos only)."""


@dataclass
class Problem:
    """Everything a planner needs, in SI units (metres, radians)."""

    a_m: float  # transverse semi-axis of the iceball
    c_m: float  # semi-axis along the needle
    offset_m: float  # tip to iceball centre
    needle_length_m: float
    radius_m: float
    holes_m: np.ndarray  # (H, 3)
    hole_ij: np.ndarray  # (H, 2) int
    hole_allowed: np.ndarray  # (H,) bool: not a forbidden hole
    grid_normal: np.ndarray
    checker: NeedleChecker
    field: DefectField
    max_angle_rad: float
    min_sep_m: float
    max_probes: int
    weights: dict[str, float]
    objective: str
    rejections: dict[str, int] = field(default_factory=dict)

    # -- needles -------------------------------------------------------------------------------
    def needle(self, center: np.ndarray, hole: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(entry, tip, unit direction) of the needle through ``hole`` whose iceball is centred at ``center``."""
        e = self.holes_m[hole]
        d = center - e
        d = d / np.linalg.norm(d)
        return e, center + d * self.offset_m, d

    def needle_ok(self, center: np.ndarray, hole: int) -> str | None:
        """None when the single needle is admissible, else the name of the failed constraint."""
        if not self.hole_allowed[hole]:
            return "forbidden_hole"
        e, t, d = self.needle(center, hole)
        if np.linalg.norm(t - e) > self.needle_length_m:
            return "needle_length"
        name = self.checker.blocking(e, t)
        return None if name is None else f"clearance:{name}"

    def pair_ok(self, c0, h0, c1, h1) -> str | None:
        e0, t0, d0 = self.needle(c0, h0)
        e1, t1, d1 = self.needle(c1, h1)
        if np.arccos(np.clip(d0 @ d1, -1, 1)) > self.max_angle_rad + ANGLE_TOL_RAD:
            return "inter_needle_angle"
        if self.checker.shafts_apart_m(e0, t0, e1, t1) < self.min_sep_m:
            return "needle_separation"
        return None

    def note(self, reason: str) -> None:
        self.rejections[reason] = self.rejections.get(reason, 0) + 1

    def hole_order(self, center: np.ndarray, pref_axis: np.ndarray | None) -> np.ndarray:
        """Allowed holes that can reach ``center``, by increasing angle between their needle and ``pref_axis``."""
        d = center - self.holes_m
        dist = np.linalg.norm(d, axis=1)
        dirs = d / dist[:, None]
        ok = self.hole_allowed & (dist + self.offset_m <= self.needle_length_m)
        idx = np.flatnonzero(ok)
        if pref_axis is None:
            pref_axis = -self.grid_normal if (center - self.holes_m.mean(0)) @ self.grid_normal < 0 else self.grid_normal
        ang = np.arccos(np.clip(dirs[idx] @ pref_axis, -1, 1))
        return idx[np.lexsort((idx, ang))]

    def hole_dirs(self, center: np.ndarray) -> np.ndarray:
        d = center - self.holes_m
        return d / np.linalg.norm(d, axis=1)[:, None]

    def compatible(self, j: int, center: np.ndarray, hole: int, centers, holes) -> str | None:
        """Check needle j (at ``center`` through ``hole``) against every other assigned needle, then alone
        (pairwise checks are cheap, the fcl clearance query last)."""
        for k in range(len(centers)):
            if k == j or holes[k] < 0:
                continue
            why = self.pair_ok(center, hole, centers[k], holes[k])
            if why is not None:
                return why
        return self.needle_ok(center, hole)

    def candidates(self, j: int, center: np.ndarray, pref_axis, centers, holes, limit: int) -> np.ndarray:
        """``hole_order`` filtered by the inter-needle angle to every other assigned needle (vectorised)."""
        order = self.hole_order(center, pref_axis)
        others = [k for k in range(len(centers)) if k != j and holes[k] >= 0]
        if others and len(order):
            dirs = self.hole_dirs(center)[order]
            od = np.array([self.axis_of(np.asarray(centers[k]), int(holes[k])) for k in others])
            cosmin = np.cos(self.max_angle_rad + ANGLE_TOL_RAD)
            order = order[(dirs @ od.T >= cosmin).all(axis=1)]
        return order[:limit]

    def axis_of(self, center: np.ndarray, hole: int) -> np.ndarray:
        d = center - self.holes_m[hole]
        return d / np.linalg.norm(d)


# ----------------------------------------------------------------------------------------------
# defect bookkeeping


class Evaluator:
    """Membership of every defect point in every iceball, with incremental single-iceball updates."""

    def __init__(self, problem: Problem, centers: np.ndarray, axes: np.ndarray):
        self.p = problem
        f = problem.field
        self.points = f.points
        self._pts32 = f.points.astype(np.float32)
        self._x = f.points[:, 0]  # non-decreasing: the defect points keep the grid's x-major order
        self.cls = f.cls
        self.interior = f.cls == TARGET_INTERIOR
        self.surface = f.cls == TARGET_SURFACE
        self.target = self.interior | self.surface
        self.shell = f.cls == SHELL
        self.external = f.cls == EXTERNAL
        self.n_target = int(self.target.sum())
        self.centers = np.array(centers, float).reshape(-1, 3)
        self.axes = np.array(axes, float).reshape(-1, 3)
        self.rows = np.stack([self._row(c, u) for c, u in zip(self.centers, self.axes)]) if len(self.centers) else \
            np.zeros((0, len(self.points)), bool)
        self.count = self.rows.sum(axis=0).astype(np.int16)

    def _row(self, center, axis) -> np.ndarray:
        reach = max(self.p.a_m, self.p.c_m)
        lo, hi = np.searchsorted(self._x, [center[0] - reach, center[0] + reach])
        row = np.zeros(len(self.points), bool)
        row[lo:hi] = ellipsoid_inside(self._pts32[lo:hi], np.float32(center), np.float32(axis),
                                      self.p.a_m, self.p.c_m)
        return row

    @property
    def n(self) -> int:
        return len(self.centers)

    def counts(self, count: np.ndarray | None = None) -> dict[str, int]:
        c = self.count if count is None else count
        frozen = c > 0
        return {
            "T_E": int((self.external & frozen).sum()),
            "T_C": int((self.shell & frozen).sum()),
            "I_I": int((c >= 2).sum()),
            "T_I": int((self.interior & ~frozen).sum()),
            "T_S": int((self.surface & ~frozen).sum()),
        }

    def objective(self, counts: dict[str, int]) -> float:
        w = self.p.weights
        if self.p.objective == "thesis":
            return abs(sum(counts[k] * w[k] for k in counts))  # eq. (4.2) as printed
        return float(sum(counts[k] * abs(w[k]) for k in counts))

    def uncovered(self, count: np.ndarray | None = None) -> np.ndarray:
        c = self.count if count is None else count
        return self.target & (c == 0)

    def covered_target(self, count: np.ndarray | None = None) -> int:
        c = self.count if count is None else count
        return int((self.target & (c > 0)).sum())

    def trial(self, j: int, center, axis):
        """(count, row) if iceball j moved to (center, axis), without committing."""
        row = self._row(center, axis)
        if j < self.n:
            count = self.count - self.rows[j] + row
        else:
            count = self.count + row
        return count, row

    def commit(self, j: int, center, axis, count=None, row=None) -> None:
        if row is None:
            count, row = self.trial(j, center, axis)
        if j < self.n:
            self.centers[j] = center
            self.axes[j] = axis
            self.rows[j] = row
        else:
            self.centers = np.vstack([self.centers, center])
            self.axes = np.vstack([self.axes, axis])
            self.rows = np.vstack([self.rows, row[None]])
        self.count = count.astype(np.int16)

    def remove(self, j: int) -> None:
        self.count = (self.count - self.rows[j]).astype(np.int16)
        keep = np.arange(self.n) != j
        self.centers, self.axes, self.rows = self.centers[keep], self.axes[keep], self.rows[keep]

    def copy(self) -> "Evaluator":
        other = object.__new__(Evaluator)
        other.__dict__.update(self.__dict__)
        other.centers, other.axes = self.centers.copy(), self.axes.copy()
        other.rows, other.count = self.rows.copy(), self.count.copy()
        return other


def mm(x_m) -> float:
    return float(x_m) / constants.MM
