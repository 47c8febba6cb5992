"""A regular voxel grid in patient RAS: shape, spacing and origin, with its affine.

Voxel ``(i, j, k)`` has its centre at ``origin_ras_m + spacing_m * (i, j, k)``;
axes are aligned with R, A, S. The NIfTI affine maps voxel indices to RAS mm.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from bioheat.errors import BioheatInputError


@dataclasses.dataclass(frozen=True)
class Grid:
    """An axis-aligned voxel grid.

    Attributes
    ----------
    shape : (3,) int
        Number of voxels along R, A, S; each at least 1.
    spacing_m : float
        Isotropic voxel edge length (m), positive and finite.
    origin_ras_m : (3,) float
        RAS position (m) of the centre of voxel (0, 0, 0).
    """

    shape: tuple[int, int, int]
    spacing_m: float
    origin_ras_m: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        shape = tuple(int(n) for n in self.shape)
        origin = tuple(float(x) for x in self.origin_ras_m)
        if len(shape) != 3 or any(n < 1 for n in shape):
            raise BioheatInputError(f"grid: shape must be three positive integers, got {self.shape}")
        if not (math.isfinite(self.spacing_m) and self.spacing_m > 0):
            raise BioheatInputError(f"grid: spacing_m must be positive and finite, got {self.spacing_m}")
        if len(origin) != 3 or not all(math.isfinite(x) for x in origin):
            raise BioheatInputError(f"grid: origin_ras_m must be three finite numbers, got {self.origin_ras_m}")
        object.__setattr__(self, "shape", shape)
        object.__setattr__(self, "spacing_m", float(self.spacing_m))
        object.__setattr__(self, "origin_ras_m", origin)

    @classmethod
    def covering(cls, lo_ras_m, hi_ras_m, spacing_m: float) -> "Grid":
        """The smallest grid of ``spacing_m`` whose voxel centres span the box [lo, hi]."""
        lo = np.asarray(lo_ras_m, float)
        hi = np.asarray(hi_ras_m, float)
        if lo.shape != (3,) or hi.shape != (3,) or np.any(hi < lo):
            raise BioheatInputError(f"grid: bad box lo={lo.tolist()} hi={hi.tolist()}")
        n = np.ceil((hi - lo) / spacing_m).astype(int) + 1
        centre = 0.5 * (lo + hi)
        origin = centre - 0.5 * (n - 1) * spacing_m
        return cls(tuple(int(v) for v in n), spacing_m, tuple(float(v) for v in origin))

    @property
    def size(self) -> int:
        return int(np.prod(self.shape))

    @property
    def voxel_volume_m3(self) -> float:
        return self.spacing_m**3

    @property
    def ras_mm_from_ijk(self) -> np.ndarray:
        """(4, 4) float: voxel index -> RAS mm (the NIfTI affine)."""
        a = np.eye(4)
        a[:3, :3] *= self.spacing_m * 1e3
        a[:3, 3] = np.asarray(self.origin_ras_m) * 1e3
        return a

    def axes_ras_m(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Voxel-centre coordinates (m) along each axis."""
        return tuple(self.origin_ras_m[d] + self.spacing_m * np.arange(self.shape[d]) for d in range(3))

    def centres_ras_m(self) -> np.ndarray:
        """(nx, ny, nz, 3) float: every voxel centre in RAS metres."""
        x, y, z = self.axes_ras_m()
        return np.stack(np.meshgrid(x, y, z, indexing="ij"), axis=-1)

    def ijk_from_ras_m(self, points_ras_m) -> np.ndarray:
        """(n, 3) float: continuous voxel indices of RAS points."""
        p = np.atleast_2d(np.asarray(points_ras_m, float))
        return (p - np.asarray(self.origin_ras_m)) / self.spacing_m

    def to_dict(self) -> dict:
        return {
            "shape": list(self.shape),
            "spacing_m": self.spacing_m,
            "origin_ras_m": list(self.origin_ras_m),
            "ras_mm_from_ijk": self.ras_mm_from_ijk.tolist(),
        }
